"""The project's simulator as an acquisition rig: camera, display, stage and object.

:class:`SimWorld` holds what the simulated camera looks at: the board's
position (set by :class:`SimStage`), the pattern it shows (set by
:class:`SimDisplay`) and whether the object is in place (set by the operator's
answers to the session's prompts, :class:`SimOperator`). :class:`SimCamera`
grabs what the camera would see in that state.

The world runs :func:`glassgauge.simulate.simulate_capture` once, for the
whole scene, on the first grab, and serves every grab from it: depth frame
``k`` of a state (position, condition) is the simulator's frame ``k mod N``
(``N = scene.n_frames``), counted from the moment the state was entered, and
the IR image of a pattern is the simulator's image of that pattern; frame
timestamps count the frames of the state at 30 Hz. A
session that records the scene's positions in its order therefore gets
exactly the frames of ``glassgauge simulate`` with the same seed, whatever
order it records them in and however often it is interrupted and resumed,
and the simulator's ground truth belongs to it. Depth is simulated only under
the scene's ``depth_pattern`` (``"white"``); the board can only be at the
scene's positions (their ``stage_mm`` readings).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from glassgauge.acquire.device import F32, Camera, DepthFrame
from glassgauge.acquire.display import Display
from glassgauge.acquire.operator import Action, Operator
from glassgauge.acquire.stage import Stage
from glassgauge.capture import CaptureSet, GroundTruth, SensorInfo
from glassgauge.errors import GlassgaugeError
from glassgauge.simulate import Scene, simulate_capture

__all__ = ["SimCamera", "SimDisplay", "SimOperator", "SimStage", "SimWorld"]

#: Frame rate of the simulated camera's timestamps (Kinect v2), frames per second.
SIM_FPS = 30.0


class SimWorld:
    """State of the simulated rig.

    Parameters
    ----------
    scene : Scene
        The simulated scene; its positions must all have a ``stage_mm``.
    seed : int, optional
        Noise seed; default ``scene.seed``.
    capture : CaptureSet, optional
        ``simulate_capture(scene, seed=seed)`` computed before (shared between
        worlds of one scene, e.g. a session and its resumption in a test).
    """

    def __init__(self, scene: Scene, seed: int | None = None, capture: CaptureSet | None = None) -> None:
        if not isinstance(scene, Scene):
            raise GlassgaugeError(f"scene: expected a glassgauge.simulate.Scene, got {type(scene).__name__}")
        if any(p.stage_mm is None for p in scene.positions):
            raise GlassgaugeError(f"scene {scene.name!r}: every board position needs a stage_mm to be driven")
        self.scene = scene
        self.seed = scene.seed if seed is None else int(seed)
        if capture is not None and (
            not isinstance(capture, CaptureSet)
            or [p.name for p in capture.positions] != [p.name for p in scene.positions]
            or capture.shape != scene.sensor.camera.shape
        ):
            raise GlassgaugeError("capture: expected the simulated capture of this scene (same positions and size)")
        self._capture: CaptureSet | None = capture
        self.position = 0
        self.object_present = False
        self.pattern = scene.depth_pattern
        self._state_grabs = 0
        self.frames_grabbed = 0

    @property
    def stage_readings_mm(self) -> list[float]:
        """``stage_mm`` of the scene's positions, in order."""
        return [float(p.stage_mm) for p in self.scene.positions if p.stage_mm is not None]

    def capture(self) -> CaptureSet:
        """The simulated session (computed once)."""
        if self._capture is None:
            self._capture = simulate_capture(self.scene, seed=self.seed)
        return self._capture

    def _enter(self) -> None:
        self._state_grabs = 0

    def move_board(self, stage_mm: float) -> float:
        """Put the board at the scene position with this stage reading; returns the reading."""
        readings = self.stage_readings_mm
        hits = [i for i, r in enumerate(readings) if abs(r - stage_mm) <= 1e-6]
        if not hits:
            raise GlassgaugeError(
                f"stage_mm: the simulated scene {self.scene.name!r} has board positions only at "
                f"stage readings {readings} mm, got {stage_mm}"
            )
        if hits[0] != self.position:
            self.position = hits[0]
            self._enter()
        return readings[hits[0]]

    def set_object(self, present: bool) -> None:
        """Put the object (and its mount) in place or take it away."""
        if present != self.object_present:
            self.object_present = present
            self._enter()

    def show(self, pattern: str) -> None:
        """Make the board show ``pattern``."""
        if pattern not in self.scene.board.pattern_names():
            raise GlassgaugeError(f"pattern: expected one of the board's patterns, got {pattern!r}")
        if pattern != self.pattern:
            self.pattern = pattern
            self._enter()

    def _condition(self) -> Any:
        pos = self.capture().positions[self.position]
        return pos.object if self.object_present else pos.reference

    def depth(self) -> DepthFrame:
        if self.pattern != self.scene.depth_pattern:
            raise GlassgaugeError(
                f"the simulated camera renders depth only while the board shows {self.scene.depth_pattern!r} "
                f"(it shows {self.pattern!r})"
            )
        cond = self._condition()
        frame = cond.depth_mm[self._state_grabs % cond.n_frames].copy()
        stamp = self._state_grabs / SIM_FPS
        self._state_grabs += 1
        self.frames_grabbed += 1
        return DepthFrame(frame, stamp)

    def ir(self) -> F32:
        cond = self._condition()
        self.frames_grabbed += 1
        return np.asarray(cond.ir[self.scene.board.pattern_names().index(self.pattern)].copy())


class SimCamera(Camera):
    """The simulated Kinect v2 of a :class:`SimWorld`."""

    name = "simulated_kinect_v2"

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._open = False
        self.ir_saturation = 65535.0

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def _check_open(self) -> None:
        if not self._open:
            raise GlassgaugeError("simulated camera: open() it before grabbing")

    def sensor_info(self) -> SensorInfo:
        return self.world.capture().sensor

    def grab_depth(self) -> DepthFrame:
        self._check_open()
        return self.world.depth()

    def grab_ir(self) -> F32:
        self._check_open()
        return self.world.ir()

    def device_metadata(self) -> dict[str, object]:
        return {"serial": f"sim-{self.world.scene.name}-seed{self.world.seed}", "firmware": "glassgauge.simulate"}

    def capture_metadata(self) -> dict[str, object]:
        """The simulator's metadata of the scene (mount, noise, scene), for the capture's ``metadata``."""
        return dict(self.world.capture().metadata)

    def ground_truth(self, positions: list[str]) -> GroundTruth | None:
        """The simulator's ground truth when the session recorded exactly the scene's positions in order."""
        names = [p.name for p in self.world.scene.positions]
        return self.world.capture().ground_truth if list(positions) == names else None


class SimDisplay(Display):
    """The board of a :class:`SimWorld` as a pattern display (no settle time)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def show(self, pattern: str) -> None:
        """Show ``pattern`` on the simulated board."""
        self.world.show(pattern)

    def close(self) -> None:
        """Nothing to release."""


class SimStage(Stage):
    """The translation stage of a :class:`SimWorld`."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def move_to(self, stage_mm: float) -> float:
        """Move the board; returns the stage reading."""
        return self.world.move_board(stage_mm)

    def close(self) -> None:
        """Nothing to release."""


class SimOperator(Operator):
    """An operator who does at once what the session asks: the object goes in or out of the world."""

    def __init__(self, world: SimWorld, log: list[str] | None = None) -> None:
        self.world = world
        self.log: list[str] = [] if log is None else log

    def request(self, action: Action) -> None:
        self.log.append(action.message)
        if action.kind == "insert_object":
            self.world.set_object(True)
        elif action.kind == "remove_object":
            self.world.set_object(False)

    def read_number(self, message: str) -> float:
        raise GlassgaugeError(f"the simulated operator cannot type a reading ({message}); use the simulated stage")

    def notify(self, message: str) -> None:
        self.log.append(message)
