"""Exact ray tracing through a transparent object (Snell with the phase index).

For each camera ray ``o + t V1`` (camera frame) :func:`trace_through_object`
finds what it meets first: the object's mount (opaque), the glass, or
nothing. Through the glass it refracts at the front surface (air to glass)
and at the back surface (glass to air) with Snell's law in vector form,
for a unit incident direction ``d``, unit normal ``N`` facing the incident
side (``cos_i = -d.N >= 0``) and ``eta = n_in / n_out``::

    k = 1 - eta^2 (1 - cos_i^2)          (k < 0: total internal reflection)
    d_t = eta d + (eta cos_i - sqrt(k)) N,    cos_t = sqrt(k)

The unpolarised Fresnel power reflectance of each interface is
``R = (R_s + R_p) / 2`` with
``R_s = ((n_in cos_i - n_out cos_t) / (n_in cos_i + n_out cos_t))^2`` and
``R_p = ((n_in cos_t - n_out cos_i) / (n_in cos_t + n_out cos_i))^2``;
the one-way transmission is ``(1 - R_front)(1 - R_back)``.

The group index plays no part here: the time of flight (``n_g`` times the
in-glass length) is the caller's business.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate.body import GlassBody, MountPanel
from glassgauge.simulate.mount import MarkerSpec
from glassgauge.simulate.objects import GlassObject

__all__ = ["TraceResult", "fresnel_reflectance", "refract", "trace_through_object"]

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def fresnel_reflectance(cos_i: ArrayLike, cos_t: ArrayLike, n_in: float, n_out: float) -> F64:
    """Unpolarised Fresnel power reflectance ``(R_s + R_p) / 2`` (module docstring).

    Parameters
    ----------
    cos_i, cos_t : array_like
        Cosines of the incidence and refraction angles, in [0, 1].
    n_in, n_out : float
        Indices on the incident and transmitted side.

    Returns
    -------
    ndarray
        Reflectance in [0, 1]; ``((n_in - n_out)/(n_in + n_out))^2`` at normal incidence.
    """
    ci = np.asarray(cos_i, dtype=np.float64)
    ct = np.asarray(cos_t, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        rs = ((n_in * ci - n_out * ct) / (n_in * ci + n_out * ct)) ** 2
        rp = ((n_in * ct - n_out * ci) / (n_in * ct + n_out * ci)) ** 2
    return np.asarray(0.5 * (rs + rp))


def refract(d: F64, normal: F64, eta: float) -> tuple[F64, B, F64, F64]:
    """Refract unit directions ``d`` at unit normals (either orientation).

    Parameters
    ----------
    d, normal : ndarray, shape (..., 3)
        Unit incident directions and unit surface normals.
    eta : float
        ``n_in / n_out``.

    Returns
    -------
    d_t : ndarray, shape (..., 3)
        Refracted unit directions (NaN where totally reflected).
    tir : ndarray of bool, shape (...)
        Total internal reflection, ``k < 0``.
    cos_i, cos_t : ndarray, shape (...)
        Cosines of incidence and refraction (``cos_t`` NaN under TIR).
    """
    dn = np.einsum("...i,...i->...", d, normal)
    nf = np.where((dn > 0)[..., None], -normal, normal)
    cos_i = np.abs(dn)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    tir = k < 0
    cos_t = np.sqrt(np.where(tir, np.nan, k))
    d_t = eta * d + (eta * cos_i - cos_t)[..., None] * nf
    return d_t, tir, cos_i, cos_t


@dataclass(frozen=True, eq=False)
class TraceResult:
    """What each ray met; shapes ``(...)`` or ``(..., 3)``, camera frame, mm.

    Attributes
    ----------
    entered : bool
        The ray enters the glass through the front surface inside the outline
        (not occluded by the mount).
    transmitted : bool
        Entered and left through the back surface: ``exit_*`` hold the exit ray.
    tir : bool
        Entered but totally reflected at the back surface.
    edge : bool
        Light lost at the object's border: entering or leaving through a
        side or step wall, or an exit ray blocked by the mount.
    mount : bool
        The ray hits the opaque mount first (``mount_point_mm``).
    missed : bool
        The ray meets neither glass nor mount nor a marker: ``exit_*`` are the ray itself.
    front_mm, back_mm : (..., 3)
        A1 (where ``entered``) and A2 (where the back is reached, incl. TIR).
    front_normal, back_normal : (..., 3)
        Unit normals at A1, A2, oriented away from the camera (object's local +z).
    inner_dir : (..., 3)
        Unit direction in the glass.
    glass_length_mm : (...)
        ``|A2 - A1|`` where the back is reached.
    exit_origin_mm, exit_dir : (..., 3)
        The ray that goes on to the board: A2 and V2 where ``transmitted``,
        the input ray where ``missed``; NaN elsewhere.
    mount_point_mm, mount_normal : (..., 3)
        Hit on the mount or a marker and its unit normal facing the camera
        (NaN elsewhere).
    transmission : (...)
        One-way Fresnel power transmission ``(1 - R1)(1 - R2)`` where
        ``transmitted``, 1 where ``missed``, 0 elsewhere.
    reflectance_front, reflectance_back : (...)
        Fresnel reflectance at A1 (from air) and at A2 (from inside; 1 under
        TIR), NaN where not reached.
    cos_front, cos_back : (...)
        Cosine of the incidence angle at A1 and (inside) at A2.
    marker : bool
        The ray ends on a front-surface marker (opaque; ``mount_point_mm``
        holds the hit); all False without markers.
    """

    entered: B
    transmitted: B
    tir: B
    edge: B
    mount: B
    missed: B
    front_mm: F64
    back_mm: F64
    front_normal: F64
    back_normal: F64
    inner_dir: F64
    glass_length_mm: F64
    exit_origin_mm: F64
    exit_dir: F64
    mount_point_mm: F64
    mount_normal: F64
    transmission: F64
    reflectance_front: F64
    reflectance_back: F64
    cos_front: F64
    cos_back: F64
    marker: B = field(default_factory=lambda: np.zeros(0, dtype=bool))


def _nearest_panel(panels: Sequence[MountPanel], o: F64, d: F64) -> tuple[F64, F64]:
    """Nearest mount hit ``t`` (NaN if none) and its panel normal sign (local z)."""
    best = np.full(o.shape[:-1], np.inf)
    sign = np.zeros(o.shape[:-1])
    for panel in panels:
        t = panel.intersect(o, d)
        closer = np.isfinite(t) & (t < best)
        best = np.where(closer, t, best)
        sign = np.where(closer, -np.sign(d[..., 2]), sign)
    return np.where(np.isfinite(best), best, np.nan), sign


def trace_through_object(
    origins: ArrayLike,
    dirs: ArrayLike,
    obj: GlassObject,
    n: float,
    *,
    mount_panels: Sequence[MountPanel] = (),
    markers: MarkerSpec | None = None,
) -> TraceResult:
    """Trace rays through a transparent object and its mount.

    Parameters
    ----------
    origins, dirs : array_like, shape (..., 3)
        Ray origins (mm) and unit directions, camera frame.
    obj : PlateObject, WedgeObject, LensObject, CylinderObject or StepObject
        The object, placed by its ``pose``.
    n : float
        Phase refractive index (> 1), used for Snell's law and Fresnel.
    mount_panels : sequence of MountPanel
        Opaque panels in the object's local frame (``MountSpec.panels(obj)``).
    markers : MarkerSpec, optional
        Opaque stickers on the front surface: a ray meeting the front surface
        inside one ends there (``marker``, with ``mount_point_mm``).

    Returns
    -------
    TraceResult
        Flags and geometry per ray. No NaN reaches the flags, the
        transmission or the exit ray of ``transmitted``/``missed`` rays.
    """
    o_c = np.asarray(origins, dtype=np.float64)
    d_c = np.asarray(dirs, dtype=np.float64)
    if o_c.shape[-1:] != (3,) or d_c.shape[-1:] != (3,):
        raise GlassgaugeError(f"origins, dirs: expected shape (..., 3), got {o_c.shape} and {d_c.shape}")
    o_c, d_c = np.broadcast_arrays(o_c, d_c)
    if not np.isfinite(n) or n <= 1.0:
        raise GlassgaugeError(f"n: expected a phase index > 1, got {n!r}")
    pose = obj.pose
    body = obj.body()
    o = pose.to_local(o_c)
    d = pose.dirs_to_local(d_c)
    hit = _first_hit(o, d, body, mount_panels, markers)
    way = _through_glass(d, body, hit, n, mount_panels)
    missed = ~hit.entered & ~hit.mount & ~way.edge & ~hit.marker

    def cam_points(mask: B, p: F64) -> F64:
        return np.where(mask[..., None], pose.to_camera(np.where(mask[..., None], p, 0.0)), np.nan)

    def cam_dirs(mask: B, v: F64) -> F64:
        return np.where(mask[..., None], pose.dirs_to_camera(np.where(mask[..., None], v, 0.0)), np.nan)

    leaves, reached, entered = way.leaves, way.reached, hit.entered
    exit_o = np.where(leaves[..., None], cam_points(leaves, way.a2), np.where(missed[..., None], o_c, np.nan))
    exit_d = np.where(leaves[..., None], cam_dirs(leaves, way.d_out), np.where(missed[..., None], d_c, np.nan))
    mount_p, mount_n = _opaque_hits(o, d, body, hit, cam_points, cam_dirs)
    transmission = np.where(leaves, (1.0 - way.r1) * (1.0 - way.r2), np.where(missed, 1.0, 0.0))
    return TraceResult(
        entered=entered,
        transmitted=leaves,
        tir=way.tir,
        edge=way.edge,
        mount=hit.mount,
        missed=missed,
        front_mm=cam_points(entered, hit.a1),
        back_mm=cam_points(reached, way.a2),
        front_normal=cam_dirs(entered, way.n1),
        back_normal=cam_dirs(reached, way.n2),
        inner_dir=cam_dirs(entered, way.d_in),
        glass_length_mm=np.where(reached, way.t_back, np.nan),
        exit_origin_mm=exit_o,
        exit_dir=exit_d,
        mount_point_mm=mount_p,
        mount_normal=mount_n,
        transmission=transmission,
        reflectance_front=np.where(entered, way.r1, np.nan),
        reflectance_back=np.where(reached, way.r2, np.nan),
        cos_front=np.where(entered, way.cos1, np.nan),
        cos_back=np.where(reached, way.cos2, np.nan),
        marker=hit.marker,
    )


class _FirstHit(NamedTuple):
    """What each local ray meets first: the glass's front (``entered``), a side wall, the mount or a marker."""

    entered: B
    side_edge: B
    mount: B
    marker: B
    a1: F64
    t_mount: F64
    mount_sign: F64


def _first_hit(
    o: F64, d: F64, body: GlassBody, mount_panels: Sequence[MountPanel], markers: MarkerSpec | None
) -> _FirstHit:
    t_front = body.front.intersect(o, d)
    a1 = o + t_front[..., None] * d
    front_inside = np.isfinite(t_front) & body.outline.contains(a1)
    # A ray whose back-surface crossing lies inside the outline without a front
    # entry came in through a side wall.
    t_back_line = body.back.intersect(o, d)
    back_inside = np.isfinite(t_back_line) & body.outline.contains(o + t_back_line[..., None] * d)
    side_entry = ~front_inside & back_inside
    t_glass = np.where(front_inside, t_front, np.where(side_entry, t_back_line, np.inf))

    t_mount, mount_sign = _nearest_panel(mount_panels, o, d)
    mount = np.isfinite(t_mount) & (t_mount < t_glass)
    marker = np.zeros(o.shape[:-1], dtype=bool)
    if markers is not None and markers.enabled:
        marker = front_inside & ~mount & markers.contains(a1)
    entered = front_inside & ~mount & ~marker
    return _FirstHit(entered, side_entry & ~mount, mount, marker, a1, t_mount, mount_sign)


class _GlassWay(NamedTuple):
    """The way of the entered rays through the glass (local frame); ``edge`` also holds the side entries."""

    n1: F64
    d_in: F64
    cos1: F64
    r1: F64
    t_back: F64
    a2: F64
    reached: B
    n2: F64
    d_out: F64
    tir: B
    cos2: F64
    r2: F64
    leaves: B
    edge: B


def _through_glass(d: F64, body: GlassBody, hit: _FirstHit, n: float, mount_panels: Sequence[MountPanel]) -> _GlassWay:
    entered, a1 = hit.entered, hit.a1
    n1 = body.front.normal(np.where(entered[..., None], a1, 0.0))
    d_in, _, cos1, cos1_t = refract(d, n1, 1.0 / n)
    r1 = fresnel_reflectance(cos1, cos1_t, 1.0, n)
    a1_safe = np.where(entered[..., None], a1, 0.0)
    d_in_safe = np.where(entered[..., None], d_in, np.array([0.0, 0.0, 1.0]))
    t_back = body.back.intersect(a1_safe, d_in_safe)
    a2 = a1_safe + t_back[..., None] * d_in_safe
    reached = entered & np.isfinite(t_back) & body.outline.contains(a2)
    if body.walls is not None:
        reached &= ~body.walls.crosses_wall(a1_safe, a2)
    edge = hit.side_edge | (entered & ~reached)

    n2 = body.back.normal(np.where(reached[..., None], a2, 0.0))
    d_out, tir2, cos2, cos2_t = refract(d_in_safe, n2, n)
    tir = reached & tir2
    r2 = np.where(tir2, 1.0, fresnel_reflectance(cos2, np.where(tir2, 0.0, cos2_t), n, 1.0))
    leaves = reached & ~tir
    if mount_panels:
        t_block, _ = _nearest_panel(
            mount_panels,
            np.where(leaves[..., None], a2, 0.0),
            np.where(leaves[..., None], d_out, 1.0),
        )
        blocked = leaves & np.isfinite(t_block)
        edge |= blocked
        leaves &= ~blocked
    return _GlassWay(n1, d_in_safe, cos1, r1, t_back, a2, reached, n2, d_out, tir, cos2, r2, leaves, edge)


def _opaque_hits(
    o: F64,
    d: F64,
    body: GlassBody,
    hit: _FirstHit,
    cam_points: Callable[[B, F64], F64],
    cam_dirs: Callable[[B, F64], F64],
) -> tuple[F64, F64]:
    """Camera-frame points and camera-facing normals of the mount and marker hits (NaN elsewhere)."""
    mount, marker, a1, t_mount = hit.mount, hit.marker, hit.a1, hit.t_mount
    mount_n_local = np.zeros((*o.shape[:-1], 3))
    mount_n_local[..., 2] = hit.mount_sign
    if not marker.any():
        return cam_points(mount, o + np.where(mount, t_mount, 0.0)[..., None] * d), cam_dirs(mount, mount_n_local)
    # A marker's hit is the front-surface point, its normal the front normal turned towards the camera.
    opaque = mount | marker
    point = np.where(marker[..., None], a1, o + np.where(mount, t_mount, 0.0)[..., None] * d)
    n_front = body.front.normal(np.where(marker[..., None], a1, 0.0))
    mount_n_local = np.where(marker[..., None], -n_front, mount_n_local)
    return cam_points(opaque, point), cam_dirs(opaque, mount_n_local)
