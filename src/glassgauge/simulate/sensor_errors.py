"""Systematic errors of a real CW-ToF sensor, for the simulator (docs/sensor-errors.md).

The ideal sensor of :mod:`glassgauge.tof` has random noise only. A Kinect v2
or Azure Kinect adds errors that are the same in every frame of one recording
and differ between recordings or between the distances and amplitudes a pixel
sees. They matter to this method because the thickness comes from the
*difference* between the object recording and the reference recordings
(physics.md section 4: about 2 mm of thickness per mm of path for glass).

:class:`SensorErrors` holds the errors that act on the decoded distance of a
pixel, per recording:

- **warm-up drift**: a distance offset that approaches ``drift_mm`` after
  power-on as ``drift(t) = drift_mm (1 - exp(-t / tau))``, with a spatial
  part ``drift_tilt_mm`` times the normalised image coordinate ``x_u``
  (the drift of one recording is a plane in ``(x_u, y_u)``). Each recording
  ``i`` (reference then object at every board position, in order) is taken
  at ``start_s + i interval_s`` after power-on; the simulator writes the
  times into the capture's metadata (``metadata["recordings"]``).
- **amplitude-related offset**: ``k ln(a_ref / a)`` with ``a`` the pixel's
  returned amplitude (mean over the frequencies), so that a darker return
  reads longer; ``amplitude_offset_mm`` is the offset between the board's
  black and white (``k = amplitude_offset_mm / ln(white / black)``).

Two further errors act on the returns before they mix and stay in
:class:`glassgauge.simulate.NoiseSpec` (where they were before): the periodic
"wiggling" ``a sin(2 pi d / period)`` of every return's distance and the
board-glass multipath second return. :func:`apply_preset` sets all of them;
``retroreflective_board`` models the hardware remedy against multipath of
Tanaka et al. (2016): a retroreflective board sends its light back towards
the source and scatters little of it towards the glass, so the second
return's gain falls by ``retro_multipath_factor``.

The ideal sensor (every magnitude 0) is the default: scenes without sensor
errors simulate bit-identically to before.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate.specs import BoardPlacement

if TYPE_CHECKING:
    from glassgauge.simulate.scene import Scene

__all__ = [
    "PRESETS",
    "SensorErrors",
    "amplitude_offset_mm",
    "apply_preset",
    "apply_recording_errors",
    "drift_mm",
    "effective_multipath_gain",
    "recording_times_s",
    "sweep_scene",
]

F64 = NDArray[np.float64]
ArrayLikeF = F64 | NDArray[np.float32]

#: Board reflectances that ``amplitude_offset_mm`` refers to (``scene.Radiometry`` defaults).
_WHITE, _BLACK = 0.85, 0.08


def _finite(value: object, name: str, *, lo: float = -math.inf, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GlassgaugeError(f"sensor_errors.{name}: expected a finite number, got {value!r}")
    v = float(value)
    if v < lo or (positive and v <= 0):
        raise GlassgaugeError(
            f"sensor_errors.{name}: expected a value {'>' if positive else '>='} {max(lo, 0.0)}, got {v}"
        )
    return v


@dataclass(frozen=True)
class SensorErrors:
    """Per-recording systematic distance errors of the simulated sensor.

    Parameters
    ----------
    drift_mm : float
        Warm-up drift reached after long operation, mm (one-way distance; 0: none).
    drift_time_constant_s : float
        Time constant ``tau`` of the warm-up, s (> 0).
    drift_tilt_mm : float
        Spatial part of the drift at full warm-up: mm per unit of the
        normalised image coordinate ``x_u``.
    start_s : float
        Time of the first recording after power-on, s (>= 0).
    interval_s : float
        Time between the starts of consecutive recordings, s (>= 0).
    amplitude_offset_mm : float
        Distance offset between returns of the black and the white board, mm
        (positive: darker reads longer).
    amplitude_ref : float
        Amplitude (``tof`` units) where the amplitude offset is zero (> 0).
    retroreflective_board : bool
        The board is retroreflective (multipath gain times ``retro_multipath_factor``).
    retro_multipath_factor : float
        Fraction of the board-glass second return left with a retroreflective board, in [0, 1].
    dark_depth_frames : int
        Protocol, not an error: depth frames of every reference recording also
        taken while the board shows black (``Condition.depth_dark_mm``, capture
        format version 2), for the amplitude-offset correction; 0: none.
    """

    drift_mm: float = 0.0
    drift_time_constant_s: float = 240.0
    drift_tilt_mm: float = 0.0
    start_s: float = 60.0
    interval_s: float = 300.0
    amplitude_offset_mm: float = 0.0
    amplitude_ref: float = 272.0
    retroreflective_board: bool = False
    retro_multipath_factor: float = 0.01
    dark_depth_frames: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "drift_mm", _finite(self.drift_mm, "drift_mm"))
        object.__setattr__(
            self, "drift_time_constant_s", _finite(self.drift_time_constant_s, "drift_time_constant_s", positive=True)
        )
        object.__setattr__(self, "drift_tilt_mm", _finite(self.drift_tilt_mm, "drift_tilt_mm"))
        object.__setattr__(self, "start_s", _finite(self.start_s, "start_s", lo=0.0))
        object.__setattr__(self, "interval_s", _finite(self.interval_s, "interval_s", lo=0.0))
        object.__setattr__(self, "amplitude_offset_mm", _finite(self.amplitude_offset_mm, "amplitude_offset_mm"))
        object.__setattr__(self, "amplitude_ref", _finite(self.amplitude_ref, "amplitude_ref", positive=True))
        if not isinstance(self.retroreflective_board, bool):
            raise GlassgaugeError(
                f"sensor_errors.retroreflective_board: expected true or false, got {self.retroreflective_board!r}"
            )
        factor = _finite(self.retro_multipath_factor, "retro_multipath_factor", lo=0.0)
        if factor > 1.0:
            raise GlassgaugeError(f"sensor_errors.retro_multipath_factor: expected a value in [0, 1], got {factor}")
        object.__setattr__(self, "retro_multipath_factor", factor)
        n = self.dark_depth_frames
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise GlassgaugeError(f"sensor_errors.dark_depth_frames: expected an integer >= 0, got {n!r}")

    @property
    def ideal(self) -> bool:
        """No per-recording error and an ordinary board: the simulator's ideal sensor."""
        return (
            self.drift_mm == 0.0
            and self.drift_tilt_mm == 0.0
            and self.amplitude_offset_mm == 0.0
            and not self.retroreflective_board
        )

    @property
    def amplitude_slope_mm(self) -> float:
        """``k`` of the amplitude offset ``k ln(a_ref / a)``, mm per e-fold of amplitude."""
        return self.amplitude_offset_mm / math.log(_WHITE / _BLACK)

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> SensorErrors:
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise GlassgaugeError(f"sensor_errors: expected an object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise GlassgaugeError(f"sensor_errors: unknown fields {unknown}")
        # __post_init__ checks every value's type and range.
        return cls(**cast("dict[str, Any]", data))


def recording_times_s(errors: SensorErrors, n_positions: int) -> F64:
    """Start time of every recording after power-on, s, shape ``(n_positions, 2)``.

    Column 0 the reference, column 1 the object recording; recordings follow
    each other at ``interval_s`` in the simulator's order (position by
    position, reference first).
    """
    index = np.arange(2 * n_positions, dtype=np.float64).reshape(n_positions, 2)
    return errors.start_s + errors.interval_s * index


def drift_mm(errors: SensorErrors, time_s: float, x_u: F64) -> F64:
    """Warm-up drift of a recording at ``time_s``: ``(drift + tilt x_u) (1 - exp(-t / tau))``, mm.

    Parameters
    ----------
    errors : SensorErrors
    time_s : float
        Time of the recording after power-on, s.
    x_u : ndarray, shape (H, W)
        Undistorted normalised image coordinate ``x/z`` of every pixel.
    """
    warm = 1.0 - math.exp(-float(time_s) / errors.drift_time_constant_s)
    return np.asarray((errors.drift_mm + errors.drift_tilt_mm * x_u) * warm, dtype=np.float64)


def amplitude_offset_mm(errors: SensorErrors, amplitude: ArrayLikeF) -> F64:
    """Amplitude-related distance offset ``k ln(a_ref / a)``, mm (0 where ``a <= 0``).

    ``k = amplitude_offset_mm / ln(white / black)`` (the board's reflectances 0.85 and 0.08).
    """
    a = np.asarray(amplitude, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        off = errors.amplitude_slope_mm * np.log(errors.amplitude_ref / a)
    return np.where(a > 0, off, 0.0)


def apply_recording_errors(
    distance_mm: NDArray[np.float32],
    amplitude: NDArray[np.float32],
    errors: SensorErrors,
    time_s: float,
    x_u: F64,
) -> NDArray[np.float32]:
    """Decoded distance of one frame with the recording's drift and amplitude offset added.

    Parameters
    ----------
    distance_mm : ndarray, shape (H, W), float32
        Fused one-way distance (NaN invalid).
    amplitude : ndarray, shape (F, H, W), float32
        Per-frequency amplitudes of the frame.
    errors : SensorErrors
    time_s : float
        Time of the recording after power-on, s.
    x_u : ndarray, shape (H, W)
        Normalised image coordinate of every pixel.

    Returns
    -------
    ndarray, shape (H, W), float32
    """
    out = distance_mm.astype(np.float64)
    if errors.drift_mm or errors.drift_tilt_mm:
        out += drift_mm(errors, time_s, x_u)
    if errors.amplitude_offset_mm:
        out += amplitude_offset_mm(errors, amplitude.mean(axis=0))
    return out.astype(np.float32)


#: Central literature values of a warmed-up-too-little Kinect-class camera (docs/sensor-errors.md).
PRESETS: dict[str, dict[str, Any]] = {
    "ideal": {
        "errors": {},
        "noise": {"multipath_gain": 0.0, "wiggle_amplitude_mm": 0.0},
    },
    "realistic": {
        "errors": {
            "drift_mm": 3.0,
            "drift_time_constant_s": 240.0,
            "drift_tilt_mm": 0.5,
            "start_s": 60.0,
            "interval_s": 300.0,
            "amplitude_offset_mm": 3.0,
        },
        # About a 1 % second return through BK7 (gain x R_back 0.041 x white 0.85).
        "noise": {"multipath_gain": 0.3, "wiggle_amplitude_mm": 2.0, "wiggle_period_mm": 625.0},
    },
}


def apply_preset(scene: Scene, name: str, **overrides: object) -> Scene:
    """A copy of ``scene`` with the sensor errors of preset ``name`` (:data:`PRESETS`).

    ``overrides`` replace single :class:`SensorErrors` fields (e.g.
    ``retroreflective_board=True``).
    """
    if name not in PRESETS:
        raise GlassgaugeError(f"sensor preset: expected one of {sorted(PRESETS)}, got {name!r}")
    preset = PRESETS[name]
    errors = SensorErrors(**{**preset["errors"], **overrides})
    return replace(scene, sensor_errors=errors, noise=replace(scene.noise, **preset["noise"]))


def effective_multipath_gain(errors: SensorErrors, gain: float) -> float:
    """Board-glass multipath gain with the board's kind taken into account."""
    return gain * errors.retro_multipath_factor if errors.retroreflective_board else gain


def sweep_scene(scene: Scene, stage_mm: Iterable[float], *, start_mm: float = 700.0) -> Scene:
    """The bare board of ``scene`` on a translation stage, one position per reading of ``stage_mm``.

    The board faces the camera at ``start_mm + s`` for every reading ``s``
    (no object, no mount): the input of ``glassgauge calibrate-depth``.
    """
    stages = [float(s) for s in stage_mm]
    if len(stages) < 3:
        raise GlassgaugeError(f"stage_mm: expected at least 3 readings, got {len(stages)}")
    positions = tuple(
        BoardPlacement(f"s{i:03d}", start_mm + s, stage_mm=s) for i, s in enumerate(stages)
    )
    return replace(scene, name=f"{scene.name}_sweep", object=None, positions=positions)
