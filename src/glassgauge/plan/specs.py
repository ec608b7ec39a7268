"""What a measurement plan is made of: camera, object and station, as frozen data.

Every field carries its unit; :meth:`__post_init__` checks plausibility and
names the field in the error. docs/planning.md explains every default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from glassgauge.camera import KINECT_V2, Intrinsics
from glassgauge.errors import GlassgaugeError
from glassgauge.simulate.scene import scale_intrinsics
from glassgauge.tof import KINECT_V2_TOF, ToFProfile

__all__ = ["CAMERAS", "CameraModel", "ObjectSpec", "StationSpec", "camera_model"]


def _positive(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise GlassgaugeError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


def _count(value: object, name: str, lo: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise GlassgaugeError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return value


@dataclass(frozen=True)
class CameraModel:
    """A CW-ToF camera for planning.

    Parameters
    ----------
    name : str
        Label.
    intrinsics : Intrinsics
        Full-resolution camera model.
    tof : ToFProfile
        Sensor noise model (:func:`glassgauge.tof.distance_sigma_mm`).
    amplitude_at_1m : float
        ToF amplitude (libfreenect2 units) of a Lambertian reflectance-1
        surface at 1000 mm, normal incidence; ``a = a_1m rho cos(i) (1000/r)^2``.
    lens_blur_sigma_px : float
        Gaussian lens blur, pixels of the (binned) image.
    binning : int
        Sensor binning (1 = native); the intrinsics are scaled by ``1/binning``.
    min_range_mm, max_range_mm : float
        Valid depth range.
    """

    name: str = "kinect_v2"
    intrinsics: Intrinsics = KINECT_V2
    tof: ToFProfile = KINECT_V2_TOF
    amplitude_at_1m: float = 320.0
    lens_blur_sigma_px: float = 0.6
    binning: int = 1
    min_range_mm: float = 500.0
    max_range_mm: float = 4500.0

    def __post_init__(self) -> None:
        _positive(self.amplitude_at_1m, "CameraModel.amplitude_at_1m")
        if not self.lens_blur_sigma_px >= 0:
            raise GlassgaugeError(f"CameraModel.lens_blur_sigma_px: expected >= 0, got {self.lens_blur_sigma_px!r}")
        _count(self.binning, "CameraModel.binning")
        if not 0 < self.min_range_mm < self.max_range_mm:
            raise GlassgaugeError("CameraModel: expected 0 < min_range_mm < max_range_mm")

    @property
    def camera(self) -> Intrinsics:
        """Intrinsics of the (binned) images."""
        return scale_intrinsics(self.intrinsics, self.binning)


#: Cameras ``glassgauge plan --camera`` knows.
CAMERAS: dict[str, CameraModel] = {"kinect_v2": CameraModel()}


def camera_model(name: str, binning: int = 1) -> CameraModel:
    """A known camera by name, at a sensor binning."""
    if name not in CAMERAS:
        raise GlassgaugeError(f"camera: expected one of {sorted(CAMERAS)}, got {name!r}")
    return replace(CAMERAS[name], binning=_count(binning, "binning"))


@dataclass(frozen=True)
class ObjectSpec:
    """A plane-parallel plate to be measured.

    Parameters
    ----------
    width_mm, height_mm : float
        Outline of the plate (x and y in its own frame), mm.
    thickness_mm : float
        Thickness, mm.
    distance_mm : float
        z of the centre of the front face in the camera frame, mm.
    tilt_deg : float
        Rotation of the plate about the camera's x axis, degrees (|tilt| < 60).
    n, n_group : float
        Phase index (refraction) and group index (time of flight), > 1.
    n_std, n_group_std : float
        Standard uncertainties of the indices (0: known exactly).
    """

    width_mm: float = 200.0
    height_mm: float = 200.0
    thickness_mm: float = 30.0
    distance_mm: float = 650.0
    tilt_deg: float = 5.0
    n: float = 1.5098
    n_group: float = 1.5249
    n_std: float = 0.0
    n_group_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_mm", "height_mm", "thickness_mm", "distance_mm"):
            _positive(getattr(self, name), f"ObjectSpec.{name}")
        if not (isinstance(self.tilt_deg, int | float) and abs(self.tilt_deg) < 60):
            raise GlassgaugeError(f"ObjectSpec.tilt_deg: expected |tilt| < 60 degrees, got {self.tilt_deg!r}")
        for name in ("n", "n_group"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 1.0 < value < 4.0):
                raise GlassgaugeError(f"ObjectSpec.{name}: expected a refractive index in (1, 4), got {value!r}")
        for name in ("n_std", "n_group_std"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value < 0.1):
                raise GlassgaugeError(f"ObjectSpec.{name}: expected a standard uncertainty in [0, 0.1), got {value!r}")


@dataclass(frozen=True)
class StationSpec:
    """The reference board, its positions and the capture.

    Parameters
    ----------
    near_mm, far_mm : float
        Distances (z) of the board at positions 1 and 2, mm; the board is
        perpendicular to the optical axis and centred on it.
    board_width_mm, board_height_mm : float
        Patterned area, mm.
    bits_x, bits_y : int
        Gray-code bits per axis; the finest stripe is ``w = size / 2**bits``.
    phase_steps : int
        Fringe steps ``K`` per axis (>= 3).
    phase_period_stripes : int
        Fringe period ``P`` in finest stripes.
    n_frames : int
        Depth frames averaged per condition.
    window_px : int
        Odd width of the solver's averaging window, pixels.
    board_white, board_black : float
        Board reflectance at the emitter wavelength.
    edge_margin_px : int
        Pixels beside another surface that the solver does not measure.
    """

    near_mm: float = 850.0
    far_mm: float = 1000.0
    board_width_mm: float = 640.0
    board_height_mm: float = 480.0
    bits_x: int = 7
    bits_y: int = 7
    phase_steps: int = 4
    phase_period_stripes: int = 4
    n_frames: int = 30
    window_px: int = 9
    board_white: float = 0.85
    board_black: float = 0.08
    edge_margin_px: int = 2

    def __post_init__(self) -> None:
        for name in ("near_mm", "far_mm", "board_width_mm", "board_height_mm"):
            _positive(getattr(self, name), f"StationSpec.{name}")
        if not self.far_mm > self.near_mm:
            raise GlassgaugeError(
                f"StationSpec.far_mm: expected the far board behind the near one, got {self.far_mm} <= {self.near_mm}"
            )
        for name in ("bits_x", "bits_y"):
            value = _count(getattr(self, name), f"StationSpec.{name}")
            if value > 12:
                raise GlassgaugeError(f"StationSpec.{name}: expected at most 12 bits, got {value}")
        _count(self.phase_steps, "StationSpec.phase_steps", 3)
        _count(self.phase_period_stripes, "StationSpec.phase_period_stripes")
        _count(self.n_frames, "StationSpec.n_frames")
        if _count(self.window_px, "StationSpec.window_px") % 2 == 0:
            raise GlassgaugeError(f"StationSpec.window_px: expected an odd width, got {self.window_px}")
        _count(self.edge_margin_px, "StationSpec.edge_margin_px", 0)
        if not 0.0 <= self.board_black < self.board_white <= 1.0:
            raise GlassgaugeError("StationSpec: expected 0 <= board_black < board_white <= 1")

    @property
    def stripe_x_mm(self) -> float:
        """Finest Gray stripe along x, mm."""
        return self.board_width_mm / 2**self.bits_x

    @property
    def stripe_y_mm(self) -> float:
        """Finest Gray stripe along y, mm."""
        return self.board_height_mm / 2**self.bits_y
