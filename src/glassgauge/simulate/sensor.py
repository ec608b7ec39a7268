"""The simulator's CW-ToF sensor: raw correlation samples of a sum of returns, with noise.

For a sum of ``R`` returns (direct path, specular glass return, multipath)
the raw correlation samples are::

    Z_f   = sum_r A_rf exp(i phi_rf),      phi_rf = 4 pi f d_r / c     (phasor sum)
    C_fk  = B_f + Re(Z_f) cos(theta_k) + Im(Z_f) sin(theta_k)

with ``A_rf = a_r / g_f`` and the offset ``B_f = kappa sum_r A_rf + ambient``
by default. Each sample gets shot noise of variance proportional to its value
plus read noise, ``var(C_fk) = max(C_fk, 0) / e + sigma_r^2``, and is clipped
at the saturation level (:mod:`glassgauge.tof` gives the model, its units and
the fit of its constants). :func:`simulate_raw` is :func:`raw_expectation`
(the noise-free samples) followed by :func:`add_raw_noise`; repeated frames of
a static scene need the expectation and :func:`raw_noise_sigma` only once.
The decoder, :func:`glassgauge.tof.decode_raw`, is the measurement's own.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import validation as check
from glassgauge.errors import GlassgaugeError
from glassgauge.tof.profile import SPEED_OF_LIGHT_MM_S, ToFProfile

__all__ = ["add_raw_noise", "raw_expectation", "raw_noise_sigma", "simulate_raw"]

F64 = NDArray[np.float64]


def _returns(arr: ArrayLike, name: str) -> F64:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise GlassgaugeError(f"{name}: expected shape (R, H, W) or (H, W), got {np.shape(arr)}")
    return a


def _offset_array(offset: ArrayLike, shape: tuple[int, int, int], name: str = "offset") -> F64:
    b = np.asarray(offset, dtype=np.float64)
    try:
        b = np.broadcast_to(b, shape)
    except ValueError as exc:
        raise GlassgaugeError(
            f"{name}: expected a scalar or an array broadcastable to (F, H, W) = {shape}, "
            f"got {b.shape}"
        ) from exc
    if not np.all(np.isfinite(b)) or np.any(b < 0):
        raise GlassgaugeError(f"{name}: expected finite non-negative raw levels")
    return b



def raw_expectation(
    returns_distance_mm: ArrayLike,
    returns_amplitude: ArrayLike,
    profile: ToFProfile,
    *,
    offset: ArrayLike | None = None,
    ambient: bool = True,
) -> NDArray[np.float32]:
    """Noise-free raw correlation samples of a sum of returns, before saturation.

    ``E[C_fk] = B_f + Re(Z_f) cos(theta_k) + Im(Z_f) sin(theta_k)`` with the
    phasor sum ``Z_f = sum_r (a_r / g_f) exp(i 4 pi f d_r / c)`` (module
    docstring). A return costs in proportion to the pixels where its amplitude
    is > 0, so sparse returns (a specular spot, a mount) are cheap.

    Parameters
    ----------
    returns_distance_mm : array_like, shape (R, H, W) or (H, W)
        One-way distance ``d_r`` of each return (half its round-trip path), mm.
        May be NaN where the return's amplitude is 0.
    returns_amplitude : array_like, shape (R, H, W) or (H, W)
        Amplitude ``a_r`` of each return, libfreenect2 units, non-negative.
    profile : ToFProfile
        Sensor parameters.
    offset : array_like, optional
        Offset ``B_f`` in raw units, broadcastable to ``(F, H, W)`` (e.g. a
        scalar, ``(H, W)`` or ``(F, 1, 1)``). Default
        ``offset_per_amplitude * sum_r a_r / g_f + ambient_offset``.
    ambient : bool
        Include ``ambient_offset`` in the default offset. The samples are linear
        in the returns: the expectation of two sets of returns is the sum of
        their expectations with the ambient offset in one of them only.

    Returns
    -------
    ndarray, shape (F, K, H, W), float32
        Expected samples in ``profile.freqs_hz`` and ``profile.phase_offsets_rad``
        order, not clipped: :func:`add_raw_noise` adds the noise and saturates.
    """
    check.instance(profile, "profile", ToFProfile)
    dist = _returns(returns_distance_mm, "returns_distance_mm")
    amp = _returns(returns_amplitude, "returns_amplitude")
    if dist.shape != amp.shape:
        raise GlassgaugeError(
            "returns_amplitude: expected the shape of returns_distance_mm "
            f"{dist.shape}, got {amp.shape}"
        )
    if not np.all(np.isfinite(amp)) or np.any(amp < 0):
        raise GlassgaugeError("returns_amplitude: expected finite non-negative amplitudes")
    n_ret, height, width = dist.shape
    n_pix = height * width
    n_f = profile.n_freqs
    flat_d = dist.reshape(n_ret, n_pix)
    flat_a = amp.reshape(n_ret, n_pix)
    i_sum = np.zeros((n_f, n_pix), dtype=np.float32)
    q_sum = np.zeros((n_f, n_pix), dtype=np.float32)
    for r in range(n_ret):
        idx = np.flatnonzero(flat_a[r])
        if idx.size == 0:
            continue
        # A return seen by most pixels is cheaper computed densely than gathered.
        dense = 2 * idx.size > n_pix
        d_r = flat_d[r] if dense else flat_d[r, idx]
        a_r = flat_a[r] if dense else flat_a[r, idx]
        if dense and idx.size < n_pix:
            d_r = np.where(a_r > 0, d_r, 0.0)
        if not np.all(np.isfinite(d_r)):
            raise GlassgaugeError(
                "returns_distance_mm: expected finite distances where the amplitude is > 0"
            )
        for f_idx, freq in enumerate(profile.freqs_hz):
            cycles = d_r * (2.0 * freq / SPEED_OF_LIGHT_MM_S)
            cycles -= np.floor(cycles)
            # Reduced in float64, the float32 trig is exact to ~1e-7 rad and much faster.
            phase = (2.0 * np.pi * cycles).astype(np.float32)
            scale = (a_r * (1.0 / profile.gains[f_idx])).astype(np.float32)
            re = np.cos(phase)
            re *= scale
            im = np.sin(phase, out=phase)
            im *= scale
            if dense:
                i_sum[f_idx] += re
                q_sum[f_idx] += im
            else:
                i_sum[f_idx, idx] += re
                q_sum[f_idx, idx] += im
    if offset is None:
        total = flat_a.sum(axis=0)
        base = np.empty((n_f, n_pix), dtype=np.float32)
        for f_idx, gain in enumerate(profile.gains):
            base[f_idx] = total * (profile.offset_per_amplitude / gain) + (profile.ambient_offset if ambient else 0.0)
    else:
        base = _offset_array(offset, (n_f, height, width)).reshape(n_f, n_pix).astype(np.float32)
    raw = np.empty((n_f, profile.n_steps, n_pix), dtype=np.float32)
    for k, theta in enumerate(profile.phase_offsets_rad):
        out = raw[:, k]
        np.multiply(i_sum, np.float32(math.cos(theta)), out=out)
        out += base
        out += np.float32(math.sin(theta)) * q_sum
    return raw.reshape(n_f, profile.n_steps, height, width)


def raw_noise_sigma(raw_mean: ArrayLike, profile: ToFProfile) -> NDArray[np.float32]:
    """Standard deviation of each raw sample: ``sqrt(max(C, 0) / e + sigma_r^2)``.

    Shot noise of variance proportional to the expected sample ``C`` plus read
    noise (module docstring; ``e = electrons_per_unit``, ``sigma_r = read_noise``).

    Parameters
    ----------
    raw_mean : array_like, shape (F, K, H, W)
        Expected samples (:func:`raw_expectation`).
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    ndarray, shape (F, K, H, W), float32
    """
    mean = check.instance(profile, "profile", ToFProfile).raw_samples(raw_mean, "raw_mean")
    sigma = np.maximum(mean, np.float32(0.0))
    sigma *= np.float32(1.0 / profile.electrons_per_unit)
    sigma += np.float32(profile.read_noise**2)
    return np.sqrt(sigma, out=sigma)


def add_raw_noise(
    raw_mean: ArrayLike,
    profile: ToFProfile,
    rng: np.random.Generator,
    *,
    sigma: ArrayLike | None = None,
) -> NDArray[np.float32]:
    """One noisy frame of raw samples: ``clip(C + sigma n, -s, s)`` with ``n ~ N(0, 1)``.

    Independent float32 standard normal draws per sample (Box-Muller), ``sigma`` from
    :func:`raw_noise_sigma` and ``s = saturation_level``. For repeated frames of
    one scene compute :func:`raw_expectation` and ``sigma`` once and call this
    per frame: the frames are then those of :func:`simulate_raw`.

    Parameters
    ----------
    raw_mean : array_like, shape (F, K, H, W)
        Expected samples (:func:`raw_expectation`).
    profile : ToFProfile
        Sensor parameters.
    rng : numpy.random.Generator
        Source of the noise.
    sigma : array_like, shape (F, K, H, W), optional
        ``raw_noise_sigma(raw_mean, profile)``, if already computed.

    Returns
    -------
    ndarray, shape (F, K, H, W), float32
        Noisy, saturated samples.
    """
    mean = check.instance(profile, "profile", ToFProfile).raw_samples(raw_mean, "raw_mean")
    if not isinstance(rng, np.random.Generator):
        raise GlassgaugeError("rng: expected a numpy.random.Generator")
    if sigma is None:
        std = raw_noise_sigma(mean, profile)
    else:
        std = np.asarray(sigma, dtype=np.float32)
        if std.shape != mean.shape:
            raise GlassgaugeError(f"sigma: expected the shape of raw_mean {mean.shape}, got {std.shape}")
    raw = _standard_normal(rng, mean.shape)
    raw *= std
    raw += mean
    sat = np.float32(profile.saturation_level)
    return np.clip(raw, -sat, sat, out=raw)


def _standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> NDArray[np.float32]:
    """Independent standard normal float32 draws (Box-Muller transform of ``rng``'s uniforms).

    ``z1 = r cos(2 pi v)``, ``z2 = r sin(2 pi v)`` with ``r = sqrt(-2 ln(1 - u))``
    for ``u``, ``v`` uniform in ``[0, 1)``. About 2.5x faster than
    ``rng.standard_normal(dtype=np.float32)`` for the 2 M draws of a frame
    (measured 6.6 vs 19 ms CPU); float32 uniforms cut the tails at
    ``sqrt(-2 ln 2^-24)`` = 5.8 sigma (probability 7e-9).
    """
    n = math.prod(shape)
    half = (n + 1) // 2
    uniform = rng.random((2, half), dtype=np.float32)
    radius = np.log1p(-uniform[0])
    radius *= np.float32(-2.0)
    np.sqrt(radius, out=radius)
    angle = uniform[1]
    angle *= np.float32(2.0 * np.pi)
    out = np.empty(2 * half, dtype=np.float32)
    np.cos(angle, out=out[:half])
    out[:half] *= radius
    np.sin(angle, out=out[half:])
    out[half:] *= radius
    return out[:n].reshape(shape)


def simulate_raw(
    returns_distance_mm: ArrayLike,
    returns_amplitude: ArrayLike,
    profile: ToFProfile,
    rng: np.random.Generator | None,
    *,
    offset: ArrayLike | None = None,
    noise: bool = True,
) -> NDArray[np.float32]:
    """Raw correlation samples of a sum of returns, with shot and read noise.

    ``C_fk = B_f + Re(Z_f) cos(theta_k) + Im(Z_f) sin(theta_k)`` with the phasor
    sum ``Z_f = sum_r (a_r / g_f) exp(i 4 pi f d_r / c)``, then noise of variance
    ``max(C_fk, 0) / e + sigma_r^2`` and clipping to ``+-saturation_level``
    (module docstring): :func:`raw_expectation` then :func:`add_raw_noise`.

    Parameters
    ----------
    returns_distance_mm : array_like, shape (R, H, W) or (H, W)
        One-way distance ``d_r`` of each return (half its round-trip path), mm.
        May be NaN where the return's amplitude is 0.
    returns_amplitude : array_like, shape (R, H, W) or (H, W)
        Amplitude ``a_r`` of each return, libfreenect2 units, non-negative.
    profile : ToFProfile
        Sensor parameters.
    rng : numpy.random.Generator or None
        Source of the noise; may be None only with ``noise=False``.
    offset : array_like, optional
        Offset ``B_f`` in raw units, broadcastable to ``(F, H, W)`` (e.g. a
        scalar, ``(H, W)`` or ``(F, 1, 1)``). Default
        ``offset_per_amplitude * sum_r a_r / g_f + ambient_offset``.
    noise : bool
        Add shot and read noise.

    Returns
    -------
    ndarray, shape (F, K, H, W), float32
        Raw samples in ``profile.freqs_hz`` and ``profile.phase_offsets_rad`` order.
    """
    check.instance(profile, "profile", ToFProfile)
    if noise and not isinstance(rng, np.random.Generator):
        raise GlassgaugeError("rng: expected a numpy.random.Generator when noise=True")
    mean = raw_expectation(returns_distance_mm, returns_amplitude, profile, offset=offset)
    if noise:
        return add_raw_noise(mean, profile, cast(np.random.Generator, rng))
    sat = np.float32(profile.saturation_level)
    return np.clip(mean, -sat, sat, out=mean)
