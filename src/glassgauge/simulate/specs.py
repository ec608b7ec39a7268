"""The parts of a simulation scene: sensor, material, board positions, radiometry, noise.

Each part is a frozen dataclass validated in ``__post_init__`` with a
plain-JSON form (``to_dict`` / ``from_dict``); :class:`glassgauge.simulate.Scene`
composes them. All positions are in the camera frame (camera at the origin,
emitter co-located), mm.

Radiometric defaults (documented assumptions, not measurements):

- ``amplitude_at_1m = 320``: the ToF amplitude (libfreenect2 units) of a
  Lambertian surface of reflectance 1 seen at 1000 mm, normal incidence. The
  white board (0.85) at 1 m then has ``a = 272``, where the sensor model's
  single-frame noise is ``tof.distance_sigma_mm(272) = 1.47`` mm, a little
  above the 1.3 mm that Fankhauser et al. (2015) measured at 1 m after the
  driver's filtering (which the sensor model does not apply).
- Board reflectance at 860 nm: white 0.85, black 0.08 (matte print or an LCD
  panel seen in the near infrared); the pattern value ``R`` in [0, 1] of
  :func:`glassgauge.patterns.board_reflectance` maps to
  ``black + (white - black) R``.
- Specular lobe of the glass surfaces: at normal incidence the front-surface
  return is ``specular_ratio = 80`` times the return of the white board at
  the same distance (for ``plate30`` at normal incidence 165 and 228 times
  the white board's return seen through the plate at the near and far
  position; docs/physics.md section 2: 100-250) and falls off as
  ``R(theta)/R(0) cos^2(pi theta / (2 theta_max))`` up to ``theta_max = 2.5 deg``
  and is exactly 0 beyond (emitter size, surface figure and lens flare lumped
  together; ``theta`` is the angle between the ray and the surface normal).
  It saturates the sensor within about 1.6 deg of normal incidence.
- Beyond the board: a background wall at 5000 mm (outside the 4500 mm range:
  out-of-range holes, as in a room), reflectance 0.5.

Off by default: board-glass interreflection (``multipath_gain = 0``) and
systematic "wiggling" (``wiggle_amplitude_mm = 0``); see :class:`NoiseSpec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from glassgauge.camera import KINECT_V2, Intrinsics
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.simulate._fields import finite_float, from_json_object, int_at_least, tuple_if_list

__all__ = [
    "BoardPlacement",
    "MaterialSpec",
    "NoiseSpec",
    "Radiometry",
    "SensorSpec",
    "scale_intrinsics",
]

F64 = NDArray[np.float64]


def scale_intrinsics(intr: Intrinsics, factor: int) -> Intrinsics:
    """Intrinsics of the same lens on a sensor binned by an integer factor.

    Pixel ``u' = (u + 0.5) / k - 0.5``: ``f' = f / k``, ``c' = (c + 0.5) / k - 0.5``,
    size ``floor(W / k) x floor(H / k)``; the distortion (in normalised
    coordinates) is unchanged.
    """
    k = int_at_least(factor, "downsample", 1)
    if k == 1:
        return intr
    return Intrinsics(
        width=intr.width // k,
        height=intr.height // k,
        fx=intr.fx / k,
        fy=intr.fy / k,
        cx=(intr.cx + 0.5) / k - 0.5,
        cy=(intr.cy + 0.5) / k - 0.5,
        dist=intr.dist,
    )


@dataclass(frozen=True)
class SensorSpec:
    """The simulated depth camera.

    Parameters
    ----------
    intrinsics : Intrinsics
        Full-resolution camera model (default: the Kinect v2 of docs/physics.md).
    downsample : int
        Integer binning factor for small, fast captures (:func:`scale_intrinsics`).
    supersample : int
        Sub-rays per pixel along each axis (``s x s`` rays on a regular grid);
        each is a separate ToF return, so edges mix phases (flying pixels).
    lens_blur_sigma_px : float
        Gaussian lens blur of the returned light, pixels (0.6 by default, an
        assumption for the Kinect v2 lens at f/1.1; 0 disables it).
    """

    intrinsics: Intrinsics = KINECT_V2
    downsample: int = 1
    supersample: int = 3
    lens_blur_sigma_px: float = 0.6

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise GlassgaugeError("SensorSpec.intrinsics: expected a glassgauge.camera.Intrinsics")
        object.__setattr__(self, "downsample", int_at_least(self.downsample, "SensorSpec.downsample", 1))
        object.__setattr__(self, "supersample", int_at_least(self.supersample, "SensorSpec.supersample", 1))
        object.__setattr__(
            self,
            "lens_blur_sigma_px",
            finite_float(self.lens_blur_sigma_px, "SensorSpec.lens_blur_sigma_px", lo=0.0),
        )
        scale_intrinsics(self.intrinsics, self.downsample)

    @property
    def camera(self) -> Intrinsics:
        """Intrinsics of the simulated images (after ``downsample``)."""
        return scale_intrinsics(self.intrinsics, self.downsample)

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {
            "intrinsics": self.intrinsics.to_dict(),
            "downsample": self.downsample,
            "supersample": self.supersample,
            "lens_blur_sigma_px": self.lens_blur_sigma_px,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> SensorSpec:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "sensor", {"intrinsics": Intrinsics.from_dict})


@dataclass(frozen=True)
class MaterialSpec:
    """Glass: phase index ``n`` (Snell, Fresnel) and group index ``n_group`` (ToF).

    Default N-BK7 at 850 nm (docs/physics.md section 2): 1.5098 and 1.5249. PMMA
    (acrylic) at 850 nm is about 1.485 / 1.50.
    """

    name: str = "N-BK7"
    n: float = 1.5098
    n_group: float = 1.5249

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", finite_float(self.n, "material.n", lo=1.0, open_lo=True))
        object.__setattr__(self, "n_group", finite_float(self.n_group, "material.n_group", lo=1.0, open_lo=True))

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {"name": self.name, "n": self.n, "n_group": self.n_group}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> MaterialSpec:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "material")


@dataclass(frozen=True)
class BoardPlacement:
    """One position of the reference board.

    The board's patterned area (``BoardPatternSpec.width_mm x height_mm``) is
    centred at ``(center_xy_mm, distance_mm)`` in the camera frame and rotated
    by ``rotation_deg`` (extrinsic x, y, z, degrees) from facing the camera
    (board x along camera x, board y along camera y). Board frame origin: the
    top-left corner of the patterned area.

    Parameters
    ----------
    name : str
        Position name (a directory name in the capture set).
    distance_mm : float
        z of the board centre, mm.
    stage_mm : float or None
        Reading of the translation stage; None: not recorded.
    center_xy_mm : 2 floats
        x, y of the board centre, mm.
    rotation_deg : 3 floats
        Board orientation.
    """

    name: str
    distance_mm: float
    stage_mm: float | None = None
    center_xy_mm: tuple[float, float] = (0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise GlassgaugeError(f"board position name: expected a non-empty string, got {self.name!r}")
        distance = finite_float(self.distance_mm, "board.distance_mm", lo=0.0, open_lo=True)
        object.__setattr__(self, "distance_mm", distance)
        if self.stage_mm is not None:
            object.__setattr__(self, "stage_mm", finite_float(self.stage_mm, "board.stage_mm"))
        cxy = tuple(finite_float(v, "board.center_xy_mm") for v in self.center_xy_mm)
        rot = tuple(finite_float(v, "board.rotation_deg") for v in self.rotation_deg)
        if len(cxy) != 2 or len(rot) != 3:
            raise GlassgaugeError("board: expected center_xy_mm of 2 and rotation_deg of 3 numbers")
        object.__setattr__(self, "center_xy_mm", cxy)
        object.__setattr__(self, "rotation_deg", rot)

    def frame(self, spec: BoardPatternSpec) -> tuple[F64, F64, F64, F64]:
        """Board frame in the camera frame: ``origin, ex, ey, normal`` (normal away from the camera)."""
        rot = np.asarray(Rotation.from_euler("xyz", self.rotation_deg, degrees=True).as_matrix())
        ex, ey, nz = rot[:, 0], rot[:, 1], rot[:, 2]
        centre = np.array([self.center_xy_mm[0], self.center_xy_mm[1], self.distance_mm])
        origin = centre - 0.5 * spec.width_mm * ex - 0.5 * spec.height_mm * ey
        return origin, ex, ey, nz

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {
            "name": self.name,
            "distance_mm": self.distance_mm,
            "stage_mm": self.stage_mm,
            "center_xy_mm": list(self.center_xy_mm),
            "rotation_deg": list(self.rotation_deg),
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> BoardPlacement:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(
            cls, data, "positions[]", {"center_xy_mm": tuple_if_list, "rotation_deg": tuple_if_list}
        )


@dataclass(frozen=True)
class Radiometry:
    """Amplitudes of the returns (module docstring for the defaults).

    Parameters
    ----------
    amplitude_at_1m : float
        Amplitude of a Lambertian reflectance-1 surface at 1000 mm, normal incidence.
    board_white, board_black : float
        Board reflectance at 860 nm where the pattern is 1 and 0.
    board_margin_mm : float
        Width of the unpatterned board border around the patterned area; it
        reflects like pattern value ``patterns.OUTSIDE_VALUE``.
    specular_ratio : float
        Front-surface specular return at normal incidence over the white board's
        diffuse return at the same distance.
    specular_lobe_deg : float
        Half-width ``theta_max`` of the compact specular lobe, degrees.
    background_distance_mm, background_reflectance : float
        The wall (plane ``z = background_distance_mm``) behind everything.
    """

    amplitude_at_1m: float = 320.0
    board_white: float = 0.85
    board_black: float = 0.08
    board_margin_mm: float = 40.0
    specular_ratio: float = 80.0
    specular_lobe_deg: float = 2.5
    background_distance_mm: float = 5000.0
    background_reflectance: float = 0.5

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("amplitude_at_1m", 0.0, math.inf),
            ("board_white", 0.0, 1.0),
            ("board_black", 0.0, 1.0),
            ("board_margin_mm", 0.0, math.inf),
            ("specular_ratio", 0.0, math.inf),
            ("specular_lobe_deg", 0.0, 90.0),
            ("background_distance_mm", 0.0, math.inf),
            ("background_reflectance", 0.0, 1.0),
        ):
            object.__setattr__(self, name, finite_float(getattr(self, name), f"radiometry.{name}", lo=lo, hi=hi))
        if self.amplitude_at_1m <= 0 or self.background_distance_mm <= 0 or self.specular_lobe_deg <= 0:
            raise GlassgaugeError(
                "radiometry: amplitude_at_1m, background_distance_mm and specular_lobe_deg must be positive"
            )
        if self.board_black > self.board_white:
            raise GlassgaugeError(
                f"radiometry.board_black: expected <= board_white ({self.board_white}), got {self.board_black}"
            )

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Radiometry:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "radiometry")


@dataclass(frozen=True)
class NoiseSpec:
    """Noise and systematic errors of the simulated sensor.

    Parameters
    ----------
    enabled : bool
        Shot and read noise of :func:`glassgauge.simulate.sensor.simulate_raw` (False:
        noise-free frames, for closed-form checks).
    ambient_offset : float
        Unsuppressed ambient light, raw units (``ToFProfile.ambient_offset``).
    multipath_gain : float
        Board-glass interreflection, off at 0: a second return from each
        board point seen through the object with amplitude
        ``multipath_gain * R_back * board_white`` times the board return and
        one-way extra path ``|B - A2|`` (light scattered by the board, mirrored
        by the glass's back surface onto the board again; the mirrored board is
        taken as white). An infinite mirror over a Lambertian plane gives a
        gain of 1; a finite plate less.
    wiggle_amplitude_mm, wiggle_period_mm : float
        Systematic periodic distance error ``a sin(2 pi d / period)`` added to
        every return's distance, off at 0 (the Kinect v2's wiggling is a few mm;
        its shape is not modelled from data).
    """

    enabled: bool = True
    ambient_offset: float = 0.0
    multipath_gain: float = 0.0
    wiggle_amplitude_mm: float = 0.0
    wiggle_period_mm: float = 1250.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise GlassgaugeError(f"noise.enabled: expected true or false, got {self.enabled!r}")
        object.__setattr__(self, "ambient_offset", finite_float(self.ambient_offset, "noise.ambient_offset", lo=0.0))
        object.__setattr__(
            self,
            "multipath_gain",
            finite_float(self.multipath_gain, "noise.multipath_gain", lo=0.0, hi=1.0),
        )
        wiggle = finite_float(self.wiggle_amplitude_mm, "noise.wiggle_amplitude_mm")
        object.__setattr__(self, "wiggle_amplitude_mm", wiggle)
        object.__setattr__(
            self,
            "wiggle_period_mm",
            finite_float(self.wiggle_period_mm, "noise.wiggle_period_mm", lo=0.0, open_lo=True),
        )

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> NoiseSpec:
        """Inverse of :meth:`to_dict`."""
        return from_json_object(cls, data, "noise")

