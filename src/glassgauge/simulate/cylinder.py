"""A solid glass cylinder standing on a plinth (the paper's Fig. 5 object)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from glassgauge.simulate._fields import positive_float
from glassgauge.simulate.body import GlassBody, MountPanel, ObjectBase, Outline
from glassgauge.simulate.pose import Pose
from glassgauge.simulate.surfaces import CylinderSurface

__all__ = ["CylinderObject"]


@dataclass(frozen=True)
class CylinderObject(ObjectBase):
    """Solid glass cylinder standing along local y (the paper's Fig. 5 object).

    Front line at ``z = 0``, axis at ``z = diameter_mm / 2``, ``|y| <= height_mm / 2``.
    The thickness along the front normal is the diameter.
    """

    kind: ClassVar[str] = "cylinder"
    diameter_mm: float = 80.0
    height_mm: float = 200.0
    pose: Pose = field(default_factory=Pose)

    def __post_init__(self) -> None:
        for name in ("diameter_mm", "height_mm"):
            object.__setattr__(self, name, positive_float(getattr(self, name), f"CylinderObject.{name}"))

    def _depth_mm(self) -> float:
        return self.diameter_mm

    def body(self) -> GlassBody:
        cyl = CylinderSurface(self.diameter_mm / 2)
        return GlassBody(front=cyl, back=cyl, outline=Outline("band", self.diameter_mm / 2, self.height_mm / 2))

    def default_marker_xy_mm(self, size_mm: float) -> tuple[tuple[float, float], ...]:
        """Centres of 3 markers on the cylinder's front line."""
        y = 0.6 * self.height_mm / 2
        return ((0.0, -y), (0.0, 0.0), (0.0, y))

    def default_mount_panels(self, width_mm: float) -> tuple[MountPanel, ...]:
        """A plinth below the cylinder (``+y`` is down), front face tangent to it."""
        r = self.diameter_mm / 2
        y0 = self.height_mm / 2
        return (MountPanel(z_mm=0.0, x_range_mm=(-r - width_mm, r + width_mm), y_range_mm=(y0, y0 + width_mm)),)

