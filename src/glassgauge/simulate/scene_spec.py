"""A simulation scene: everything a simulated capture session depends on, as data.

A :class:`Scene` is a frozen dataclass with a plain-JSON form
(:meth:`Scene.to_dict`, :meth:`Scene.from_dict`, :meth:`Scene.to_json`):
sensor, object and its pose, material, mount, markers, board patterns and
positions, radiometry, noise settings, sensor errors, number of depth frames
and seed (the parts: :mod:`glassgauge.simulate.specs`,
:mod:`glassgauge.simulate.objects`). All positions are in the camera frame
(camera at the origin, emitter co-located), mm.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.simulate._fields import from_json_object, int_at_least
from glassgauge.simulate.mount import MarkerSpec, MountSpec
from glassgauge.simulate.objects import GlassObject, PlateObject, object_from_dict
from glassgauge.simulate.sensor_errors import SensorErrors
from glassgauge.simulate.specs import BoardPlacement, MaterialSpec, NoiseSpec, Radiometry, SensorSpec

__all__ = ["Scene"]

#: A JSON object (module-level: inside :class:`Scene` the name ``object`` is a field).
_JSONObject = dict[str, object]


def _default_positions() -> tuple[BoardPlacement, ...]:
    return (
        BoardPlacement("near", 850.0, stage_mm=0.0),
        BoardPlacement("far", 1000.0, stage_mm=150.0),
    )


def _positions_from_list(value: object) -> tuple[BoardPlacement, ...]:
    if not isinstance(value, list):
        raise GlassgaugeError(f"scene.positions: expected a list of board positions, got {type(value).__name__}")
    return tuple(BoardPlacement.from_dict(p) for p in value)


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
        object.__setattr__(self, "n_frames", int_at_least(self.n_frames, "scene.n_frames", 1))
        object.__setattr__(self, "seed", int_at_least(self.seed, "scene.seed", 0))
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

    def to_dict(self) -> _JSONObject:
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
    def from_dict(cls, data: _JSONObject) -> Scene:
        """Build a scene from :meth:`to_dict` output (missing fields take defaults)."""
        parsers: dict[str, Callable[..., object]] = {
            "object": lambda v: None if v is None else object_from_dict(v),
            "material": MaterialSpec.from_dict,
            "mount": MountSpec.from_dict,
            "markers": MarkerSpec.from_dict,
            "board": BoardPatternSpec.from_dict,
            "positions": _positions_from_list,
            "sensor": SensorSpec.from_dict,
            "radiometry": Radiometry.from_dict,
            "noise": NoiseSpec.from_dict,
            "sensor_errors": SensorErrors.from_dict,
        }
        return from_json_object(cls, data, "scene", parsers)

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
