"""What holds or marks the glass: the opaque mount and the matte front-surface markers.

The mount (:class:`MountSpec`) is opaque and diffuse. The built-in scenes hold
plates in a frame whose front face is coplanar with the glass's front surface
and the cylinder on a plinth whose front face is tangent to the cylinder: the
reconstruction may use the mount's directly measured depth as a position cue.
Every scene also exists without a mount (``MountSpec(kind="none")``), the
object then seen against the bare board.

Markers (:class:`MarkerSpec`) are small matte stickers on the front surface:
opaque and diffuse, seen directly by the camera, hiding the glass behind them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate._fields import finite_float, from_json_object, positive_float
from glassgauge.simulate.body import MountPanel, ObjectBase

__all__ = ["MarkerSpec", "MountSpec"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class MountSpec:
    """The opaque holder of the object.

    Parameters
    ----------
    kind : {"frame", "none"}
        ``"frame"``: the object's default holder (a frame around plates and
        lenses, a plinth under the cylinder) whose front face is coplanar with
        the front vertex of the object; ``"none"``: no mount.
    width_mm : float
        Frame width (plinth height for the cylinder), mm.
    reflectance : float
        Diffuse reflectance at 860 nm, in (0, 1]; anodised or painted metal
        is dark, about 0.2-0.4 (the default 0.3 is an assumption, not measured).
    """

    kind: str = "frame"
    width_mm: float = 40.0
    reflectance: float = 0.3

    def __post_init__(self) -> None:
        if self.kind not in ("frame", "none"):
            raise GlassgaugeError(f"MountSpec.kind: expected 'frame' or 'none', got {self.kind!r}")
        object.__setattr__(self, "width_mm", positive_float(self.width_mm, "MountSpec.width_mm"))
        r = finite_float(self.reflectance, "MountSpec.reflectance")
        if not 0 < r <= 1:
            raise GlassgaugeError(f"MountSpec.reflectance: expected a value in (0, 1], got {r}")
        object.__setattr__(self, "reflectance", r)

    def panels(self, obj: ObjectBase) -> tuple[MountPanel, ...]:
        """The mount's panels in the object's local frame."""
        return () if self.kind == "none" else obj.default_mount_panels(self.width_mm)

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {"kind": self.kind, "width_mm": self.width_mm, "reflectance": self.reflectance}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> MountSpec:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "mount")



def _xy_pairs(value: object) -> object:
    """A JSON list of ``[x, y]`` lists as a tuple of tuples (anything else is left to the checks)."""
    if not isinstance(value, list):
        return value
    return tuple(tuple(p) if isinstance(p, list) else p for p in value)


@dataclass(frozen=True)
class MarkerSpec:
    """Small matte stickers on the object's front surface (a position cue a user can add).

    A camera ray that meets the front surface inside a marker ends there: the
    marker is opaque and diffuse (its thickness, about 0.1 mm for a label, is
    neglected) and the glass behind it is hidden. Markers are off when
    ``xy_mm`` is empty.

    Parameters
    ----------
    xy_mm : tuple of (x, y)
        Marker centres in the object's local front coordinates, mm; a marker
        covers the front-surface points whose local ``(x, y)`` lie in it.
    size_mm : float
        Side of a square marker or diameter of a disc, mm.
    shape : {"square", "disc"}
        Marker outline (squares with sides along local x and y).
    reflectance : float
        Diffuse reflectance at 860 nm, in (0, 1]; white paper labels are about
        0.8 (an assumption, not measured).
    """

    xy_mm: tuple[tuple[float, float], ...] = ()
    size_mm: float = 8.0
    shape: str = "square"
    reflectance: float = 0.8

    def __post_init__(self) -> None:
        if not isinstance(self.xy_mm, list | tuple):
            raise GlassgaugeError(f"MarkerSpec.xy_mm: expected a list of [x, y] pairs, got {self.xy_mm!r}")
        pts = []
        for p in self.xy_mm:
            if not isinstance(p, list | tuple) or len(p) != 2:
                raise GlassgaugeError(f"MarkerSpec.xy_mm: expected [x, y] pairs, got {p!r}")
            pts.append((finite_float(p[0], "MarkerSpec.xy_mm"), finite_float(p[1], "MarkerSpec.xy_mm")))
        object.__setattr__(self, "xy_mm", tuple(pts))
        object.__setattr__(self, "size_mm", positive_float(self.size_mm, "MarkerSpec.size_mm"))
        if self.shape not in ("square", "disc"):
            raise GlassgaugeError(f"MarkerSpec.shape: expected 'square' or 'disc', got {self.shape!r}")
        r = finite_float(self.reflectance, "MarkerSpec.reflectance")
        if not 0 < r <= 1:
            raise GlassgaugeError(f"MarkerSpec.reflectance: expected a value in (0, 1], got {r}")
        object.__setattr__(self, "reflectance", r)

    @property
    def enabled(self) -> bool:
        """Whether there is any marker."""
        return bool(self.xy_mm)

    def contains(self, p: F64) -> NDArray[np.bool_]:
        """Whether local points ``(..., 3)`` lie inside a marker (by their x, y; NaN: False)."""
        out = np.zeros(np.shape(p)[:-1], dtype=bool)
        half = self.size_mm / 2
        with np.errstate(invalid="ignore"):
            for cx, cy in self.xy_mm:
                dx, dy = p[..., 0] - cx, p[..., 1] - cy
                if self.shape == "disc":
                    out |= dx * dx + dy * dy <= half * half
                else:
                    out |= (np.abs(dx) <= half) & (np.abs(dy) <= half)
        return out

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {
            "xy_mm": [list(p) for p in self.xy_mm],
            "size_mm": self.size_mm,
            "shape": self.shape,
            "reflectance": self.reflectance,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> MarkerSpec:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "markers", {"xy_mm": _xy_pairs})
