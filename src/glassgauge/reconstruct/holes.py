"""The holes stage of a measurement: where the object's depth cannot be used.

A pixel of board position 1's object depth is a hole when its depth is
invalid (0, NaN, outside ``sensor.valid_range_mm``:
:func:`glassgauge.patching.detect_holes`) or when a specular reflection off
the glass adds to its return (:func:`glassgauge.patching.detect_specular`,
noise-aware, on the white/black or inverse board frames), grown by
:data:`SPECULAR_DILATE_PX_AT_512` and beyond that by the rings whose depth is
still pulled by the glare's light (:func:`glare_rings`). The fixed growth is
a floor: the fill reads the ring beside a hole, and the ring test missed
real contamination there (lens150_nomount: ring 1 off by -0.39 mm of path at
t 2.9; full-resolution realistic plate30, seed 5: no ring grown and a
0.46 mm error over a filled glare). :func:`find_holes` is the
stage, :func:`glare_mask` splits its result by cause for the report, and
:func:`white_ir` gives the white board frame the guided fills use.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.capture import CaptureSet
from glassgauge.patching import detect_holes, detect_specular
from glassgauge.reconstruct.masking import contaminated_rings

__all__ = ["RING_TEST_K", "RING_WINDOW_PX_AT_512", "SPECULAR_DILATE_PX_AT_512", "find_holes", "glare_mask",
           "glare_rings", "white_ir"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: Growth of the glare region at 512 px image width where its rings are too small to test (the lens blur's tail).
SPECULAR_DILATE_PX_AT_512 = 2
#: Fit window of the glare's ring test at 512 px image width (the solver's default window).
RING_WINDOW_PX_AT_512 = 9
#: Significance of the glare's ring test, standard errors of the ring's median (``SolverParams.ring_test_k``).
RING_TEST_K = 4.0


def white_ir(capture: CaptureSet, condition: Literal["object", "reference"]) -> F64 | None:
    """IR image of the all-white board frame at position 1 (``object`` or ``reference``), if the board has one."""
    names = capture.board.pattern_names()
    if "white" not in names:
        return None
    stack = getattr(capture.positions[0], condition).ir
    return np.asarray(stack[names.index("white")], dtype=np.float64)


def glare_mask(capture: CaptureSet, depth_z_mm: F64, holes: Mask) -> Mask:
    """The holes that are specular contamination, not missing depth (the report's map of causes)."""
    return holes & ~detect_holes(depth_z_mm, range_mm=capture.sensor.valid_range_mm)


def _frame_mean_sigma(depth_mm: ArrayLike) -> tuple[F64, F64]:
    """Per-pixel mean over the valid frames (depth > 0) and its standard error (NaN without two)."""
    d = np.asarray(depth_mm, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    n = ok.sum(axis=0)
    z = np.where(ok, d, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, z.sum(axis=0) / n, np.nan)
        var = np.where(n > 1, (np.where(ok, d - mean, 0.0) ** 2).sum(axis=0) / (n - 1) / n, np.nan)
    return mean, np.sqrt(var)


def glare_rings(capture: CaptureSet, depth_z_mm: F64, holes: Mask, glare: Mask) -> Mask:
    """Rings around a glare whose depth is still pulled towards the glass surface by its light.

    The glass's depth excess over the reference recording,
    ``q = z_object - z_reference`` (the excess path along the ray, smooth over
    the glass), is tested ring by ring outwards from the glare on the pixels
    seen through the glass (``q > 5`` standard errors):
    :func:`~glassgauge.reconstruct.masking.contaminated_rings` with a window of
    :data:`RING_WINDOW_PX_AT_512` and :data:`RING_TEST_K`; where a ring is too
    small to test nothing more is grown (:func:`find_holes` grows the glare by
    :data:`SPECULAR_DILATE_PX_AT_512` in any case).
    """
    z_ref, s_ref = _frame_mean_sigma(capture.positions[0].reference.depth_mm)
    _, s_obj = _frame_mean_sigma(capture.positions[0].object.depth_mm)
    q = depth_z_mm - z_ref
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(q) & ~holes & (q > 5.0 * np.hypot(s_ref, s_obj))
    width = capture.sensor.intrinsics.width
    size = max(3, 2 * round(RING_WINDOW_PX_AT_512 * width / 512 / 2) + 1)
    return contaminated_rings(q, keep, glare, size, RING_TEST_K, max_rings=size)[0]


def find_holes(capture: CaptureSet, depth_z_mm: F64) -> Mask:
    """Depth holes of position 1: invalid depth (0/NaN/out of range) plus specularly contaminated pixels."""
    sensor = capture.sensor
    holes = detect_holes(depth_z_mm, range_mm=sensor.valid_range_mm)
    first = capture.positions[0]
    if capture.board.white_black or capture.board.inverse:
        glare = detect_specular(
            first.object.ir,
            first.reference.ir,
            capture.board,
            depth_object_mm=first.object.depth_mm,
            depth_reference_mm=first.reference.depth_mm,
            saturation=sensor.ir_saturation,
            dilate_px=0,
        )
        if glare.any():
            dilate = max(1, round(SPECULAR_DILATE_PX_AT_512 * sensor.intrinsics.width / 512))
            # The fixed growth is a floor: the fill reads the ring beside a hole, and the test missed a
            # 0.4 mm contamination there (t 2.9 on lens150_nomount; realistic plate30 seed 5: 0.46 mm fills).
            floor = ndimage.binary_dilation(glare, structure=np.ones((3, 3), bool), iterations=dilate)
            holes |= floor | glare_rings(capture, depth_z_mm, holes | glare, glare)
    return holes
