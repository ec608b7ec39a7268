"""Sensor-error corrections from the capture itself, and the uncertainty budget."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from glassgauge.camera import Intrinsics
from glassgauge.capture import CaptureSet
from glassgauge.errors import GlassgaugeError
from glassgauge.metrics import coverage, thickness_error_stats
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.reconstruct.corrections import (
    DEFAULT_STAGE_STD_MM,
    CorrectionParams,
    correct_capture,
    direct_board_mask,
    fit_difference_plane,
    stage_std_mm,
)
from glassgauge.reconstruct.depth_curve import DepthCurve
from glassgauge.reconstruct.recordings import RecordingPaths
from glassgauge.reconstruct.stage_readings import DEFAULT_STAGE_TURN_MRAD, reference_planes
from glassgauge.report.summary import summarize
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture
from glassgauge.simulate.sensor_errors import SensorErrors, recording_times_s

SMALL_CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)
DRIFT = SensorErrors(drift_mm=3.0, drift_time_constant_s=240.0, start_s=60.0, interval_s=300.0)
OFF = CorrectionParams(drift=False, stage=False, amplitude=False, multipath=False, reference_residual=False)
IDEAL = SensorErrors()


@cache
def small_capture(errors: SensorErrors = IDEAL, wiggle_mm: float = 0.0) -> CaptureSet:
    scene = replace(
        builtin_scene("plate30"),
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=5,
        sensor_errors=errors,
    )
    if wiggle_mm:
        scene = replace(scene, noise=replace(scene.noise, wiggle_amplitude_mm=wiggle_mm, wiggle_period_mm=625.0))
    return simulate_capture(scene, seed=3)


def stats(capture: CaptureSet, params: MeasureParams) -> tuple[dict[str, float], float, object]:
    m = measure(capture, params)
    truth = capture.ground_truth
    assert truth is not None
    region = np.asarray(truth.masks["object"], bool) & m.valid
    st = thickness_error_stats(m.thickness_mm, truth.thickness_mm, region)
    cov = coverage(m.thickness_mm, truth.thickness_mm, m.uncertainty_mm, 0.95, mask=region)
    return st, cov, m


def test_fit_difference_plane_recovers_a_plane_with_outliers():
    rng = np.random.default_rng(0)
    y, x = np.mgrid[-0.5:0.5:60j, -0.6:0.6:70j]
    diff = 1.2 + 0.4 * x - 0.3 * y + rng.normal(0, 0.01, x.shape)
    diff[20:40, 20:40] += 8.0  # the object's excess path
    coef, cov, inl, count = fit_difference_plane(diff, np.ones(x.shape, bool), x, y)
    assert coef == pytest.approx([1.2, 0.4, -0.3], abs=3e-3)
    assert not inl[25:35, 25:35].any() and count > 3000
    assert np.sqrt(cov[0, 0]) < 1e-3


def test_direct_board_mask_follows_the_ir_ratio():
    ir_ref = np.full((20, 20), 1000.0)
    ir_obj = ir_ref.copy()
    ir_obj[5:15, 5:15] *= 0.85  # seen through glass
    path = np.full((20, 20), 900.0)
    mask = direct_board_mask(ir_obj, ir_ref, path, path, erode_px=1)
    assert not mask[4:16, 4:16].any() and mask[1, 1] and mask[18, 10]


def test_drift_correction_removes_the_drift_and_the_stage_offset_matches():
    ideal, _, _ = stats(small_capture(), MeasureParams())
    off, cov_off, m_off = stats(small_capture(DRIFT), MeasureParams(corrections=OFF))
    on, _, m_on = stats(small_capture(DRIFT), MeasureParams())
    effect_off = abs(off["bias_mm"] - ideal["bias_mm"])
    effect_on = abs(on["bias_mm"] - ideal["bias_mm"])
    assert effect_off > 2.0  # about 2 x the 1.67 mm drift between the position-1 recordings
    assert effect_on < 0.1 * effect_off
    assert on["rmse_mm"] < ideal["rmse_mm"] + 0.05
    # Honest before correction: the measured drift is in the uncertainty.
    assert cov_off > 0.9 and m_off.uncertainty_budget["drift"] > 2.0
    assert m_on.uncertainty_budget["drift"] < 0.05
    times = recording_times_s(DRIFT, 2)
    warm = [1 - math.exp(-t / 240.0) for t in times.ravel()]
    report = m_on.sensor_corrections
    assert report["drift_at_object_mm"]["near"] == pytest.approx(3.0 * (warm[1] - warm[0]), abs=0.03)
    # The far reference drifted 3 (warm[2] - warm[0]) mm of path: its plane by about that times cos.
    assert report["stage_offset_mm"]["far"] == pytest.approx(3.0 * (warm[2] - warm[0]), rel=0.05)
    applied = report["applied"]
    assert applied["drift"] and applied["stage"] and applied["reference_residual"]
    assert not applied["depth_curve"] and not applied["amplitude"]


def test_budget_in_summary_and_ideal_capture_barely_changed():
    capture = small_capture()
    _, report = correct_capture(capture)
    assert abs(report.stage_offset_mm["far"]) < 0.05
    assert abs(report.drift_at_object_mm["near"]) < 0.02
    m = measure(capture, MeasureParams())
    s = summarize(m)
    budget = s["uncertainty_budget"]
    assert {"depth_noise", "decoding", "position", "drift", "stage", "combined"} <= set(budget)
    terms = [v for k, v in budget.items() if k != "combined"]
    assert budget["combined"] == pytest.approx(math.sqrt(sum(v * v for v in terms)), rel=1e-9)
    assert budget["depth_noise"] > budget["drift"]


def test_a_drift_tilt_between_the_references_is_no_turn_of_the_board():
    """The stage translates the board: a drift that tilts across the image must not turn the far plane."""
    tilted = replace(DRIFT, drift_tilt_mm=0.5)
    _, report = correct_capture(small_capture(tilted))
    times = recording_times_s(tilted, 2)
    warm = [1 - math.exp(-t / 240.0) for t in times.ravel()]
    # Before: the far plane turned by the tilt's change between the references over the board's distance.
    turn = 1e3 * 0.5 * (warm[2] - warm[0]) / 1150.0
    assert report.stage_turn_mrad["far"] == pytest.approx(turn, rel=0.35)
    # After: the corrected references are parallel (to the plane fits' noise: 0.05 mrad on the ideal
    # capture) and the stage's separation apart.
    work = RecordingPaths(correct_capture(small_capture(tilted))[0])
    (n1, c1, _), (nk, ck, _) = reference_planes(work)
    assert 1e3 * math.acos(min(1.0, float(n1 @ nk))) < 0.25 * turn
    stages = [p.stage_mm or 0.0 for p in small_capture(tilted).positions]
    assert ck - c1 == pytest.approx(abs(stages[-1] - stages[0]), abs=0.02)
    # The stated stage term holds a real turn of the stage (the data cannot tell it from a drift).
    assert report.stage_sigma_mm > 1e-3 * DEFAULT_STAGE_TURN_MRAD * 100.0


def test_the_drift_is_measured_where_the_curve_cancels():
    """With wiggling and its curve the drift plane is the recordings' offset itself, not that times 1 - w'."""
    def drift(amp: float) -> float:
        true = np.arange(400.0, 2200.0, 1.0)
        wiggle = amp * np.sin(2 * np.pi * true / 625.0)
        curve = DepthCurve(true + wiggle, wiggle, 0.0, "exact", 7.5) if amp else None
        _, report = correct_capture(small_capture(DRIFT, amp), CorrectionParams(depth_curve=curve))
        return report.drift_at_object_mm["near"]

    # Same noise draw: the exact curve leaves the drift as without wiggling (fitted to the corrected paths,
    # where the board's w' is about -0.015 to -0.02, it read 0.032 mm high).
    assert drift(2.0) == pytest.approx(drift(0.0), abs=0.003)


def test_stage_readings_missing_is_noted():
    capture = small_capture()
    positions = [replace(p, stage_mm=None) for p in capture.positions]
    _, report = correct_capture(replace(capture, positions=positions))
    assert not report.applied["stage"] and any("stage" in n for n in report.notes)


def test_stage_std_from_the_caller_then_the_capture_then_the_default():
    capture = small_capture()
    assert stage_std_mm(capture, CorrectionParams()) == DEFAULT_STAGE_STD_MM
    recorded = replace(capture, metadata={**capture.metadata, "stage_std_mm": 0.4})
    assert stage_std_mm(recorded, CorrectionParams()) == 0.4
    assert stage_std_mm(recorded, CorrectionParams(stage_sigma_mm=0.1)) == 0.1
    for bad in ("0.4", True, -0.1, 80.0):
        with pytest.raises(GlassgaugeError, match=r"metadata\.stage_std_mm"):
            correct_capture(replace(capture, metadata={**capture.metadata, "stage_std_mm": bad}))


def test_stated_stage_accuracy_enters_the_stage_term():
    capture = small_capture()
    # The far reading 1 mm off: the data cannot tell it from a drift between the references.
    positions = list(capture.positions)
    positions[-1] = replace(positions[-1], stage_mm=float(positions[-1].stage_mm or 0.0) + 1.0)
    off_reading = replace(capture, positions=positions)
    _, tight = correct_capture(off_reading, CorrectionParams(stage_sigma_mm=0.02))
    _, stated = correct_capture(off_reading, CorrectionParams(stage_sigma_mm=1.0))
    assert tight.stage_offset_mm["far"] == pytest.approx(stated.stage_offset_mm["far"])
    assert abs(stated.stage_offset_mm["far"] + 1.0) < 0.1
    # sqrt(2) x the reading's std in path mm, and the plane fits' standard errors.
    assert stated.stage_sigma_mm == pytest.approx(math.sqrt(2.0), rel=0.02)
    assert tight.stage_sigma_mm < 0.05


def test_bad_correction_params():
    with pytest.raises(GlassgaugeError, match="drift"):
        CorrectionParams(drift="yes")  # type: ignore[arg-type]
    with pytest.raises(GlassgaugeError, match="ir_ratio_tol"):
        CorrectionParams(ir_ratio_tol=0.9)
    with pytest.raises(GlassgaugeError, match="wiggle_slope_prior"):
        CorrectionParams(wiggle_slope_prior=-1.0)
    with pytest.raises(GlassgaugeError, match="stage_sigma_mm"):
        CorrectionParams(stage_sigma_mm=-0.1)


def test_amplitude_offset_corrected_from_the_dark_pattern_depth():
    errors = SensorErrors(amplitude_offset_mm=3.0, dark_depth_frames=5)
    ideal, _, _ = stats(small_capture(), MeasureParams())
    off, _, m_off = stats(small_capture(errors), MeasureParams(corrections=OFF))
    on, _, m_on = stats(small_capture(errors), MeasureParams())
    slope = m_on.sensor_corrections["amplitude_slope_mm"]["near"]
    assert slope == pytest.approx(errors.amplitude_slope_mm, rel=0.15)
    effect_off = abs(off["bias_mm"] - ideal["bias_mm"])
    effect_on = abs(on["bias_mm"] - ideal["bias_mm"])
    assert effect_off > 0.2 and effect_on < 0.2 * effect_off
    assert m_off.uncertainty_budget["amplitude"] > 0.5 * effect_off


def test_the_references_amplitude_offset_is_no_stage_offset():
    # The far board returns less light (1 / d^2): left in the reference, its offset reads as a plane offset.
    errors = SensorErrors(amplitude_offset_mm=3.0, dark_depth_frames=5)
    capture = small_capture(errors)
    _, report = correct_capture(capture)
    names = capture.board.pattern_names()
    white = [np.asarray(p.reference.ir[names.index("white")], float) for p in capture.positions]
    black = [np.asarray(p.reference.ir[names.index("black")], float) for p in capture.positions]
    level = [float(np.median(w[np.log(w / b) > 0.5])) for w, b in zip(white, black, strict=True)]
    left_in = errors.amplitude_slope_mm * math.log(level[0] / level[1])
    assert left_in > 0.2
    assert abs(report.stage_offset_mm["far"]) < 0.15 * left_in
    _, off = correct_capture(capture, CorrectionParams(amplitude=False))
    assert off.stage_offset_mm["far"] == pytest.approx(left_in, rel=0.3)
