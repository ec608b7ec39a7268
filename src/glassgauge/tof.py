"""Continuous-wave time-of-flight sensor model (Kinect v2 class).

A CW-ToF pixel correlates the returned light with the modulation signal at
``K`` phase steps ``theta_k`` for each of ``F`` modulation frequencies ``f``.
For a sum of ``R`` returns (direct path, specular glass return, multipath)
the raw correlation samples are::

    Z_f   = sum_r A_rf exp(i phi_rf),      phi_rf = 4 pi f d_r / c     (phasor sum)
    C_fk  = B_f + Re(Z_f) cos(theta_k) + Im(Z_f) sin(theta_k)
          = B_f + |Z_f| cos(arg Z_f - theta_k)

with ``d_r`` the one-way distance of return ``r`` (half its round-trip path)
and ``c = 299 792 458 m/s``. Two returns of relative amplitude ``r`` and
phase difference ``delta`` give the phase shift
``atan2(r sin delta, 1 + r cos delta)`` of the phasor sum.

Units
-----
- ``amplitude`` (``a``): libfreenect2 amplitude units; a return has the same
  amplitude at every frequency. libfreenect2 computes it from the three samples as
  ``a = g_f * 2/3 * |sum_k C_fk exp(i theta_k)|`` with the per-frequency gains
  ``g = (1.3226, 1.0, 1.6129)`` (``ab_multiplier_per_frq`` and
  ``ab_multiplier`` in ``cpu_depth_packet_processor.cpp``), so the raw
  correlation amplitude is ``A_f = a / g_f``. The IR image is
  ``min(16 * mean_f a_f, 65535)``.
- ``offset`` (``B_f``): raw sample units (the scale of the 16-bit raw values,
  where 32767 means saturated). By default ``B_f = kappa * sum_r A_rf + ambient``
  with ``kappa = ToFProfile.offset_per_amplitude``: the DC level of the
  returned light, which is at least its modulated part.

Noise
-----
Each sample gets shot noise with variance proportional to its value plus
read noise, ``var(C_fk) = max(C_fk, 0) / e + sigma_r^2`` (``e`` =
``electrons_per_unit``, ``sigma_r`` = ``read_noise``). Through the least-squares
demodulation this gives, averaged over the phase ``phi``, the per-frequency
phase noise (exact for every phase when the variance is constant)::

    sigma_phi_f = sqrt((B_f / e + sigma_r^2) * (|P_I|^2 + |P_Q|^2) / 2) / A_f
                = sqrt(2 (B_f / e + sigma_r^2) / K) / A_f      (uniform steps)

with ``P_I``, ``P_Q`` the rows of the demodulation matrix. For 3 uniform steps
the exact variance is ``2 / (3 A_f^2) (B_f / e + sigma_r^2 - A_f cos(3 phi) / (2 e))``:
the shot-noise part varies by ``+-A_f / (2 B_f)`` with the phase. The one-way distance
noise is ``sigma_d_f = c sigma_phi_f / (4 pi f)`` and the fused distance has
``sigma_d = sqrt(sum_f w_f^2 sigma_d_f^2)`` (:func:`distance_sigma_mm`).

The defaults of :data:`KINECT_V2_TOF` (``kappa = 1``, ``e = 108``,
``sigma_r = 1.35``) are a least-squares fit (log scale, ``a`` from 20 to 100)
of this model to the per-frequency phase noise that Lawin et al. (ECCV 2016)
measured on raw Kinect v2 data, ``sigma_f = atan(1/sqrt(q_f^2 - 1))``,
``q_f = g1 a + g2 a^2 + g0``. One-way distance noise per frame and pixel,
80 / 16 / 120 MHz and fused (:func:`distance_sigma_mm`):

======  ========================  ======  ========================  ======
  a     model, mm                 fused   Lawin et al., mm          fused
======  ========================  ======  ========================  ======
   20   22.6 / 86.3 / 18.2        14.6    25.2 / 79.9 / 21.8        16.4
   50   9.5 / 36.8 / 7.6          6.1     9.6 / 33.2 / 7.5          6.0
  100   5.1 / 20.2 / 4.1          3.3     5.7 / 22.3 / 3.9          3.4
  150   3.6 / 14.5 / 2.9          2.3     4.9 / 24.3 / 2.8          3.0
  320   2.0 / 8.3 / 1.6           1.3
 1000   0.96 / 4.1 / 0.72         0.61
======  ========================  ======  ========================  ======

Lawin's quadratic ``q_f`` peaks at ``a`` = 158, 115, 335 and means nothing beyond.
This is raw single-pixel noise: the driver's bilateral filtering of the
phasors lowers it, and the 1.3 mm at 1 m that Fankhauser et al. (2015)
measured on filtered depth is reached here at ``a = 320``. Not modelled: the
quantisation of the 11-bit raw codes, wiggling, drift.

Decoding
--------
Per frequency, ``(B, I, Q)`` follow from the samples by least squares (the
DFT for uniform steps); phase ``arg(I + iQ)`` in ``[0, 2 pi)``, amplitude
``g_f |I + iQ|``. The frequencies are integer multiples ``m_f`` of a base
frequency ``f_0`` (80, 16, 120 MHz = 10, 2, 15 x 8 MHz), so the unwrapped phases
``Phi_f = 2 pi (p_f + n_f)`` of a distance ``d`` lie on the line
``Phi = 2 pi m d / U`` with ``U = c / (2 f_0)`` the joint unambiguous range
(18.737 m for the Kinect v2). :func:`unwrap_phases` picks the wrap counts
``n_f`` whose phase vector is closest to that line (the residual
``|Phi x m / |m||`` of libfreenect2's dealiasing) and fuses the unwrapped
distances with the weights ``w_f`` (``f / sum f`` = 10/27, 2/27, 15/27).

Validity (libfreenect2, ``cpu_depth_packet_processor.cpp``): a pixel is invalid
when any amplitude is below 3 or their sum below 10, when any raw sample
reached the saturation level, when the unwrapping residual exceeds
``clip(12.89 a_max^-0.533, 0.349, 0.611)`` rad, or when its depth is outside
500-4500 mm (libfreenect2 checks z-depth: pass ``ray_norm`` to :func:`decode_raw`).
Non-finite raw samples are flagged too. The reasons are bit flags ``INVALID_*``
in ``ToFFrame.reason``.
libfreenect2's flying-pixel and edge-aware filters are not modelled.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError

__all__ = [
    "INVALID_FLAGS",
    "INVALID_LOW_AMPLITUDE",
    "INVALID_NONFINITE",
    "INVALID_RANGE",
    "INVALID_SATURATED",
    "INVALID_UNWRAP",
    "KINECT_V2_TOF",
    "SPEED_OF_LIGHT_MM_S",
    "ToFFrame",
    "ToFProfile",
    "decode_raw",
    "distance_sigma_mm",
    "distance_to_phase",
    "phase_sigma_rad",
    "phase_to_distance",
    "reason_names",
    "simulate_raw",
    "unwrap_phases",
]

F64 = NDArray[np.float64]

#: Speed of light in vacuum, mm/s.
SPEED_OF_LIGHT_MM_S = 299_792_458.0e3

#: Bit flags of ``ToFFrame.reason`` (0 = valid).
INVALID_LOW_AMPLITUDE = 1
INVALID_SATURATED = 2
INVALID_UNWRAP = 4
INVALID_RANGE = 8
INVALID_NONFINITE = 16

#: Flag name -> bit, for reports.
INVALID_FLAGS: dict[str, int] = {
    "low_amplitude": INVALID_LOW_AMPLITUDE,
    "saturated": INVALID_SATURATED,
    "unwrap": INVALID_UNWRAP,
    "range": INVALID_RANGE,
    "nonfinite": INVALID_NONFINITE,
}

# Largest frequency ratio accepted: beyond it the wrap lattice is too dense to unwrap.
_MAX_WRAP_RATIO = 1000


def _float_tuple(value: object, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise GlassgaugeError(
            f"ToFProfile.{name}: expected a sequence of numbers, got {value!r}"
        ) from exc
    if not all(math.isfinite(v) for v in out):
        raise GlassgaugeError(f"ToFProfile.{name}: expected finite values, got {value!r}")
    return out


def _positive_number(
    value: object, name: str, *, allow_zero: bool = False, allow_inf: bool = False
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise GlassgaugeError(f"ToFProfile.{name}: expected a number, got {value!r}")
    v = float(value)
    ok = (v >= 0 if allow_zero else v > 0) and (math.isfinite(v) or (allow_inf and v == math.inf))
    if not ok:
        kind = "non-negative" if allow_zero else "positive"
        raise GlassgaugeError(f"ToFProfile.{name}: expected a finite {kind} number, got {value!r}")
    return v


@dataclass(frozen=True)
class ToFProfile:
    """Parameters of a multi-frequency CW-ToF sensor.

    Parameters
    ----------
    freqs_hz : tuple of float
        Modulation frequencies ``f``, Hz; integer multiples of a common base
        frequency (their ratios at most 1000).
    phase_offsets_rad : tuple of float
        Phase steps ``theta_k`` of the correlation samples, rad; at least 3
        distinct modulo 2 pi (so that the demodulation is solvable).
    fusion_weights : tuple of float or None
        Weights ``w_f`` of the fused distance; normalised to sum 1. ``None``
        uses ``f / sum f`` (libfreenect2: 80/216, 16/216, 120/216).
    gains : tuple of float
        Per-frequency amplitude gains ``g_f``: amplitude ``a = g_f A_f``.
    min_amplitude : float
        A pixel is invalid if the amplitude of any frequency is below this.
    min_amplitude_sum : float
        ... or if the sum of the amplitudes is below this.
    saturation_level : float
        Raw level at which a sample saturates (clipped, pixel flagged).
    valid_range_mm : (float, float)
        Valid depth range, mm (depth = distance unless a ray norm is given to
        :func:`decode_raw`).
    unwrap_tol_scale, unwrap_tol_exponent : float
        Unwrapping tolerance ``clip(scale * a_max ** exponent, *unwrap_tol_range_rad)``
        on the phase residual, rad (libfreenect2: 12.89, -0.533).
    unwrap_tol_range_rad : (float, float)
        Clamp of that tolerance, rad (libfreenect2: 0.349, 0.611).
    offset_per_amplitude : float
        ``kappa``: default offset ``B_f = kappa * sum_r A_rf + ambient_offset``.
    ambient_offset : float
        Extra offset in raw units (unsuppressed ambient light).
    electrons_per_unit : float
        Shot-noise gain ``e``: a sample of value ``C`` has shot variance ``C / e``
        raw units squared; ``inf`` disables shot noise.
    read_noise : float
        Read noise ``sigma_r`` per sample, raw units.
    ir_scale, ir_max : float
        IR image ``min(ir_scale * mean_f a_f, ir_max)``.
    """

    freqs_hz: tuple[float, ...] = (80e6, 16e6, 120e6)
    phase_offsets_rad: tuple[float, ...] = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
    fusion_weights: tuple[float, ...] | None = None
    gains: tuple[float, ...] = (1.3226, 1.0, 1.6129)
    min_amplitude: float = 3.0
    min_amplitude_sum: float = 10.0
    saturation_level: float = 32767.0
    valid_range_mm: tuple[float, float] = (500.0, 4500.0)
    unwrap_tol_scale: float = 12.89
    unwrap_tol_exponent: float = -0.533
    unwrap_tol_range_rad: tuple[float, float] = (0.349, 0.611)
    offset_per_amplitude: float = 1.0
    ambient_offset: float = 0.0
    electrons_per_unit: float = 108.0
    read_noise: float = 1.35
    ir_scale: float = 16.0
    ir_max: float = 65535.0
    _ratios: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        freqs = _float_tuple(self.freqs_hz, "freqs_hz")
        if not freqs or any(f <= 0 for f in freqs) or len(set(freqs)) != len(freqs):
            raise GlassgaugeError(
                "ToFProfile.freqs_hz: expected distinct positive frequencies, got "
                f"{self.freqs_hz!r}"
            )
        ints = [round(f) for f in freqs]
        if any(abs(f - i) > 1e-6 * f for f, i in zip(freqs, ints, strict=True)):
            raise GlassgaugeError(
                f"ToFProfile.freqs_hz: expected whole numbers of Hz, got {freqs!r}"
            )
        base = math.gcd(*ints)
        ratios = tuple(i // base for i in ints)
        if max(ratios) > _MAX_WRAP_RATIO:
            raise GlassgaugeError(
                f"ToFProfile.freqs_hz: frequency ratios {ratios} to the common base {base} Hz "
                f"exceed {_MAX_WRAP_RATIO}; choose frequencies with a larger common divisor"
            )
        n_f = len(freqs)
        if n_f > 3:
            # The closest-vector search of unwrap_phases is exact for up to 3 frequencies.
            raise GlassgaugeError(
                f"ToFProfile.freqs_hz: expected 1 to 3 frequencies, got {len(freqs)}"
            )
        steps = _float_tuple(self.phase_offsets_rad, "phase_offsets_rad")
        design = np.stack([np.ones(len(steps)), np.cos(steps), np.sin(steps)], axis=1)
        if len(steps) < 3 or np.linalg.matrix_rank(design) < 3:
            raise GlassgaugeError(
                "ToFProfile.phase_offsets_rad: expected at least 3 phase steps distinct "
                f"modulo 2 pi, got {self.phase_offsets_rad!r}"
            )
        gains = _float_tuple(self.gains, "gains")
        if len(gains) != n_f or any(g <= 0 for g in gains):
            raise GlassgaugeError(
                f"ToFProfile.gains: expected {n_f} positive gains, got {self.gains!r}"
            )
        if self.fusion_weights is None:
            weights = tuple(f / sum(freqs) for f in freqs)
        else:
            weights = _float_tuple(self.fusion_weights, "fusion_weights")
            if len(weights) != n_f or any(w < 0 for w in weights) or sum(weights) <= 0:
                raise GlassgaugeError(
                    f"ToFProfile.fusion_weights: expected {n_f} non-negative weights with a "
                    f"positive sum, got {self.fusion_weights!r}"
                )
            weights = tuple(w / sum(weights) for w in weights)
        for name in ("valid_range_mm", "unwrap_tol_range_rad"):
            pair = _float_tuple(getattr(self, name), name)
            if len(pair) != 2 or not 0 <= pair[0] < pair[1]:
                raise GlassgaugeError(
                    f"ToFProfile.{name}: expected (low, high) with 0 <= low < high, got "
                    f"{getattr(self, name)!r}"
                )
            object.__setattr__(self, name, pair)
        for name in (
            "min_amplitude",
            "min_amplitude_sum",
            "ambient_offset",
            "read_noise",
            "offset_per_amplitude",
        ):
            value = _positive_number(getattr(self, name), name, allow_zero=True)
            object.__setattr__(self, name, value)
        for name in ("saturation_level", "unwrap_tol_scale", "ir_scale", "ir_max"):
            object.__setattr__(self, name, _positive_number(getattr(self, name), name))
        object.__setattr__(
            self, "electrons_per_unit",
            _positive_number(self.electrons_per_unit, "electrons_per_unit", allow_inf=True),
        )
        exponent = self.unwrap_tol_exponent
        if (
            isinstance(exponent, bool)
            or not isinstance(exponent, int | float)
            or not math.isfinite(exponent)
        ):
            raise GlassgaugeError(
                f"ToFProfile.unwrap_tol_exponent: expected a finite number, got {exponent!r}"
            )
        object.__setattr__(self, "unwrap_tol_exponent", float(exponent))
        object.__setattr__(self, "freqs_hz", freqs)
        object.__setattr__(self, "phase_offsets_rad", steps)
        object.__setattr__(self, "gains", gains)
        object.__setattr__(self, "fusion_weights", weights)
        object.__setattr__(self, "_ratios", ratios)

    @property
    def n_freqs(self) -> int:
        """Number of modulation frequencies ``F``."""
        return len(self.freqs_hz)

    @property
    def n_steps(self) -> int:
        """Number of phase steps ``K`` per frequency."""
        return len(self.phase_offsets_rad)

    @property
    def weights(self) -> F64:
        """Fusion weights ``w_f``, shape ``(F,)``, summing to 1."""
        # __post_init__ replaced None by the frequency-proportional default.
        return np.asarray(cast(tuple[float, ...], self.fusion_weights), dtype=np.float64)

    @property
    def wrap_ratios(self) -> tuple[int, ...]:
        """Integers ``m_f = f / f_0`` with ``f_0`` the frequencies' greatest common divisor."""
        return self._ratios

    @property
    def unambiguous_mm(self) -> F64:
        """Per-frequency unambiguous one-way range ``c / (2 f)``, mm, shape ``(F,)``."""
        return SPEED_OF_LIGHT_MM_S / (2.0 * np.asarray(self.freqs_hz))

    @property
    def joint_unambiguous_mm(self) -> float:
        """Unambiguous range of the frequencies together, ``c / (2 f_0)``, mm."""
        return float(self.unambiguous_mm[0] * self._ratios[0])

    @property
    def demodulation_matrix(self) -> F64:
        """Least-squares demodulation ``(B, I, Q) = P @ C``, shape ``(3, K)``.

        ``P`` is the pseudo-inverse of the design ``[1, cos theta_k, sin theta_k]``.
        """
        steps = np.asarray(self.phase_offsets_rad)
        design = np.stack([np.ones_like(steps), np.cos(steps), np.sin(steps)], axis=1)
        return np.linalg.pinv(design)

    def unwrap_tolerance_rad(self, amplitude_max: ArrayLike) -> F64:
        """Unwrapping tolerance ``clip(scale * a_max ** exponent, lo, hi)``, rad."""
        a = np.maximum(np.asarray(amplitude_max, dtype=np.float64), np.finfo(np.float64).tiny)
        lo, hi = self.unwrap_tol_range_rad
        return np.clip(self.unwrap_tol_scale * a**self.unwrap_tol_exponent, lo, hi)


#: Kinect v2 defaults (libfreenect2 parameters; noise fitted to Lawin et al. 2016).
KINECT_V2_TOF = ToFProfile()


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


def _combine(coef: NDArray[np.floating], arrays: NDArray[np.floating]) -> NDArray[np.floating]:
    """``coef @ arrays`` for a small ``(M, F)`` matrix and ``(F, ...)`` arrays.

    Explicit sums over the few coefficients: BLAS matmul with an inner dimension
    of 2-3 spawns threads that cost more than the arithmetic on a shared CPU.
    """
    out = np.zeros((coef.shape[0], *arrays.shape[1:]), dtype=arrays.dtype)
    for i in range(coef.shape[0]):
        for j in range(coef.shape[1]):
            if coef[i, j] != 0:
                out[i] += coef[i, j] * arrays[j]
    return out


def reason_names(reason: int) -> tuple[str, ...]:
    """Names of the flags set in one ``reason`` value, e.g. ``("saturated",)``."""
    return tuple(name for name, bit in INVALID_FLAGS.items() if int(reason) & bit)


def _check_freq(freq_hz: ArrayLike) -> F64:
    f = np.asarray(freq_hz, dtype=np.float64)
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise GlassgaugeError(f"freq_hz: expected positive finite frequencies, got {freq_hz!r}")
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
    (module docstring).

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
    if not isinstance(profile, ToFProfile):
        raise GlassgaugeError(f"profile: expected a ToFProfile, got {type(profile).__name__}")
    dist = _returns(returns_distance_mm, "returns_distance_mm")
    amp = _returns(returns_amplitude, "returns_amplitude")
    if dist.shape != amp.shape:
        raise GlassgaugeError(
            "returns_amplitude: expected the shape of returns_distance_mm "
            f"{dist.shape}, got {amp.shape}"
        )
    if not np.all(np.isfinite(amp)) or np.any(amp < 0):
        raise GlassgaugeError("returns_amplitude: expected finite non-negative amplitudes")
    present = amp > 0
    if not np.all(np.isfinite(dist[present])):
        raise GlassgaugeError(
            "returns_distance_mm: expected finite distances where the amplitude is > 0"
        )
    gen: np.random.Generator | None = None
    if noise:
        if not isinstance(rng, np.random.Generator):
            raise GlassgaugeError("rng: expected a numpy.random.Generator when noise=True")
        gen = rng
    _, height, width = dist.shape
    if not present.all():
        # Absent returns contribute nothing; zero their distance so NaN cannot leak.
        dist = np.where(present, dist, 0.0)
    shape3 = (profile.n_freqs, height, width)
    i_sum = np.empty(shape3)
    q_sum = np.empty(shape3)
    for f_idx, freq in enumerate(profile.freqs_hz):
        cycles = dist * (2.0 * freq / SPEED_OF_LIGHT_MM_S)
        cycles -= np.floor(cycles)
        # Reduced in float64, the float32 trig is exact to ~1e-7 rad and much faster.
        phase = (2.0 * np.pi * cycles).astype(np.float32)
        scale = amp / profile.gains[f_idx]
        i_sum[f_idx] = np.sum(scale * np.cos(phase), axis=0)
        q_sum[f_idx] = np.sum(scale * np.sin(phase), axis=0)
    if offset is None:
        gains = np.asarray(profile.gains)[:, None, None]
        base = profile.offset_per_amplitude * amp.sum(axis=0)[None] / gains + profile.ambient_offset
    else:
        base = _offset_array(offset, shape3)
    base32, i32, q32 = (x.astype(np.float32) for x in (base, i_sum, q_sum))
    raw = np.empty((profile.n_freqs, profile.n_steps, height, width), dtype=np.float32)
    for k, theta in enumerate(profile.phase_offsets_rad):
        raw[:, k] = base32 + np.float32(math.cos(theta)) * i32 + np.float32(math.sin(theta)) * q32
    if gen is not None:
        std = np.maximum(raw, 0.0)
        std *= np.float32(1.0 / profile.electrons_per_unit)
        std += np.float32(profile.read_noise**2)
        np.sqrt(std, out=std)
        std *= gen.standard_normal(raw.shape, dtype=np.float32)
        raw += std
    sat = np.float32(profile.saturation_level)
    return np.clip(raw, -sat, sat, out=raw)


@functools.lru_cache(maxsize=16)
def _unwrap_lattice(ratios: tuple[int, ...]) -> tuple[F64, F64, F64]:
    """Integer bases for unwrapping with the frequency ratios ``m``.

    Returns ``K`` (F-1, F), a Lagrange-reduced basis of the integer vectors
    orthogonal to ``m``; ``N`` (F, F-1) with ``K N = I``; and ``Q = (K K^T)^-1``.
    """
    n_f = len(ratios)
    vec = list(ratios)
    unimod = np.eye(n_f, dtype=np.int64)
    # Extended Euclid by row operations: unimod @ m ends as (gcd, 0, ..., 0) up to order.
    while np.count_nonzero(vec) > 1:
        piv = min((i for i in range(n_f) if vec[i] != 0), key=lambda i: abs(vec[i]))
        for j in range(n_f):
            if j != piv and vec[j] != 0:
                q = vec[j] // vec[piv]
                vec[j] -= q * vec[piv]
                unimod[j] -= q * unimod[piv]
    piv = int(np.flatnonzero(vec)[0])
    unimod[[0, piv]] = unimod[[piv, 0]]
    basis = unimod[1:].astype(np.float64)
    if n_f == 3:
        # Lagrange reduction, so the closest lattice point is within +-1 of Babai's.
        b1, b2 = basis
        while True:
            if b1 @ b1 > b2 @ b2:
                b1, b2 = b2, b1
            mu = np.rint((b1 @ b2) / (b1 @ b1))
            if mu == 0:
                break
            b2 = b2 - mu * b1
        basis = np.stack([b1, b2])
    lift: F64 = np.rint(np.linalg.inv(unimod.astype(np.float64)))[:, 1:]
    qform: F64 = np.zeros((0, 0))
    if n_f > 1:
        # basis = V @ unimod[1:] with V = basis @ lift unimodular: undo V on the lift.
        lift = np.rint(lift @ np.linalg.inv(basis @ lift))
        qform = np.asarray(np.linalg.inv(basis @ basis.T), dtype=np.float64)
    for arr in (basis, lift, qform):
        arr.setflags(write=False)
    return basis, lift, qform


def unwrap_phases(phase_rad: ArrayLike, profile: ToFProfile) -> tuple[F64, F64]:
    """Multi-frequency phase unwrapping and fusion.

    With ``p_f = phi_f / (2 pi)`` the wrapped cycles and ``m_f`` the frequency
    ratios, noise-free unwrapped cycles ``v = p + n`` (``n`` integer wrap
    counts) lie on the line ``m x``, ``x = d / U`` (``U`` the joint unambiguous
    range). The wrap counts chosen minimise the residual::

        r = 2 pi |v - m (v . m) / |m|^2|        (rad)

    over all integer ``n``, exactly: with ``K`` a reduced basis of the integer
    vectors orthogonal to ``m``, ``r^2 / (2 pi)^2 = y^T (K K^T)^-1 y`` with
    ``y = K p + j`` and ``j = K n`` ranging over all integer vectors, a closest
    vector problem in F - 1 dimensions solved by rounding and checking the
    neighbours. The fused distance is ``d = U * mod(sum_f w_f v_f / m_f, 1)``.

    Parameters
    ----------
    phase_rad : array_like, shape (F, ...)
        Wrapped phase per frequency, rad, in ``profile.freqs_hz`` order.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    distance_mm : ndarray, shape (...)
        Fused one-way distance in ``[0, U)``, mm, float64.
    consistency_rad : ndarray, shape (...)
        Residual ``r`` of the chosen wrap counts, rad, float64.
    """
    phase = np.asarray(phase_rad, dtype=np.float64)
    if phase.ndim < 1 or phase.shape[0] != profile.n_freqs:
        raise GlassgaugeError(
            f"phase_rad: expected shape (F, ...) with F = {profile.n_freqs}, got {phase.shape}"
        )
    out_shape = phase.shape[1:]
    cycles = phase.reshape(profile.n_freqs, -1) / (2.0 * np.pi)
    # x - floor(x) is np.mod(x, 1) without its slow sign handling.
    cycles -= np.floor(cycles)
    ratios = np.asarray(profile.wrap_ratios, dtype=np.float64)
    basis, lift, qform = _unwrap_lattice(profile.wrap_ratios)
    n_dim = basis.shape[0]
    y = _combine(basis, cycles)
    j_round = -np.rint(y)
    frac = y + j_round
    # r^2 of the neighbour j_round + s is base + s . grad + s^T Q s.
    grad = 2.0 * _combine(qform, frac)
    base = 0.5 * np.sum(frac * grad, axis=0)
    steps = np.array(list(itertools.product((0.0, -1.0, 1.0), repeat=n_dim)))
    steps = steps.reshape(3**n_dim, n_dim)
    best_r2 = base
    best_idx = np.zeros(base.shape, dtype=np.intp)
    for idx in range(1, len(steps)):
        s = steps[idx]
        r2 = base + float(s @ qform @ s)
        for i in range(n_dim):
            if s[i] > 0:
                r2 += grad[i]
            elif s[i] < 0:
                r2 -= grad[i]
        better = r2 < best_r2
        best_r2 = np.where(better, r2, best_r2)
        best_idx[better] = idx
    best_j = j_round + steps[best_idx].T
    v = cycles + _combine(lift, best_j)
    joint = _combine((profile.weights / ratios)[None], v)[0]
    distance = profile.joint_unambiguous_mm * (joint - np.floor(joint))
    consistency = 2.0 * np.pi * np.sqrt(np.maximum(best_r2, 0.0))
    return distance.reshape(out_shape), consistency.reshape(out_shape)


def decode_raw(
    raw: ArrayLike, profile: ToFProfile, *, ray_norm: ArrayLike | None = None
) -> ToFFrame:
    """Decode raw correlation samples into distance, amplitude, IR and validity.

    ``(B, I, Q) = P @ C`` per frequency (``P`` =
    :attr:`ToFProfile.demodulation_matrix`), phase ``arg(I + i Q)``, amplitude
    ``a_f = g_f |I + i Q|``, then :func:`unwrap_phases` and the validity rules of
    the module docstring.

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
    if not isinstance(profile, ToFProfile):
        raise GlassgaugeError(f"profile: expected a ToFProfile, got {type(profile).__name__}")
    samples = np.asarray(raw)
    n_f, n_k = profile.n_freqs, profile.n_steps
    if samples.ndim != 4 or samples.shape[:2] != (n_f, n_k):
        raise GlassgaugeError(
            f"raw: expected shape (F, K, H, W) with F = {n_f} frequencies and K = {n_k} phase "
            f"steps, got {samples.shape}"
        )
    if not np.issubdtype(samples.dtype, np.number):
        raise GlassgaugeError(f"raw: expected a numeric array, got dtype {samples.dtype}")
    height, width = samples.shape[2:]
    norm: F64 | None = None
    if ray_norm is not None:
        norm = np.asarray(ray_norm, dtype=np.float64)
        if norm.shape != (height, width) or not np.all(norm > 0):
            raise GlassgaugeError(
                f"ray_norm: expected positive values of shape (H, W) = {(height, width)}, "
                f"got {norm.shape}"
            )
    # float32 like the raw data: phase errors ~1e-7 rad, far below any noise.
    samples = samples.astype(np.float32, copy=False)
    finite = np.all(np.isfinite(samples), axis=(0, 1))
    saturated = np.any(samples >= profile.saturation_level, axis=(0, 1))
    demod = profile.demodulation_matrix.astype(np.float32)
    base, i_c, q_c = _combine(demod, samples.transpose(1, 0, 2, 3))
    amplitude = np.asarray(profile.gains, dtype=np.float32)[:, None, None] * np.sqrt(
        i_c * i_c + q_c * q_c
    )
    phase = np.arctan2(q_c, i_c)
    phase += np.float32(2.0 * np.pi) * (phase < 0)
    distance, consistency = unwrap_phases(phase, profile)

    reason = np.zeros((height, width), dtype=np.uint8)
    low = np.any(amplitude < profile.min_amplitude, axis=0) | (
        amplitude.sum(axis=0) < profile.min_amplitude_sum
    )
    reason[low] |= INVALID_LOW_AMPLITUDE
    reason[saturated] |= INVALID_SATURATED
    tol = profile.unwrap_tolerance_rad(np.nan_to_num(amplitude.max(axis=0)))
    reason[consistency > tol] |= INVALID_UNWRAP
    depth = distance if norm is None else distance / norm
    lo, hi = profile.valid_range_mm
    reason[(depth < lo) | (depth > hi)] |= INVALID_RANGE
    # NaN compares false everywhere above; flag it on its own.
    reason[~finite] = INVALID_NONFINITE
    valid = reason == 0

    ir = np.minimum(profile.ir_scale * amplitude.mean(axis=0), profile.ir_max)
    ir[saturated] = profile.ir_max
    return ToFFrame(
        distance_mm=np.where(valid, distance, np.nan).astype(np.float32),
        amplitude=amplitude.astype(np.float32),
        ir=ir.astype(np.float32),
        valid=valid,
        reason=reason,
        phase_rad=phase.astype(np.float32),
        offset=base.astype(np.float32),
        consistency_rad=consistency.astype(np.float32),
        unwrapped_mm=distance.astype(np.float32),
    )


def phase_sigma_rad(
    amplitude: ArrayLike, offset: ArrayLike | None = None, profile: ToFProfile = KINECT_V2_TOF
) -> F64:
    """Per-frequency phase noise of one frame, averaged over the phase.

    ``sigma_phi_f = sqrt((B_f / e + sigma_r^2) (|P_I|^2 + |P_Q|^2) / 2) / A_f``
    with ``A_f = a / g_f`` (module docstring); for K uniform steps
    ``sqrt(2 (B_f / e + sigma_r^2) / K) / A_f``.

    Parameters
    ----------
    amplitude : array_like, shape (...)
        Amplitude ``a`` of a single return, libfreenect2 units, positive.
    offset : array_like, optional
        Offset ``B_f`` in raw units, broadcastable to ``(F, ...)``; default
        ``offset_per_amplitude * a / g_f + ambient_offset``.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    ndarray, shape (F, ...)
        Phase standard deviation per frequency, rad.
    """
    a = np.asarray(amplitude, dtype=np.float64)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise GlassgaugeError("amplitude: expected finite positive amplitudes")
    gains = np.asarray(profile.gains).reshape((-1,) + (1,) * a.ndim)
    amp_raw = a[None] / gains
    if offset is None:
        base = profile.offset_per_amplitude * amp_raw + profile.ambient_offset
    else:
        base = np.asarray(offset, dtype=np.float64)
        try:
            base = np.broadcast_to(base, amp_raw.shape)
        except ValueError as exc:
            raise GlassgaugeError(
                f"offset: expected an array broadcastable to (F, ...) = {amp_raw.shape}, "
                f"got {base.shape}"
            ) from exc
        if not np.all(np.isfinite(base)) or np.any(base < 0):
            raise GlassgaugeError("offset: expected finite non-negative raw levels")
    demod = profile.demodulation_matrix
    gain_iq = 0.5 * float(np.sum(demod[1] ** 2) + np.sum(demod[2] ** 2))
    var_sample = base / profile.electrons_per_unit + profile.read_noise**2
    return np.sqrt(var_sample * gain_iq) / amp_raw


def distance_sigma_mm(
    amplitude: ArrayLike, offset: ArrayLike | None = None, profile: ToFProfile = KINECT_V2_TOF
) -> F64:
    """Noise of the fused one-way distance of one frame (correct unwrapping).

    ``sigma_d = sqrt(sum_f (w_f c sigma_phi_f / (4 pi f))^2)`` with
    ``sigma_phi_f`` from :func:`phase_sigma_rad`. Kinect v2 defaults: 14.6,
    6.1, 3.3, 1.3, 0.61 mm at ``a`` = 20, 50, 100, 320, 1000.

    Parameters
    ----------
    amplitude : array_like, shape (...)
        Amplitude ``a`` of a single return, libfreenect2 units, positive.
    offset : array_like, optional
        Offset ``B_f`` in raw units, broadcastable to ``(F, ...)``.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    ndarray, shape (...)
        Standard deviation of ``ToFFrame.distance_mm``, mm.
    """
    sig_phi = phase_sigma_rad(amplitude, offset, profile)
    extra = (1,) * (sig_phi.ndim - 1)
    mm_per_rad = (profile.unambiguous_mm / (2.0 * np.pi) * profile.weights).reshape((-1, *extra))
    return np.sqrt(np.sum((mm_per_rad * sig_phi) ** 2, axis=0))
