"""Opaque things in front of the board that the depth sees directly: the mount, front-surface markers.

Glass only lengthens the ToF path to the board (``D_obj >= D_ref``); an
opaque surface in front of it shortens it. Both detectors compare the
object recording's path-length map with the reference's.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.capture import CaptureSet
from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import F64
from glassgauge.reconstruct.board_calibration import CalibratedBoards
from glassgauge.reconstruct.depth import depth_stack_to_path

#: How much nearer than the board a marker reads, mm (a sticker on glass at least this far in front of it).
MARKER_GAP_MM = 30.0
#: Farthest ring (pixels) searched for glass around a marker.
_REACH_PX = 12

__all__ = ["MARKER_GAP_MM", "detect_markers", "detect_mount", "markers_of_capture", "unmix_marker_paths"]


def detect_mount(
    object_path_mm: ArrayLike,
    reference_path_mm: ArrayLike,
    *,
    min_gap_mm: float = 30.0,
    erode_px: int = 2,
) -> NDArray[np.bool_]:
    """Opaque pixels in front of the board: the object's mount or holder.

    Glass only lengthens the ToF path to the board (``D_obj >= D_ref``); an
    opaque surface in front of it shortens it, ``D_obj < D_ref - min_gap_mm``.
    The mask is eroded by ``erode_px`` so that pixels mixing the mount with
    what lies beside it (flying pixels) do not enter the plane fit.

    Parameters
    ----------
    object_path_mm, reference_path_mm : array_like, shape (H, W)
        Averaged path-length maps with and without the object at one board
        position, mm; NaN invalid.
    min_gap_mm : float
        How much closer than the board a pixel must read, mm (> 0).
    erode_px : int
        Erosion of the mask, pixels (>= 0).

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    obj = np.asarray(object_path_mm, dtype=np.float64)
    ref = np.asarray(reference_path_mm, dtype=np.float64)
    if obj.shape != ref.shape or obj.ndim != 2:
        raise GlassgaugeError(
            f"reference_path_mm: expected a (H, W) map like object_path_mm {obj.shape}, got {ref.shape}"
        )
    if not (np.isfinite(min_gap_mm) and min_gap_mm > 0):
        raise GlassgaugeError(f"min_gap_mm: expected a positive gap in mm, got {min_gap_mm!r}")
    if isinstance(erode_px, bool) or not isinstance(erode_px, int) or erode_px < 0:
        raise GlassgaugeError(f"erode_px: expected a non-negative integer, got {erode_px!r}")
    with np.errstate(invalid="ignore"):
        mount = np.isfinite(obj) & np.isfinite(ref) & (obj < ref - min_gap_mm)
    if erode_px and mount.any():
        mount = ndimage.binary_erosion(mount, structure=np.ones((3, 3), bool), iterations=erode_px)
    return np.asarray(mount, dtype=bool)


def _board_fraction(ir_white: F64, ir_black: F64, ring: NDArray[np.bool_]) -> F64:
    """Per-pixel share of the board in the white-pattern return, ``beta = kappa / kappa_glass``.

    An opaque marker returns the same light whatever the board shows; the
    board seen through the glass beside it has the pattern contrast
    ``kappa_glass = (I_w - I_b) / I_w`` (median over ``ring``). A pixel that
    mixes the marker with the board has ``kappa = beta kappa_glass``, where
    ``beta`` is the board's share of its white-pattern amplitude. NaN where
    the ring has no contrast.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        kappa = (ir_white - ir_black) / ir_white
    kg = float(np.median(kappa[ring])) if ring.any() else float("nan")
    if not (np.isfinite(kg) and kg > 0):
        return np.full(ir_white.shape, np.nan)
    return np.asarray(np.clip(kappa / kg, 0.0, 1.0), dtype=np.float64)


def _glass_annulus(blob: NDArray[np.bool_], glass: NDArray[np.bool_], min_px: int = 8) -> NDArray[np.bool_]:
    """The object pixels nearest around ``blob``: rings grown until they hold ``min_px`` (at most ``_REACH_PX``).

    The cleaning (holes, specular and mixed pixels) may drop a few pixels
    around a marker; the glass beyond them sees the same board.
    """
    inner = ndimage.binary_dilation(blob)
    grown = inner
    for _ in range(_REACH_PX):
        grown = ndimage.binary_dilation(grown)
        annulus = grown & ~inner & glass
        if int(annulus.sum()) >= min_px:
            break
    return annulus


def _surrounded(blob: NDArray[np.bool_], glass: NDArray[np.bool_], max_gap_rad: float) -> bool:
    """Whether object pixels within ``_REACH_PX`` of ``blob`` surround it (no gap of directions > ``max_gap_rad``)."""
    annulus = ndimage.binary_dilation(blob, iterations=_REACH_PX) & ~blob & glass
    rows, cols = np.nonzero(annulus)
    if rows.size < 3:
        return False
    r0, c0 = (float(np.mean(a)) for a in np.nonzero(blob))
    angles = np.sort(np.arctan2(rows - r0, cols - c0))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * np.pi]))
    return float(gaps.max()) <= max_gap_rad


def _box(sl: tuple[slice, ...], pad: int) -> tuple[slice, ...]:
    """A bounding box grown by ``pad`` pixels, clipped at 0 (numpy clips the stop)."""
    return tuple(slice(max(s.start - pad, 0), s.stop + pad) for s in sl)


def _maps(*arrays: ArrayLike | None) -> list[F64 | None]:
    """The given maps as float64 arrays (None kept)."""
    return [None if a is None else np.asarray(a, dtype=np.float64) for a in arrays]


def detect_markers(
    object_path_mm: ArrayLike,
    reference_path_mm: ArrayLike,
    object_mask: ArrayLike,
    *,
    ir_white: ArrayLike | None = None,
    ir_black: ArrayLike | None = None,
    min_gap_mm: float = MARKER_GAP_MM,
    max_area_px: int = 400,
    max_gap_deg: float = 300.0,
    max_spread_mm: float = 5.0,
    max_board_fraction: float = 0.5,
    exclude: ArrayLike | None = None,
    exclude_gap_px: int = 2,
) -> NDArray[np.bool_]:
    """Small matte markers on the object's front surface, seen directly by the depth.

    A marker (sticker, tape) reads much nearer than the board, like a mount
    (``D_obj < D_ref - min_gap_mm``), but it is a small blob (at most
    ``max_area_px`` pixels) on the object: the pixels seen through the glass
    (``object_mask``) within 12 pixels of it leave no gap of directions,
    seen from its centroid, wider than ``max_gap_deg`` (300: the glass lies
    on at least 60 degrees around it, as at a plate's corner; the cleaning
    drops a few pixels around a bright marker: holes, mixed pixels). A blob within ``exclude_gap_px`` of
    ``exclude`` (saturated IR: the front surface's specular glare of the
    camera's own light also reads nearer than the board and, like a marker,
    does not change with the board's pattern) is no marker.

    With the white- and black-pattern IR images a marker must be opaque: the
    board's share ``beta`` of the return (:func:`_board_fraction`, from the
    pattern contrast relative to the glass around the blob) is at most
    ``max_board_fraction`` on at least 3 of its pixels, which are the blob.
    Without them, the blob's core (eroded by one pixel: the lens blur mixes
    every edge pixel with the farther return through the glass) must exist
    and its robust spread ``1.4826 MAD`` of the paths be at most
    ``max_spread_mm``.

    Parameters
    ----------
    object_path_mm, reference_path_mm : array_like, shape (H, W)
        Averaged path-length maps with and without the object at one board
        position, mm; NaN invalid.
    object_mask : array_like of bool, shape (H, W)
        Pixels seen through the object.
    ir_white, ir_black : array_like, shape (H, W), optional
        The object recording's IR under the board's white and black patterns.
    min_gap_mm, max_area_px, max_gap_deg, max_spread_mm, max_board_fraction
        The tests above.
    exclude : array_like of bool, shape (H, W), optional
        Pixels that cannot be a marker, nor lie next to one.
    exclude_gap_px : int
        How far (pixels) a marker keeps from ``exclude``.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    obj = np.asarray(object_path_mm, dtype=np.float64)
    ref = np.asarray(reference_path_mm, dtype=np.float64)
    irw, irb = _maps(ir_white, ir_black)
    glass = np.asarray(object_mask, dtype=bool)
    if obj.ndim != 2 or ref.shape != obj.shape or glass.shape != obj.shape:
        raise GlassgaugeError(
            f"detect_markers: expected (H, W) maps of one shape, got {obj.shape}, {ref.shape}, {glass.shape}"
        )
    shapes = {a.shape for a in (irw, irb) if a is not None}
    if (irw is None) != (irb is None) or not shapes <= {obj.shape}:
        raise GlassgaugeError(f"ir_white, ir_black: expected both or neither, of shape {obj.shape}")
    if not (np.isfinite(min_gap_mm) and min_gap_mm > 0):
        raise GlassgaugeError(f"min_gap_mm: expected a positive gap in mm, got {min_gap_mm!r}")
    if isinstance(max_area_px, bool) or not isinstance(max_area_px, int) or max_area_px < 1:
        raise GlassgaugeError(f"max_area_px: expected a positive integer, got {max_area_px!r}")
    if not 0 < max_board_fraction < 1:
        raise GlassgaugeError(f"max_board_fraction: expected a value in (0, 1), got {max_board_fraction!r}")
    banned = np.zeros(obj.shape, bool) if exclude is None else np.asarray(exclude, dtype=bool)
    if banned.shape != obj.shape:
        raise GlassgaugeError(f"exclude: expected shape {obj.shape}, got {banned.shape}")
    if exclude_gap_px and banned.any():
        banned = ndimage.binary_dilation(banned, iterations=exclude_gap_px)
    with np.errstate(invalid="ignore"):
        near = np.isfinite(obj) & np.isfinite(ref) & (obj < ref - min_gap_mm)
    out = np.zeros(obj.shape, bool)
    labels, _ = ndimage.label(near)
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        box = _box(sl, _REACH_PX + 2)
        blob = labels[box] == k
        if int(blob.sum()) > max_area_px or banned[box][blob].any():
            continue
        if not _surrounded(blob, glass[box], np.deg2rad(max_gap_deg)):
            continue
        if irw is not None and irb is not None:
            beta = _board_fraction(irw[box], irb[box], _glass_annulus(blob, glass[box]))
            opaque = blob & (beta <= max_board_fraction)
            if int(opaque.sum()) >= 3:
                out[box] |= blob
            continue
        core = ndimage.binary_erosion(blob, structure=np.ones((3, 3), bool))
        if not core.any():
            continue
        values = obj[box][core]
        if 1.4826 * float(np.median(np.abs(values - np.median(values)))) <= max_spread_mm:
            out[box] |= blob
    return out


def unmix_marker_paths(
    path_mm: ArrayLike,
    sigma_mm: ArrayLike,
    markers: ArrayLike,
    object_mask: ArrayLike,
    ir_white: ArrayLike,
    ir_black: ArrayLike,
    *,
    max_board_fraction: float = 0.5,
) -> tuple[F64, F64]:
    """Marker paths with the board's mixed-in return removed, and their uncertainty, mm.

    The lens blur mixes a marker pixel's return with the board seen through
    the glass beside it, which only lengthens the path. To first order the
    measured path is the amplitude-weighted mean
    ``D = (1 - beta) D_m + beta D_g``, with ``beta`` the board's share
    (:func:`_board_fraction`) and ``D_g`` the median path of the glass
    around the marker, so ``D_m = (D - beta D_g) / (1 - beta)``. Phase
    mixing is not linear in the amplitudes, so the correction's own size
    ``|D - D_m|`` is added in quadrature to ``sigma_mm``: it does not
    average down over a marker's pixels. Pixels with ``beta`` over
    ``max_board_fraction`` are NaN; outside ``markers`` the inputs are kept.

    Parameters
    ----------
    path_mm, sigma_mm : array_like, shape (H, W)
        Path-length map and its uncertainty, mm.
    markers, object_mask : array_like of bool, shape (H, W)
        Marker pixels (:func:`detect_markers`) and pixels seen through the object.
    ir_white, ir_black : array_like, shape (H, W)
        IR under the board's white (the depth's pattern) and black patterns.
    max_board_fraction : float
        Largest ``beta`` corrected, in (0, 1).

    Returns
    -------
    path_mm, sigma_mm : ndarray, shape (H, W)
    """
    d, sig, irw, irb = (np.asarray(a, dtype=np.float64) for a in (path_mm, sigma_mm, ir_white, ir_black))
    mk, glass = np.asarray(markers, dtype=bool), np.asarray(object_mask, dtype=bool)
    if not all(a.shape == d.shape for a in (sig, irw, irb, mk, glass)):
        raise GlassgaugeError(f"unmix_marker_paths: expected (H, W) maps of shape {d.shape}")
    out_d, out_s = d.copy(), sig.copy()
    labels, _ = ndimage.label(mk)
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        box = _box(sl, _REACH_PX + 2)
        blob = labels[box] == k
        outer = _glass_annulus(blob, glass[box])
        d_glass = d[box][outer]
        d_glass = d_glass[np.isfinite(d_glass)]
        beta = _board_fraction(irw[box], irb[box], outer)
        with np.errstate(invalid="ignore", divide="ignore"):
            dm = (d[box] - beta * (float(np.median(d_glass)) if d_glass.size else np.nan)) / (1.0 - beta)
        dm = np.where(beta <= max_board_fraction, dm, np.nan)
        out_d[box] = np.where(blob, dm, out_d[box])
        out_s[box] = np.where(blob, np.hypot(sig[box], d[box] - dm), out_s[box])
    return out_d, out_s


def markers_of_capture(
    capture: CaptureSet, boards: CalibratedBoards, measured1: F64, d1: F64, s1: F64, glass: NDArray[np.bool_]
) -> tuple[NDArray[np.bool_], F64, F64]:
    """Front-surface markers of a capture and the paths ``d1, s1`` with their marker pixels unmixed.

    :func:`detect_markers` on position 1 with its white- and black-pattern
    IR, saturated IR (the front surface's glare) excluded; a marker is fixed
    to the glass, so it also reads nearer than the board at every other
    position. The marker pixels of ``d1, s1`` are replaced by
    :func:`unmix_marker_paths`.
    """
    names = capture.board.pattern_names()
    saturation = getattr(capture.sensor, "ir_saturation", None)
    ir1 = np.asarray(capture.positions[0].object.ir, dtype=np.float64)
    glare = (ir1 >= 0.99 * float(65535.0 if saturation is None else saturation)).any(axis=0)
    steady = np.ones(glass.shape, bool)
    for k in range(1, len(capture.positions)):
        other, _, _ = depth_stack_to_path(capture.positions[k].object.depth_mm, capture.sensor)
        with np.errstate(invalid="ignore"):
            steady &= ~(np.isfinite(other) & (other >= boards.reference_path_mm[k] - MARKER_GAP_MM))
    irw, irb = ir1[names.index("white")], ir1[names.index("black")]
    markers = detect_markers(measured1, boards.reference_path_mm[0], glass, ir_white=irw, ir_black=irb, exclude=glare)
    markers &= steady
    if not markers.any():
        return markers, d1, s1
    # The raw depth: the hole detection may flag a bright marker as specular.
    d_m, s_m = unmix_marker_paths(measured1, s1, markers, glass, irw, irb)
    return markers, np.where(markers, d_m, d1), np.where(markers, s_m, s1)
