"""Phase delay and one-way distance of a CW-ToF measurement (paper eq. 1).

``d = c/2 * phi / (2 pi f)``: a phase ``phi`` at modulation frequency ``f``
is a one-way distance ``d``, unambiguous up to ``c / (2 f)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.tof.profile import SPEED_OF_LIGHT_MM_S
from glassgauge.validation import ParameterError

__all__ = ["distance_to_phase", "phase_to_distance"]

F64 = NDArray[np.float64]


def _check_freq(freq_hz: ArrayLike) -> F64:
    f = np.asarray(freq_hz, dtype=np.float64)
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ParameterError("freq_hz", f"expected positive finite frequencies, got {freq_hz!r}")
    return f


def phase_to_distance(phase_rad: ArrayLike, freq_hz: ArrayLike) -> F64:
    """One-way distance of a phase delay (paper eq. 1).

    ``d = c/2 * phi / (2 pi f)``.

    Parameters
    ----------
    phase_rad : array_like
        Phase delay ``phi``, rad (wrapped or unwrapped).
    freq_hz : array_like
        Modulation frequency ``f``, Hz; broadcasts with ``phase_rad``.

    Returns
    -------
    ndarray
        One-way distance, mm.
    """
    f = _check_freq(freq_hz)
    return np.asarray(phase_rad, dtype=np.float64) * (SPEED_OF_LIGHT_MM_S / (4.0 * np.pi * f))


def distance_to_phase(distance_mm: ArrayLike, freq_hz: ArrayLike, *, wrap: bool = False) -> F64:
    """Phase delay of a one-way distance, the inverse of :func:`phase_to_distance`.

    ``phi = 4 pi f d / c``.

    Parameters
    ----------
    distance_mm : array_like
        One-way distance ``d``, mm.
    freq_hz : array_like
        Modulation frequency ``f``, Hz; broadcasts with ``distance_mm``.
    wrap : bool
        Reduce the phase to ``[0, 2 pi)`` (what a sensor measures).

    Returns
    -------
    ndarray
        Phase, rad.
    """
    f = _check_freq(freq_hz)
    phase = np.asarray(distance_mm, dtype=np.float64) * (4.0 * np.pi * f / SPEED_OF_LIGHT_MM_S)
    return np.mod(phase, 2.0 * np.pi) if wrap else phase
