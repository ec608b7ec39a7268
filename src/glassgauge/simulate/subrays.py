"""Trace the board views of one condition: each sub-ray's returns, before the sensor sees them.

Step 1-2 of :mod:`glassgauge.simulate.session`: ``s x s`` sub-rays per pixel
(:func:`sub_pixel_rays`) are traced (:func:`glassgauge.simulate.trace_through_object`)
to what each finally meets: the board (seen directly or through the glass),
the mount or a marker, or the background wall; rays lost at edges or by total
internal reflection return nothing. Each sub-ray gets a diffuse return of
one-way optical distance ``d = s + n_g L + t`` and amplitude
``a = a_1m rho T^2 cos(beta) (1000 mm / l)^2`` (``rho`` still to be multiplied
in for board returns, which depend on the pattern shown), plus the specular
returns of the front and back glass surfaces and, optionally, board-glass
multipath (:class:`SubRays`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixels_to_rays, undistort_normalized
from glassgauge.simulate.objects import GlassObject, MountPanel
from glassgauge.simulate.scene import BoardPlacement, Scene
from glassgauge.simulate.sensor_errors import effective_multipath_gain
from glassgauge.simulate.trace import TraceResult, trace_through_object

__all__ = [
    "KIND_BACKGROUND",
    "KIND_BOARD_DIRECT",
    "KIND_BOARD_GLASS",
    "KIND_MOUNT",
    "KIND_NAMES",
    "KIND_NONE",
    "SubRays",
    "specular_lobe",
    "sub_pixel_rays",
    "trace_condition",
    "trace_conditions",
]

F64 = NDArray[np.float64]
B = NDArray[np.bool_]

#: Codes of the kinds of diffuse return per sub-ray (:attr:`SubRays.kind`).
KIND_NONE, KIND_BOARD_GLASS, KIND_BOARD_DIRECT, KIND_MOUNT, KIND_BACKGROUND = 0, 1, 2, 3, 4
#: Names of the kinds of return; diffuse kind code ``k`` (1-4) is ``KIND_NAMES[k - 1]``.
KIND_NAMES = (
    "board_glass",
    "board_direct",
    "mount",
    "background",
    "specular_front",
    "specular_back",
    "multipath",
)

#: Sub-rays traced at once: bounds the tracer's temporaries (a (chunk, 3) float64 array is 3 MiB).
_CHUNK_RAYS = 1 << 17


@dataclass(frozen=True, eq=False)
class SubRays:
    """Returns of each sub-ray for one condition and board position, shape ``(M, S)``.

    ``M`` pixels (row-major), ``S`` sub-rays per pixel. Distances are one-way
    optical distances, mm (0 where absent); amplitudes in ``tof`` units before
    the board reflectance (``diffuse_amp`` still needs ``rho`` where ``kind``
    is a board kind).

    Attributes
    ----------
    kind : uint8
        Diffuse return: 0 none (lost), 1 board through glass, 2 board direct,
        3 mount, 4 background (:data:`KIND_NAMES`).
    diffuse_dist, diffuse_amp : float64
        The diffuse return.
    board_x, board_y : float64
        Board coordinates of board returns, mm (NaN elsewhere).
    spec_front_dist, spec_front_amp, spec_back_dist, spec_back_amp : float64
        Specular returns of the front and back glass surfaces.
    multipath_dist, multipath_amp : float64
        Board-glass interreflection (0 unless ``NoiseSpec.multipath_gain > 0``;
        the amplitude still needs ``rho``).
    board_point : float64, shape (M, S, 3) or (M, S, 0)
        Board hit, camera frame, mm (NaN where the ray does not end on the board);
        empty unless asked for (``points=True``).
    """

    kind: NDArray[np.uint8]
    diffuse_dist: F64
    diffuse_amp: F64
    board_x: F64
    board_y: F64
    spec_front_dist: F64
    spec_front_amp: F64
    spec_back_dist: F64
    spec_back_amp: F64
    multipath_dist: F64
    multipath_amp: F64
    board_point: F64


def _board_hit(
    origin: F64, dirs: F64, placement: BoardPlacement, scene: Scene
) -> tuple[F64, F64, F64, F64, NDArray[np.bool_]]:
    """Ray-board intersection: ``t``, board x, y, cos(incidence), on-board mask."""
    b_origin, ex, ey, nz = placement.frame(scene.board)
    den = dirs @ nz
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((b_origin - origin) @ nz) / den
    p = origin + t[..., None] * dirs
    x = (p - b_origin) @ ex
    y = (p - b_origin) @ ey
    m = scene.radiometry.board_margin_mm
    with np.errstate(invalid="ignore"):
        on = (
            np.isfinite(t)
            & (t > 0)
            & (x >= -m)
            & (x <= scene.board.width_mm + m)
            & (y >= -m)
            & (y <= scene.board.height_mm + m)
        )
    return t, x, y, np.abs(den), on


def specular_lobe(theta_rad: F64, half_width_rad: float) -> F64:
    """Compact specular lobe ``cos^2(pi theta / (2 theta_max))`` for ``theta < theta_max``, else 0.

    ``theta`` is the angle between the viewing ray and the surface normal
    (half the deviation of the mirrored ray from the way back). A compact lobe
    keeps the specular return exactly zero away from the spot (docs/physics.md
    section 2), where a Gaussian's tails, 200 times the board's return, would
    still bias the depth several degrees away.
    """
    x = np.asarray(theta_rad, dtype=np.float64) / half_width_rad
    return np.where(x < 1.0, np.cos(0.5 * np.pi * np.minimum(x, 1.0)) ** 2, 0.0)


def trace_condition(
    scene: Scene, rays: F64, placement: BoardPlacement, *, with_object: bool, points: bool = False
) -> SubRays:
    """Per sub-ray returns of one condition at one board position.

    Parameters
    ----------
    scene : Scene
        The scene.
    rays : ndarray, shape (M, S, 3)
        Unit sub-ray directions from the camera centre.
    placement : BoardPlacement
        Board position.
    with_object : bool
        Object condition (object and mount present) or reference.
    points : bool
        Also return the board hits (``SubRays.board_point``; shape ``(M, S, 0)``
        otherwise, to save memory).

    Returns
    -------
    SubRays
    """
    return trace_conditions(scene, rays, (placement,), with_object=with_object, points=points)[0]


def trace_conditions(
    scene: Scene,
    rays: F64,
    placements: Sequence[BoardPlacement],
    *,
    with_object: bool,
    points: bool = False,
) -> list[SubRays]:
    """:func:`trace_condition` for several board positions, tracing the object once."""
    m = rays.shape[0]
    step = max(1, _CHUNK_RAYS // max(1, rays.shape[1]))
    out: list[dict[str, NDArray[Any]]] = [{} for _ in placements]
    for i in range(0, m, step):
        for j, part in enumerate(_trace_chunk(scene, rays[i : i + step], placements, with_object, points)):
            for name in SubRays.__dataclass_fields__:
                value = getattr(part, name)
                if name not in out[j]:
                    out[j][name] = np.empty((m, *value.shape[1:]), dtype=value.dtype)
                out[j][name][i : i + step] = value
    return [SubRays(**fields) for fields in out]


@dataclass(frozen=True, eq=False)
class _Leg:
    """The way of each sub-ray up to its last segment, the same for every board position.

    ``go_on``: the ray goes on past the object (through it or beside it) from
    ``exit_origin`` along ``exit_dir``; ``through``: it crossed the glass;
    ``pre_optical_mm`` / ``pre_geometric_mm``: optical (``s + n_g L``) and
    geometric (``s + L``) length before the exit; ``transmission``: one-way
    Fresnel transmission (0 where the ray does not go on).
    """

    trace: TraceResult | None
    go_on: B
    through: B
    exit_origin: F64
    exit_dir: F64
    pre_optical_mm: F64
    pre_geometric_mm: F64
    transmission: F64


def _leg(scene: Scene, rays: F64, with_object: bool) -> _Leg:
    shape = rays.shape[:-1]
    obj = scene.object
    if not with_object or obj is None:
        zeros = np.zeros(shape)
        return _Leg(
            trace=None,
            go_on=np.ones(shape, dtype=bool),
            through=np.zeros(shape, dtype=bool),
            exit_origin=np.zeros((*shape, 3)),
            exit_dir=rays,
            pre_optical_mm=zeros,
            pre_geometric_mm=zeros,
            transmission=np.ones(shape),
        )
    tr = _trace_object(scene, obj, rays)
    go_on = tr.transmitted | tr.missed
    through = tr.transmitted
    s = np.where(through, np.linalg.norm(np.nan_to_num(tr.front_mm), axis=-1), 0.0)
    length = np.where(through, np.nan_to_num(tr.glass_length_mm), 0.0)
    return _Leg(
        trace=tr,
        go_on=go_on,
        through=through,
        exit_origin=np.where(go_on[..., None], tr.exit_origin_mm, 0.0),
        exit_dir=np.where(go_on[..., None], tr.exit_dir, rays),
        pre_optical_mm=s + scene.material.n_group * length,
        pre_geometric_mm=s + length,
        transmission=np.where(go_on, tr.transmission, 0.0),
    )


def _specular_returns(scene: Scene, tr: TraceResult) -> tuple[F64, F64, F64, F64]:
    """Distances and amplitudes of the front and back surfaces' specular returns: ``sf_d, sf_a, sb_d, sb_a``."""
    rad = scene.radiometry
    n = scene.material.n
    n_g = scene.material.n_group
    r0 = ((n - 1.0) / (n + 1.0)) ** 2
    lobe = math.radians(rad.specular_lobe_deg)
    peak = rad.amplitude_at_1m * rad.board_white * rad.specular_ratio
    ent = tr.entered
    s_front = np.where(ent, np.linalg.norm(np.nan_to_num(tr.front_mm), axis=-1), 1.0)
    theta1 = np.arccos(np.clip(np.nan_to_num(tr.cos_front), 0.0, 1.0))
    sf_a = np.where(
        ent,
        peak * (1000.0 / s_front) ** 2 * np.nan_to_num(tr.reflectance_front) / r0 * specular_lobe(theta1, lobe),
        0.0,
    )
    sf_d = np.where(ent, s_front, 0.0)
    reached = np.isfinite(tr.glass_length_mm)
    length = np.nan_to_num(tr.glass_length_mm)
    theta2 = np.arccos(np.clip(np.nan_to_num(tr.cos_back), 0.0, 1.0))
    t1 = 1.0 - np.nan_to_num(tr.reflectance_front)
    # Outside, the back reflection's deviation is about n times its inner angle.
    sb_a = np.where(
        reached,
        peak
        * (1000.0 / (s_front + length)) ** 2
        * np.nan_to_num(tr.reflectance_back)
        / r0
        * t1**2
        * specular_lobe(n * theta2, lobe),
        0.0,
    )
    sb_d = np.where(reached, s_front + n_g * length, 0.0)
    return sf_d, sf_a, sb_d, sb_a


class _Diffuse(NamedTuple):
    """The diffuse return of each sub-ray at one board position, and where it met the board."""

    kind: NDArray[np.uint8]
    dist: F64
    amp: F64
    on_board: B
    t_board: F64
    board_x: F64
    board_y: F64


def _diffuse_return(scene: Scene, rays: F64, leg: _Leg, placement: BoardPlacement) -> _Diffuse:
    """What each sub-ray finally meets (board, background, mount or marker) and its diffuse return."""
    rad = scene.radiometry
    exit_o, exit_d, go_on, through, tr = leg.exit_origin, leg.exit_dir, leg.go_on, leg.through, leg.trace
    t_b, bx, by, cos_b, on_board = _board_hit(exit_o, exit_d, placement, scene)
    on_board &= go_on
    bg_z = rad.background_distance_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        t_bg = (bg_z - exit_o[..., 2]) / exit_d[..., 2]
    on_bg = go_on & ~on_board & np.isfinite(t_bg) & (t_bg > 0)

    kind = np.zeros(rays.shape[:-1], dtype=np.uint8)
    kind[on_board & through] = KIND_BOARD_GLASS
    kind[on_board & ~through] = KIND_BOARD_DIRECT
    kind[on_bg] = KIND_BACKGROUND
    t_last = np.where(on_board, t_b, np.where(on_bg, t_bg, 0.0))
    cos_last = np.where(on_board, cos_b, np.where(on_bg, np.abs(exit_d[..., 2]), 0.0))
    refl = np.where(on_board, 1.0, np.where(on_bg, rad.background_reflectance, 0.0))
    dist = leg.pre_optical_mm + t_last
    geom = leg.pre_geometric_mm + t_last
    if tr is not None:
        # Markers on the glass are opaque and diffuse like the mount, with their own reflectance.
        opaque = tr.mount | tr.marker
        m_dist = np.linalg.norm(np.nan_to_num(tr.mount_point_mm), axis=-1)
        m_cos = np.abs(np.einsum("...i,...i->...", rays, np.nan_to_num(tr.mount_normal)))
        kind[opaque] = KIND_MOUNT
        dist = np.where(opaque, m_dist, dist)
        geom = np.where(opaque, m_dist, geom)
        cos_last = np.where(opaque, m_cos, cos_last)
        refl = np.where(tr.mount, scene.mount.reflectance, refl)
        refl = np.where(tr.marker, scene.markers.reflectance, refl)
        trans_p = np.where(opaque, 1.0, leg.transmission)
    else:
        trans_p = leg.transmission
    present = kind != KIND_NONE
    with np.errstate(divide="ignore", invalid="ignore"):
        amp = np.where(present, rad.amplitude_at_1m * refl * trans_p**2 * cos_last * (1000.0 / geom) ** 2, 0.0)
    dist = np.where(present, dist, 0.0)
    return _Diffuse(kind, dist, amp, on_board, t_b, bx, by)


def _trace_chunk(
    scene: Scene, rays: F64, placements: Sequence[BoardPlacement], with_object: bool, points: bool
) -> list[SubRays]:
    """:class:`SubRays` of a chunk of sub-rays ``(m, S, 3)`` at every board position."""
    leg = _leg(scene, rays, with_object)
    zeros = np.zeros(rays.shape[:-1])
    tr = leg.trace
    sf_d, sf_a, sb_d, sb_a = (zeros,) * 4 if tr is None else _specular_returns(scene, tr)
    gain = effective_multipath_gain(scene.sensor_errors, scene.noise.multipath_gain)
    out = []
    for placement in placements:
        dif = _diffuse_return(scene, rays, leg, placement)
        if points:
            hit = leg.exit_origin + dif.t_board[..., None] * leg.exit_dir
            board_point = np.where(dif.on_board[..., None], hit, np.nan)
        else:
            board_point = np.empty((*rays.shape[:-1], 0))
        mp_d = mp_a = zeros
        if tr is not None and gain > 0:
            glass_board = dif.kind == KIND_BOARD_GLASS
            gap = np.where(glass_board, dif.t_board, 0.0)
            white = scene.radiometry.board_white
            mp_a = np.where(glass_board, dif.amp * gain * np.nan_to_num(tr.reflectance_back) * white, 0.0)
            mp_d = np.where(glass_board, dif.dist + gap, 0.0)
        out.append(
            SubRays(
                kind=dif.kind,
                diffuse_dist=dif.dist,
                diffuse_amp=dif.amp,
                board_x=np.where(dif.on_board, dif.board_x, np.nan),
                board_y=np.where(dif.on_board, dif.board_y, np.nan),
                spec_front_dist=sf_d,
                spec_front_amp=sf_a,
                spec_back_dist=sb_d,
                spec_back_amp=sb_a,
                multipath_dist=mp_d,
                multipath_amp=mp_a,
                board_point=board_point,
            )
        )
    return out


def _trace_object(scene: Scene, obj: GlassObject, rays: F64) -> TraceResult:
    """:func:`trace_through_object` of only the rays that can meet the object ``obj`` of ``scene`` or its mount.

    A ray can only meet what lies in the box of :meth:`local_bounds_mm`; rays
    whose normalised image coordinates ``(x/z, y/z)`` are outside the bounding
    rectangle of the box's projected corners miss (exactly: a perspective view
    of a box is the convex hull of its projected corners).
    """
    panels: tuple[MountPanel, ...] = scene.mount.panels(obj)
    n = scene.material.n
    lo, hi = obj.local_bounds_mm(panels)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cam = obj.pose.to_camera(corners)
    if np.any(cam[:, 2] <= 1.0):
        return trace_through_object(np.zeros(3), rays, obj, n, mount_panels=panels, markers=scene.markers)
    xy = cam[:, :2] / cam[:, 2:3]
    margin = 1e-6
    rxy = rays[..., :2] / rays[..., 2:3]
    near = np.all((rxy >= xy.min(axis=0) - margin) & (rxy <= xy.max(axis=0) + margin), axis=-1)
    if near.all():
        return trace_through_object(np.zeros(3), rays, obj, n, mount_panels=panels, markers=scene.markers)
    part = trace_through_object(np.zeros(3), rays[near], obj, n, mount_panels=panels, markers=scene.markers)
    shape = rays.shape[:-1]
    fields: dict[str, NDArray[Any]] = {}
    for name in TraceResult.__dataclass_fields__:
        value = getattr(part, name)
        if name == "missed":
            full = np.ones(shape, dtype=bool)
        elif value.dtype == bool:
            full = np.zeros(shape, dtype=bool)
        elif name == "transmission":
            full = np.ones(shape)
        elif name == "exit_origin_mm":
            full = np.zeros((*shape, 3))
        elif name == "exit_dir":
            full = rays.copy()
        else:
            full = np.full(shape + value.shape[1:], np.nan)
        full[near] = value
        fields[name] = full
    return TraceResult(**fields)


#: Pixels around the image in the grid that the sub-pixel rays are interpolated from
#: (keeps the spline's boundary effects outside the image).
_RAY_GRID_MARGIN = 6


@functools.lru_cache(maxsize=2)
def sub_pixel_rays(intr: Intrinsics, ss: int) -> F64:
    """Unit rays of ``ss x ss`` sub-pixel samples, shape ``(H*W, ss*ss, 3)``, read-only.

    With ``ss > 1`` the undistorted normalised coordinates of the samples are a
    cubic-spline interpolation of their exact values
    (:func:`glassgauge.camera.undistort_normalized`) on the pixel grid grown by
    ``_RAY_GRID_MARGIN`` pixels: within 1.1e-4 px of the exact undistortion over
    the Kinect v2 image, full size or downsampled 4x (measured), far below the
    ``1/ss`` px spacing of the samples,
    at a quarter of the cost of undistorting the 2 M samples one by one. Cached:
    repeated simulations of one camera share the rays.
    """
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    if ss == 1:
        rays = pixels_to_rays(np.stack([u, v], axis=-1).reshape(-1, 1, 2), intr)
        rays.setflags(write=False)
        return rays
    off = (np.arange(ss) + 0.5) / ss - 0.5
    du, dv = np.meshgrid(off, off, indexing="xy")
    m = _RAY_GRID_MARGIN
    gv, gu = np.mgrid[-m : intr.height + m, -m : intr.width + m].astype(np.float64)
    grid = undistort_normalized(np.stack([(gu - intr.cx) / intr.fx, (gv - intr.cy) / intr.fy], axis=-1), intr)
    rows = v.reshape(-1, 1) + dv.reshape(1, -1) + m
    cols = u.reshape(-1, 1) + du.reshape(1, -1) + m
    coords = np.stack([rows.ravel(), cols.ravel()])
    rays = np.ones((coords.shape[1], 3))
    for axis in range(2):
        rays[:, axis] = ndimage.map_coordinates(grid[..., axis], coords, order=3, mode="nearest")
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays = rays.reshape(intr.height * intr.width, ss * ss, 3)
    rays.setflags(write=False)
    return rays
