"""The reference boards' own evidence of wiggling (reconstruct.wiggle) and its place in the budget."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from glassgauge.camera import KINECT_V2, Intrinsics, pixel_rays
from glassgauge.capture import CaptureSet
from glassgauge.errors import GlassgaugeError
from glassgauge.metrics import coverage, thickness_error_stats
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.reconstruct.depth_curve import fit_depth_curve
from glassgauge.reconstruct.wiggle import WiggleEvidence, position_slope
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture
from glassgauge.simulate.sensor_errors import apply_preset

SMALL_CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)


def _slope(measured: np.ndarray, board: np.ndarray, rays: np.ndarray) -> tuple[float, float]:
    """The departure of the measured ranges from their fitted plane along the rays, and its slope."""
    ok = board & np.isfinite(measured)
    points = measured[ok, None] * rays[ok]
    normal, _, _ = fit_plane_robust(points)
    # Refined by least squares on all points, as the board calibration's plane is.
    centre = points.mean(axis=0)
    normal = np.linalg.svd(np.cov((points - centre).T))[0][:, 2]
    d_mm = float(normal @ centre)
    with np.errstate(invalid="ignore", divide="ignore"):
        departure = measured - d_mm / (rays @ normal)
    return position_slope(measured, departure, board, rays)


def _board(wiggle_mm: float, period_mm: float = 625.0, noise_mm: float = 0.3, seed: int = 0):
    """A board tilted 3 degrees at about 900 mm seen by the Kinect v2, ranges with a wiggle and noise.

    The board spans about 100 mm of range (the bench's boards: 90 mm), the
    interval over which the estimator's quadratic holds.
    """
    rays = pixel_rays(KINECT_V2)
    normal = np.array([0.0, np.sin(np.radians(3.0)), -np.cos(np.radians(3.0))])
    d_mm = -900.0
    with np.errstate(invalid="ignore", divide="ignore"):
        true = d_mm / (rays @ normal)
    rng = np.random.default_rng(seed)
    measured = true + wiggle_mm * np.sin(2.0 * np.pi * true / period_mm) + rng.normal(0.0, noise_mm, true.shape)
    board = np.isfinite(true) & (true > 0) & (true < 1000.0)
    return measured, board, rays, true


def test_a_wiggle_shows_as_the_departure_slope_well_above_its_standard_error():
    measured, board, rays, true = _board(2.0)
    slope, sigma = _slope(measured, board, rays)
    k = 2.0 * np.pi / 625.0
    local = 2.0 * k * np.cos(k * true[board])
    # What the plane absorbs (a range scale, an offset as -w / d) shifts it by up to w / d (2e-3).
    rms = np.sqrt(np.mean(local**2))
    assert rms - 2.5e-3 < slope < rms + 2.5e-3
    assert slope > 10.0 * sigma


def test_noise_alone_stays_below_the_detection_limit():
    for seed in range(3):
        measured, board, rays, _ = _board(0.0, noise_mm=0.6, seed=seed)
        slope, sigma = _slope(measured, board, rays)
        assert 0.0 < sigma < 1e-3 and slope < 3.0 * sigma


def test_too_few_board_pixels_is_nan():
    measured, board, rays, _ = _board(2.0)
    few = np.zeros_like(board)
    few[200, 200:300] = True
    assert all(np.isnan(position_slope(measured, measured - measured.mean(), few, rays)))


def test_evidence_rejects_negative_values():
    assert WiggleEvidence(0.01, 1e-3).detected and not WiggleEvidence(0.0, 1e-3).detected
    with pytest.raises(GlassgaugeError, match="limit"):
        WiggleEvidence(0.0, -1.0)


@cache
def _capture(wiggle_mm: float, preset: str) -> CaptureSet:
    scene = replace(
        builtin_scene("plate30"),
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=5,
    )
    scene = apply_preset(scene, preset, dark_depth_frames=5)
    scene = replace(scene, noise=replace(scene.noise, wiggle_amplitude_mm=wiggle_mm, wiggle_period_mm=625.0))
    return simulate_capture(scene, seed=3)


def _measured(capture: CaptureSet) -> tuple[dict[str, float], float, dict[str, float]]:
    m = measure(capture, MeasureParams())
    truth = capture.ground_truth
    assert truth is not None
    region = np.asarray(truth.masks["object"], bool) & m.valid
    st = thickness_error_stats(m.thickness_mm, truth.thickness_mm, region)
    return st, coverage(m.thickness_mm, truth.thickness_mm, m.uncertainty_mm, 0.95, mask=region), m.uncertainty_budget


def test_a_small_wiggle_without_a_curve_is_covered():
    # 0.6 mm at 625 mm: a slope of about 4e-3 at the boards, 0.1-0.2 mm of thickness. The other errors of the
    # realistic preset are left out: at 128 x 106 and 5 frames its multipath alone leaves -0.4 mm.
    st, cov, budget = _measured(_capture(0.6, "ideal"))
    flat, _, _ = _measured(_capture(0.0, "ideal"))
    effect = abs(st["bias_mm"] - flat["bias_mm"])
    assert effect > 0.05
    assert budget["wiggle_uncalibrated"] > 0.7 * effect
    assert cov > 0.93


def test_an_undetected_wiggle_enters_as_its_detection_limit_and_stays_small():
    st, cov, budget = _measured(_capture(0.0, "ideal"))
    assert 0.0 < budget["wiggle_uncalibrated"] < 0.5 * budget["combined"]
    assert not math.isnan(st["rmse_mm"]) and cov > 0.9


def test_depth_curve_sigma_holds_noise_that_neighbouring_pixels_share():
    # A fronto-parallel board at 800-1100 mm in 25 mm steps, ranges with a wiggle and noise common to 4 x 4
    # pixel blocks: the pixels of a bin are not independent, the bins' own scatter shows it.
    rays = pixel_rays(SMALL_CAMERA)
    stages = np.arange(0.0, 300.0, 25.0)
    rng = np.random.default_rng(3)
    maps = []
    for s in stages:
        true = (800.0 + s) / rays[..., 2]
        block = np.kron(rng.normal(0.0, 0.5, (27, 32)), np.ones((4, 4)))[: rays.shape[0], : rays.shape[1]]
        maps.append(true + 2.0 * np.sin(2 * np.pi * true / 625.0) + block)
    curve = fit_depth_curve(maps, stages, rays)
    # Its error against the simulated wiggle, up to the constant that is degenerate with the board distance.
    true_d = curve.distance_mm.copy()
    for _ in range(20):
        true_d = curve.distance_mm - 2.0 * np.sin(2 * np.pi * true_d / 625.0)
    err = curve.error_mm - (curve.distance_mm - true_d)
    rms = float(np.sqrt(np.mean((err - np.mean(err)) ** 2)))
    # (The per-pixel estimate rms / sqrt(n) alone states 0.55 times the error here; noise shared over more than
    # a bin is not seen by either.)
    assert 0.65 * rms <= curve.sigma_mm <= 2.5 * rms
