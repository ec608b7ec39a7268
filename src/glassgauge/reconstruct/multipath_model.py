"""The board-glass second return's distance error (the model of :mod:`glassgauge.reconstruct.multipath`).

A second return of relative amplitude ``r`` whose extra one-way path is the
board-glass gap ``t`` shifts the phase at modulation frequency ``f`` by
``atan2(r sin(t / s_f), 1 + r cos(t / s_f))``, ``s_f = c / 4 pi f``; the
fused distance (weights ``w_f``) is off by ``eps(t; r)``, to first order
``r G(t)`` with ``G(t) = sum_f w_f s_f sin(t / s_f)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import tof

__all__ = ["multipath_error_mm", "multipath_response_mm"]

F64 = NDArray[np.float64]

_C_MM_PER_S = 299_792_458_000.0


def multipath_response_mm(gap_mm: ArrayLike, profile: tof.ToFProfile | None = None) -> F64:
    """``G(t) = sum_f w_f s_f sin(t / s_f)``: fused distance error per unit strength, mm (first order)."""
    prof = tof.KINECT_V2_TOF if profile is None else profile
    t = np.asarray(gap_mm, dtype=np.float64)
    out = np.zeros_like(t)
    for f, w in zip(prof.freqs_hz, prof.weights, strict=True):
        scale = _C_MM_PER_S / (4.0 * math.pi * f)
        out += w * scale * np.sin(t / scale)
    return out


def multipath_error_mm(gap_mm: ArrayLike, strength: ArrayLike, profile: tof.ToFProfile | None = None) -> F64:
    """Exact fused distance error ``eps(t; r)`` of a second return (module docstring), mm."""
    prof = tof.KINECT_V2_TOF if profile is None else profile
    t = np.asarray(gap_mm, dtype=np.float64)
    r = np.asarray(strength, dtype=np.float64)
    out = np.zeros(np.broadcast_shapes(t.shape, r.shape))
    for f, w in zip(prof.freqs_hz, prof.weights, strict=True):
        scale = _C_MM_PER_S / (4.0 * math.pi * f)
        out += w * scale * np.arctan2(r * np.sin(t / scale), 1.0 + r * np.cos(t / scale))
    return out
