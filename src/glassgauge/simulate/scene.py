"""Simulation scenes: everything a simulated capture session depends on, as data.

A :class:`Scene` is a frozen dataclass with a plain-JSON form
(:meth:`Scene.to_dict`, :meth:`Scene.from_dict`, :func:`load_scene`): sensor,
object and its pose, material, mount, board patterns and positions,
radiometry, noise settings, number of depth frames and seed. All positions are
in the camera frame (camera at the origin, emitter co-located), mm.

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

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from glassgauge.camera import KINECT_V2, Intrinsics
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.simulate.objects import (
    CylinderObject,
    GlassObject,
    LensObject,
    MarkerSpec,
    MountSpec,
    PlateObject,
    Pose,
    StepObject,
    WedgeObject,
    _known,
    object_from_dict,
)
from glassgauge.simulate.sensor_errors import SensorErrors

__all__ = [
    "SCENE_NAMES",
    "VARIANT_SUFFIXES",
    "BoardPlacement",
    "MaterialSpec",
    "NoiseSpec",
    "Radiometry",
    "Scene",
    "SensorSpec",
    "builtin_scene",
    "load_scene",
    "scale_intrinsics",
]

F64 = NDArray[np.float64]


def _num(value: object, name: str, *, lo: float = -math.inf, hi: float = math.inf, open_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GlassgaugeError(f"{name}: expected a finite number, got {value!r}")
    v = float(value)
    if v < lo or v > hi or (open_lo and v == lo):
        bound = f"({lo}, {hi}]" if open_lo else f"[{lo}, {hi}]"
        raise GlassgaugeError(f"{name}: expected a value in {bound}, got {v}")
    return v


def _int(value: object, name: str, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise GlassgaugeError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return int(value)


def scale_intrinsics(intr: Intrinsics, factor: int) -> Intrinsics:
    """Intrinsics of the same lens on a sensor binned by an integer factor.

    Pixel ``u' = (u + 0.5) / k - 0.5``: ``f' = f / k``, ``c' = (c + 0.5) / k - 0.5``,
    size ``floor(W / k) x floor(H / k)``; the distortion (in normalised
    coordinates) is unchanged.
    """
    k = _int(factor, "downsample", 1)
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
        object.__setattr__(self, "downsample", _int(self.downsample, "SensorSpec.downsample", 1))
        object.__setattr__(self, "supersample", _int(self.supersample, "SensorSpec.supersample", 1))
        object.__setattr__(
            self,
            "lens_blur_sigma_px",
            _num(self.lens_blur_sigma_px, "SensorSpec.lens_blur_sigma_px", lo=0.0),
        )
        scale_intrinsics(self.intrinsics, self.downsample)

    @property
    def camera(self) -> Intrinsics:
        """Intrinsics of the simulated images (after ``downsample``)."""
        return scale_intrinsics(self.intrinsics, self.downsample)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {
            "intrinsics": self.intrinsics.to_dict(),
            "downsample": self.downsample,
            "supersample": self.supersample,
            "lens_blur_sigma_px": self.lens_blur_sigma_px,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SensorSpec:
        """Inverse of :meth:`to_dict`."""
        fields = _known(cls, data, "sensor")
        if "intrinsics" in fields:
            fields["intrinsics"] = Intrinsics.from_dict(fields["intrinsics"])
        return cls(**fields)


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
        object.__setattr__(self, "n", _num(self.n, "material.n", lo=1.0, open_lo=True))
        object.__setattr__(self, "n_group", _num(self.n_group, "material.n_group", lo=1.0, open_lo=True))

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {"name": self.name, "n": self.n, "n_group": self.n_group}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MaterialSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(**_known(cls, data, "material"))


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
        object.__setattr__(self, "distance_mm", _num(self.distance_mm, "board.distance_mm", lo=0.0, open_lo=True))
        if self.stage_mm is not None:
            object.__setattr__(self, "stage_mm", _num(self.stage_mm, "board.stage_mm"))
        cxy = tuple(_num(v, "board.center_xy_mm") for v in self.center_xy_mm)
        rot = tuple(_num(v, "board.rotation_deg") for v in self.rotation_deg)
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

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {
            "name": self.name,
            "distance_mm": self.distance_mm,
            "stage_mm": self.stage_mm,
            "center_xy_mm": list(self.center_xy_mm),
            "rotation_deg": list(self.rotation_deg),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BoardPlacement:
        """Inverse of :meth:`to_dict`."""
        fields = _known(cls, data, "positions[]")
        for key in ("center_xy_mm", "rotation_deg"):
            if key in fields and isinstance(fields[key], list):
                fields[key] = tuple(fields[key])
        return cls(**fields)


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
            object.__setattr__(self, name, _num(getattr(self, name), f"radiometry.{name}", lo=lo, hi=hi))
        if self.amplitude_at_1m <= 0 or self.background_distance_mm <= 0 or self.specular_lobe_deg <= 0:
            raise GlassgaugeError(
                "radiometry: amplitude_at_1m, background_distance_mm and specular_lobe_deg must be positive"
            )
        if self.board_black > self.board_white:
            raise GlassgaugeError(
                f"radiometry.board_black: expected <= board_white ({self.board_white}), got {self.board_black}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Radiometry:
        """Inverse of :meth:`to_dict`."""
        return cls(**_known(cls, data, "radiometry"))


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
        object.__setattr__(self, "ambient_offset", _num(self.ambient_offset, "noise.ambient_offset", lo=0.0))
        object.__setattr__(
            self,
            "multipath_gain",
            _num(self.multipath_gain, "noise.multipath_gain", lo=0.0, hi=1.0),
        )
        object.__setattr__(self, "wiggle_amplitude_mm", _num(self.wiggle_amplitude_mm, "noise.wiggle_amplitude_mm"))
        object.__setattr__(
            self,
            "wiggle_period_mm",
            _num(self.wiggle_period_mm, "noise.wiggle_period_mm", lo=0.0, open_lo=True),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NoiseSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(**_known(cls, data, "noise"))


def _default_positions() -> tuple[BoardPlacement, ...]:
    return (
        BoardPlacement("near", 850.0, stage_mm=0.0),
        BoardPlacement("far", 1000.0, stage_mm=150.0),
    )


@dataclass(frozen=True)
class Scene:
    """A complete description of a simulated capture session.

    Parameters
    ----------
    name : str
        Scene name.
    object : PlateObject, WedgeObject, LensObject, CylinderObject, StepObject or None
        The transparent object and its pose; None: the board alone in both conditions.
    material : MaterialSpec
        Glass indices.
    mount : MountSpec
        Opaque holder (present in the object condition only; the reference
        condition shows the board with object and holder removed).
    markers : MarkerSpec
        Matte stickers on the object's front surface (none by default; object
        condition only).
    board : BoardPatternSpec
        What the board shows.
    positions : tuple of BoardPlacement
        At least 2 board positions.
    sensor : SensorSpec
        Camera model and sampling.
    radiometry : Radiometry
        Amplitudes.
    noise : NoiseSpec
        Noise and systematic errors.
    sensor_errors : SensorErrors
        Per-recording systematic errors (warm-up drift, amplitude offset) and
        the board's kind (``glassgauge.simulate.sensor_errors``); ideal by default.
    n_frames : int
        Depth frames per condition.
    depth_pattern : str
        Pattern the board shows during depth frames (one of the board's pattern
        names; "white" by default, so dark stripes do not lower the amplitude).
    seed : int
        Default seed of :func:`glassgauge.simulate.simulate_capture`.
    description : str
        Free text.
    """

    name: str = "plate30"
    object: GlassObject | None = field(default_factory=PlateObject)
    material: MaterialSpec = field(default_factory=MaterialSpec)
    mount: MountSpec = field(default_factory=MountSpec)
    markers: MarkerSpec = field(default_factory=MarkerSpec)
    board: BoardPatternSpec = field(default_factory=BoardPatternSpec)
    positions: tuple[BoardPlacement, ...] = field(default_factory=_default_positions)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    radiometry: Radiometry = field(default_factory=Radiometry)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    sensor_errors: SensorErrors = field(default_factory=SensorErrors)
    n_frames: int = 30
    depth_pattern: str = "white"
    seed: int = 0
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise GlassgaugeError(f"scene.name: expected a non-empty string, got {self.name!r}")
        positions = tuple(self.positions)
        if len(positions) < 2 or not all(isinstance(p, BoardPlacement) for p in positions):
            raise GlassgaugeError("scene.positions: expected at least 2 board positions")
        names = [p.name for p in positions]
        if len(set(names)) != len(names):
            raise GlassgaugeError(f"scene.positions: expected unique names, got {names}")
        object.__setattr__(self, "positions", positions)
        if not isinstance(self.sensor_errors, SensorErrors):
            raise GlassgaugeError("scene.sensor_errors: expected a glassgauge.simulate.sensor_errors.SensorErrors")
        object.__setattr__(self, "n_frames", _int(self.n_frames, "scene.n_frames", 1))
        object.__setattr__(self, "seed", _int(self.seed, "scene.seed", 0))
        if self.depth_pattern not in self.board.pattern_names():
            raise GlassgaugeError(
                f"scene.depth_pattern: expected one of the board's patterns, got {self.depth_pattern!r}"
            )

    def with_options(
        self,
        *,
        downsample: int | None = None,
        n_frames: int | None = None,
        noise: bool | None = None,
        mount: str | None = None,
        markers: bool | None = None,
    ) -> Scene:
        """A copy with a smaller sensor, fewer frames, noise switched on/off, another mount or markers.

        ``mount``: a :class:`MountSpec` kind (``"none"``: the object against the
        bare board). ``markers=True`` puts the object's default markers (8 mm
        squares, :meth:`default_marker_xy_mm`) on its front surface, False removes them.
        """
        scene = self
        if mount is not None:
            scene = replace(scene, mount=replace(scene.mount, kind=mount))
        if markers is not None:
            if not markers:
                spec = MarkerSpec()
            elif scene.object is None:
                raise GlassgaugeError("markers: the scene has no object to put markers on")
            else:
                size = scene.markers.size_mm
                spec = replace(scene.markers, xy_mm=scene.object.default_marker_xy_mm(size))
            scene = replace(scene, markers=spec)
        if downsample is not None:
            scene = replace(scene, sensor=replace(scene.sensor, downsample=downsample))
        if n_frames is not None:
            scene = replace(scene, n_frames=n_frames)
        if noise is not None:
            scene = replace(scene, noise=replace(scene.noise, enabled=noise))
        return scene

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form; :meth:`from_dict` inverts it exactly."""
        return {
            "name": self.name,
            "description": self.description,
            "object": None if self.object is None else self.object.to_dict(),
            "material": self.material.to_dict(),
            "mount": self.mount.to_dict(),
            **({"markers": self.markers.to_dict()} if self.markers.enabled else {}),
            "board": self.board.to_dict(),
            "positions": [p.to_dict() for p in self.positions],
            "sensor": self.sensor.to_dict(),
            "radiometry": self.radiometry.to_dict(),
            "noise": self.noise.to_dict(),
            "n_frames": self.n_frames,
            "depth_pattern": self.depth_pattern,
            "seed": self.seed,
            # Only when set: scenes of the ideal sensor keep their JSON form.
            **({} if self.sensor_errors == SensorErrors() else {"sensor_errors": self.sensor_errors.to_dict()}),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scene:
        """Build a scene from :meth:`to_dict` output (missing fields take defaults)."""
        fields = _known(cls, data, "scene")
        parsers: dict[str, Callable[[Any], Any]] = {
            "object": lambda v: None if v is None else object_from_dict(v),
            "material": MaterialSpec.from_dict,
            "mount": MountSpec.from_dict,
            "markers": MarkerSpec.from_dict,
            "board": BoardPatternSpec.from_dict,
            "positions": lambda v: tuple(BoardPlacement.from_dict(p) for p in v),
            "sensor": SensorSpec.from_dict,
            "radiometry": Radiometry.from_dict,
            "noise": NoiseSpec.from_dict,
            "sensor_errors": SensorErrors.from_dict,
        }
        for key, parse in parsers.items():
            if key in fields:
                fields[key] = parse(fields[key])
        return cls(**fields)

    def to_json(self) -> str:
        """JSON text of :meth:`to_dict`."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> Scene:
        """Inverse of :meth:`to_json`."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise GlassgaugeError(f"scene JSON: {exc}") from exc
        return cls.from_dict(data)


def _plate30() -> Scene:
    return Scene(
        name="plate30",
        description="30 mm N-BK7 plate, 200 x 200 mm, at 650 mm, tilted 5 deg about x, in a frame",
        object=PlateObject(200.0, 200.0, 30.0, pose=Pose((0.0, 0.0, 650.0), (5.0, 0.0, 0.0))),
    )


def _plate25() -> Scene:
    return Scene(
        name="plate25",
        description="25 mm N-BK7 plate, 200 x 200 mm, at 650 mm, tilted 5 deg about x and 3 deg about y",
        object=PlateObject(200.0, 200.0, 25.0, pose=Pose((0.0, 0.0, 650.0), (5.0, 3.0, 0.0))),
    )


def _wedge() -> Scene:
    return Scene(
        name="wedge",
        description="3 deg N-BK7 wedge, 25 mm at the centre, 160 x 160 mm, at 650 mm, tilted 6 deg about x",
        object=WedgeObject(160.0, 160.0, 25.0, 3.0, pose=Pose((0.0, 0.0, 650.0), (6.0, 0.0, 0.0))),
    )


def _curved() -> Scene:
    return Scene(
        name="curved",
        description="plano-convex N-BK7 lens, R = 1200 mm, 30 mm at the centre, 180 mm diameter, at 650 mm",
        object=LensObject(180.0, 30.0, 1200.0, None, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0))),
    )


def _cylinder() -> Scene:
    return Scene(
        name="cylinder",
        description="solid N-BK7 cylinder, 80 mm diameter, 200 mm tall, standing on a plinth at 650 mm",
        object=CylinderObject(80.0, 200.0, pose=Pose((0.0, 0.0, 650.0), (0.0, 0.0, 0.0))),
    )


def _step() -> Scene:
    return Scene(
        name="step",
        description="stepped N-BK7 plate 30/25/20 mm, 240 x 200 mm, at 650 mm, tilted 5 deg about x",
        object=StepObject(240.0, 200.0, (30.0, 25.0, 20.0), pose=Pose((0.0, 0.0, 650.0), (5.0, 0.0, 0.0))),
    )


def _wedge1() -> Scene:
    return Scene(
        name="wedge1",
        description="1 deg N-BK7 wedge, 20 mm at the centre, 160 x 160 mm, at 650 mm, tilted 6 deg about x",
        object=WedgeObject(160.0, 160.0, 20.0, 1.0, pose=Pose((0.0, 0.0, 650.0), (6.0, 0.0, 0.0))),
    )


def _lens150() -> Scene:
    # f = R / (n - 1) = 150 / 0.51 = 294 mm; edge thickness 14.6 mm.
    return Scene(
        name="lens150",
        description=(
            "strong plano-convex N-BK7 lens, R = 150 mm (f about 294 mm), 25 mm at the centre, "
            "110 mm diameter, at 650 mm, tilted 4 deg about x"
        ),
        object=LensObject(110.0, 25.0, 150.0, None, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0))),
    )


def _meniscus() -> Scene:
    # Both centres of curvature behind the lens, the front more curved: a positive meniscus.
    return Scene(
        name="meniscus",
        description=(
            "N-BK7 meniscus, front R = 300 mm, back R = 500 mm, 20 mm at the centre, "
            "150 mm diameter, at 650 mm, tilted 4 deg about x"
        ),
        object=LensObject(150.0, 20.0, 300.0, 500.0, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0))),
    )


_BUILTINS = {
    "plate30": _plate30,
    "plate25": _plate25,
    "wedge": _wedge,
    "curved": _curved,
    "cylinder": _cylinder,
    "step": _step,
    "wedge1": _wedge1,
    "lens150": _lens150,
    "meniscus": _meniscus,
}

#: Variants of every built-in scene: ``<name>_nomount`` (no mount, the object
#: seen against the bare board) and ``<name>_markers`` (no mount, the default
#: matte markers on the front surface).
VARIANT_SUFFIXES: tuple[str, ...] = ("_nomount", "_markers")

#: Names of the built-in scenes and their variants; ``plate30`` is the default.
SCENE_NAMES: tuple[str, ...] = tuple(_BUILTINS) + tuple(
    base + suffix for suffix in VARIANT_SUFFIXES for base in _BUILTINS
)


def builtin_scene(name: str = "plate30") -> Scene:
    """A built-in scene by name (:data:`SCENE_NAMES`)."""
    if name in _BUILTINS:
        return _BUILTINS[name]()
    for suffix, note in (
        ("_nomount", "no mount, seen against the bare board"),
        ("_markers", "no mount, 8 mm matte square markers on the front surface"),
    ):
        base = name[: -len(suffix)] if name.endswith(suffix) else None
        if base in _BUILTINS:
            scene = _BUILTINS[base]().with_options(mount="none", markers=suffix == "_markers")
            return replace(scene, name=name, description=f"{scene.description}; {note}")
    raise GlassgaugeError(f"scene: expected one of {list(SCENE_NAMES)} or a .json file, got {name!r}")


def load_scene(name_or_path: str | Path) -> Scene:
    """A built-in scene by name, or a scene JSON file (:meth:`Scene.to_json`)."""
    text = str(name_or_path)
    if text in SCENE_NAMES:
        return builtin_scene(text)
    path = Path(name_or_path)
    if path.suffix.lower() != ".json":
        raise GlassgaugeError(f"scene: expected one of {list(SCENE_NAMES)} or a .json file, got {text!r}")
    try:
        content = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise GlassgaugeError(f"{path}: cannot read the scene file ({exc.strerror})") from exc
    try:
        return Scene.from_json(content)
    except GlassgaugeError as exc:
        raise GlassgaugeError(f"{path}: {exc}") from exc
