"""The holes stage of a measurement: where the object's depth cannot be used.

A pixel of board position 1's object depth is a hole when its depth is
invalid (0, NaN, outside ``sensor.valid_range_mm``:
:func:`glassgauge.patching.detect_holes`) or when a specular reflection off
the glass adds to its return (:func:`glassgauge.patching.detect_specular`,
noise-aware, on the white/black or inverse board frames), grown by the lens
blur's tail (:data:`SPECULAR_DILATE_PX_AT_512`). :func:`find_holes` is the
stage, :func:`glare_mask` splits its result by cause for the report, and
:func:`white_ir` gives the white board frame the guided fills use.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from glassgauge.capture import CaptureSet
from glassgauge.patching import detect_holes, detect_specular

__all__ = ["SPECULAR_DILATE_PX_AT_512", "find_holes", "glare_mask", "white_ir"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: Growth of the glare region at 512 px image width (the lens blur's tail, ``detect_specular``).
SPECULAR_DILATE_PX_AT_512 = 2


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


def find_holes(capture: CaptureSet, depth_z_mm: F64) -> Mask:
    """Depth holes of position 1: invalid depth (0/NaN/out of range) plus specularly contaminated pixels."""
    sensor = capture.sensor
    holes = detect_holes(depth_z_mm, range_mm=sensor.valid_range_mm)
    first = capture.positions[0]
    if capture.board.white_black or capture.board.inverse:
        dilate = max(1, round(SPECULAR_DILATE_PX_AT_512 * sensor.intrinsics.width / 512))
        holes |= detect_specular(
            first.object.ir,
            first.reference.ir,
            capture.board,
            depth_object_mm=first.object.depth_mm,
            depth_reference_mm=first.reference.depth_mm,
            saturation=sensor.ir_saturation,
            dilate_px=dilate,
        )
    return holes
