"""calibrate-depth: fit of the wiggling curve from a simulated stage sweep, the curve file and the command."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.capture import CaptureSet, write_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.reconstruct.depth import depth_stack_to_path
from glassgauge.reconstruct.depth_curve import (
    DepthCurve,
    fit_depth_curve,
    mixed_outline_pixels,
    read_depth_curve,
    write_depth_curve,
)
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture
from glassgauge.simulate.sensor_errors import sweep_scene

CAMERA = Intrinsics(width=128, height=106, fx=91.4, fy=91.4, cx=63.5, cy=52.5)
AMP, PERIOD = 2.0, 625.0


@cache
def sweep() -> CaptureSet:
    base = replace(
        builtin_scene("plate30"),
        sensor=SensorSpec(intrinsics=CAMERA, supersample=1, lens_blur_sigma_px=0.0),
        board=BoardPatternSpec(bits_x=2, bits_y=2, phase_steps=0, inverse=False),
        n_frames=5,
    )
    base = replace(base, noise=replace(base.noise, wiggle_amplitude_mm=AMP, wiggle_period_mm=PERIOD))
    return simulate_capture(sweep_scene(base, np.arange(0.0, 625.0, 40.0)), seed=2)


def simulated_error(measured_mm: np.ndarray) -> np.ndarray:
    """The simulator's w at the true distance of a measured one (d = d* + w(d*))."""
    true = np.array(measured_mm, dtype=np.float64)
    for _ in range(30):
        true = measured_mm - AMP * np.sin(2 * np.pi * true / PERIOD)
    return AMP * np.sin(2 * np.pi * true / PERIOD)


def test_fitted_curve_matches_the_simulated_wiggling_within_0_1_mm():
    cap = sweep()
    paths = [depth_stack_to_path(p.reference.depth_mm, cap.sensor)[0] for p in cap.positions]
    curve = fit_depth_curve(paths, [p.stage_mm for p in cap.positions], pixel_rays(CAMERA))
    lo, hi = curve.range_mm
    assert lo < 850 and hi > 1150  # boards at 700-1300 mm; each distance needs 3 of them
    diff = curve.error_mm - simulated_error(curve.distance_mm)
    # The constant part is degenerate with the board's distance and moves every path alike.
    assert np.abs(diff - diff.mean()).max() < 0.1
    # Applying it removes the wiggle: the corrected error is flat.
    d = np.linspace(lo, hi, 200)
    resid = simulated_error(d) - curve.correction_mm(d)
    assert np.ptp(resid) < 0.2 and np.ptp(simulated_error(d)) > 3.5


def test_curve_file_round_trip_and_bad_files(tmp_path: Path):
    curve = DepthCurve(np.array([800.0, 900.0, 1000.0]), np.array([0.5, -0.5, 0.25]), 0.01, "test", 7.5)
    path = write_depth_curve(curve, tmp_path / "c.json")
    back = read_depth_curve(path)
    assert np.array_equal(back.distance_mm, curve.distance_mm) and back.sigma_mm == 0.01
    assert back.correlation_mm == 7.5
    assert back.correction_mm(np.array([850.0]))[0] == pytest.approx(0.0)
    assert np.isnan(back.correction_mm(np.array([700.0, np.nan]))).all()
    with pytest.raises(GlassgaugeError, match="exists"):
        write_depth_curve(curve, path)
    (tmp_path / "bad.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(GlassgaugeError, match="format"):
        read_depth_curve(tmp_path / "bad.json")
    with pytest.raises(GlassgaugeError, match="increasing"):
        DepthCurve(np.array([2.0, 1.0]), np.array([0.0, 0.0]))
    with pytest.raises(GlassgaugeError, match="correlation_mm"):
        DepthCurve(np.array([1.0, 2.0]), np.array([0.0, 0.0]), 0.01, "", -1.0)
    # A file without the correlation length (written before it existed) reads as unknown.
    data = json.loads(path.read_text())
    del data["correlation_mm"]
    (tmp_path / "old.json").write_text(json.dumps(data))
    assert read_depth_curve(tmp_path / "old.json").correlation_mm == 0.0


def test_combination_sigma_closed_forms():
    table = np.arange(600.0, 1600.0, 5.0)
    curve = DepthCurve(table, np.zeros_like(table), 0.01, "t", 7.5)
    unknown = replace(curve, correlation_mm=0.0)
    near, far = np.full(50, 900.0), np.full(50, 1200.0)
    w = np.ones(50)
    # Groups far apart (>> l), each at one distance: independent, sigma sqrt(sum s^2).
    assert curve.combination_sigma_mm([(1.0, near), (-1.0, far)], w) == pytest.approx(0.01 * math.sqrt(2), rel=1e-3)
    # Two groups at the same distance with opposite signs cancel.
    assert curve.combination_sigma_mm([(1.0, near), (-1.0, near)], w) == pytest.approx(0.0, abs=1e-9)
    # Delta apart: 2 sigma^2 (1 - exp(-Delta^2 / 4 l^2)).
    expect = 0.01 * math.sqrt(2.0 * (1.0 - math.exp(-(17.0**2) / (4 * 7.5**2))))
    assert curve.combination_sigma_mm([(1.0, near + 17.0), (-1.0, near)], w) == pytest.approx(expect, rel=2e-3)
    # Unknown correlation: each group's error shared by its pixels, as before.
    assert unknown.combination_sigma_mm([(1.0, near), (-1.0, far), (1.0, far), (-1.0, near)], w) == pytest.approx(0.02)


def test_combination_sigma_matches_smoothed_independent_bins():
    """Monte Carlo: independent 5 mm bins smoothed by 1.5 bins, the pixels spread over 60 mm."""
    rng = np.random.default_rng(3)
    table = np.arange(600.0, 1600.0, 5.0)
    kernel_sum_sq = 1.0 / (2.0 * math.sqrt(math.pi) * 1.5)
    curve = DepthCurve(table, np.zeros_like(table), math.sqrt(kernel_sum_sq), "t", 7.5)
    d1 = rng.uniform(860.0, 920.0, 400)
    groups = [(1.0, d1 + 300.0 + 8.0), (-1.0, d1 + 300.0), (-1.0, d1 + 8.0), (1.0, d1)]
    a = rng.uniform(0.5, 1.5, d1.size)
    draws = []
    for _ in range(2000):
        err = ndimage.gaussian_filter1d(rng.normal(size=table.size), 1.5, mode="nearest")
        draws.append(sum(s * np.sum(a * np.interp(d, table, err)) for s, d in groups) / a.sum())
    stated = curve.combination_sigma_mm(groups, a)
    assert stated < 0.5 * 2.0 * curve.sigma_mm  # spread pixels and close pairs average the error down
    assert float(np.std(draws)) == pytest.approx(stated, rel=0.12)


def test_fit_rejects_too_few_readings():
    rays = pixel_rays(CAMERA)
    with pytest.raises(GlassgaugeError, match="3"):
        fit_depth_curve([np.full(CAMERA.shape, 800.0)] * 2, [0.0, 10.0], rays)


def test_calibrate_depth_command(tmp_path: Path):
    sweep_dir = write_capture(sweep(), tmp_path / "sweep")
    out = tmp_path / "curve.json"
    cmd = [sys.executable, "-m", "glassgauge", "calibrate-depth", str(sweep_dir), "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    curve = read_depth_curve(out)
    diff = curve.error_mm - simulated_error(curve.distance_mm)
    assert np.abs(diff - diff.mean()).max() < 0.1
    again = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert again.returncode == 2 and "exists" in again.stderr
    bad = subprocess.run(
        [*cmd[:4], str(tmp_path / "missing"), "--out", str(tmp_path / "x.json")], capture_output=True, text=True
    )
    assert bad.returncode == 2


def test_mixed_outline_pixels_are_the_ones_off_the_board_plane():
    rays = pixel_rays(CAMERA)
    # A flat board at 900 mm along z with a slow wiggle-like bend and noise; a rectangle of the image.
    z = 900.0 + 0.5 * np.sin(np.arange(CAMERA.width) / 20.0)[None, :]
    path = z / rays[..., 2] + np.random.default_rng(0).normal(0.0, 0.05, rays.shape[:2])
    path[:10], path[:, :12] = np.nan, np.nan
    assert not mixed_outline_pixels(path, rays).any()
    mixed = path.copy()
    # Outline pixels whose footprint also sees the wall 400 mm behind: 10 % of it in the mix.
    mixed[10, 40:60] += 40.0
    flagged = mixed_outline_pixels(mixed, rays)
    assert flagged[10, 40:60].all() and flagged.sum() == 20
