"""Decoding raw correlation samples into distance, amplitude, IR and validity.

Per frequency, ``(B, I, Q)`` follow from the samples by least squares (the
DFT for uniform steps); phase ``arg(I + iQ)`` in ``[0, 2 pi)``, amplitude
``g_f |I + iQ|``; then :func:`~glassgauge.tof.unwrap.unwrap_phases` and the
per-pixel validity rules of libfreenect2 (:mod:`glassgauge.tof`).
:func:`decode_ir` is the amplitude-only part of :func:`decode_raw`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import validation as check
from glassgauge.tof._kernels import blank, flag, ray_norm_or_none
from glassgauge.tof.frames import (
    INVALID_LOW_AMPLITUDE,
    INVALID_NONFINITE,
    INVALID_RANGE,
    INVALID_SATURATED,
    INVALID_UNWRAP,
    IRFrame,
    ToFFrame,
)
from glassgauge.tof.profile import ToFProfile
from glassgauge.tof.unwrap import unwrap_phases

__all__ = ["decode_ir", "decode_raw"]


def _demodulate(samples: NDArray[np.float32], profile: ToFProfile) -> NDArray[np.float32]:
    """``(B, I, Q) = P @ C`` per frequency: shape ``(F, 3, H, W)``, float32."""
    # einsum's own loop, not BLAS: matmul's threads cost more than the arithmetic on a shared CPU.
    return np.einsum("rk,fkhw->frhw", profile.demodulation_matrix.astype(np.float32), samples)


def _amplitude_and_flags(
    samples: NDArray[np.float32], i_c: NDArray[np.float32], q_c: NDArray[np.float32], profile: ToFProfile
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.uint8], NDArray[np.bool_]]:
    """Amplitude ``a_f = g_f |I + i Q|``, IR image, amplitude/saturation flags, finite mask."""
    amplitude = np.multiply(i_c, i_c)
    amplitude += q_c * q_c
    np.sqrt(amplitude, out=amplitude)
    amplitude *= np.asarray(profile.gains, dtype=np.float32)[:, None, None]
    finite = np.all(np.isfinite(samples), axis=(0, 1))
    saturated = np.any(samples >= np.float32(profile.saturation_level), axis=(0, 1))
    a_sum = amplitude.sum(axis=0)
    low = np.any(amplitude < np.float32(profile.min_amplitude), axis=0)
    low |= a_sum < np.float32(profile.min_amplitude_sum)
    reason = flag(low, INVALID_LOW_AMPLITUDE)
    reason |= flag(saturated, INVALID_SATURATED)
    ir = a_sum
    ir *= np.float32(profile.ir_scale / profile.n_freqs)
    np.minimum(ir, np.float32(profile.ir_max), out=ir)
    # ir <= ir_max: the maximum sets saturated pixels to ir_max.
    np.maximum(ir, saturated * np.float32(profile.ir_max), out=ir)
    return amplitude, ir, reason, finite



def decode_ir(raw: ArrayLike, profile: ToFProfile) -> IRFrame:
    """Amplitudes and IR image of raw samples, without phases or unwrapping.

    The amplitude part of :func:`decode_raw` (same values): ``(I, Q)`` by the
    demodulation ``P @ C``, ``a_f = g_f |I + i Q|`` and
    ``IR = min(ir_scale * mean_f a_f, ir_max)``, ``ir_max`` where a sample
    saturated. What an IR image of a pattern needs, at a fraction of the cost.

    Parameters
    ----------
    raw : array_like, shape (F, K, H, W)
        Raw samples as :func:`simulate_raw` returns them.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    IRFrame
    """
    samples = check.instance(profile, "profile", ToFProfile).raw_samples(raw, "raw")
    demod = _demodulate(samples, profile)
    i_c, q_c = demod[:, 1], demod[:, 2]
    amplitude, ir, reason, finite = _amplitude_and_flags(samples, i_c, q_c, profile)
    if not finite.all():
        reason[~finite] = INVALID_NONFINITE
    return IRFrame(ir=ir, amplitude=amplitude, reason=reason)


def decode_raw(
    raw: ArrayLike, profile: ToFProfile, *, ray_norm: ArrayLike | None = None
) -> ToFFrame:
    """Decode raw correlation samples into distance, amplitude, IR and validity.

    ``(B, I, Q) = P @ C`` per frequency (``P`` =
    :attr:`ToFProfile.demodulation_matrix`), phase ``arg(I + i Q)``, amplitude
    ``a_f = g_f |I + i Q|``, then :func:`unwrap_phases` and the per-pixel
    validity rules of the module docstring. Flying pixels are a test on
    neighbourhoods: :func:`filter_flying_pixels`.

    Parameters
    ----------
    raw : array_like, shape (F, K, H, W)
        Raw samples as :func:`simulate_raw` returns them.
    profile : ToFProfile
        Sensor parameters.
    ray_norm : array_like, shape (H, W), optional
        ``|(x_u, y_u, 1)|`` per pixel (:func:`glassgauge.camera.ray_norm_factor`):
        the range check then applies to the z-depth ``d / ray_norm`` as in
        libfreenect2; without it, to the distance.

    Returns
    -------
    ToFFrame
    """
    samples = check.instance(profile, "profile", ToFProfile).raw_samples(raw, "raw")
    height, width = samples.shape[2:]
    norm = ray_norm_or_none(ray_norm, (height, width))
    demod = _demodulate(samples, profile)
    base, i_c, q_c = demod[:, 0], demod[:, 1], demod[:, 2]
    amplitude, ir, reason, finite = _amplitude_and_flags(samples, i_c, q_c, profile)
    phase = np.arctan2(q_c, i_c)
    phase += np.float32(2.0 * np.pi) * (phase < 0)
    distance, consistency = unwrap_phases(phase, profile)
    # The tolerance clip(s a^e, lo, hi) in float32; a floor keeps 0^e finite.
    a_max = np.maximum(amplitude.max(axis=0), np.float32(np.finfo(np.float32).tiny))
    tol = np.power(a_max, np.float32(profile.unwrap_tol_exponent), out=a_max)
    tol *= np.float32(profile.unwrap_tol_scale)
    lo, hi = profile.unwrap_tol_range_rad
    np.clip(tol, np.float32(lo), np.float32(hi), out=tol)
    reason |= flag(consistency > tol, INVALID_UNWRAP)
    dist32 = distance.astype(np.float32)
    depth = dist32 if norm is None else dist32 / norm
    lo_mm, hi_mm = profile.valid_range_mm
    reason |= flag((depth < np.float32(lo_mm)) | (depth > np.float32(hi_mm)), INVALID_RANGE)
    if not finite.all():
        # NaN compares false everywhere above; flag it on its own.
        reason[~finite] = INVALID_NONFINITE
    valid = reason == 0
    return ToFFrame(
        distance_mm=blank(dist32, valid),
        amplitude=amplitude,
        ir=ir,
        valid=valid,
        reason=reason,
        phase_rad=phase,
        offset=np.ascontiguousarray(base),
        consistency_rad=consistency.astype(np.float32),
        unwrapped_mm=dist32,
    )
