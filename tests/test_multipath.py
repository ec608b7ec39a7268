"""Board-glass multipath: the exact model, the r >= 0 estimate and its coverage, the fit on simulated captures."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from scipy import ndimage, stats

from glassgauge import tof
from glassgauge.camera import Intrinsics
from glassgauge.capture import CaptureSet
from glassgauge.errors import GlassgaugeError
from glassgauge.metrics import coverage, thickness_error_stats
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.reconstruct import light_paths_from_capture
from glassgauge.reconstruct.corrections import CorrectionParams
from glassgauge.reconstruct.depth import depth_stack_to_path, prepare_depth
from glassgauge.reconstruct.depth_curve import DepthCurve
from glassgauge.reconstruct.multipath import (
    _misfit_var,
    constrained_strength,
    gap_sensitivity,
    multipath_error_mm,
    multipath_response_mm,
    truncated_normal_moments,
)
from glassgauge.reconstruct.multipath_data import position_difference
from glassgauge.reconstruct.multipath_model import (
    curve_wiggle_mm,
    wiggled_multipath_error_mm,
    wiggled_multipath_response_mm,
)
from glassgauge.reconstruct.multipath_profile import GapGeometry, _gaps, diffuse_reflectance, profile_gap
from glassgauge.reconstruct.recordings import RecordingPaths
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture

SMALL_CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)
C_MM_PER_S = 299_792_458_000.0


@cache
def small_capture(gain: float) -> CaptureSet:
    base = builtin_scene("plate30")
    scene = replace(
        base,
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=8,
        noise=replace(base.noise, multipath_gain=gain),
    )
    return simulate_capture(scene, seed=6)


def test_exact_model_is_the_phasor_sum_and_first_order_is_g():
    gap = np.linspace(0.0, 900.0, 181)
    r = 0.02
    expected = np.zeros_like(gap)
    prof = tof.KINECT_V2_TOF
    for f, w in zip(prof.freqs_hz, prof.weights, strict=True):
        scale = C_MM_PER_S / (4 * math.pi * f)
        # Direct return of unit amplitude plus one delayed by the gap: the phase of the sum.
        phasor = 1.0 + r * np.exp(1j * gap / scale)
        expected += w * scale * np.angle(phasor)
    np.testing.assert_allclose(multipath_error_mm(gap, r), expected, atol=1e-9)
    small = multipath_error_mm(gap, 1e-5) / 1e-5
    np.testing.assert_allclose(small, multipath_response_mm(gap), atol=1e-2)
    # Second order: |eps - r G| <= r^2 sum w s / 2 (the atan2 series).
    bound = r * r * sum(w * C_MM_PER_S / (4 * math.pi * f) for f, w in zip(prof.freqs_hz, prof.weights, strict=True))
    assert np.max(np.abs(multipath_error_mm(gap, r) - r * multipath_response_mm(gap))) <= bound / 2 + 1e-9


def _sine_curve(amplitude_mm: float = 2.0, period_mm: float = 625.0, hi_mm: float = 2000.0) -> DepthCurve:
    """The curve of a wiggle ``w(D) = a sin(2 pi D / P)``, tabulated by the measured path ``D + w(D)``."""
    true = np.arange(500.0, hi_mm, 0.5)
    wig = amplitude_mm * np.sin(2 * np.pi * true / period_mm)
    return DepthCurve(true + wig, wig)


def test_wiggled_model_is_two_wiggled_returns_then_the_curve():
    curve = _sine_curve()
    prof = tof.KINECT_V2_TOF
    d, gap, r = np.linspace(850.0, 1050.0, 41), np.linspace(150.0, 330.0, 41), 0.012
    wig = 2.0 * np.sin(2 * np.pi * np.stack([d, d + gap]) / 625.0)
    fused = np.zeros_like(d)
    for f, w in zip(prof.freqs_hz, prof.weights, strict=True):
        scale = C_MM_PER_S / (4 * math.pi * f)
        # Each return is wiggled at its own distance, then the phasors add.
        phasor = np.exp(1j * (d + wig[0]) / scale) + r * np.exp(1j * (d + gap + wig[1]) / scale)
        fused += w * (d + wig[0] + scale * np.angle(phasor * np.exp(-1j * (d + wig[0]) / scale)))
    expected = fused - curve.correction_mm(fused) - d
    np.testing.assert_allclose(wiggled_multipath_error_mm(gap, r, d, curve), expected, atol=1e-6)
    # About eps(g) (1 - w_c'): the curve's slope at the fused distance removes part of it.
    g = gap + wig[1] - wig[0]
    first = multipath_response_mm(g) * (1.0 - curve.slope(d + wig[0]))
    np.testing.assert_allclose(wiggled_multipath_response_mm(gap, d, curve), first, atol=0.05)
    np.testing.assert_array_equal(wiggled_multipath_error_mm(gap, r, d, None), multipath_error_mm(gap, r))


def test_a_second_return_beyond_the_curve_is_nan_unless_a_stand_in_is_given():
    curve = _sine_curve(hi_mm=1100.0)
    d, gap = np.array([900.0, 900.0]), np.array([100.0, 300.0])
    plain = wiggled_multipath_error_mm(gap, 0.01, d, curve)
    assert np.isfinite(plain[0]) and np.isnan(plain[1])
    stand_in = wiggled_multipath_error_mm(gap, 0.01, d, curve, outside_mm=0.5)
    assert stand_in[0] == plain[0]
    w_direct = float(curve_wiggle_mm(curve, d[1:])[0])
    eps = float(multipath_error_mm(300.0 + 0.5 - w_direct, 0.01))
    assert stand_in[1] == pytest.approx(eps * (1.0 - float(curve.slope(900.0 + w_direct))), abs=2e-3)


@pytest.mark.parametrize("mean", [-3.0, -0.5, 0.0, 1.0, 4.0])
def test_truncated_normal_moments_match_scipy(mean: float):
    sigma = 0.7
    mu, s = truncated_normal_moments(mean, sigma)
    ref = stats.truncnorm((0.0 - mean) / sigma, np.inf, loc=mean, scale=sigma)
    assert mu == pytest.approx(float(ref.mean()), rel=1e-6)
    assert s == pytest.approx(float(ref.std()), rel=1e-6)


def test_constrained_strength_limits_and_far_tail():
    assert constrained_strength(2e-4, 1e-6) == (0.0, pytest.approx(math.hypot(2e-4, 1e-6)))
    value, u = constrained_strength(5.0, 1.0)
    assert value == 5.0 and u == pytest.approx(1.0, rel=1e-4)
    assert constrained_strength(2.9, 1.0) == (0.0, 1.0)
    assert constrained_strength(-60.0, 1.0) == (0.0, 1.0)
    # The posterior's tail stays finite (no 0/0 of the normal's tail).
    mu, s = truncated_normal_moments(-60.0, 1.0)
    assert 0.0 < mu < 0.02 and 0.0 < s < 0.02


@pytest.mark.parametrize("true_r", [0.0, 0.5, 1.0, 5.0])
def test_constrained_strength_covers_the_true_strength(true_r: float):
    # A return between about 2 and 3 standard errors is neither applied nor covered (docs/sensor-errors.md).
    rng = np.random.default_rng(11)
    fits = rng.normal(true_r, 1.0, 4000)
    hits = []
    for fit in fits:
        value, u = constrained_strength(float(fit), 1.0)
        hits.append(abs(value - true_r) <= 1.96 * u)
    assert 0.93 <= float(np.mean(hits)) <= 1.0


def test_prepare_depth_float32_matches_float64():
    rng = np.random.default_rng(2)
    stack = (1000.0 + rng.normal(0.0, 0.5, (12, 20, 30))).astype(np.float32)
    stack[3, 4, 5] = 0.0
    stack[7, 1, 2] = np.nan
    stack[:, 0, 0] = 0.0
    m32, s32, c32 = prepare_depth(stack)
    m64, s64, c64 = prepare_depth(stack.astype(np.float64))
    np.testing.assert_array_equal(c32, c64)
    np.testing.assert_allclose(m32, m64, atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(s32, s64, rtol=1e-4, equal_nan=True)
    assert np.isnan(m32[0, 0]) and c32[4, 5] == 11


def test_recording_paths_mean_and_shift_match_the_frames():
    cap = small_capture(0.0)
    work = RecordingPaths(cap)
    np.testing.assert_allclose(
        work.mean(0, "object"), depth_stack_to_path(cap.positions[0].object.depth_mm, cap.sensor)[0], atol=1e-6
    )
    shift = np.full(cap.sensor.shape, 0.25)
    work.add_shift(1, "reference", shift)
    shifted = work.corrected()
    before = depth_stack_to_path(cap.positions[1].reference.depth_mm, cap.sensor)[0]
    after = depth_stack_to_path(shifted.positions[1].reference.depth_mm, cap.sensor)[0]
    ok = np.isfinite(before)
    assert ok.mean() > 0.5
    np.testing.assert_allclose((after - before)[ok], 0.25, atol=1e-3)
    np.testing.assert_allclose(work.mean(1, "reference")[ok], after[ok], atol=1e-3)
    assert shifted.positions[0].object is cap.positions[0].object


def _measure(cap: CaptureSet, multipath: bool) -> tuple[dict[str, float], dict[str, object], dict[str, float]]:
    m = measure(cap, MeasureParams(corrections=CorrectionParams(multipath=multipath)))
    truth = cap.ground_truth
    assert truth is not None
    region = np.asarray(truth.masks["object"], bool) & m.valid
    return thickness_error_stats(m.thickness_mm, truth.thickness_mm, region), m.sensor_corrections, m.uncertainty_budget


def test_fit_recovers_a_one_percent_return_and_removes_its_bias():
    gain = 0.3
    cap = small_capture(gain)
    n = builtin_scene("plate30").material.n
    # The simulator's return: gain x back-surface Fresnel reflectance (normal incidence) x board albedo.
    true_r = gain * ((n - 1) / (n + 1)) ** 2 * builtin_scene("plate30").radiometry.board_white
    on, report, budget = _measure(cap, True)
    off, _, budget_off = _measure(cap, False)
    r, u = float(report["multipath_strength"]), float(report["multipath_strength_sigma"])
    assert report["applied"]["multipath"]  # type: ignore[index]
    assert abs(r - true_r) <= 3.0 * u + 2e-4
    assert abs(off["bias_mm"]) > 2.0
    assert abs(on["bias_mm"]) < 0.1 * abs(off["bias_mm"])
    # Before correction the uncertainty holds the fitted error; after it, far less.
    assert budget_off["multipath"] > 1.0 > budget["multipath"]


def test_no_correction_invented_on_an_ideal_capture():
    cap = small_capture(0.0)
    on, report, budget = _measure(cap, True)
    off, _, _ = _measure(cap, False)
    r, u = float(report["multipath_strength"]), float(report["multipath_strength_sigma"])
    assert r >= 0.0
    assert r <= 3.0 * u
    # What it applied moves the thickness by less than the uncertainty it states for it.
    assert abs(on["bias_mm"] - off["bias_mm"]) <= 1.96 * budget["multipath"] + 1e-6


def test_misfit_is_not_invented_from_the_references_correlated_noise():
    """m holds the references' smoothed noise: correlated over pixels, it is noise, not a varying return."""
    rng = np.random.default_rng(5)
    ok = np.zeros((200, 200), dtype=bool)
    ok[10:190, 10:190] = True
    # Per pixel as on a full-resolution plate: the objects' noise and the two references' (about as large).
    white, shared = 0.3, 0.42
    smoothed = ndimage.gaussian_filter(rng.normal(0.0, shared, ok.shape), 4.0, mode="nearest")
    res = (rng.normal(0.0, white, ok.shape) + smoothed)[ok]
    var = np.full(res.size, white**2)
    # Smoothed once more by 4 px: per pixel sigma^2 / (4 pi (4^2 + 4^2)).
    correlated = np.full(ok.shape, shared**2 / (4.0 * math.pi * 32.0))
    assert _misfit_var(res, var, ok, 4.0) > 0.0
    assert _misfit_var(res, var, ok, 4.0, correlated) == 0.0
    # A real structure on top of it is still found, at about its variance.
    _, xx = np.nonzero(ok)
    structure = 0.05 * np.sin(2 * np.pi * xx / 60.0)
    assert _misfit_var(res + structure, var, ok, 4.0, correlated) == pytest.approx(0.05**2 / 2, rel=0.5)


# ----------------------------------------------------------------------------- position not determined: the profile
def _plate_geometry(tilt: float = 0.05) -> GapGeometry:
    """Pinhole rays, boards at z = 1000 and 1150 mm, a tilted 30 mm slab whose front is near z = 600 mm."""
    v, u = np.mgrid[0:40, 0:50].astype(np.float64)
    rays = np.stack([(u - 24.5) / 100.0, (v - 19.5) / 100.0, np.ones_like(u)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    # Front plane z = 600 + tilt x along each ray: s = 600 / (V_z - tilt V_x).
    front = (600.0 / (rays[..., 2] - tilt * rays[..., 0]))[..., None] * rays
    back = front + 30.0 * rays
    b1 = back + ((1000.0 - back[..., 2]) / rays[..., 2])[..., None] * rays
    bk = back + ((1150.0 - back[..., 2]) / rays[..., 2])[..., None] * rays
    return GapGeometry(rays, b1, bk, front, back, np.ones(rays.shape[:2], dtype=bool))


@pytest.mark.parametrize("true_r", [0.0, 0.01])
def test_profile_range_holds_the_true_error_for_an_unknown_position(true_r: float):
    geo = _plate_geometry()
    t1 = np.linalg.norm(geo.board1_mm - geo.back_mm, axis=-1)
    sep = np.linalg.norm(geo.board_last_mm - geo.board1_mm, axis=-1)
    rng = np.random.default_rng(4)
    m = multipath_error_mm(t1 + sep, true_r) - multipath_error_mm(t1, true_r) + rng.normal(0.0, 0.3, t1.shape)
    var = np.full(t1.shape, 0.09)
    # The solver knows the slab's shape, not its place: the front handed over sits 150 mm nearer the camera.
    shifted = replace(geo, front_mm=geo.front_mm * 0.75, back_mm=geo.front_mm * 0.75 + 30.0 * geo.rays)
    prof = profile_gap(shifted, (m, var), geo.valid, diffuse_reflectance(1.5))
    assert prof is not None and prof.n_px == t1.size
    truth = multipath_error_mm(t1, true_r)
    assert np.all(np.abs(truth - prof.correction_mm) <= prof.deviation_mm + 1e-9)
    assert prof.strength_range[0] <= true_r <= prof.strength_range[1]
    assert prof.gap_range_mm[0] <= float(np.mean(t1)) <= prof.gap_range_mm[1]
    # No return fits every position (r = 0); a return rules out the gaps where dG has the wrong sign.
    assert (prof.n_accepted == prof.n_positions) if true_r == 0 else (prof.n_accepted < prof.n_positions)
    # Without a return seen nothing is corrected (the range from 0 is the uncertainty); a return is corrected.
    assert (not prof.correction_mm.any() and prof.strength == 0.0) if true_r == 0 else prof.strength > 0.0


def test_profile_position_mode_keeps_the_in_glass_segment():
    geo = _plate_geometry(tilt=0.0)
    t1 = np.linalg.norm(geo.board1_mm - geo.back_mm, axis=-1)
    gaps, feasible = _gaps(geo, np.array([1.0, 0.9]))
    np.testing.assert_allclose(gaps[0], t1, atol=1e-9)
    # Scaling the front by 0.9 moves the back towards the camera by a tenth of the front range, along the ray.
    np.testing.assert_allclose(gaps[1], t1 + 0.1 * np.linalg.norm(geo.front_mm, axis=-1), atol=1e-9)
    assert feasible.all()


def test_diffuse_reflectance_limits():
    # The hemispherical reflectance of glass against air (n = 1.5: 0.092) and none without an index step.
    assert diffuse_reflectance(1.5) == pytest.approx(0.0918, abs=5e-4)
    assert diffuse_reflectance(1.0) == pytest.approx(0.0, abs=1e-12)
    assert diffuse_reflectance(1.7) > diffuse_reflectance(1.5)


def test_no_mount_multipath_is_covered_or_not_determined():
    # Without a mount the gap is unknown: the 1 % return must not leave a confident wrong thickness.
    base = builtin_scene("plate30_nomount")
    scene = replace(
        base,
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=5,
        noise=replace(base.noise, multipath_gain=0.3),
    )
    cap = simulate_capture(scene, seed=6)
    m = measure(cap, MeasureParams())
    truth = cap.ground_truth
    assert truth is not None
    region = np.asarray(truth.masks["object"], bool) & m.valid
    cov = coverage(m.thickness_mm, truth.thickness_mm, m.uncertainty_mm, 0.95, mask=region)
    assert m.sensor_corrections["multipath_model"] == "profile"
    assert cov >= 0.93 or not m.thickness_determined
    if not m.thickness_determined:
        assert "multipath" in m.not_determined_reason
    err = np.abs(m.thickness_mm - truth.thickness_mm)[region]
    assert float(np.median(err)) <= 1.96 * float(np.median(m.uncertainty_mm[region]))


def test_gap_sensitivity_is_the_derivative_of_the_refitted_error():
    # First order: eps_1 = mean(m) G(t) / dG(t); its derivative from G' = sum w cos(t / s_f).
    prof = tof.KINECT_V2_TOF
    scales = [C_MM_PER_S / (4 * math.pi * f) for f in prof.freqs_hz]

    def g_prime(t: float) -> float:
        return sum(w * math.cos(t / s) for w, s in zip(prof.weights, scales, strict=True))

    t1, sep, r = 171.0, 151.0, 0.01
    g1 = float(multipath_response_mm(np.array(t1)))
    dg = float(multipath_response_mm(np.array(t1 + sep))) - g1
    dg_prime = g_prime(t1 + sep) - g_prime(t1)
    expected = r * dg * (g_prime(t1) * dg - g1 * dg_prime) / dg**2
    n = np.full(50, t1)
    got = gap_sensitivity(n, np.full(50, sep), np.full(50, r * dg), np.full(50, 0.5), step_mm=0.01)
    assert got == pytest.approx(expected, rel=1e-4)


def test_stated_strength_ceiling_is_validated_and_narrows_the_profile():
    with pytest.raises(GlassgaugeError, match="multipath_max_strength"):
        CorrectionParams(multipath_max_strength=1.5)
    # An untilted slab: the gap is the same at every pixel, so only the ceiling bounds r.
    geo = _plate_geometry(tilt=0.0)
    t1 = np.linalg.norm(geo.board1_mm - geo.back_mm, axis=-1)
    sep = np.linalg.norm(geo.board_last_mm - geo.board1_mm, axis=-1)
    noise = np.random.default_rng(4).normal(0.0, 0.3, t1.shape)
    m = multipath_error_mm(t1 + sep, 0.01) - multipath_error_mm(t1, 0.01) + noise
    var = np.full(t1.shape, 0.09)
    wide = profile_gap(geo, (m, var), geo.valid, diffuse_reflectance(1.5))
    narrow = profile_gap(geo, (m, var), geo.valid, 0.012)
    assert wide is not None and narrow is not None
    assert wide.strength_range[1] > 0.012 >= narrow.strength_range[1] and narrow.bound_mm < wide.bound_mm
    assert np.all(np.abs(multipath_error_mm(t1, 0.01) - narrow.correction_mm) <= narrow.deviation_mm + 1e-9)


def test_position_difference_of_a_noise_free_wedge_is_zero():
    # The exit ray crosses the boards' gap along V2, the reference ray along V1: for a wedge (V2 != V1) the
    # geometric term is |B_K - B_1| (1 - V2.n / V1.n); with (1 - V1.V2) m was +-0.39 mm (5-95 %) here.
    base = builtin_scene("wedge")
    scene = replace(
        base,
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=2,
    ).with_options(noise=False)
    cap = simulate_capture(scene, seed=3)
    paths = light_paths_from_capture(cap)
    m, _ = position_difference(cap, paths)
    assert cap.ground_truth is not None
    obj = np.asarray(cap.ground_truth.masks["object"], bool)
    inner = ndimage.binary_erosion(obj, iterations=3) & np.asarray(paths.valid, bool) & np.isfinite(m)
    assert inner.sum() > 300
    assert float(np.percentile(np.abs(m[inner]), 95)) < 0.01


def test_profile_chi2_series_matches_the_exact_model_with_the_offset_marginalised():
    from glassgauge.reconstruct.multipath_model import series_order
    from glassgauge.reconstruct.multipath_profile import _chi2, _moments

    rng = np.random.default_rng(7)
    t1 = rng.uniform(150.0, 450.0, 400)
    sep = np.full(400, 300.0)
    m = multipath_error_mm(t1 + sep, 0.02) - multipath_error_mm(t1, 0.02) + 0.3 + rng.normal(0.0, 0.2, 400)
    w = rng.uniform(5.0, 30.0, 400)
    strengths = np.array([0.0, 0.005, 0.02, 0.05, 0.09])
    prior = 40.0
    got = _chi2(_moments(t1, sep, m, w, series_order(0.09)), strengths, prior)
    for r, chi2 in zip(strengths, got, strict=True):
        e = m - (multipath_error_mm(t1 + sep, r) - multipath_error_mm(t1, r))
        # min over c of sum w (e - c)^2 + prior c^2: c = sum w e / (sum w + prior); the series (1e-7 rad) leaves
        # far less than the 3.84 of the acceptance.
        c = float(np.sum(w * e)) / (float(np.sum(w)) + prior)
        assert chi2 == pytest.approx(float(np.sum(w * (e - c) ** 2)) + prior * c * c, abs=0.01)
    no_offset = _chi2(_moments(t1, sep, m, w, 7), strengths[:1], math.inf)
    assert no_offset[0] == pytest.approx(float(np.sum(w * m * m)), rel=1e-12)
