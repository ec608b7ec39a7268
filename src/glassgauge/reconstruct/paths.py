"""Per-pixel light paths through a transparent object (docs/physics.md section 3).

For one pixel with unit ray ``V1`` the light enters the object at
``A1 = s V1``, leaves it at ``A2 = B1 - t V2`` and meets the reference board at
``B1`` (board position 1); ``V2`` is the exit direction, the unit direction of
the line through the board points of all positions. The measured one-way ToF
length at position 1 is::

    D = s + n_g |A2 - A1| + t                                   (paper eq. 5, 6, 8)

with ``n_g`` the group index. Fixing one of ``s``, ``t`` leaves the other as
the root of a quadratic: both cases have the form ``n_g |P - x V| = L - x``,
solved by :func:`solve_segment`. The paper's eq. 7 is the case ``x = s``,
``V = V1``, ``P = A2 = B1 - t V2`` (the paper writes ``OB1`` where ``OA2``
belongs), ``L = D - t``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.capture import CaptureSet, swapped_conditions_hint
from glassgauge.errors import GlassgaugeError
from glassgauge.patching.holes import ir_gain
from glassgauge.patterns import BoardCalibration, BoardDecode
from glassgauge.reconstruct.board_calibration import CalibratedBoards, calibrate_board_positions
from glassgauge.reconstruct.depth import depth_stack_to_path
from glassgauge.reconstruct.object_region import RegionParams, attenuating_regions, object_region
from glassgauge.reconstruct.opaque import detect_markers, detect_mount, markers_of_capture
from glassgauge.reconstruct.wiggle import reference_wiggle

__all__ = [
    "LightPaths",
    "RegionParams",
    "compute_light_paths",
    "detect_markers",
    "detect_mount",
    "fit_exit_lines",
    "light_paths_from_capture",
    "solve_exit_distance",
    "solve_front_distance",
    "solve_segment",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


def _dot(a: F64, b: F64) -> F64:
    return np.einsum("...i,...i->...", a, b)


def solve_segment(
    p_mm: ArrayLike, v: ArrayLike, l_mm: ArrayLike, n_group: float
) -> tuple[F64, Mask]:
    """Solve ``n_g |P - x V| = L - x`` for the physical root ``x``.

    Squaring gives the quadratic::

        (n_g^2 - 1) x^2 - 2 (n_g^2 P.V - L) x + (n_g^2 |P|^2 - L^2) = 0

    A root is physical when ``0 < x < L`` (the in-glass length ``(L - x)/n_g``
    is positive, which also undoes the squaring) and ``(P - x V).V > 0`` (the
    segment runs forward along ``V``). Where both roots are physical the one
    with the minus sign before the square root is taken (docs/physics.md section 3:
    at normal incidence ``x = (n_g p - L)/(n_g - 1)``).

    Parameters
    ----------
    p_mm : array_like, shape (..., 3)
        The fixed end of the in-glass segment relative to the ray origin, mm.
    v : array_like, shape (..., 3)
        Unit direction of the ray on which ``x`` is measured.
    l_mm : array_like, shape (...)
        Optical length left for ``x`` plus the glass segment, mm.
    n_group : float
        Group index ``n_g > 1``.

    Returns
    -------
    x_mm : ndarray, shape (...)
        The physical root, NaN where there is none.
    feasible : ndarray of bool, shape (...)
        Where a physical root exists. Infeasible pixels are flagged, never
        clamped into numbers.
    """
    if not np.isfinite(n_group) or n_group <= 1.0:
        raise GlassgaugeError(f"n_group: expected a group index > 1, got {n_group!r}")
    p = np.asarray(p_mm, dtype=np.float64)
    vv = np.asarray(v, dtype=np.float64)
    lq = np.asarray(l_mm, dtype=np.float64)
    n2 = n_group * n_group
    a = n2 - 1.0
    b = n2 * _dot(p, vv) - lq
    c = n2 * _dot(p, p) - lq * lq
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        # Stable pair: q / a and c / q avoid cancellation in b - sqrt(disc).
        q = b + np.copysign(root, b)
        x_big = q / a
        x_small = c / q
        x_minus = np.where(b >= 0, x_small, x_big)
        x_plus = np.where(b >= 0, x_big, x_small)

        def physical(x: F64) -> Mask:
            ahead = _dot(p - x[..., None] * vv, vv)
            return np.isfinite(x) & (x > 0) & (x < lq) & (ahead > 0)

        ok_minus = physical(x_minus)
        ok_plus = physical(x_plus)
    x = np.where(ok_minus, x_minus, np.where(ok_plus, x_plus, np.nan))
    return x, ok_minus | ok_plus


def solve_front_distance(
    t_mm: ArrayLike,
    rays: ArrayLike,
    board1_mm: ArrayLike,
    exit_dir: ArrayLike,
    path_mm: ArrayLike,
    n_group: float,
) -> tuple[F64, Mask]:
    """Front-surface range ``s = |OA1|`` for a given ``t = |A2B1|`` (corrected eq. 7).

    With ``P = A2 = B1 - t V2`` and ``L = D - t``::

        s = [ (n_g^2 P.V1 - L) - sqrt((n_g^2 P.V1 - L)^2 - (n_g^2 - 1)(n_g^2 |P|^2 - L^2)) ]
            / (n_g^2 - 1)

    Parameters
    ----------
    t_mm : array_like, shape (H, W)
        Distance from the exit point ``A2`` back to ``B1``, mm.
    rays : array_like, shape (H, W, 3)
        Unit camera rays ``V1``.
    board1_mm : array_like, shape (H, W, 3)
        Board points ``B1`` at position 1, mm.
    exit_dir : array_like, shape (H, W, 3)
        Unit exit directions ``V2``.
    path_mm : array_like, shape (H, W)
        Measured one-way ToF length ``D`` at position 1, mm.
    n_group : float
        Group index.

    Returns
    -------
    s_mm : ndarray, shape (H, W)
        Front range, NaN where ``t`` admits no physical path.
    feasible : ndarray of bool, shape (H, W)
    """
    t = np.asarray(t_mm, dtype=np.float64)
    a2 = np.asarray(board1_mm, dtype=np.float64) - t[..., None] * np.asarray(exit_dir, np.float64)
    return solve_segment(a2, rays, np.asarray(path_mm, dtype=np.float64) - t, n_group)


def solve_exit_distance(
    s_mm: ArrayLike,
    rays: ArrayLike,
    board1_mm: ArrayLike,
    exit_dir: ArrayLike,
    path_mm: ArrayLike,
    n_group: float,
) -> tuple[F64, Mask]:
    """Exit distance ``t = |A2B1|`` for a given front range ``s`` (the dual of eq. 7).

    With ``A1 = s V1``, ``Q = B1 - A1`` and ``M = D - s`` the exit point
    ``A2 = B1 - t V2`` satisfies ``n_g |Q - t V2| = M - t``, the same quadratic
    as :func:`solve_segment` with ``V = V2``.

    Returns
    -------
    t_mm : ndarray, shape (H, W)
        Exit distance, NaN where infeasible.
    feasible : ndarray of bool, shape (H, W)
    """
    s = np.asarray(s_mm, dtype=np.float64)
    q = np.asarray(board1_mm, dtype=np.float64) - s[..., None] * np.asarray(rays, np.float64)
    return solve_segment(q, exit_dir, np.asarray(path_mm, dtype=np.float64) - s, n_group)


@dataclass(frozen=True, eq=False)
class LightPaths:
    """What the data say about every pixel's path through the object.

    Attributes
    ----------
    rays : ndarray, shape (H, W, 3)
        Unit camera rays ``V1``.
    board_mm : ndarray, shape (K, H, W, 3)
        Board points seen through the object at each of ``K >= 2`` positions
        (position 1 first), mm; NaN where not decoded.
    board1_mm : ndarray, shape (H, W, 3)
        ``B1``, the board point at position 1.
    exit_dir : ndarray, shape (H, W, 3)
        ``V2``, unit direction of the line fitted through the board points,
        oriented away from the camera.
    path_mm : ndarray, shape (H, W)
        ``D``, one-way ToF length with the object at position 1, mm (NaN where
        invalid). Outside the object (e.g. on an opaque mount) it is the range
        of the surface seen directly.
    sigma_path_mm : ndarray, shape (H, W)
        Standard uncertainty of ``D`` (of the averaged frames), mm.
    sigma_board_mm : ndarray, shape (K, H, W)
        Standard uncertainty of each board point, per coordinate, mm.
    valid : ndarray of bool, shape (H, W)
        Pixels with a complete, finite path through the object.
    mount : ndarray of bool, shape (H, W) or None
        Pixels on an opaque mount whose front face is coplanar with the
        object's front surface (the position cue), if known.
    sigma_board_floor_mm : float
        Systematic board-point uncertainty (calibration residual RMS), mm; it
        does not average down over pixels.
    markers : ndarray of bool, shape (H, W) or None
        Pixels on small matte markers stuck to the object's front surface,
        whose depth is the front surface's range (:func:`detect_markers`).
    """

    rays: F64
    board_mm: F64
    board1_mm: F64
    exit_dir: F64
    path_mm: F64
    sigma_path_mm: F64
    sigma_board_mm: F64
    valid: Mask
    mount: Mask | None = None
    sigma_board_floor_mm: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    markers: Mask | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        return (int(self.path_mm.shape[0]), int(self.path_mm.shape[1]))


def fit_exit_lines(board_mm: ArrayLike, rays: ArrayLike) -> F64:
    """Unit exit directions ``V2`` from the board points of ``K >= 2`` positions.

    For ``K = 2`` this is ``normalize(B2 - B1)``; for more positions the
    direction of the total-least-squares line, the principal eigenvector of
    the per-pixel scatter matrix ``sum_k (B_k - mean)(B_k - mean)^T``.

    Parameters
    ----------
    board_mm : array_like, shape (K, H, W, 3)
        Board points, mm.
    rays : array_like, shape (H, W, 3)
        Camera rays, used to orient ``V2`` away from the camera (``V2.V1 > 0``).

    Returns
    -------
    ndarray, shape (H, W, 3)
        Unit directions, NaN where a point is missing or points coincide.
    """
    b = np.asarray(board_mm, dtype=np.float64)
    if b.ndim != 4 or b.shape[-1] != 3 or b.shape[0] < 2:
        raise GlassgaugeError(
            f"board_mm: expected shape (K, H, W, 3) with K >= 2 board positions, got {b.shape}"
        )
    if b.shape[0] == 2:
        d = b[1] - b[0]
    else:
        # NaN propagates into the scatter and marks the pixel as missing.
        centred = b - b.mean(axis=0)
        scatter = np.einsum("khwi,khwj->hwij", centred, centred)
        finite = np.isfinite(scatter).all(axis=(-1, -2))
        scatter[~finite] = np.eye(3)
        _, vecs = np.linalg.eigh(scatter)
        d = vecs[..., :, 2]
        d[~finite] = np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.linalg.norm(d, axis=-1, keepdims=True)
        v2 = np.where(norm > 1e-9, d / norm, np.nan)
    sign = np.sign(_dot(v2, np.asarray(rays, dtype=np.float64)))
    return v2 * np.where(sign == 0, 1.0, sign)[..., None]


def compute_light_paths(
    rays: ArrayLike,
    board_mm: ArrayLike,
    path_mm: ArrayLike,
    *,
    sigma_path_mm: ArrayLike | float = 0.0,
    sigma_board_mm: ArrayLike | float = 0.0,
    valid: ArrayLike | None = None,
    mount: ArrayLike | None = None,
    sigma_board_floor_mm: float = 0.0,
    min_separation_mm: float = 1.0,
    markers: ArrayLike | None = None,
) -> LightPaths:
    """Assemble and check the per-pixel light-path data.

    Parameters
    ----------
    rays : array_like, shape (H, W, 3)
        Unit camera rays ``V1`` (``camera.pixel_rays``).
    board_mm : array_like, shape (K, H, W, 3)
        Board points seen through the object, position 1 first, mm.
    path_mm : array_like, shape (H, W)
        One-way ToF length with the object in place at position 1, mm; NaN or
        ``<= 0`` is invalid.
    sigma_path_mm, sigma_board_mm : array_like or float
        Standard uncertainties of ``D`` (shape ``(H, W)``) and of the board
        points (shape ``(K, H, W)``, per coordinate), mm.
    valid : array_like of bool, shape (H, W), optional
        Pixels to reconstruct (e.g. the object region); default all.
    mount : array_like of bool, shape (H, W), optional
        Opaque-mount pixels for the position cue.
    sigma_board_floor_mm : float
        Systematic board-point uncertainty, mm.
    min_separation_mm : float
        Board points of two positions closer than this are coincident: no
        exit direction, the pixel is masked.
    markers : array_like of bool, shape (H, W), optional
        Front-surface marker pixels for the position cue.

    Returns
    -------
    LightPaths

    Raises
    ------
    GlassgaugeError
        On fewer than 2 board positions, mismatched shapes, or when no pixel
        is left valid (e.g. every ``B1`` coincides with ``B2``).
    """
    v1 = np.asarray(rays, dtype=np.float64)
    if v1.ndim != 3 or v1.shape[-1] != 3:
        raise GlassgaugeError(f"rays: expected shape (H, W, 3), got {v1.shape}")
    h, w = v1.shape[:2]
    b = np.asarray(board_mm, dtype=np.float64)
    if b.ndim != 4 or b.shape[0] < 2:
        raise GlassgaugeError(
            f"board_mm: expected shape (K, H, W, 3) with K >= 2 board positions, got {b.shape}"
        )
    if b.shape[1:] != (h, w, 3):
        raise GlassgaugeError(f"board_mm: expected shape (K, {h}, {w}, 3), got {b.shape}")
    d = np.asarray(path_mm, dtype=np.float64)
    if d.shape != (h, w):
        raise GlassgaugeError(f"path_mm: expected shape ({h}, {w}), got {d.shape}")
    sd = np.broadcast_to(np.asarray(sigma_path_mm, dtype=np.float64), (h, w)).copy()
    try:
        sb = np.broadcast_to(np.asarray(sigma_board_mm, dtype=np.float64), b.shape[:3]).copy()
    except ValueError as exc:
        raise GlassgaugeError(
            f"sigma_board_mm: expected a float or shape {b.shape[:3]}, got "
            f"{np.shape(sigma_board_mm)}"
        ) from exc
    keep = np.ones((h, w), bool) if valid is None else np.asarray(valid, dtype=bool)
    if keep.shape != (h, w):
        raise GlassgaugeError(f"valid: expected shape ({h}, {w}), got {keep.shape}")
    mnt = None if mount is None else np.asarray(mount, dtype=bool)
    if mnt is not None and mnt.shape != (h, w):
        raise GlassgaugeError(f"mount: expected shape ({h}, {w}), got {mnt.shape}")
    mk = None if markers is None else np.asarray(markers, dtype=bool)
    if mk is not None and mk.shape != (h, w):
        raise GlassgaugeError(f"markers: expected shape ({h}, {w}), got {mk.shape}")
    if not np.isfinite(min_separation_mm) or min_separation_mm < 0:
        raise GlassgaugeError(f"min_separation_mm: expected >= 0, got {min_separation_mm!r}")

    d = np.where(d > 0, d, np.nan)
    separation = np.linalg.norm(b[-1] - b[0], axis=-1)
    v2 = fit_exit_lines(b, v1)
    ok = (
        keep
        & np.isfinite(d)
        & np.isfinite(b).all(axis=(0, 3))
        & np.isfinite(v2).all(axis=-1)
        & (separation >= min_separation_mm)
        & np.isfinite(sd)
        & np.isfinite(sb).all(axis=0)
    )
    if keep.any() and not ok.any():
        coincident = np.isfinite(separation) & (separation < min_separation_mm) & keep
        why = (
            "every B1 coincides with B2 (the board positions do not differ)"
            if coincident.sum() >= 0.5 * keep.sum()
            else "no pixel has finite depth and board points at every position"
        )
        raise GlassgaugeError(f"light paths: no valid pixel left: {why}")
    return LightPaths(
        rays=v1,
        board_mm=b,
        board1_mm=b[0],
        exit_dir=v2,
        path_mm=d,
        sigma_path_mm=sd,
        sigma_board_mm=sb,
        valid=ok,
        mount=mnt,
        sigma_board_floor_mm=float(sigma_board_floor_mm),
        markers=mk,
    )


def _plane_departure(calib: BoardCalibration, rays: F64, sigma_px: float) -> F64 | None:
    """Smoothed path departure of a reference from its calibrated plane, (H, W) mm (0 where unknown); None if off."""
    res = calib.plane_residual_mm
    if sigma_px <= 0 or res is None:
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.asarray(res, dtype=np.float64) / np.abs(rays @ np.asarray(calib.normal, dtype=np.float64))
    ok = np.isfinite(along) & (np.abs(np.nan_to_num(along, nan=np.inf)) < 20.0)
    num = ndimage.gaussian_filter(np.where(ok, along, 0.0), sigma_px, mode="nearest")
    den = ndimage.gaussian_filter(ok.astype(np.float64), sigma_px, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-3, num / den, 0.0)


def _default_object_mask(
    boards: CalibratedBoards, d1: F64, s1: F64, measured1: F64, sigma1: F64, region: RegionParams
) -> tuple[Mask, Mask]:
    """The object pixels of :func:`object_region` from the position-1 data."""
    rays = boards.rays
    excess = d1 - np.einsum("...i,...i->...", boards.board_mm[0], rays)
    sig = np.where(np.isfinite(s1), s1, np.inf)
    usable = np.logical_and.reduce(boards.decoded) & np.isfinite(excess) & np.isfinite(sig)
    direct = measured1 - boards.reference_path_mm[0]
    direct_sigma = np.hypot(sigma1, boards.reference_sigma_mm[0])
    return object_region(excess, sig, usable, direct, direct_sigma, region)


def _ir_ratio(capture: CaptureSet, same_surface: Mask) -> F64:
    """Position 1's IR of the object over the reference condition (pattern-stack means), NaN where dark.

    Divided by the gain between the two recordings (:func:`glassgauge.patching.holes.ir_gain`: the
    median ratio where both see the same board surface directly), so that an exposure or emitter
    change between the recordings is not read as the glass's attenuation.
    """
    pos = capture.positions[0]
    obj = np.asarray(pos.object.ir, dtype=np.float64).mean(axis=0)
    ref = np.asarray(pos.reference.ir, dtype=np.float64).mean(axis=0)
    gain = ir_gain(obj, ref, same_surface)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ref > 0, obj / (gain * ref), np.nan)


def _confirm_capture(
    capture: CaptureSet, object_mask: Mask, rejected: Mask, region: RegionParams, seen_directly: Mask
) -> tuple[Mask, Mask]:
    """Keep the regions that dim the board as glass does; refuse a capture whose excess is mostly no object.

    A depth offset between the recordings (uncorrected drift) or swapped
    recordings raise ``E`` and ``X`` alike on the bare board; only glass dims
    it (:func:`attenuating_regions`). Small rejected regions (noise, a rim)
    beside a confirmed object are left out silently. The capture is refused
    when no region is confirmed, or when the rejected pixels outnumber the
    confirmed ones and :func:`glassgauge.capture.swapped_conditions_hint` sees
    swapped recordings.
    """
    if object_mask.any():
        # The board beside the object, away from its blurred rim: the gain's pixels.
        beside = seen_directly & ~ndimage.binary_dilation(object_mask | rejected, iterations=3)
        ratio = _ir_ratio(capture, beside)
        object_mask, dim = attenuating_regions(object_mask, ratio, region.max_ir_ratio)
        rejected = rejected | dim
    n_rejected, n_found = int(rejected.sum()), int(object_mask.sum())
    if n_rejected == 0 or n_rejected < n_found:
        return object_mask, rejected
    hint = swapped_conditions_hint(capture)
    if hint is None and n_found:
        return object_mask, rejected
    why = (
        f"light paths: {n_rejected} pixels show an excess path E = D - B1.V1 that the same pixels' direct "
        "excess D_obj - D_ref or the board's dimming does not confirm (glass reads farther than the bare "
        f"board, by about E, and dims it), against {n_found} confirmed"
    )
    if hint is not None:
        raise GlassgaugeError(f"{hint}; {why}")
    raise GlassgaugeError(f"{why}: no object found; are the reference and object recordings swapped?")


def light_paths_from_capture(
    capture: CaptureSet,
    *,
    object_path_mm: ArrayLike | None = None,
    object_sigma_mm: ArrayLike | None = None,
    object_mask: ArrayLike | None = None,
    mount_mask: ArrayLike | None = None,
    min_excess_mm: float = 1.0,
    object_decoded: Sequence[BoardDecode] | None = None,
    reference_residual_sigma_px: float = 0.0,
    region: RegionParams | None = None,
) -> LightPaths:
    """Light paths of a :class:`glassgauge.capture.CaptureSet`.

    Each board position is calibrated from its reference condition
    (:func:`glassgauge.reconstruct.board_calibration.calibrate_board_positions`);
    the object condition's decoded coordinates map through the same
    calibration to ``B_k``. ``D`` is the averaged object-condition depth of
    position 1, converted to path length.

    Parameters
    ----------
    capture : CaptureSet
        The capture (see docs/architecture.md).
    object_path_mm, object_sigma_mm : array_like, shape (H, W), optional
        A prepared (e.g. hole-patched) object path-length map of position 1
        and its uncertainty, replacing the averaged frames.
    object_mask : array_like of bool, shape (H, W), optional
        Pixels to reconstruct; default: the pixels that decode at every
        position inside the regions of significant excess path
        ``E = D - B1.V1`` confirmed by the direct excess ``D_obj - D_ref``
        (:func:`glassgauge.reconstruct.object_region.object_region`).
    mount_mask : array_like of bool, shape (H, W), optional
        Opaque mount pixels; by default, when ``capture.metadata["mount"]``
        declares a mount (``kind`` other than ``"none"``: its front face lies
        in the plane through the object's front vertex), found by
        :func:`detect_mount` from the position-1 depth, else None.
    min_excess_mm : float
        Per-pixel excess path that marks a pixel as seen through the object
        on its own, mm (``RegionParams.strong_mm``; ignored when ``region`` is given).
    object_decoded : sequence of BoardDecode, optional
        The object condition's decoded board coordinates, one per position
        (``patterns.decode_board``), when the caller has them already; decoded
        here otherwise.
    reference_residual_sigma_px : float
        When > 0, subtract from ``D`` the position-1 reference's departure
        from its own calibrated board plane along each ray,
        ``(n . P - d) / (n . V1)``, Gaussian-smoothed by this many pixels: a
        path error common to both recordings (a sensor offset, an
        amplitude-related offset varying over the board) then cancels, while
        ``B1`` lies on that same plane (docs/sensor-errors.md). 0: off.
    region : RegionParams, optional
        Thresholds of the default object region.

    Returns
    -------
    LightPaths
        ``extra["reference_wiggle"]``: the reference boards' range departure slope and its
        detection limit (:func:`glassgauge.reconstruct.wiggle.reference_wiggle`);
        ``extra["object_rejected_px"]``: candidate pixels of excess path that
        the direct excess did not confirm (0 with ``object_mask``).

    Raises
    ------
    GlassgaugeError
        On fewer than two positions, or when no pixel is left (the message
        says when candidate regions were rejected as no object).
    """
    if region is None:
        region = RegionParams(strong_mm=min_excess_mm)
    boards = calibrate_board_positions(capture, object_decoded)
    sensor = capture.sensor
    rays = boards.rays
    measured1, sigma1, _ = depth_stack_to_path(capture.positions[0].object.depth_mm, sensor)
    d1, s1 = measured1, sigma1
    if object_path_mm is not None:
        d1 = np.asarray(object_path_mm, dtype=np.float64)
        if object_sigma_mm is not None:
            s1 = np.asarray(object_sigma_mm, dtype=np.float64)
    common = _plane_departure(boards.calibrations[0], rays, reference_residual_sigma_px)
    if common is not None:
        d1 = d1 - common
    n_rejected = 0
    if object_mask is None:
        object_mask, rejected = _default_object_mask(boards, d1, s1, measured1, sigma1, region)
        with np.errstate(invalid="ignore"):
            seen_directly = np.abs(measured1 - boards.reference_path_mm[0]) <= 4.0 * np.hypot(
                sigma1, boards.reference_sigma_mm[0]
            ) + 0.5
        object_mask, rejected = _confirm_capture(capture, object_mask, rejected, region, seen_directly)
        n_rejected = int(rejected.sum())
    reference1 = boards.reference_path_mm[0]
    markers, d1, s1 = markers_of_capture(capture, boards, measured1, d1, s1, np.asarray(object_mask, dtype=bool))
    mount_info = capture.metadata.get("mount")
    if mount_mask is None and isinstance(mount_info, dict) and mount_info.get("kind", "none") != "none":
        mount_mask = detect_mount(measured1, reference1) & ~markers
    paths = compute_light_paths(
        rays,
        boards.board_mm,
        d1,
        sigma_path_mm=np.where(np.isfinite(s1), s1, np.inf),
        sigma_board_mm=boards.sigma_board_mm,
        valid=object_mask,
        mount=mount_mask,
        sigma_board_floor_mm=boards.sigma_floor_mm,
        markers=markers if markers.any() else None,
    )
    paths.extra["object_rejected_px"] = n_rejected
    paths.extra["reference_wiggle"] = reference_wiggle(boards)
    return paths
