"""A guided, resumable acquisition session that ends in a capture set (format v1).

A :class:`SessionPlan` says what to record: the board positions (name and
stage reading), the frames per condition, the board's patterns, the
material and free-form metadata. :func:`run_session` records it with a
:class:`Rig` (camera, display, stage, operator) in this order, which moves the
object only once::

    reference at every position (object out), then object at every position (object in)

Each step moves the stage, asks the operator to insert or remove the object,
shows the depth pattern and grabs ``n_frames`` depth frames, then shows every
pattern and grabs ``ir_frames`` IR images of it (averaged), runs the quality
gates (:mod:`glassgauge.acquire.gates`) and, when none failed, saves the step.

**Resumable.** Steps are saved in a state directory next to the output,
``.<out>.acquire/``: every step file and the state file are written to a
temporary name, flushed and renamed, so a crash leaves either the old or the
new state. A rerun with the same plan and camera loads the saved steps and
records only the missing ones; the capture it writes holds the same images
as an uninterrupted run (the saved steps are the same bytes; a simulated
camera renders the others the same). Only at the end is the capture written
(:func:`glassgauge.capture.write_capture`, atomic) and the state directory,
which the session created, removed. Nothing is ever written under the final
name before it is complete.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from glassgauge import __version__
from glassgauge.acquire import gates as G
from glassgauge.acquire.device import Camera
from glassgauge.acquire.display import Display
from glassgauge.acquire.operator import Action, Operator
from glassgauge.acquire.plan import PositionPlan, SessionPlan, WarmupPlan, step_id
from glassgauge.acquire.stage import Stage
from glassgauge.acquire.state import STATE_FORMAT, STATE_VERSION, SessionState, Step, utc
from glassgauge.camera import Intrinsics
from glassgauge.capture import BoardPosition, CaptureSet, Condition, SensorInfo, write_capture
from glassgauge.errors import GlassgaugeError

__all__ = [
    "STATE_FORMAT",
    "STATE_VERSION",
    "AcquisitionGateError",
    "PositionPlan",
    "Rig",
    "SessionPlan",
    "WarmupPlan",
    "run_session",
    "state_dir_for",
]

class AcquisitionGateError(GlassgaugeError):
    """A quality gate failed; ``results`` holds every gate of the step."""

    def __init__(self, step: str, results: Sequence[G.GateResult]) -> None:
        self.step = step
        self.results = list(results)
        failed = [r for r in results if r.failed]
        lines = "\n".join(f"  - {r.gate}: {r.message}" for r in failed)
        super().__init__(
            f"step {step!r}: {len(failed)} quality gate(s) failed; nothing of this step was kept, "
            f"fix the cause and rerun the same command (it resumes here):\n{lines}"
        )


@dataclass
class Rig:
    """What the session drives: camera, display, stage and operator."""

    camera: Camera
    display: Display
    stage: Stage
    operator: Operator


def state_dir_for(out: str | os.PathLike[str]) -> Path:
    """The state directory of a session writing ``out``: ``.<name>.acquire`` beside it."""
    p = Path(out).absolute()
    return p.parent / f".{p.name}.acquire"


def run_session(
    plan: SessionPlan,
    rig: Rig,
    out: str | os.PathLike[str],
    *,
    intrinsics: Intrinsics | None = None,
    overwrite: bool = False,
    clock: Callable[[], float] = time.time,
    sleep: Callable[[float], None] = time.sleep,
    on_step: Callable[[str], None] | None = None,
    created_by: str = f"glassgauge {__version__} acquire",
) -> Path:
    """Record ``plan`` with ``rig`` and write the capture set to ``out``; resumes a saved state.

    Parameters
    ----------
    plan : SessionPlan
        What to record.
    rig : Rig
        Camera (opened and closed here), display, stage and operator.
    out : path
        Capture directory to write; must not exist unless ``overwrite``.
    intrinsics : Intrinsics, optional
        Calibrated intrinsics (``glassgauge calibrate-camera``) that replace
        the camera's; their size must be the camera's.
    overwrite : bool
        Replace an existing capture at ``out`` at the end.
    clock, sleep : callable
        Wall clock (s) for the metadata's times and the warm-up wait (tests pass fakes).
    on_step : callable, optional
        Called with the step id after each step is saved.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    AcquisitionGateError
        A quality gate failed (policy ``"stop"``); the steps saved so far stay.
    GlassgaugeError
        Bad plan, a state of another plan or camera, a device error.
    """
    target = Path(out)
    if target.exists() and not overwrite:
        raise GlassgaugeError(f"--out: {target} exists; choose a new directory or pass --overwrite")
    state_dir = state_dir_for(target)
    cam = rig.camera
    cam.open()
    try:
        sensor = cam.sensor_info()
        if intrinsics is not None:
            if intrinsics.shape != sensor.shape:
                raise GlassgaugeError(
                    f"intrinsics: the calibrated intrinsics are for {intrinsics.width} x {intrinsics.height} images, "
                    f"the camera gives {sensor.shape[1]} x {sensor.shape[0]}"
                )
            sensor = replace(sensor, intrinsics=intrinsics)
        device = cam.device_metadata()
        state = SessionState(state_dir, plan)
        resumed = state.load_or_create(sensor, device, clock())
        pending = [(c, p) for c, p in plan.steps if not state.done(step_id(c, p))]
        run: dict[str, Any] = {"started_utc": utc(clock()), "resumed": resumed,
                               "steps_pending": [step_id(c, p) for c, p in pending], "preflight": []}
        state.data["runs"].append(run)
        state.save()
        if resumed:
            rig.operator.notify(f"resuming the session in {state_dir}: {len(pending)} of {len(plan.steps)} steps left")
        session = _Session(plan, rig, sensor, state, clock, sleep)
        for k, (cond, pos) in enumerate(pending):
            session.prepare(cond, pos)
            if k == 0:
                run["preflight"] = [r.to_dict() for r in session.preflight(step_id(cond, pos))]
                state.save()
            session.record(cond, pos)
            if on_step is not None:
                on_step(step_id(cond, pos))
        capture = session.assemble(created_by)
    finally:
        cam.close()
    write_capture(capture, target, overwrite=overwrite)
    shutil.rmtree(state_dir, ignore_errors=True)
    rig.operator.notify(f"wrote {target}")
    return target


class _Session:
    def __init__(
        self,
        plan: SessionPlan,
        rig: Rig,
        sensor: SensorInfo,
        state: SessionState,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
    ) -> None:
        self.plan = plan
        self.rig = rig
        self.sensor = sensor
        self.state = state
        self.clock = clock
        self.sleep = sleep
        self.object_in: bool | None = None  # unknown until the operator was asked
        self.reading_mm: float | None = None

    def prepare(self, cond: str, pos: PositionPlan) -> None:
        """Stage to the position, object in or out as the condition needs."""
        want = cond == "object"
        if self.object_in is not want:
            if want:
                self.rig.operator.request(Action(
                    "insert_object",
                    "Put the object (with its holder) between the camera and the board, inside the board's "
                    "outline; do not touch the board or the camera.",
                ))
            else:
                self.rig.operator.request(Action(
                    "remove_object",
                    "Take the object and its holder out of the camera's view; leave the board alone in view.",
                ))
            self.object_in = want
        self.reading_mm = float(self.rig.stage.move_to(pos.stage_mm))
        self.rig.operator.notify(f"{cond} at {pos.name} (stage {self.reading_mm:g} mm)")

    def _ir(self, pattern: str) -> np.ndarray:
        self.rig.display.show(pattern)
        imgs = [np.asarray(self.rig.camera.grab_ir(), dtype=np.float64) for _ in range(self.plan.ir_frames)]
        if len(imgs) == 1:
            return imgs[0].astype(np.float32)
        return np.mean(imgs, axis=0).astype(np.float32)

    def preflight(self, step_id: str) -> list[G.GateResult]:
        """NIR modulation first, then the warm-up drift, in the state of the first pending step."""
        p = self.plan
        results = [G.nir_modulation(self._ir("white"), self._ir("black"), p.gates)]
        if p.warmup.frames:
            self.rig.display.show(p.depth_pattern)
            depths, times = [], []
            for k in range(p.warmup.frames):
                if k:
                    self.sleep(p.warmup.interval_s)
                f = self.rig.camera.grab_depth()
                depths.append(f.depth_mm)
                times.append(f.timestamp_s)
            white, black = self._ir("white"), self._ir("black")
            mask = G.board_mask(white, black, p.gates)
            results.append(G.depth_drift(G.median_depths(np.stack(depths), mask), np.asarray(times), p.gates))
        for r in results:
            self.rig.operator.notify(f"  [{r.status}] {r.gate}: {r.message}")
        self._judge(f"preflight of {step_id}", results)
        return results

    def _judge(self, step_id: str, results: list[G.GateResult]) -> None:
        if self.plan.gate_policy == "stop" and any(r.failed for r in results):
            raise AcquisitionGateError(step_id, results)

    def record(self, cond: str, pos: PositionPlan) -> None:
        p = self.plan
        sid = step_id(cond, pos)
        started = self.clock()
        self.rig.display.show(p.depth_pattern)
        frames = [self.rig.camera.grab_depth() for _ in range(p.n_frames)]
        depth = np.stack([np.asarray(f.depth_mm, dtype=np.float32) for f in frames])
        times = np.asarray([f.timestamp_s for f in frames], dtype=np.float64)
        ir = np.stack([self._ir(name) for name in p.board.pattern_names()])
        if depth.shape[1:] != self.sensor.shape or ir.shape[1:] != self.sensor.shape:
            raise GlassgaugeError(
                f"step {sid}: the camera gave {depth.shape[1:]} depth and {ir.shape[1:]} IR images, its "
                f"intrinsics say {self.sensor.shape}"
            )
        assert self.reading_mm is not None  # prepare() ran
        step = Step(depth, times, ir, self.reading_mm)
        results = self._gates(cond, pos, step)
        for r in results:
            self.rig.operator.notify(f"  [{r.status}] {r.gate}: {r.message}")
        self._judge(sid, results)
        record = {"recorded_utc": utc(started), "stage_reading_mm": self.reading_mm,
                  "device_status": self.rig.camera.status(), "gates": [r.to_dict() for r in results]}
        self.state.put(sid, step, record)

    def _gates(self, cond: str, pos: PositionPlan, step: Step) -> list[G.GateResult]:
        p, g = self.plan, self.plan.gates
        names = p.board.pattern_names()
        white, black = step.ir[names.index("white")], step.ir[names.index("black")]
        mask = G.board_mask(white, black, g)
        ref = cond == "reference"
        sat_level = self.rig.camera.ir_saturation
        results = [
            G.saturation(white, mask, sat_level, g),
            G.pattern_contrast(step.ir, p.board, mask, g),
            G.depth_validity(step.depth_mm, mask, g.min_depth_valid if ref else g.min_depth_valid_object),
            G.decode_fraction(step.ir, p.board, mask, g.min_decoded if ref else g.min_decoded_object, sat_level),
            G.depth_drift(G.median_depths(step.depth_mm, mask), step.times_s, g),
        ]
        intr, conv = self.sensor.intrinsics, self.sensor.depth_convention
        if ref:
            plane = G.board_plane(step.depth_mm, mask, intr, conv, g)
            results.append(G.board_flat(plane, g, reference=True))
            first = p.positions[0]
            if pos != first:
                base = self.state.get(step_id("reference", first))
                bw, bb = base.ir[names.index("white")], base.ir[names.index("black")]
                base_plane = G.board_plane(base.depth_mm, G.board_mask(bw, bb, g), intr, conv, g)
                declared = p.stage_direction * (step.stage_reading_mm - base.stage_reading_mm)
                results.append(G.board_moved(base_plane, plane, declared, g))
        else:
            base = self.state.get(step_id("reference", pos))
            bw, bb = base.ir[names.index("white")], base.ir[names.index("black")]
            results.append(G.object_present(base.depth_mm, step.depth_mm, bw, white, G.board_mask(bw, bb, g), g))
        return results

    def assemble(self, created_by: str) -> CaptureSet:
        p = self.plan
        positions = []
        steps_meta: dict[str, Any] = {}
        for pos in p.positions:
            conds = {}
            readings = []
            for cond in ("reference", "object"):
                sid = step_id(cond, pos)
                step = self.state.get(sid)
                conds[cond] = Condition(step.depth_mm, step.ir)
                readings.append(step.stage_reading_mm)
                steps_meta[sid] = self.state.data["steps"][sid]
            positions.append(BoardPosition(pos.name, readings[0], conds["reference"], conds["object"]))
        cam = self.rig.camera
        truth = cam.ground_truth([pos.name for pos in p.positions])
        extra = getattr(cam, "capture_metadata", None)
        metadata: dict[str, Any] = dict(extra()) if callable(extra) else {}
        metadata.update(p.metadata)
        metadata["acquisition"] = {
            "created_by": created_by,
            "device": self.state.data["device"],
            "started_utc": self.state.data["started_utc"],
            "plan": self.state.data["plan"],
            "steps": {k: {kk: vv for kk, vv in v.items() if kk not in ("file", "checksum")}
                      for k, v in steps_meta.items()},
            "runs": self.state.data["runs"],
        }
        return CaptureSet(self.sensor, p.material, p.board, positions, truth, metadata)
