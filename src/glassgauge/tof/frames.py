"""What decoding a ToF frame gives: :class:`ToFFrame`, :class:`IRFrame` and the validity flags.

A pixel's ``reason`` is a set of bit flags ``INVALID_*`` (0 = valid), the
rules of libfreenect2's ``cpu_depth_packet_processor.cpp`` (:mod:`glassgauge.tof`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "INVALID_FLAGS",
    "INVALID_FLYING",
    "INVALID_LOW_AMPLITUDE",
    "INVALID_NONFINITE",
    "INVALID_RANGE",
    "INVALID_SATURATED",
    "INVALID_UNWRAP",
    "IRFrame",
    "ToFFrame",
    "reason_names",
]

#: Bit flags of ``ToFFrame.reason`` (0 = valid).
INVALID_LOW_AMPLITUDE = 1
INVALID_SATURATED = 2
INVALID_UNWRAP = 4
INVALID_RANGE = 8
INVALID_NONFINITE = 16
INVALID_FLYING = 32

#: Flag name -> bit, for reports.
INVALID_FLAGS: dict[str, int] = {
    "low_amplitude": INVALID_LOW_AMPLITUDE,
    "saturated": INVALID_SATURATED,
    "unwrap": INVALID_UNWRAP,
    "range": INVALID_RANGE,
    "nonfinite": INVALID_NONFINITE,
    "flying": INVALID_FLYING,
}



def reason_names(reason: int) -> tuple[str, ...]:
    """Names of the flags set in one ``reason`` value, e.g. ``("saturated",)``."""
    return tuple(name for name, bit in INVALID_FLAGS.items() if int(reason) & bit)



@dataclass(frozen=True, eq=False)
class ToFFrame:
    """One decoded ToF frame.

    Attributes
    ----------
    distance_mm : ndarray, shape (H, W), float32
        Fused, unwrapped one-way distance, mm; NaN where invalid.
    amplitude : ndarray, shape (F, H, W), float32
        Per-frequency amplitude ``a_f``, libfreenect2 units.
    ir : ndarray, shape (H, W), float32
        IR image ``min(ir_scale * mean_f a_f, ir_max)``; ``ir_max`` where saturated.
    valid : ndarray, shape (H, W), bool
        ``reason == 0``.
    reason : ndarray, shape (H, W), uint8
        Bit flags ``INVALID_*`` (0 = valid).
    phase_rad : ndarray, shape (F, H, W), float32
        Wrapped phase per frequency in ``[0, 2 pi)``.
    offset : ndarray, shape (F, H, W), float32
        Offset ``B_f`` per frequency, raw units.
    consistency_rad : ndarray, shape (H, W), float32
        Unwrapping residual (distance of the unwrapped phase vector from the
        noise-free line), rad.
    unwrapped_mm : ndarray, shape (H, W), float32
        Fused distance before invalidation, mm (NaN only for non-finite raw data).
    """

    distance_mm: NDArray[np.float32]
    amplitude: NDArray[np.float32]
    ir: NDArray[np.float32]
    valid: NDArray[np.bool_]
    reason: NDArray[np.uint8]
    phase_rad: NDArray[np.float32]
    offset: NDArray[np.float32]
    consistency_rad: NDArray[np.float32]
    unwrapped_mm: NDArray[np.float32]



@dataclass(frozen=True, eq=False)
class IRFrame:
    """Amplitude-only decoding of one frame (:func:`decode_ir`).

    Attributes
    ----------
    ir : ndarray, shape (H, W), float32
        IR image ``min(ir_scale * mean_f a_f, ir_max)``; ``ir_max`` where saturated.
    amplitude : ndarray, shape (F, H, W), float32
        Per-frequency amplitude ``a_f``, libfreenect2 units.
    reason : ndarray, shape (H, W), uint8
        The flags that need no phase: ``INVALID_LOW_AMPLITUDE``,
        ``INVALID_SATURATED``, ``INVALID_NONFINITE``.
    """

    ir: NDArray[np.float32]
    amplitude: NDArray[np.float32]
    reason: NDArray[np.uint8]
