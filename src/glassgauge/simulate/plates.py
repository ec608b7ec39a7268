"""Flat-fronted glass: the plane-parallel plate, the wedge and the stepped plate.

All three have the front surface ``z = 0`` in the local frame
(:mod:`glassgauge.simulate.pose`) and a rectangular outline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate._fields import finite_float, positive_float
from glassgauge.simulate.body import GlassBody, ObjectBase, Outline
from glassgauge.simulate.pose import Pose
from glassgauge.simulate.surfaces import PlaneSurface, StepSurface

__all__ = ["PlateObject", "StepObject", "WedgeObject"]


@dataclass(frozen=True)
class PlateObject(ObjectBase):
    """Plane-parallel plate: front ``z = 0``, back ``z = thickness_mm``."""

    kind: ClassVar[str] = "plate"
    width_mm: float = 200.0
    height_mm: float = 200.0
    thickness_mm: float = 30.0
    pose: Pose = field(default_factory=Pose)

    def __post_init__(self) -> None:
        for name in ("width_mm", "height_mm", "thickness_mm"):
            object.__setattr__(self, name, positive_float(getattr(self, name), f"PlateObject.{name}"))

    def body(self) -> GlassBody:
        return GlassBody(
            front=PlaneSurface(0.0),
            back=PlaneSurface(self.thickness_mm),
            outline=Outline("rect", self.width_mm / 2, self.height_mm / 2),
        )


@dataclass(frozen=True)
class WedgeObject(ObjectBase):
    """Wedge plate: front ``z = 0``, back ``z = thickness_mm + tan(wedge_deg) x``.

    ``thickness_mm`` is the thickness on the local z axis; with the front normal
    along z the thickness at ``x`` is ``thickness_mm + tan(wedge_deg) x``.
    """

    kind: ClassVar[str] = "wedge"
    width_mm: float = 200.0
    height_mm: float = 200.0
    thickness_mm: float = 25.0
    wedge_deg: float = 3.0
    pose: Pose = field(default_factory=Pose)

    def __post_init__(self) -> None:
        for name in ("width_mm", "height_mm", "thickness_mm"):
            object.__setattr__(self, name, positive_float(getattr(self, name), f"WedgeObject.{name}"))
        w = finite_float(self.wedge_deg, "WedgeObject.wedge_deg")
        thin = self.thickness_mm - abs(math.tan(math.radians(w))) * self.width_mm / 2
        if not -45 < w < 45 or thin <= 0:
            raise GlassgaugeError(
                f"WedgeObject.wedge_deg: expected an angle that keeps the thin edge positive, got {w}"
            )
        object.__setattr__(self, "wedge_deg", w)

    def body(self) -> GlassBody:
        return GlassBody(
            front=PlaneSurface(0.0),
            back=PlaneSurface(self.thickness_mm, slope_x=math.tan(math.radians(self.wedge_deg))),
            outline=Outline("rect", self.width_mm / 2, self.height_mm / 2),
        )



@dataclass(frozen=True)
class StepObject(ObjectBase):
    """Stepped plate: flat front ``z = 0``, back in equal-width steps along x.

    ``thicknesses_mm[i]`` is the thickness of the i-th step from ``-x`` to ``+x``.
    """

    kind: ClassVar[str] = "step"
    width_mm: float = 240.0
    height_mm: float = 200.0
    thicknesses_mm: tuple[float, ...] = (30.0, 25.0, 20.0)
    pose: Pose = field(default_factory=Pose)

    def __post_init__(self) -> None:
        for name in ("width_mm", "height_mm"):
            object.__setattr__(self, name, positive_float(getattr(self, name), f"StepObject.{name}"))
        ts = tuple(positive_float(t, "StepObject.thicknesses_mm") for t in self.thicknesses_mm)
        if not ts:
            raise GlassgaugeError("StepObject.thicknesses_mm: expected at least one thickness")
        object.__setattr__(self, "thicknesses_mm", ts)

    def body(self) -> GlassBody:
        k = len(self.thicknesses_mm)
        edges = tuple(-self.width_mm / 2 + self.width_mm * i / k for i in range(1, k))
        back = StepSurface(edges, self.thicknesses_mm)
        return GlassBody(
            front=PlaneSurface(0.0),
            back=back,
            outline=Outline("rect", self.width_mm / 2, self.height_mm / 2),
            walls=back,
        )

