"""Round lenses with spherical or plane surfaces (plano-convex, meniscus, ...)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate._fields import finite_float, positive_float
from glassgauge.simulate.body import GlassBody, MountPanel, ObjectBase, Outline
from glassgauge.simulate.pose import Pose
from glassgauge.simulate.surfaces import PlaneSurface, SphereSurface, Surface

__all__ = ["LensObject"]


@dataclass(frozen=True)
class LensObject(ObjectBase):
    """Round lens with spherical (or plane) surfaces.

    Front vertex at ``z = 0`` with radius ``front_radius_mm``, back vertex at
    ``z = center_thickness_mm`` with ``back_radius_mm``; radii follow
    :class:`SphereSurface` (positive bulges towards the camera), ``None`` is a
    plane. Plano-convex: ``front_radius_mm > 0, back_radius_mm=None``;
    meniscus: both positive, ``back_radius_mm > front_radius_mm``.
    """

    kind: ClassVar[str] = "lens"
    diameter_mm: float = 200.0
    center_thickness_mm: float = 30.0
    front_radius_mm: float | None = 1500.0
    back_radius_mm: float | None = None
    pose: Pose = field(default_factory=Pose)

    def __post_init__(self) -> None:
        for name in ("diameter_mm", "center_thickness_mm"):
            object.__setattr__(self, name, positive_float(getattr(self, name), f"LensObject.{name}"))
        for name in ("front_radius_mm", "back_radius_mm"):
            r = getattr(self, name)
            if r is not None:
                r = finite_float(r, f"LensObject.{name}")
                if abs(r) <= self.diameter_mm / 2:
                    raise GlassgaugeError(
                        f"LensObject.{name}: expected |radius| > diameter/2 = {self.diameter_mm / 2}, got {r}"
                    )
                object.__setattr__(self, name, r)
        edge = self.edge_thickness_mm
        if not edge > 0:
            raise GlassgaugeError(f"LensObject: the surfaces cross inside the diameter (edge thickness {edge:.3f} mm)")

    def _surface(self, vertex: float, r: float | None) -> Surface:
        return PlaneSurface(vertex) if r is None else SphereSurface(vertex, r)

    @property
    def edge_thickness_mm(self) -> float:
        """Axial thickness at the rim, mm."""
        rim = np.array(self.diameter_mm / 2)
        zf = float(self._surface(0.0, self.front_radius_mm).z_at(rim, np.array(0.0)))
        zb = float(self._surface(self.center_thickness_mm, self.back_radius_mm).z_at(rim, np.array(0.0)))
        return zb - zf

    def body(self) -> GlassBody:
        return GlassBody(
            front=self._surface(0.0, self.front_radius_mm),
            back=self._surface(self.center_thickness_mm, self.back_radius_mm),
            outline=Outline("circle", self.diameter_mm / 2, self.diameter_mm / 2),
        )

    def default_marker_xy_mm(self, size_mm: float) -> tuple[tuple[float, float], ...]:
        """Centres of 4 markers on the diagonals, at 70 % of the radius."""
        a = 0.7 * self.diameter_mm / 2 / math.sqrt(2.0)
        return ((-a, -a), (a, -a), (-a, a), (a, a))

    def default_mount_panels(self, width_mm: float) -> tuple[MountPanel, ...]:
        """A square frame around the rim, coplanar with the front vertex."""
        r = self.diameter_mm / 2
        return (
            MountPanel(
                z_mm=0.0,
                x_range_mm=(-r - width_mm, r + width_mm),
                y_range_mm=(-r - width_mm, r + width_mm),
                window=Outline("circle", r, r),
            ),
        )

