"""Analytic optical surfaces in an object's local frame, vectorised over rays.

Every surface lives in the local frame of its object (origin at the front
vertex, local ``z`` along the object's axis, pointing away from the camera;
see :mod:`glassgauge.simulate.objects`). A surface answers two questions for
rays ``p(t) = o + t d`` given as arrays of shape ``(..., 3)``:

- :meth:`intersect`: the smallest ray parameter ``t > eps`` at which the ray
  meets the surface's valid sheet, NaN where it does not (with unit ``d`` the
  parameter is a distance in mm);
- :meth:`normal`: the unit normal at points on the surface, oriented with a
  non-negative local ``z`` component (pointing "backwards", away from the
  camera side of the object).

Sheets: a sphere is restricted to the hemisphere that holds its vertex, a
cylinder is the whole (convex) cylinder, a stepped plane is a set of planar
pieces over ``x`` intervals joined by walls that :meth:`StepSurface.crosses_wall`
reports.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError

__all__ = [
    "CylinderSurface",
    "PlaneSurface",
    "SphereSurface",
    "StepSurface",
    "Surface",
]

F64 = NDArray[np.float64]

#: Smallest accepted ray parameter, mm: keeps a ray from re-hitting the surface it starts on.
EPS_MM = 1e-9


def _finite(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GlassgaugeError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _orient_back(n: F64) -> F64:
    """Flip normals so that their local z component is non-negative."""
    return np.where(n[..., 2:3] < 0, -n, n)


def _smallest_positive(t0: F64, t1: F64, ok0: NDArray[np.bool_], ok1: NDArray[np.bool_]) -> F64:
    """Per ray, the smaller of two accepted roots above ``EPS_MM``; NaN if none."""
    a = np.where(ok0 & (t0 > EPS_MM), t0, np.inf)
    b = np.where(ok1 & (t1 > EPS_MM), t1, np.inf)
    t = np.minimum(a, b)
    return np.where(np.isfinite(t), t, np.nan)


class Surface:
    """Interface of an analytic surface (see the module docstring)."""

    def intersect(self, o: F64, d: F64) -> F64:  # pragma: no cover - interface
        """Smallest ``t > eps`` with ``o + t d`` on the surface, shape ``(...)``; NaN if none."""
        raise NotImplementedError

    def normal(self, p: F64) -> F64:  # pragma: no cover - interface
        """Unit normal at surface points ``p (..., 3)``, local ``z`` component >= 0."""
        raise NotImplementedError

    def z_at(self, x: F64, y: F64) -> F64:  # pragma: no cover - interface
        """Surface height ``z(x, y)`` (NaN where the sheet has no point)."""
        raise NotImplementedError


@dataclass(frozen=True)
class PlaneSurface(Surface):
    """Plane ``z = z0_mm + slope_x x + slope_y y``.

    Intersection: with ``m = (-slope_x, -slope_y, 1)``,
    ``t = (z0 - o.m) / (d.m)``; normal ``m / |m|``.
    """

    z0_mm: float = 0.0
    slope_x: float = 0.0
    slope_y: float = 0.0

    def __post_init__(self) -> None:
        for name in ("z0_mm", "slope_x", "slope_y"):
            object.__setattr__(self, name, _finite(getattr(self, name), f"PlaneSurface.{name}"))

    @property
    def _m(self) -> F64:
        return np.array([-self.slope_x, -self.slope_y, 1.0])

    def intersect(self, o: F64, d: F64) -> F64:
        m = self._m
        den = d @ m
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.z0_mm - o @ m) / den
        return np.where(np.isfinite(t) & (t > EPS_MM), t, np.nan)

    def normal(self, p: F64) -> F64:
        m = self._m / np.linalg.norm(self._m)
        return np.broadcast_to(m, np.shape(p)).copy()

    def z_at(self, x: F64, y: F64) -> F64:
        return self.z0_mm + self.slope_x * np.asarray(x) + self.slope_y * np.asarray(y)


@dataclass(frozen=True)
class SphereSurface(Surface):
    """Spherical cap with its vertex at ``(0, 0, vertex_z_mm)`` on the local z axis.

    The centre is ``C = (0, 0, vertex_z_mm + radius_mm)``: a positive radius
    bulges towards the camera (-z), a negative one away from it. Only the
    hemisphere holding the vertex, ``(p - C).(V - C) > 0``, is the surface.
    Intersection solves ``|o + t d - C|^2 = R^2``.
    """

    vertex_z_mm: float
    radius_mm: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertex_z_mm", _finite(self.vertex_z_mm, "SphereSurface.vertex_z_mm"))
        r = _finite(self.radius_mm, "SphereSurface.radius_mm")
        if r == 0.0:
            raise GlassgaugeError("SphereSurface.radius_mm: expected a non-zero radius (use a plane)")
        object.__setattr__(self, "radius_mm", r)

    @property
    def centre(self) -> F64:
        """Centre of the sphere, local frame, mm."""
        return np.array([0.0, 0.0, self.vertex_z_mm + self.radius_mm])

    def intersect(self, o: F64, d: F64) -> F64:
        c = self.centre
        oc = o - c
        a = np.einsum("...i,...i->...", d, d)
        b = np.einsum("...i,...i->...", d, oc)
        cc = np.einsum("...i,...i->...", oc, oc) - self.radius_mm**2
        disc = b * b - a * cc
        root = np.sqrt(np.maximum(disc, 0.0))
        t0 = (-b - root) / a
        t1 = (-b + root) / a
        side = -self.radius_mm  # (V - C) z component
        ok = disc >= 0
        z0 = o[..., 2] + t0 * d[..., 2] - c[2]
        z1 = o[..., 2] + t1 * d[..., 2] - c[2]
        return _smallest_positive(t0, t1, ok & (z0 * side > 0), ok & (z1 * side > 0))

    def normal(self, p: F64) -> F64:
        n = (p - self.centre) / abs(self.radius_mm)
        return _orient_back(n)

    def z_at(self, x: F64, y: F64) -> F64:
        r2 = np.asarray(x) ** 2 + np.asarray(y) ** 2
        with np.errstate(invalid="ignore"):
            sag = np.sign(self.radius_mm) * (abs(self.radius_mm) - np.sqrt(self.radius_mm**2 - r2))
        return self.vertex_z_mm + sag


@dataclass(frozen=True)
class CylinderSurface(Surface):
    """Circular cylinder with axis parallel to local y through ``(0, *, radius_mm)``.

    Its front line (nearest the camera) is ``z = 0``. Intersection solves
    ``(o_x + t d_x)^2 + (o_z + t d_z - R)^2 = R^2`` and takes the smallest
    positive root, which is the entry from outside and the exit from inside.
    """

    radius_mm: float

    def __post_init__(self) -> None:
        r = _finite(self.radius_mm, "CylinderSurface.radius_mm")
        if r <= 0:
            raise GlassgaugeError(f"CylinderSurface.radius_mm: expected a positive radius, got {r}")
        object.__setattr__(self, "radius_mm", r)

    def intersect(self, o: F64, d: F64) -> F64:
        r = self.radius_mm
        ox, oz = o[..., 0], o[..., 2] - r
        dx, dz = d[..., 0], d[..., 2]
        a = dx * dx + dz * dz
        b = dx * ox + dz * oz
        cc = ox * ox + oz * oz - r * r
        disc = b * b - a * cc
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(np.maximum(disc, 0.0))
            t0 = (-b - root) / a
            t1 = (-b + root) / a
        ok = (disc >= 0) & (a > 0)
        return _smallest_positive(t0, t1, ok, ok)

    def normal(self, p: F64) -> F64:
        n = np.stack([p[..., 0], np.zeros(p.shape[:-1]), p[..., 2] - self.radius_mm], axis=-1) / self.radius_mm
        # Outward on the far half, inward on the near half: orient consistently backwards.
        return _orient_back(n)

    def z_at(self, x: F64, y: F64) -> F64:
        with np.errstate(invalid="ignore"):
            return self.radius_mm - np.sqrt(self.radius_mm**2 - np.asarray(x) ** 2) + 0.0 * np.asarray(y)


@dataclass(frozen=True)
class StepSurface(Surface):
    """Planes ``z = z_mm[i]`` over ``x_edges_mm[i-1] <= x < x_edges_mm[i]``.

    ``x_edges_mm`` holds the ``len(z_mm) - 1`` inner step edges, increasing;
    the first piece extends to ``-inf`` and the last to ``+inf``. Between
    pieces stand walls ``x = x_edges_mm[i]``; :meth:`crosses_wall` tells
    which straight segments inside the glass run into one.
    """

    x_edges_mm: tuple[float, ...]
    z_mm: tuple[float, ...]

    def __post_init__(self) -> None:
        edges = tuple(_finite(e, "StepSurface.x_edges_mm") for e in self.x_edges_mm)
        zs = tuple(_finite(z, "StepSurface.z_mm") for z in self.z_mm)
        if len(zs) < 1 or len(edges) != len(zs) - 1:
            raise GlassgaugeError(
                f"StepSurface: expected len(x_edges_mm) == len(z_mm) - 1, got {len(edges)} and {len(zs)}"
            )
        if any(b <= a for a, b in itertools.pairwise(edges)):
            raise GlassgaugeError(f"StepSurface.x_edges_mm: expected increasing values, got {edges}")
        object.__setattr__(self, "x_edges_mm", edges)
        object.__setattr__(self, "z_mm", zs)

    def piece(self, x: F64) -> NDArray[np.intp]:
        """Index of the planar piece over local ``x``."""
        return np.searchsorted(np.asarray(self.x_edges_mm), np.asarray(x), side="right")

    def intersect(self, o: F64, d: F64) -> F64:
        best = np.full(o.shape[:-1], np.inf)
        lo = (-np.inf, *self.x_edges_mm)
        hi = (*self.x_edges_mm, np.inf)
        dz = d[..., 2]
        for z, a, b in zip(self.z_mm, lo, hi, strict=True):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (z - o[..., 2]) / dz
                x = o[..., 0] + t * d[..., 0]
                ok = np.isfinite(t) & (t > EPS_MM) & (x >= a) & (x < b)
            best = np.where(ok & (t < best), t, best)
        return np.where(np.isfinite(best), best, np.nan)

    def normal(self, p: F64) -> F64:
        n = np.zeros(np.shape(p))
        n[..., 2] = 1.0
        return n

    def z_at(self, x: F64, y: F64) -> F64:
        return np.asarray(self.z_mm)[self.piece(x)] + 0.0 * np.asarray(y)

    def crosses_wall(self, a: F64, b: F64) -> NDArray[np.bool_]:
        """Whether the segment ``a -> b`` (inside the glass) runs into a step wall.

        The wall at ``x_edges_mm[i]`` is solid glass only up to the smaller of
        the two neighbouring depths; a segment crossing the wall's plane
        between the two depths leaves the glass through the wall.
        """
        hit = np.zeros(np.shape(a)[:-1], dtype=bool)
        for i, xe in enumerate(self.x_edges_mm):
            z_lo, z_hi = sorted((self.z_mm[i], self.z_mm[i + 1]))
            dx = b[..., 0] - a[..., 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                f = (xe - a[..., 0]) / dx
            zc = a[..., 2] + f * (b[..., 2] - a[..., 2])
            hit |= np.isfinite(f) & (f > 0) & (f < 1) & (zc > z_lo) & (zc < z_hi)
        return hit
