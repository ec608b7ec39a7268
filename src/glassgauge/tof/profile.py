"""The parameters of a multi-frequency CW-ToF sensor (:class:`ToFProfile`) and the Kinect v2 defaults.

The noise defaults (``offset_per_amplitude``, ``electrons_per_unit``,
``read_noise``) are a fit to Lawin et al. (ECCV 2016); the decoding and
filter thresholds are libfreenect2's (``cpu_depth_packet_processor.cpp``).
The :mod:`glassgauge.tof` docstring gives the model they parametrise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import validation as check
from glassgauge.validation import ParameterError

__all__ = [
    "EMITTER_WAVELENGTH_NM",
    "KINECT_V2_TOF",
    "SPEED_OF_LIGHT_MM_S",
    "ToFProfile",
    "sensor_wavelength_nm",
]

F64 = NDArray[np.float64]

#: Speed of light in vacuum, mm/s.
SPEED_OF_LIGHT_MM_S = 299_792_458.0e3

# Largest frequency ratio accepted: beyond it the wrap lattice is too dense to unwrap.
_MAX_WRAP_RATIO = 1000
#: Fields that must be finite and >= 0.
_NON_NEGATIVE = (
    "min_amplitude",
    "min_amplitude_sum",
    "ambient_offset",
    "read_noise",
    "offset_per_amplitude",
    "flying_min_amplitude",
    "edge_ir_rel_std",
    "edge_close_delta_mm",
    "edge_far_delta_mm",
    "edge_max_delta_mm",
    "edge_avg_delta_mm",
)
#: Fields that must be finite and > 0.
_POSITIVE = ("saturation_level", "unwrap_tol_scale", "ir_scale", "ir_max", "flying_max_edge", "edge_ir_floor")
#: On/off switches.
_SWITCHES = ("flying_pixel_filter", "edge_filter")


def _check_freqs(value: object) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """Frequencies and their integer ratios to the common base frequency."""
    name = "ToFProfile.freqs_hz"
    freqs = check.float_tuple(value, name)
    if not freqs or any(f <= 0 for f in freqs) or len(set(freqs)) != len(freqs):
        raise ParameterError(name, f"expected distinct positive frequencies, got {value!r}")
    ints = [round(f) for f in freqs]
    if any(abs(f - i) > 1e-6 * f for f, i in zip(freqs, ints, strict=True)):
        raise ParameterError(name, f"expected whole numbers of Hz, got {freqs!r}")
    base = math.gcd(*ints)
    ratios = tuple(i // base for i in ints)
    if max(ratios) > _MAX_WRAP_RATIO:
        raise ParameterError(
            name,
            f"expected frequency ratios of at most {_MAX_WRAP_RATIO} to their common base, got {ratios} "
            f"to {base} Hz; choose frequencies with a larger common divisor",
        )
    if len(freqs) > 3:
        # The closest-vector search of unwrap_phases is exact for up to 3 frequencies.
        raise ParameterError(name, f"expected 1 to 3 frequencies, got {len(freqs)}")
    return freqs, ratios


def _check_steps(value: object) -> tuple[float, ...]:
    """Phase steps whose demodulation is solvable: at least 3 distinct modulo 2 pi."""
    steps = check.float_tuple(value, "ToFProfile.phase_offsets_rad")
    design = np.stack([np.ones(len(steps)), np.cos(steps), np.sin(steps)], axis=1)
    if len(steps) < 3 or np.linalg.matrix_rank(design) < 3:
        raise ParameterError(
            "ToFProfile.phase_offsets_rad",
            f"expected at least 3 phase steps distinct modulo 2 pi, got {value!r}",
        )
    return steps


def _check_gains(value: object, n_freqs: int) -> tuple[float, ...]:
    gains = check.float_tuple(value, "ToFProfile.gains")
    if len(gains) != n_freqs or any(g <= 0 for g in gains):
        raise ParameterError("ToFProfile.gains", f"expected {n_freqs} positive gains, got {value!r}")
    return gains


def _check_weights(value: object, freqs: tuple[float, ...]) -> tuple[float, ...]:
    """Fusion weights normalised to sum 1; None: proportional to the frequencies."""
    if value is None:
        return tuple(f / sum(freqs) for f in freqs)
    weights = check.float_tuple(value, "ToFProfile.fusion_weights")
    if len(weights) != len(freqs) or any(w < 0 for w in weights) or sum(weights) <= 0:
        raise ParameterError(
            "ToFProfile.fusion_weights",
            f"expected {len(freqs)} non-negative weights with a positive sum, got {value!r}",
        )
    return tuple(w / sum(weights) for w in weights)


def _check_interval(value: object, name: str) -> tuple[float, float]:
    """``(low, high)`` with ``0 <= low < high``."""
    expected = "(low, high) with 0 <= low < high"
    pair = check.float_tuple(value, f"ToFProfile.{name}", expected=expected)
    if len(pair) != 2 or not 0 <= pair[0] < pair[1]:
        raise ParameterError(f"ToFProfile.{name}", f"expected {expected}, got {value!r}")
    return (pair[0], pair[1])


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
    flying_pixel_filter : bool
        Apply the max-edge test of libfreenect2's joint bilateral filter in
        :func:`filter_flying_pixels`.
    flying_min_amplitude : float
        Neighbours with an amplitude below this do not count in that test
        (``joint_bilateral_ab_threshold``, 3).
    flying_max_edge : float
        The test fails where ``sum_n (1 - cos(phi - phi_n)) / 2`` reaches this
        at any frequency (``joint_bilateral_max_edge``, 2.5).
    edge_filter : bool
        Apply libfreenect2's edge-aware filter in :func:`filter_flying_pixels`.
    edge_ir_floor : float
        Floor of the 3 x 3 mean of the amplitude sum ``sum_f a_f`` in the
        relative IR spread (``edge_ab_avg_min_value``, 50).
    edge_ir_rel_std : float
        Relative IR spread from which a pixel can be an edge
        (``edge_ab_std_dev_threshold``, 0.05).
    edge_close_delta_mm, edge_far_delta_mm, edge_max_delta_mm, edge_avg_delta_mm : float
        Depth differences to the nearest and farthest neighbour that make an
        edge pixel: more than 50 mm to the nearest, 30 mm to the farthest, 100 mm
        to one of them, 0 mm on average (libfreenect2's ``edge_*_threshold``).
    wavelength_nm : float
        Centre wavelength of the emitter, nm (300-2000): the refractive indices
        of the object are taken there (:data:`EMITTER_WAVELENGTH_NM`).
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
    flying_pixel_filter: bool = True
    flying_min_amplitude: float = 3.0
    flying_max_edge: float = 2.5
    edge_filter: bool = True
    edge_ir_floor: float = 50.0
    edge_ir_rel_std: float = 0.05
    edge_close_delta_mm: float = 50.0
    edge_far_delta_mm: float = 30.0
    edge_max_delta_mm: float = 100.0
    edge_avg_delta_mm: float = 0.0
    wavelength_nm: float = 860.0
    _ratios: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        freqs, ratios = _check_freqs(self.freqs_hz)
        values: dict[str, object] = {
            "freqs_hz": freqs,
            "_ratios": ratios,
            "phase_offsets_rad": _check_steps(self.phase_offsets_rad),
            "gains": _check_gains(self.gains, len(freqs)),
            "fusion_weights": _check_weights(self.fusion_weights, freqs),
            "valid_range_mm": _check_interval(self.valid_range_mm, "valid_range_mm"),
            "unwrap_tol_range_rad": _check_interval(self.unwrap_tol_range_rad, "unwrap_tol_range_rad"),
        }
        for name in _NON_NEGATIVE:
            values[name] = check.positive_number(getattr(self, name), f"ToFProfile.{name}", allow_zero=True)
        for name in _POSITIVE:
            values[name] = check.positive_number(getattr(self, name), f"ToFProfile.{name}")
        for name in _SWITCHES:
            values[name] = check.boolean(getattr(self, name), f"ToFProfile.{name}")
        values["wavelength_nm"] = check.number_in_range(
            self.wavelength_nm,
            "ToFProfile.wavelength_nm",
            300.0,
            2000.0,
            expected="a near-infrared emitter wavelength in 300-2000 nm",
        )
        values["electrons_per_unit"] = check.positive_number(
            self.electrons_per_unit, "ToFProfile.electrons_per_unit", allow_inf=True
        )
        values["unwrap_tol_exponent"] = check.finite_number(self.unwrap_tol_exponent, "ToFProfile.unwrap_tol_exponent")
        for name, value in values.items():
            object.__setattr__(self, name, value)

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

    def raw_samples(self, raw: ArrayLike, name: str = "raw") -> NDArray[np.float32]:
        """``raw`` as float32 ``(F, K, H, W)``, checked against this profile's frequencies and steps.

        Raises
        ------
        ParameterError
            Naming ``name``, the expected and the actual shape or dtype.
        """
        samples = np.asarray(raw)
        n_f, n_k = self.n_freqs, self.n_steps
        if samples.ndim != 4 or samples.shape[:2] != (n_f, n_k):
            raise ParameterError(
                name,
                f"expected shape (F, K, H, W) with F = {n_f} frequencies and K = {n_k} phase steps, "
                f"got {samples.shape}",
            )
        if not np.issubdtype(samples.dtype, np.number):
            raise ParameterError(name, f"expected a numeric array, got dtype {samples.dtype}")
        # float32 like the raw data: phase errors ~1e-7 rad, far below any noise.
        return samples.astype(np.float32, copy=False)


#: Kinect v2 defaults (libfreenect2 parameters; noise fitted to Lawin et al. 2016).
KINECT_V2_TOF = ToFProfile()

#: Emitter centre wavelengths of known sensors, nm, keyed by ``SensorInfo.name``.
#: Kinect v2: 860 nm (the value of this package's sensor profile; Microsoft published no emitter
#: datasheet and published figures range 827-860 nm). Azure Kinect DK and the Orbbec Femto family,
#: which is built on the same Microsoft ToF module: 850 nm, the value quoted for their NIR laser
#: diodes (check the unit's datasheet and set ``SensorInfo.wavelength_nm``). The simulator's sensor
#: is at 850 nm: its scenes give the object's indices at 850 nm (``simulate.scene.MaterialSpec``).
EMITTER_WAVELENGTH_NM: dict[str, float] = {
    "kinect_v2": KINECT_V2_TOF.wavelength_nm,
    "simulated_kinect_v2": 850.0,
    "azure_kinect": 850.0,
    "orbbec_femto": 850.0,
    "orbbec_femto_bolt": 850.0,
    "orbbec_femto_mega": 850.0,
}


def sensor_wavelength_nm(name: str) -> float | None:
    """Emitter wavelength of the sensor called ``name`` (:data:`EMITTER_WAVELENGTH_NM`), or None."""
    return EMITTER_WAVELENGTH_NM.get(name.strip().lower().replace("-", "_").replace(" ", "_"))

