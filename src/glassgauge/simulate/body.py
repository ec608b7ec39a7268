"""What every glass object is made of: an outline, a glass body, mount panels and the shared base.

An object is a front surface, a back surface and a lateral outline
(:class:`Outline`) in its local frame (:mod:`glassgauge.simulate.pose`): a ray
enters the glass through the front surface inside the outline and must leave
through the back surface inside the outline; anything else (side walls, step
walls) is an *edge* ray whose light is lost. :class:`MountPanel` is one opaque
plane of a holder; :class:`ObjectBase` gives every object family its JSON form,
bounds, default markers and default mount.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate._fields import positive_float
from glassgauge.simulate.pose import Pose
from glassgauge.simulate.surfaces import EPS_MM, StepSurface, Surface

__all__ = ["GlassBody", "MountPanel", "ObjectBase", "Outline"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Outline:
    """Lateral extent of an object in its local ``(x, y)``.

    ``kind="rect"``: ``|x| <= half_width_mm`` and ``|y| <= half_height_mm``;
    ``kind="circle"``: ``x^2 + y^2 <= half_width_mm^2``;
    ``kind="band"``: ``|y| <= half_height_mm`` only (a cylinder bounds x itself).
    """

    kind: str
    half_width_mm: float
    half_height_mm: float

    def __post_init__(self) -> None:
        if self.kind not in ("rect", "circle", "band"):
            raise GlassgaugeError(f"Outline.kind: expected 'rect', 'circle' or 'band', got {self.kind!r}")
        positive_float(self.half_width_mm, "Outline.half_width_mm")
        positive_float(self.half_height_mm, "Outline.half_height_mm")

    def contains(self, p: F64) -> NDArray[np.bool_]:
        """Whether local points ``(..., 3)`` lie inside the outline (NaN: False)."""
        x, y = p[..., 0], p[..., 1]
        with np.errstate(invalid="ignore"):
            if self.kind == "circle":
                return np.asarray(x * x + y * y <= self.half_width_mm**2)
            inside_y = np.abs(y) <= self.half_height_mm
            if self.kind == "band":
                return np.asarray(inside_y)
            return np.asarray((np.abs(x) <= self.half_width_mm) & inside_y)


@dataclass(frozen=True)
class GlassBody:
    """Front and back surface, outline and optional step walls, local frame."""

    front: Surface
    back: Surface
    outline: Outline
    walls: StepSurface | None = None

    def thickness_along_normal(self, a1: F64, n1: F64) -> F64:
        """Distance from front points ``a1`` along the inward normal ``n1`` to the back.

        docs/physics.md section 6: the thickness at A1 is ``tau`` with
        ``A1 + tau n1`` on the back surface, ``n1`` the front normal pointing
        into the glass (local ``+z`` orientation of :mod:`surfaces`). NaN where
        the normal line leaves through the outline or misses the back.
        """
        tau = self.back.intersect(a1, n1)
        p = a1 + tau[..., None] * n1
        ok = self.outline.contains(p)
        return np.where(ok, tau, np.nan)



@dataclass(frozen=True)
class MountPanel:
    """Opaque planar panel ``z = z_mm`` of the mount, local frame of the object.

    Covers ``x_range_mm x y_range_mm`` minus ``window`` (an :class:`Outline`
    the glass shows through), if given.
    """

    z_mm: float
    x_range_mm: tuple[float, float]
    y_range_mm: tuple[float, float]
    window: Outline | None = None

    def intersect(self, o: F64, d: F64) -> F64:
        """Ray parameter of the hit on the panel (local rays), NaN if none."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.z_mm - o[..., 2]) / d[..., 2]
        p = o + t[..., None] * d
        x, y = p[..., 0], p[..., 1]
        with np.errstate(invalid="ignore"):
            ok = (
                np.isfinite(t)
                & (t > EPS_MM)
                & (x >= self.x_range_mm[0])
                & (x <= self.x_range_mm[1])
                & (y >= self.y_range_mm[0])
                & (y <= self.y_range_mm[1])
            )
        if self.window is not None:
            ok &= ~self.window.contains(p)
        return np.where(ok, t, np.nan)



class ObjectBase:
    """Shared JSON handling of the object specifications."""

    kind: ClassVar[str]
    pose: Pose

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form with a ``kind`` key; :func:`object_from_dict` inverts it."""
        out: dict[str, object] = {"kind": self.kind}
        for name in self.__dataclass_fields__:  # type: ignore[attr-defined]
            value = getattr(self, name)
            if isinstance(value, Pose):
                out[name] = value.to_dict()
            elif isinstance(value, tuple):
                out[name] = list(value)
            else:
                out[name] = value
        return out

    def body(self) -> GlassBody:  # pragma: no cover - interface
        """The analytic surfaces in the local frame."""
        raise NotImplementedError

    def local_bounds_mm(self, panels: tuple[MountPanel, ...] = ()) -> tuple[F64, F64]:
        """Axis-aligned box ``(lo, hi)`` (local frame, mm) holding the glass and ``panels``.

        The surfaces' heights are sampled on a 9 x 9 grid over the outline's
        bounding box (their extremes lie on its centre, edges or corners).
        """
        body = self.body()
        hw, hh = body.outline.half_width_mm, body.outline.half_height_mm
        g = np.linspace(-1.0, 1.0, 9)
        x, y = np.meshgrid(g * hw, g * hh)
        with np.errstate(invalid="ignore"):
            zs = np.concatenate([body.front.z_at(x, y).ravel(), body.back.z_at(x, y).ravel(), [0.0]])
        zs = zs[np.isfinite(zs)]
        lo = np.array([-hw, -hh, zs.min()])
        hi = np.array([hw, hh, max(zs.max(), self._depth_mm())])
        for panel in panels:
            lo = np.minimum(lo, [panel.x_range_mm[0], panel.y_range_mm[0], panel.z_mm])
            hi = np.maximum(hi, [panel.x_range_mm[1], panel.y_range_mm[1], panel.z_mm])
        return lo, hi

    def _depth_mm(self) -> float:
        """Extra depth of the glass not seen by the surfaces' heights (the cylinder's far half)."""
        return 0.0

    def default_marker_xy_mm(self, size_mm: float) -> tuple[tuple[float, float], ...]:
        """Centres of 4 markers near the corners of the outline (local x, y), inset to hold them whole."""
        body = self.body()
        hw, hh = body.outline.half_width_mm, body.outline.half_height_mm
        ix = hw - max(0.15 * hw, 1.5 * size_mm)
        iy = hh - max(0.15 * hh, 1.5 * size_mm)
        return ((-ix, -iy), (ix, -iy), (-ix, iy), (ix, iy))

    def default_mount_panels(self, width_mm: float) -> tuple[MountPanel, ...]:
        """A frame of the given width around the outline, coplanar with the front vertex."""
        body = self.body()
        hw, hh = body.outline.half_width_mm, body.outline.half_height_mm
        return (
            MountPanel(
                z_mm=0.0,
                x_range_mm=(-hw - width_mm, hw + width_mm),
                y_range_mm=(-hh - width_mm, hh + width_mm),
                window=body.outline,
            ),
        )

