"""Acquisition sessions with the simulated rig: capture = simulator, resumption, gates in a session, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import tifffile

from glassgauge.acquire import (
    AcquisitionGateError,
    PositionPlan,
    Rig,
    SessionPlan,
    run_session,
    state_dir_for,
)
from glassgauge.acquire.sim import SimCamera, SimDisplay, SimOperator, SimStage, SimWorld
from glassgauge.camera import Intrinsics
from glassgauge.capture import CaptureSet, Material, read_capture
from glassgauge.cli import EXIT_BAD_INPUT, main
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.simulate import Scene, SensorSpec, builtin_scene, simulate_capture

# The small camera of the pipeline tests: the plate fills much of it, everything decodes.
SMALL_CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)


@cache
def small_scene() -> Scene:
    return replace(
        builtin_scene("plate30"),
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=4,
        seed=3,
    )


@cache
def small_capture() -> CaptureSet:
    return simulate_capture(small_scene())


@cache
def reference_measurement():
    """What ``demo`` computes on the small scene: the in-memory simulated capture, measured."""
    return measure(small_capture(), MeasureParams())


def plan_for(scene: Scene, **kw) -> SessionPlan:
    kw.setdefault("metadata", {"operator": "test"})
    return SessionPlan(
        positions=tuple(PositionPlan(p.name, float(p.stage_mm)) for p in scene.positions),
        n_frames=scene.n_frames,
        board=scene.board,
        material=Material(scene.material.n, scene.material.n_group),
        **kw,
    )


def sim_rig(camera_cls=SimCamera) -> tuple[Rig, SimWorld]:
    world = SimWorld(small_scene(), capture=small_capture())
    return Rig(camera_cls(world), SimDisplay(world), SimStage(world), SimOperator(world)), world


def fixed_clock() -> float:
    return 1.8e9


def run(out: Path, rig: Rig | None = None, plan: SessionPlan | None = None, **kw) -> Path:
    rig = rig or sim_rig()[0]
    return run_session(plan or plan_for(small_scene()), rig, out, clock=fixed_clock, **kw)


def test_sim_session_records_the_simulators_frames_and_truth(tmp_path: Path):
    rig, world = sim_rig()
    out = run(tmp_path / "cap", rig)
    got, want = read_capture(out), small_capture()
    for pa, pb in zip(got.positions, want.positions, strict=True):
        assert pa.name == pb.name and pa.stage_mm == pb.stage_mm
        for cond in ("reference", "object"):
            np.testing.assert_array_equal(pa.conditions[cond].depth_mm, pb.conditions[cond].depth_mm)
            np.testing.assert_array_equal(pa.conditions[cond].ir, pb.conditions[cond].ir)
    assert got.ground_truth is not None
    np.testing.assert_array_equal(got.ground_truth.thickness_mm, want.ground_truth.thickness_mm)
    assert got.metadata["mount"] == want.metadata["mount"]
    acq = got.metadata["acquisition"]
    assert set(acq["steps"]) == {"reference-near", "reference-far", "object-near", "object-far"}
    assert all(g["status"] != "fail" for s in acq["steps"].values() for g in s["gates"])
    assert acq["runs"][0]["preflight"][0]["gate"] == "nir_modulation"
    assert got.metadata["operator"] == "test"
    # The operator was asked once to remove the object and once to insert it.
    prompts = [m for m in rig.operator.log if m.startswith(("Take the object", "Put the object"))]
    assert len(prompts) == 2 and prompts[0].startswith("Take") and world.object_present
    assert not state_dir_for(out).exists()


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _without_runs(manifest: bytes) -> dict:
    data = json.loads(manifest)
    data["metadata"]["acquisition"].pop("runs")
    data["checksums"].pop("manifest.json", None)
    return data


class Interrupt(Exception):
    """Stands for a kill: nothing after it runs."""


@pytest.mark.parametrize("kill_after", [0, 1, 2, 3])
def test_session_survives_a_kill_after_any_step(tmp_path: Path, kill_after: int):
    whole = _files(run(tmp_path / "whole"))
    out = tmp_path / "cap"
    done: list[str] = []

    def kill(step: str) -> None:
        done.append(step)
        if len(done) == kill_after + 1:
            raise Interrupt(step)

    with pytest.raises(Interrupt):
        run(out, on_step=kill)
    assert not out.exists()
    state = json.loads((state_dir_for(out) / "state.json").read_text())
    assert sorted(state["steps"]) == sorted(done)
    resumed = run(out)
    files = _files(resumed)
    assert files.keys() == whole.keys()
    for name in whole:
        if name == "manifest.json":
            assert _without_runs(files[name]) == _without_runs(whole[name])
        else:
            assert files[name] == whole[name], name
    runs = json.loads(files["manifest.json"])["metadata"]["acquisition"]["runs"]
    assert [r["resumed"] for r in runs] == [False, True]
    assert len(runs[1]["steps_pending"]) == 3 - kill_after


class FailingCamera(SimCamera):
    """Fails in the middle of the third step's IR images (a crash during a step)."""

    calls = 0

    def grab_ir(self):
        FailingCamera.calls += 1
        if FailingCamera.calls == 2 + 2 * 38 + 10:
            raise Interrupt("cable pulled")
        return super().grab_ir()


def test_a_crash_inside_a_step_keeps_only_the_finished_steps(tmp_path: Path):
    out = tmp_path / "cap"
    FailingCamera.calls = 0
    rig, _ = sim_rig(FailingCamera)
    with pytest.raises(Interrupt):
        run(out, rig)
    state_dir = state_dir_for(out)
    state = json.loads((state_dir / "state.json").read_text())
    assert sorted(state["steps"]) == ["reference-far", "reference-near"]
    assert sorted(p.name for p in state_dir.iterdir()) == ["reference-far.npz", "reference-near.npz", "state.json"]
    run(out)
    assert read_capture(out).n_positions == 2


def test_resume_refuses_another_plan(tmp_path: Path):
    out = tmp_path / "cap"
    with pytest.raises(Interrupt):
        run(out, on_step=lambda s: (_ for _ in ()).throw(Interrupt(s)))
    with pytest.raises(GlassgaugeError, match="different plan"):
        run(out, plan=plan_for(small_scene(), ir_frames=2))


class SaturatingCamera(SimCamera):
    def grab_ir(self):
        return np.full_like(super().grab_ir(), 65535.0)


def test_a_failed_gate_stops_the_step_and_a_rerun_after_the_fix_resumes(tmp_path: Path):
    out = tmp_path / "cap"
    rig, _ = sim_rig(SaturatingCamera)
    with pytest.raises(AcquisitionGateError) as err:
        run(out, rig)
    # A uniform IR image has no white-black contrast: the NIR check fails first, before any step.
    assert "nir_modulation" in str(err.value) and "does not modulate near-infrared" in str(err.value)
    assert json.loads((state_dir_for(out) / "state.json").read_text())["steps"] == {}
    run(out)
    assert out.is_dir()


def test_gate_policy_record_keeps_going_and_records_the_failure(tmp_path: Path):
    class NoObjectCamera(SimCamera):
        def grab_depth(self):
            self.world.object_present = False
            return super().grab_depth()

        def grab_ir(self):
            self.world.object_present = False
            return super().grab_ir()

    rig, _ = sim_rig(NoObjectCamera)
    out = run(tmp_path / "cap", rig, plan=plan_for(small_scene(), gate_policy="record"))
    steps = read_capture(out).metadata["acquisition"]["steps"]
    gate = next(g for g in steps["object-near"]["gates"] if g["gate"] == "object_present")
    assert gate["status"] == "fail" and "the object is not in view" in gate["message"]


def test_sim_stage_refuses_a_position_the_scene_does_not_have(tmp_path: Path):
    plan = SessionPlan(positions=(PositionPlan("near", 0.0), PositionPlan("mid", 75.0)), n_frames=4,
                       board=small_scene().board)
    with pytest.raises(GlassgaugeError, match=r"stage readings \[0.0, 150.0\]"):
        run(tmp_path / "cap", plan=plan)


def test_session_plan_round_trips_and_rejects_bad_input(tmp_path: Path):
    plan = plan_for(small_scene(), ir_frames=3, stage_direction=-1)
    path = tmp_path / "session.json"
    path.write_text(json.dumps(plan.to_dict()))
    again = SessionPlan.from_file(path)
    assert again.to_dict() == plan.to_dict() and again.fingerprint() == plan.fingerprint()
    with pytest.raises(GlassgaugeError, match="unknown field"):
        SessionPlan.from_dict({"frames": 3})
    with pytest.raises(GlassgaugeError, match="at least 2"):
        SessionPlan(positions=(PositionPlan("a", 0.0),))
    with pytest.raises(GlassgaugeError, match="unique"):
        SessionPlan(positions=(PositionPlan("a", 0.0), PositionPlan("A", 1.0)))
    with pytest.raises(GlassgaugeError, match="letters, digits"):
        SessionPlan(positions=(PositionPlan("a/b", 0.0), PositionPlan("c", 1.0)))
    with pytest.raises(GlassgaugeError, match="n_frames"):
        SessionPlan(n_frames=0)
    with pytest.raises(GlassgaugeError, match="stage_mm"):
        PositionPlan("a", float("nan"))


def test_existing_output_is_refused(tmp_path: Path):
    out = tmp_path / "cap"
    out.mkdir()
    with pytest.raises(GlassgaugeError, match="exists"):
        run(out)
    assert list(out.iterdir()) == []


def test_calibrated_intrinsics_replace_the_cameras_and_must_fit(tmp_path: Path):
    better = replace(SMALL_CAMERA, fx=151.0, fy=151.0)
    cap = read_capture(run(tmp_path / "cap", intrinsics=better))
    assert cap.sensor.intrinsics == better
    with pytest.raises(GlassgaugeError, match="calibrated intrinsics are for 64 x 53"):
        run(tmp_path / "cap2", intrinsics=replace(SMALL_CAMERA, width=64, height=53, cx=31.5, cy=26.0))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "glassgauge", *args], capture_output=True, text=True, timeout=600)


def test_cli_acquire_sim_then_measure_gives_the_demo_result(tmp_path: Path, capsys):
    scene_file = tmp_path / "small.json"
    scene_file.write_text(small_scene().to_json())
    out = tmp_path / "cap"
    # The installed command, unattended, in a subprocess (exit code and all).
    proc = _cli("acquire", "--device", "sim", "--scene", str(scene_file), "--out", str(out), "--quiet",
                "--operator", "ci", "--notes", "unattended")
    assert proc.returncode == 0, proc.stderr
    meas = tmp_path / "meas"
    assert main(["measure", str(out), "--out", str(meas), "--quiet"]) == 0, capsys.readouterr().err
    # The same thickness map, to the bit, as measuring the simulated capture in memory (the demo's path).
    ref = reference_measurement()
    got = tifffile.imread(meas / "thickness.tiff")
    np.testing.assert_array_equal(got, np.where(ref.valid, ref.thickness_mm, np.nan).astype(got.dtype))
    summary = json.loads((meas / "summary.json").read_text())
    truth = small_capture().ground_truth
    err = (ref.thickness_mm - truth.thickness_mm)[ref.valid]
    assert summary["thickness_rmse_mm"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-6)
    assert summary["thickness_rmse_mm"] < 0.5
    meta = read_capture(out).metadata
    assert meta["operator"] == "ci" and meta["notes"] == "unattended"
    # Rerunning into the finished capture is refused with the bad-input code.
    proc = _cli("acquire", "--device", "sim", "--scene", str(scene_file), "--out", str(out), "--quiet")
    assert proc.returncode == 2 and "exists" in proc.stderr


def test_cli_acquire_reports_a_gate_failure_with_its_message(tmp_path: Path, capsys):
    # At 128 x 106 the default 7-bit board's finest stripes are not resolved: the decode gate says so.
    code = main(["acquire", "--device", "sim", "--scene", "plate30", "--downsample", "4", "--frames", "2",
                 "--out", str(tmp_path / "cap"), "--quiet"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT
    assert "decode_fraction" in err and "use a board with fewer bits" in err
    assert state_dir_for(tmp_path / "cap").is_dir() and not (tmp_path / "cap").exists()


@pytest.mark.parametrize(("device", "module"), [("k4a", "pyk4a"), ("kinect2", "pylibfreenect2")])
def test_cli_real_devices_without_their_sdk_say_what_to_install(tmp_path: Path, capsys, device, module):
    try:
        __import__(module)
    except ImportError:
        pass
    else:  # pragma: no cover - a machine with the SDK
        pytest.skip(f"{module} is installed")
    code = main(["acquire", "--device", device, "--display", "sheets", "--out", str(tmp_path / device)])
    assert code == EXIT_BAD_INPUT
    assert f"pip install 'glassgauge[{device}]'" in capsys.readouterr().err


def test_warm_up_check_refuses_a_drifting_sensor_and_passes_a_settled_one(tmp_path: Path):
    from glassgauge.acquire import DepthFrame, WarmupPlan

    now = [0.0]

    def sleep(seconds: float) -> None:
        now[0] += seconds

    class DriftingCamera(SimCamera):
        rate_mm_per_s = 0.3 / 60.0  # 0.3 mm/min, a sensor minutes after power-on

        def grab_depth(self):
            f = super().grab_depth()
            valid = f.depth_mm > 0
            depth = np.where(valid, f.depth_mm + np.float32(self.rate_mm_per_s * now[0]), 0.0).astype(np.float32)
            return DepthFrame(depth, now[0])

    plan = plan_for(small_scene(), warmup=WarmupPlan(frames=5, interval_s=60.0))
    rig, _ = sim_rig(DriftingCamera)
    with pytest.raises(AcquisitionGateError, match="40-50 minutes"):
        run_session(plan, rig, tmp_path / "cap", clock=fixed_clock, sleep=sleep)
    assert now[0] == 240.0  # four waits of a minute between five frames
    DriftingCamera.rate_mm_per_s = 0.0
    now[0] = 0.0
    out = run_session(plan, sim_rig(DriftingCamera)[0], tmp_path / "cap", clock=fixed_clock, sleep=sleep)
    pre = read_capture(out).metadata["acquisition"]["runs"][-1]["preflight"]
    assert [g["gate"] for g in pre] == ["nir_modulation", "depth_drift"] and pre[1]["status"] == "pass"


def test_cli_session_file_drives_the_sim(tmp_path: Path, capsys):
    scene_file = tmp_path / "small.json"
    scene_file.write_text(small_scene().to_json())
    plan = plan_for(small_scene(), metadata={"object": "plate from the session file"})
    session = tmp_path / "plan.json"
    session.write_text(json.dumps(plan.to_dict()))
    out = tmp_path / "cap"
    code = main(["acquire", "--device", "sim", "--scene", str(scene_file), "--session", str(session),
                 "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert read_capture(out).metadata["object"] == "plate from the session file"


def test_cli_refuses_unattended_runs_that_need_a_person(tmp_path: Path, capsys):
    code = main(["acquire", "--device", "kinect2", "--yes", "--out", str(tmp_path / "x")])
    assert code == EXIT_BAD_INPUT and "--yes needs a stage that moves by itself" in capsys.readouterr().err
    code = main(["acquire", "--device", "k4a", "--stage", "gcode", "--out", str(tmp_path / "x")])
    assert code == EXIT_BAD_INPUT and "needs --port" in capsys.readouterr().err


def test_cli_acquire_records_the_front_distance_and_the_stage_accuracy(tmp_path: Path, capsys):
    scene_file = tmp_path / "small.json"
    scene_file.write_text(small_scene().to_json())
    base = ["acquire", "--device", "sim", "--scene", str(scene_file), "--quiet"]
    for bad, option in ((["--front-distance-mm", "-1"], "--front-distance-mm"),
                        (["--front-distance-std-mm", "5"], "--front-distance-mm too"),
                        (["--stage-std-mm", "nan"], "--stage-std-mm")):
        code = main([*base, "--out", str(tmp_path / "bad"), *bad])
        assert code == EXIT_BAD_INPUT and option in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()
    out = tmp_path / "cap"
    code = main([*base, "--out", str(out), "--front-distance-mm", "652", "--front-distance-std-mm", "20",
                 "--stage-std-mm", "0.3"])
    assert code == 0, capsys.readouterr().err
    meta = read_capture(out).metadata
    assert (meta["front_distance_mm"], meta["front_distance_std_mm"], meta["stage_std_mm"]) == (652.0, 20.0, 0.3)
