"""Simulate a complete capture session of a scene, with exact ground truth.

For every board position and both conditions (reference: the board alone;
object: the object in its mount in front of the board) the simulator

1. traces ``s x s`` sub-rays per pixel (:func:`glassgauge.simulate.trace_through_object`)
   to what each finally meets: the board (seen directly or through the glass),
   the mount, or the background wall; rays lost at edges or by total internal
   reflection return nothing;
2. gives each sub-ray a diffuse return of one-way optical distance
   ``d = s + n_g L + t`` (group index in glass) and amplitude
   ``a = a_1m rho T^2 cos(beta) (1000 mm / l)^2`` with ``rho`` the reflectance
   (board: ``black + (white - black) R(x, y)`` under the pattern shown),
   ``T`` the one-way Fresnel transmission, ``beta`` the incidence angle on the
   surface hit and ``l = s + L + t`` the geometric length (inverse-square
   fall-off of the emitter's light; a Lambertian surface's radiance does not
   depend on distance), plus specular returns of the front and back glass
   surfaces (``scene.Radiometry``) and, optionally, board-glass multipath;
3. merges the sub-rays of a pixel by kind of return (board through glass,
   board direct, mount, background, specular front, specular back, multipath):
   amplitudes add, the distance is the amplitude-weighted mean. Sub-rays of one
   kind differ by much less than a wavelength (1.25 m at 120 MHz), where this
   equals the phasor sum to second order; different kinds stay separate
   returns, so pixels across an edge mix phases (flying pixels);
4. applies a Gaussian lens blur of ``lens_blur_sigma_px`` to each kind's
   amplitude and amplitude-weighted distance (a blur of the returned light);
5. computes the noise-free raw samples of the returns once per condition and
   pattern (:func:`glassgauge.simulate.sensor.raw_expectation`, 3 frequencies x 3 phases;
   the pattern-independent returns once per condition) and draws the shot and
   read noise and saturation per frame (:func:`glassgauge.simulate.sensor.add_raw_noise`,
   the statistics of :func:`glassgauge.simulate.sensor.simulate_raw`); decodes each of
   ``n_frames`` depth frames with the board showing ``scene.depth_pattern``
   (:func:`glassgauge.tof.decode_raw`: unwrapping, fusion, validity; then the
   driver's flying-pixel and edge filters, :func:`glassgauge.tof.filter_flying_pixels`)
   and writes z-depth (``d / |(x_u, y_u, 1)|``, 0 where invalid); decodes only
   the amplitudes of one frame per pattern for the IR images
   (:func:`glassgauge.tof.decode_ir`).

The emitter is co-located with the camera (``SensorInfo.emitter_baseline_mm = 0``)
and the light's way back retraces its way out (reciprocity), so the one-way
distance is half the round trip. Not modelled: light reaching a board point by
a different route than the one the pixel sees it by (only near the object's
outline), the glass cylinder's flat end faces, and the smoothing of the driver's
bilateral filter. Pixels that mix surfaces are marked in
``GroundTruth.masks["mixed"]``; the driver's filters remove the flying ones among
them (``masks["hole_flying"]``), the others stay valid with wrong depths.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge import tof
from glassgauge.camera import Intrinsics, pixels_to_rays, ray_norm_factor, undistort_normalized
from glassgauge.capture import (
    BoardPosition,
    CaptureSet,
    Condition,
    GroundTruth,
    Material,
    SensorInfo,
)
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import OUTSIDE_VALUE, board_reflectance
from glassgauge.simulate.objects import MountPanel
from glassgauge.simulate.scene import BoardPlacement, Scene
from glassgauge.simulate.sensor import add_raw_noise, raw_expectation, raw_noise_sigma
from glassgauge.simulate.sensor_errors import apply_recording_errors, effective_multipath_gain, recording_times_s
from glassgauge.simulate.trace import TraceResult, trace_through_object

__all__ = [
    "KIND_NAMES",
    "SubRays",
    "simulate_capture",
    "simulate_frames",
    "specular_lobe",
    "trace_condition",
    "trace_conditions",
]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

# Kinds of diffuse return per sub-ray.
_NONE, _BOARD_GLASS, _BOARD_DIRECT, _MOUNT, _BACKGROUND = 0, 1, 2, 3, 4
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


def _trace_chunk(
    scene: Scene, rays: F64, placements: Sequence[BoardPlacement], with_object: bool, points: bool
) -> list[SubRays]:
    rad = scene.radiometry
    n_g = scene.material.n_group
    n = scene.material.n
    shape = rays.shape[:-1]
    zeros = np.zeros(shape)
    a1m = rad.amplitude_at_1m
    tr = _trace_object(scene, rays) if with_object and scene.object is not None else None
    if tr is None:
        go_on = np.ones(shape, dtype=bool)
        through = np.zeros(shape, dtype=bool)
        exit_o = np.zeros((*shape, 3))
        exit_d = rays
        pre_opt = zeros
        pre_geom = zeros
        trans = np.ones(shape)
    else:
        go_on = tr.transmitted | tr.missed
        through = tr.transmitted
        exit_o = np.where(go_on[..., None], tr.exit_origin_mm, 0.0)
        exit_d = np.where(go_on[..., None], tr.exit_dir, rays)
        s = np.where(through, np.linalg.norm(np.nan_to_num(tr.front_mm), axis=-1), 0.0)
        length = np.where(through, np.nan_to_num(tr.glass_length_mm), 0.0)
        pre_opt = s + n_g * length
        pre_geom = s + length
        trans = np.where(go_on, tr.transmission, 0.0)

    sf_d = sf_a = sb_d = sb_a = zeros
    if tr is not None:
        r0 = ((n - 1.0) / (n + 1.0)) ** 2
        lobe = math.radians(rad.specular_lobe_deg)
        peak = a1m * rad.board_white * rad.specular_ratio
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
    gain = effective_multipath_gain(scene.sensor_errors, scene.noise.multipath_gain)
    out = []
    for placement in placements:
        t_b, bx, by, cos_b, on_board = _board_hit(exit_o, exit_d, placement, scene)
        on_board &= go_on
        bg_z = rad.background_distance_mm
        with np.errstate(divide="ignore", invalid="ignore"):
            t_bg = (bg_z - exit_o[..., 2]) / exit_d[..., 2]
        on_bg = go_on & ~on_board & np.isfinite(t_bg) & (t_bg > 0)

        kind = np.zeros(shape, dtype=np.uint8)
        kind[on_board & through] = _BOARD_GLASS
        kind[on_board & ~through] = _BOARD_DIRECT
        kind[on_bg] = _BACKGROUND
        t_last = np.where(on_board, t_b, np.where(on_bg, t_bg, 0.0))
        cos_last = np.where(on_board, cos_b, np.where(on_bg, np.abs(exit_d[..., 2]), 0.0))
        refl = np.where(on_board, 1.0, np.where(on_bg, rad.background_reflectance, 0.0))
        dist = pre_opt + t_last
        geom = pre_geom + t_last
        if tr is not None:
            # Markers on the glass are opaque and diffuse like the mount, with their own reflectance.
            opaque = tr.mount | tr.marker
            m_dist = np.linalg.norm(np.nan_to_num(tr.mount_point_mm), axis=-1)
            m_cos = np.abs(np.einsum("...i,...i->...", rays, np.nan_to_num(tr.mount_normal)))
            kind[opaque] = _MOUNT
            dist = np.where(opaque, m_dist, dist)
            geom = np.where(opaque, m_dist, geom)
            cos_last = np.where(opaque, m_cos, cos_last)
            refl = np.where(tr.mount, scene.mount.reflectance, refl)
            refl = np.where(tr.marker, scene.markers.reflectance, refl)
            trans_p = np.where(opaque, 1.0, trans)
        else:
            trans_p = trans
        present = kind != _NONE
        with np.errstate(divide="ignore", invalid="ignore"):
            amp = np.where(present, a1m * refl * trans_p**2 * cos_last * (1000.0 / geom) ** 2, 0.0)
        dist = np.where(present, dist, 0.0)
        if points:
            board_point = np.where(on_board[..., None], exit_o + t_b[..., None] * exit_d, np.nan)
        else:
            board_point = np.empty((*shape, 0))

        mp_d = mp_a = zeros
        if tr is not None and gain > 0:
            glass_board = kind == _BOARD_GLASS
            gap = np.where(glass_board, t_b, 0.0)
            mp_a = np.where(glass_board, amp * gain * np.nan_to_num(tr.reflectance_back) * rad.board_white, 0.0)
            mp_d = np.where(glass_board, dist + gap, 0.0)
        out.append(
            SubRays(
                kind=kind,
                diffuse_dist=dist,
                diffuse_amp=amp,
                board_x=np.where(on_board, bx, np.nan),
                board_y=np.where(on_board, by, np.nan),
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


def _trace_object(scene: Scene, rays: F64) -> TraceResult:
    """:func:`trace_through_object` of only the rays that can meet the object or its mount.

    A ray can only meet what lies in the box of :meth:`local_bounds_mm`; rays
    whose normalised image coordinates ``(x/z, y/z)`` are outside the bounding
    rectangle of the box's projected corners miss (exactly: a perspective view
    of a box is the convex hull of its projected corners).
    """
    obj = scene.object
    assert obj is not None  # callers check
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


@functools.lru_cache(maxsize=2)
def _sub_pixel_rays(intr: Intrinsics, ss: int) -> F64:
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


#: Pixels around the image in the grid that the sub-pixel rays are interpolated from
#: (keeps the spline's boundary effects outside the image).
_RAY_GRID_MARGIN = 6


class _Returns:
    """Per-pixel merged returns of one condition, ready for ``sensor.raw_expectation``.

    The returns that do not depend on the board's pattern (mount, background,
    specular) are merged and blurred once, and so are their raw samples
    (:meth:`expectation`); the board's returns are merged per pattern from the
    board sub-rays only (``np.bincount`` over their pixels).
    """

    def __init__(self, sub: SubRays, scene: Scene, hw: tuple[int, int]) -> None:
        self.sub = sub
        self.scene = scene
        self.hw = hw
        self.n_sub = sub.kind.shape[1]
        flat_kind = sub.kind.reshape(-1)
        pix = np.repeat(np.arange(sub.kind.shape[0]), self.n_sub)
        self.board: list[tuple[NDArray[np.intp], F64, F64, F64, F64]] = []
        self.labels: list[str] = []
        self.multipath: tuple[NDArray[np.intp], F64, F64, F64, F64] | None = None
        for k in (_BOARD_GLASS, _BOARD_DIRECT):
            idx = np.flatnonzero(flat_kind == k)
            if idx.size:
                entry = (
                    pix[idx],
                    sub.diffuse_amp.reshape(-1)[idx],
                    sub.diffuse_dist.reshape(-1)[idx],
                    sub.board_x.reshape(-1)[idx],
                    sub.board_y.reshape(-1)[idx],
                )
                self.board.append(entry)
                self.labels.append(KIND_NAMES[k - 1])
                if k == _BOARD_GLASS and np.any(sub.multipath_amp):
                    self.multipath = (
                        entry[0],
                        sub.multipath_amp.reshape(-1)[idx],
                        sub.multipath_dist.reshape(-1)[idx],
                        entry[3],
                        entry[4],
                    )
        if self.multipath is not None:
            self.labels.append("multipath")
        self.static: list[tuple[F64, F64]] = []
        for k in (_MOUNT, _BACKGROUND):
            sel = sub.kind == k
            if sel.any():
                self.labels.append(KIND_NAMES[k - 1])
                self.static.append(
                    self._merge_dense(np.where(sel, sub.diffuse_dist, 0.0), np.where(sel, sub.diffuse_amp, 0.0))
                )
        for label, d, a in (
            ("specular_front", sub.spec_front_dist, sub.spec_front_amp),
            ("specular_back", sub.spec_back_dist, sub.spec_back_amp),
        ):
            if a.any():
                self.labels.append(label)
                self.static.append(self._merge_dense(d, a))
        self._static_raw: dict[tof.ToFProfile, F32] = {}

    def _finish(self, ad_pix: F64, a_pix: F64) -> tuple[F64, F64]:
        """Lens blur of a merged return and its amplitude-weighted distance."""
        sigma = self.scene.sensor.lens_blur_sigma_px
        a_pix = a_pix.reshape(self.hw)
        ad_pix = ad_pix.reshape(self.hw)
        if sigma > 0:
            a_pix, ad_pix = _lens_blur(a_pix, ad_pix, sigma)
        with np.errstate(divide="ignore", invalid="ignore"):
            d_pix = np.where(a_pix > 0, ad_pix / a_pix, 0.0)
        wiggle = self.scene.noise.wiggle_amplitude_mm
        if wiggle:
            d_pix = d_pix + wiggle * np.sin(2.0 * np.pi * d_pix / self.scene.noise.wiggle_period_mm)
        return d_pix, a_pix

    def _merge_dense(self, d: F64, a: F64) -> tuple[F64, F64]:
        return self._finish((a * d).mean(axis=1), a.mean(axis=1))

    def _merge_sparse(self, entry: tuple[NDArray[np.intp], F64, F64, F64, F64], pattern: str) -> tuple[F64, F64]:
        pix, amp, dist, bx, by = entry
        rad = self.scene.radiometry
        value = board_reflectance(self.scene.board, pattern, bx, by)
        a = amp * (rad.board_black + (rad.board_white - rad.board_black) * value)
        m = self.sub.kind.shape[0]
        a_pix = np.bincount(pix, weights=a, minlength=m) / self.n_sub
        ad_pix = np.bincount(pix, weights=a * dist, minlength=m) / self.n_sub
        return self._finish(ad_pix, a_pix)

    def _board_pairs(self, pattern: str) -> list[tuple[F64, F64]]:
        pairs = [self._merge_sparse(entry, pattern) for entry in self.board]
        if self.multipath is not None:
            pairs.append(self._merge_sparse(self.multipath, pattern))
        return pairs

    def stacks(self, pattern: str) -> tuple[F64, F64]:
        """Distances and amplitudes ``(R, H, W)`` of the returns under ``pattern``.

        The returns are those of :attr:`labels` (names of ``KIND_NAMES``), in order.
        """
        pairs = self._board_pairs(pattern) + self.static
        if not pairs:
            return np.zeros((1, *self.hw)), np.zeros((1, *self.hw))
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])

    def expectation(self, pattern: str, profile: tof.ToFProfile) -> F32:
        """Noise-free raw samples ``(F, K, H, W)`` under ``pattern`` (``sensor.raw_expectation``).

        The samples are linear in the returns: those of the pattern-independent
        returns (with the ambient offset) are computed once and the board's added.
        """
        if profile not in self._static_raw:
            pairs = self.static or [(np.zeros(self.hw), np.zeros(self.hw))]
            dist = np.stack([p[0] for p in pairs])
            amp = np.stack([p[1] for p in pairs])
            self._static_raw[profile] = raw_expectation(dist, amp, profile)
        static = self._static_raw[profile]
        pairs = self._board_pairs(pattern)
        if not pairs:
            return static.copy()
        dist = np.stack([p[0] for p in pairs])
        amp = np.stack([p[1] for p in pairs])
        board = raw_expectation(dist, amp, profile, ambient=False)
        board += static
        return board


def _lens_blur(a: F64, ad: F64, sigma: float) -> tuple[F64, F64]:
    """Gaussian blur (``mode="nearest"``, 4 sigma) of two maps that vanish outside ``a > 0``.

    Filters only the bounding box of ``a > 0`` grown by the kernel's reach: the
    result is the same as filtering the whole image (outside the grown box both
    are exactly 0), at a fraction of the cost for a return that covers part of
    the view.
    """
    rows = np.flatnonzero(a.any(axis=1))
    if rows.size == 0:
        return a, ad
    cols = np.flatnonzero(a.any(axis=0))
    reach = _blur_reach(sigma)
    r0, r1 = max(rows[0] - reach, 0), min(rows[-1] + reach + 1, a.shape[0])
    c0, c1 = max(cols[0] - reach, 0), min(cols[-1] + reach + 1, a.shape[1])
    out = []
    for img in (a, ad):
        full = np.zeros_like(img)
        full[r0:r1, c0:c1] = ndimage.gaussian_filter(img[r0:r1, c0:c1], sigma, mode="nearest", truncate=4.0)
        out.append(full)
    return out[0], out[1]


def _frames(
    mean: F32,
    count: int,
    profile: tof.ToFProfile,
    rng: np.random.Generator,
    norm: F64,
    noise: bool,
) -> Iterator[tof.ToFFrame]:
    """``count`` decoded depth frames of the noise-free samples ``mean`` (:meth:`_Returns.expectation`).

    The scene is static: the noise level is computed once and each frame draws
    only its noise (:func:`glassgauge.simulate.sensor.add_raw_noise`), the same statistics as a
    :func:`glassgauge.simulate.sensor.simulate_raw` per frame. Each frame is decoded and
    flying-pixel filtered (:func:`tof.filter_flying_pixels`) as the driver does.
    """

    def decode(raw: F32) -> tof.ToFFrame:
        frame = tof.decode_raw(raw, profile, ray_norm=norm)
        return tof.filter_flying_pixels(frame, profile, ray_norm=norm)

    if not noise:
        sat = np.float32(profile.saturation_level)
        frame = decode(np.clip(mean, -sat, sat))
        for _ in range(count):
            yield frame
        return
    sigma = raw_noise_sigma(mean, profile)
    for _ in range(count):
        yield decode(add_raw_noise(mean, profile, rng, sigma=sigma))


def _ir_image(mean: F32, profile: tof.ToFProfile, rng: np.random.Generator, noise: bool) -> F32:
    """One IR image of the noise-free samples ``mean``: amplitudes only (:func:`tof.decode_ir`)."""
    if noise:
        raw = add_raw_noise(mean, profile, rng)
    else:
        sat = np.float32(profile.saturation_level)
        raw = np.clip(mean, -sat, sat, out=mean)
    return tof.decode_ir(raw, profile).ir


def _zdepth(frame: tof.ToFFrame, norm: F64) -> F32:
    """z-depth as the sensor writes it: ``d / |(x_u, y_u, 1)|``, 0 where invalid."""
    z = np.where(frame.valid, frame.distance_mm.astype(np.float64) / norm, 0.0)
    return np.nan_to_num(z, nan=0.0).astype(np.float32)


_HOLE_CAUSES = (
    ("hole_low_amplitude", tof.INVALID_LOW_AMPLITUDE),
    ("hole_saturated", tof.INVALID_SATURATED),
    ("hole_unwrap", tof.INVALID_UNWRAP),
    ("hole_range", tof.INVALID_RANGE),
    ("hole_flying", tof.INVALID_FLYING),
)


def _profile(scene: Scene) -> tof.ToFProfile:
    return replace(tof.KINECT_V2_TOF, ambient_offset=scene.noise.ambient_offset)


def simulate_frames(
    scene: Scene,
    position: int = 0,
    *,
    with_object: bool = True,
    pattern: str | None = None,
    count: int = 1,
    seed: int | None = None,
) -> list[tof.ToFFrame]:
    """Decoded ToF frames of one condition, for noise studies and tests.

    The same returns and sensor as :func:`simulate_capture` (trace, merge,
    blur; ``count`` draws of fresh noise, decoding and the driver's flying-pixel
    filters).

    Parameters
    ----------
    scene : Scene
        The scene.
    position : int
        Index into ``scene.positions``.
    with_object : bool
        Object condition (True) or reference (False).
    pattern : str, optional
        Pattern the board shows; default ``scene.depth_pattern``.
    count : int
        Number of frames.
    seed : int, optional
        Noise seed; default ``scene.seed``.

    Returns
    -------
    list of glassgauge.tof.ToFFrame
        ``distance_mm`` is the one-way distance (NaN invalid), not z-depth.
    """
    if not isinstance(position, int) or not 0 <= position < len(scene.positions):
        raise GlassgaugeError(f"position: expected an index in [0, {len(scene.positions)}), got {position!r}")
    pattern = scene.depth_pattern if pattern is None else pattern
    if pattern not in scene.board.pattern_names():
        raise GlassgaugeError(f"pattern: expected one of the board's patterns, got {pattern!r}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise GlassgaugeError(f"count: expected a positive integer, got {count!r}")
    intr = scene.sensor.camera
    rays = _sub_pixel_rays(intr, scene.sensor.supersample)
    sub = trace_condition(scene, rays, scene.positions[position], with_object=with_object and scene.object is not None)
    rng = np.random.default_rng(scene.seed if seed is None else seed)
    returns = _Returns(sub, scene, intr.shape)
    norm = ray_norm_factor(intr)
    profile = _profile(scene)
    return list(_frames(returns.expectation(pattern, profile), count, profile, rng, norm, scene.noise.enabled))


def simulate_capture(scene: Scene, *, seed: int | None = None, progress: bool = False) -> CaptureSet:
    """Simulate a full capture set of ``scene`` with exact ground truth.

    Parameters
    ----------
    scene : Scene
        What to simulate (:func:`glassgauge.simulate.builtin_scene`).
    seed : int, optional
        Seed of the noise; default ``scene.seed``. Same seed, same bytes.
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    CaptureSet
        ``P`` positions, each with ``n_frames`` z-depth frames (float32 mm, 0
        invalid) and one IR image per pattern for both conditions, and a
        :class:`~glassgauge.capture.GroundTruth` (module docstring; the masks
        are described in ``GroundTruth.extra["masks"]``).
    """
    if not isinstance(scene, Scene):
        raise GlassgaugeError(f"scene: expected a glassgauge.simulate.Scene, got {type(scene).__name__}")
    rng = np.random.default_rng(scene.seed if seed is None else seed)
    intr = scene.sensor.camera
    hw = intr.shape
    norm = ray_norm_factor(intr)
    profile = _profile(scene)
    patterns = scene.board.pattern_names()
    n_pos = len(scene.positions)
    total = n_pos * 2 * (scene.n_frames + len(patterns))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"simulate {scene.name}", unit="frame")
    sub_rays = _sub_pixel_rays(intr, scene.sensor.supersample)
    centre = pixels_to_rays(
        np.stack(
            np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64)),
            -1,
        ).reshape(-1, 1, 2),
        intr,
    )
    errors = scene.sensor_errors
    times = recording_times_s(errors, n_pos)
    x_u = _normalised_x(intr)
    positions: list[BoardPosition] = []
    hole_counts = {name: np.zeros(hw) for name, _ in _HOLE_CAUSES}
    n_object_frames = 0
    mixed = np.zeros(hw, dtype=bool)
    specular = np.zeros(hw, dtype=bool)
    reach = _blur_reach(scene.sensor.lens_blur_sigma_px)
    # The object is traced once for all board positions.
    object_subs = dict(
        enumerate(trace_conditions(scene, sub_rays, scene.positions, with_object=scene.object is not None))
    )
    for i_pos, placement in enumerate(scene.positions):
        conds: dict[str, Condition] = {}
        for cond in ("reference", "object"):
            if cond == "reference":
                sub = trace_condition(scene, sub_rays, placement, with_object=False)
            else:
                # Popped so that its memory goes once the position is done.
                sub = object_subs.pop(i_pos)
            returns = _Returns(sub, scene, hw)
            if cond == "object":
                mix, spec = _mixing(returns, returns.stacks(scene.depth_pattern)[1], reach)
                mixed |= mix
                specular |= spec
            mean = returns.expectation(scene.depth_pattern, profile)
            depth = np.empty((scene.n_frames, *hw), dtype=np.float32)
            time_s = float(times[i_pos, 0 if cond == "reference" else 1])
            for i, frame in enumerate(_frames(mean, scene.n_frames, profile, rng, norm, scene.noise.enabled)):
                if not errors.ideal:
                    shifted = apply_recording_errors(frame.distance_mm, frame.amplitude, errors, time_s, x_u)
                    frame = replace(frame, distance_mm=shifted)
                depth[i] = _zdepth(frame, norm)
                if cond == "object":
                    for name, flag in _HOLE_CAUSES:
                        hole_counts[name] += (frame.reason & flag) > 0
                    n_object_frames += 1
                if bar is not None:
                    bar.update(1)
            ir = np.empty((len(patterns), *hw), dtype=np.float32)
            for j, pattern in enumerate(patterns):
                ir[j] = _ir_image(returns.expectation(pattern, profile), profile, rng, scene.noise.enabled)
                if bar is not None:
                    bar.update(1)
            dark = None
            if cond == "reference" and errors.dark_depth_frames:
                key = (scene.seed if seed is None else seed, i_pos)
                dark = _dark_depth(returns, scene, profile, norm, time_s, x_u, key)
            conds[cond] = Condition(depth_mm=depth, ir=ir, depth_dark_mm=dark)
        positions.append(
            BoardPosition(
                name=placement.name,
                stage_mm=placement.stage_mm,
                reference=conds["reference"],
                object=conds["object"],
            )
        )
    if bar is not None:
        bar.close()
    truth = _ground_truth(scene, centre, mixed, specular, hw, hole_counts, n_object_frames)
    sensor = SensorInfo(
        intrinsics=intr,
        name="simulated_kinect_v2",
        depth_convention="z",
        depth_scale_mm=1.0,
        emitter_baseline_mm=0.0,
        baseline_corrected=True,
        valid_range_mm=profile.valid_range_mm,
        ir_saturation=profile.ir_max,
    )
    return CaptureSet(
        sensor=sensor,
        material=Material(n=scene.material.n, n_group=scene.material.n_group),
        board=scene.board,
        positions=positions,
        ground_truth=truth,
        metadata=_metadata(scene, seed if seed is not None else scene.seed, times),
    )


def _dark_depth(
    returns: _Returns, scene: Scene, profile: tof.ToFProfile, norm: F64, time_s: float, x_u: F64, key: tuple[int, int]
) -> F32:
    """Depth frames of a reference recording while the board shows black (own noise stream: the rest is unchanged)."""
    errors = scene.sensor_errors
    rng = np.random.default_rng([key[0], 7919, key[1]])
    mean = returns.expectation("black", profile)
    out = np.empty((errors.dark_depth_frames, *returns.hw), dtype=np.float32)
    for i, frame in enumerate(_frames(mean, errors.dark_depth_frames, profile, rng, norm, scene.noise.enabled)):
        shifted = apply_recording_errors(frame.distance_mm, frame.amplitude, errors, time_s, x_u)
        out[i] = _zdepth(replace(frame, distance_mm=shifted), norm)
    return out


def _normalised_x(intr: Intrinsics) -> F64:
    """Undistorted normalised image coordinate ``x_u`` of every pixel centre, shape (H, W)."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    xy = undistort_normalized(np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], axis=-1), intr)
    return np.asarray(xy[..., 0], dtype=np.float64)


def _mount_metadata(scene: Scene) -> dict[str, Any]:
    obj = scene.object
    if obj is None or scene.mount.kind == "none":
        return {"kind": "none", "front_face_coplanar_with_object_front": False}
    if obj.kind == "cylinder":
        kind, coplanar = "plinth", False
        note = "plinth under the cylinder, front face tangent to the cylinder's front line"
    else:
        kind, coplanar = "frame", obj.kind in ("plate", "wedge", "step")
        note = "frame around the glass, front face in the plane of the front vertex"
    pose = obj.pose
    normal = pose.dirs_to_camera(np.array([0.0, 0.0, -1.0]))
    return {
        "kind": kind,
        "front_face_coplanar_with_object_front": coplanar,
        "front_plane_point_mm": [float(v) for v in pose.origin],
        "front_plane_normal": [float(v) for v in normal],
        "width_mm": scene.mount.width_mm,
        "reflectance": scene.mount.reflectance,
        "in_reference_condition": False,
        "note": note,
    }


def _metadata(scene: Scene, seed: int, times: F64 | None = None) -> dict[str, Any]:
    extra: dict[str, Any] = {}
    if not scene.sensor_errors.ideal and times is not None:
        # When each recording was taken (s after power-on): what a real capture's timestamps give.
        extra["recordings"] = {
            p.name: {"reference": {"time_s": float(times[i, 0])}, "object": {"time_s": float(times[i, 1])}}
            for i, p in enumerate(scene.positions)
        }
        extra["sensor_errors"] = scene.sensor_errors.to_dict()
    return extra | {
        "simulator": "glassgauge.simulate",
        "scene": scene.name,
        "scene_description": scene.description,
        "seed": int(seed),
        "depth_pattern": scene.depth_pattern,
        "n_frames": scene.n_frames,
        "reference_condition": "board alone (object and mount removed)",
        "mount": _mount_metadata(scene),
        "noise": scene.noise.to_dict(),
        "supersample": scene.sensor.supersample,
        "lens_blur_sigma_px": scene.sensor.lens_blur_sigma_px,
    }


def _blur_reach(sigma_px: float) -> int:
    """Radius of the lens-blur kernel, pixels (scipy's ``int(4 sigma + 0.5)``)."""
    return int(4.0 * sigma_px + 0.5) if sigma_px > 0 else 0


def _dilate(mask: NDArray[np.bool_], radius: int) -> NDArray[np.bool_]:
    """Pixels within the square blur support of ``mask``."""
    if radius == 0:
        return mask
    return np.asarray(ndimage.binary_dilation(mask, structure=np.ones((2 * radius + 1,) * 2, dtype=bool)))


def _mixing(returns: _Returns, amp: F64, reach: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Mixed and specular pixels of one condition, shape (H, W).

    ``amp`` holds the amplitudes of ``returns.labels`` under the depth pattern,
    ``(R, H, W)``. Mixed: at least two kinds of diffuse return each bring more than
    ``_MIX_RATIO`` of the pixel's light (after the lens blur; its phase error is
    then above ``_MIX_RATIO`` rad), or one kind spans paths more than
    ``_MIXED_SPREAD_MM`` apart within the pixel. Specular: any specular light.
    """
    labels = returns.labels
    total = amp.sum(axis=0)
    # Multipath is its own error, not an edge: it does not make a pixel mixed.
    diffuse = [i for i, name in enumerate(labels) if name in KIND_NAMES[:4]]
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(total > 0, amp / total, 0.0)
    n_kinds = (share[diffuse] > _MIX_RATIO).sum(axis=0)
    spread = _dilate(_spread(returns.sub).reshape(returns.hw), reach)
    spec = np.zeros(returns.hw, dtype=bool)
    for i, name in enumerate(labels):
        if name.startswith("specular"):
            spec |= share[i] > _MIX_RATIO
    return (n_kinds >= 2) | spread, spec


def _spread(sub: SubRays) -> NDArray[np.bool_]:
    """Pixels whose sub-rays see paths far apart, shape (M,)."""
    present = sub.kind != _NONE
    hi = np.max(np.where(present, sub.diffuse_dist, -np.inf), axis=1)
    lo = np.min(np.where(present, sub.diffuse_dist, np.inf), axis=1)
    spread = np.where(present.any(axis=1), hi - lo, 0.0)
    return np.asarray(spread > _MIXED_SPREAD_MM)


def _ground_truth(
    scene: Scene,
    centre: F64,
    mixed: NDArray[np.bool_],
    specular: NDArray[np.bool_],
    hw: tuple[int, int],
    hole_counts: dict[str, F64],
    n_object_frames: int,
) -> GroundTruth:
    h, w = hw
    rays = centre[:, 0, :]
    nan3 = np.full((h, w, 3), np.nan)
    masks: dict[str, NDArray[np.bool_]] = {}
    front = back = n_front = n_back = nan3
    thickness = np.full(hw, np.nan)
    obj = scene.object
    if obj is not None:
        panels = scene.mount.panels(obj)
        tr = trace_through_object(np.zeros(3), rays, obj, scene.material.n, mount_panels=panels, markers=scene.markers)
        front = tr.front_mm.reshape(h, w, 3)
        back = tr.back_mm.reshape(h, w, 3)
        n_front = tr.front_normal.reshape(h, w, 3)
        n_back = tr.back_normal.reshape(h, w, 3)
        pose = obj.pose
        a1 = pose.to_local(np.where(tr.entered[:, None], tr.front_mm, 0.0))
        n1 = pose.dirs_to_local(
            np.where(tr.entered[:, None], tr.front_normal, pose.dirs_to_camera(np.array([0.0, 0.0, 1.0])))
        )
        tau = np.where(tr.entered, obj.body().thickness_along_normal(a1, n1), np.nan)
        thickness = tau.reshape(hw)
        masks["object"] = tr.entered.reshape(hw)
        masks["transmitted"] = tr.transmitted.reshape(hw)
        masks["tir"] = tr.tir.reshape(hw)
        masks["edge"] = tr.edge.reshape(hw)
        masks["mount"] = tr.mount.reshape(hw)
        if scene.markers.enabled:
            masks["marker"] = tr.marker.reshape(hw)
    else:
        for name in ("object", "transmitted", "tir", "edge", "mount"):
            masks[name] = np.zeros(hw, dtype=bool)
    board_points = np.full((len(scene.positions), h, w, 3), np.nan)
    path = np.full((len(scene.positions), h, w), np.nan)
    subs = trace_conditions(scene, centre, scene.positions, with_object=obj is not None, points=True)
    for i, (placement, sub) in enumerate(zip(scene.positions, subs, strict=True)):
        board_points[i] = sub.board_point.reshape(h, w, 3)
        path[i] = np.where(sub.kind[:, 0] != _NONE, sub.diffuse_dist[:, 0], np.nan).reshape(hw)
        masks[f"board_{placement.name}"] = np.isin(sub.kind[:, 0], (_BOARD_GLASS, _BOARD_DIRECT)).reshape(hw)
    masks["mixed"] = mixed
    masks["specular"] = specular
    if n_object_frames:
        any_hole = np.zeros(hw, dtype=bool)
        for name, count in hole_counts.items():
            masks[name] = count / n_object_frames >= 0.5
            any_hole |= masks[name]
        masks["hole"] = any_hole
    origin_ex_ey = {}
    for placement in scene.positions:
        o, ex, ey, nz = placement.frame(scene.board)
        origin_ex_ey[placement.name] = {
            "origin_mm": o.tolist(),
            "ex": ex.tolist(),
            "ey": ey.tolist(),
            "normal": nz.tolist(),
        }
    extra = {
        "scene": scene.to_dict(),
        "n": scene.material.n,
        "n_group": scene.material.n_group,
        "board_poses": origin_ex_ey,
        "outside_pattern_value": OUTSIDE_VALUE,
        "masks": {
            "object": "centre ray enters the glass through its front surface",
            "transmitted": "centre ray leaves through the back surface (exit ray reaches board or background)",
            "tir": "total internal reflection at the back surface",
            "edge": "light lost at a side or step wall",
            "mount": "centre ray hits the opaque mount",
            "marker": "centre ray ends on a matte marker on the front surface (scenes with markers only)",
            "board_<position>": "centre ray ends on the board (patterned area or margin) in the object condition",
            "specular": f"specular light of the glass brings more than {_MIX_RATIO} of the pixel's light",
            "mixed": (
                f"two kinds of surface each bring more than {_MIX_RATIO} of the pixel's light, or "
                f"its paths span more than {_MIXED_SPREAD_MM} mm (flying pixels; object condition, "
                "depth pattern)"
            ),
            "hole_<cause>": (
                "invalid for this cause (low_amplitude, saturated, unwrap, range, flying) in at least half "
                "of the object-condition depth frames"
            ),
            "hole": "any hole_<cause>",
            "hole_flying": "removed by the driver's flying-pixel and edge filters (tof.filter_flying_pixels)",
        },
        "path_mm": (
            "noise-free one-way ToF distance of the centre ray, object condition; z-depth = path / |(x_u, y_u, 1)|"
        ),
    }
    return GroundTruth(
        front_mm=front,
        back_mm=back,
        front_normal=n_front,
        back_normal=n_back,
        thickness_mm=thickness,
        board_points_mm=board_points,
        path_mm=path,
        masks=masks,
        extra=extra,
    )


#: Share of a pixel's light above which a second kind of return counts as mixing.
_MIX_RATIO = 1e-4
#: Sub-ray path spread above which a pixel counts as mixed (a depth edge), mm.
_MIXED_SPREAD_MM = 50.0
