"""Tests of the ToF sensor model (tof, and the simulator's simulate.sensor): round trips, unwrapping, noise."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from glassgauge.errors import GlassgaugeError
from glassgauge.simulate.sensor import _standard_normal, add_raw_noise, raw_expectation, raw_noise_sigma, simulate_raw
from glassgauge.tof import (
    INVALID_FLYING,
    INVALID_LOW_AMPLITUDE,
    INVALID_NONFINITE,
    INVALID_RANGE,
    INVALID_SATURATED,
    INVALID_UNWRAP,
    KINECT_V2_TOF,
    SPEED_OF_LIGHT_MM_S,
    ToFFrame,
    ToFProfile,
    decode_ir,
    decode_raw,
    distance_sigma_mm,
    distance_to_phase,
    filter_flying_pixels,
    phase_sigma_rad,
    phase_to_distance,
    reason_names,
    unwrap_phases,
)
from glassgauge.validation import ParameterError

KINECT = KINECT_V2_TOF
FREQS = np.asarray(KINECT.freqs_hz)
JOINT_MM = KINECT.joint_unambiguous_mm


def circular_error(a, b, period):
    err = np.abs(np.asarray(a, dtype=np.float64) - b) % period
    return np.minimum(err, period - err)


def lawin_sigma_mm(a):
    """Per-frequency phase noise of Lawin et al. (2016) as one-way distance, mm."""
    coef = np.array([[0.8211, -0.002601, -3.550], [1.2596, -0.005478, -4.336],
                     [0.6448, -0.000963, -3.368]])
    q = coef[:, 0] * a + coef[:, 1] * a * a + coef[:, 2]
    return np.arctan(1.0 / np.sqrt(q * q - 1.0)) * SPEED_OF_LIGHT_MM_S / (4 * np.pi * FREQS)


# --- profile and eq. 1 -------------------------------------------------------


def test_kinect_profile_constants():
    assert KINECT.wrap_ratios == (10, 2, 15)
    assert JOINT_MM == pytest.approx(SPEED_OF_LIGHT_MM_S / (2 * 8e6))
    np.testing.assert_allclose(KINECT.weights, [10 / 27, 2 / 27, 15 / 27])
    np.testing.assert_allclose(KINECT.unambiguous_mm, SPEED_OF_LIGHT_MM_S / (2 * FREQS))
    # Demodulation of 3 uniform steps is the DFT: P_I = 2/3 cos(theta_k).
    steps = np.asarray(KINECT.phase_offsets_rad)
    np.testing.assert_allclose(KINECT.demodulation_matrix[1], 2 / 3 * np.cos(steps), atol=1e-15)


def test_phase_distance_closed_form_and_inverse():
    # A full cycle at f is the unambiguous range c / (2 f).
    assert phase_to_distance(2 * np.pi, 80e6) == pytest.approx(1873.7028625, rel=1e-12)
    d = np.linspace(0.0, 20000.0, 101)
    for f in FREQS:
        phase = distance_to_phase(d, f)
        np.testing.assert_allclose(phase_to_distance(phase, f), d, rtol=1e-14, atol=1e-10)
        wrapped = distance_to_phase(d, f, wrap=True)
        assert np.all((wrapped >= 0) & (wrapped < 2 * np.pi))
        np.testing.assert_allclose(np.cos(wrapped), np.cos(phase), atol=1e-9)


def test_fusion_weights_normalised_and_default():
    prof = ToFProfile(fusion_weights=(1.0, 0.0, 1.0))
    np.testing.assert_allclose(prof.weights, [0.5, 0.0, 0.5])
    # The default profile is libfreenect2's Kinect v2: 80/16/120 MHz fused by f / sum f, its gains and thresholds.
    default = ToFProfile()
    assert default.freqs_hz == (80e6, 16e6, 120e6)
    np.testing.assert_allclose(default.weights, np.array([80.0, 16.0, 120.0]) / 216.0)
    assert default.gains == (1.3226, 1.0, 1.6129)
    assert (default.min_amplitude, default.min_amplitude_sum) == (3.0, 10.0)


# --- noise-free round trips --------------------------------------------------


def test_round_trip_0p5_to_18m_noise_free():
    rng = np.random.default_rng(0)
    dist = np.linspace(500.5, 18000.0, 64 * 80).reshape(64, 80)
    amp = rng.uniform(5.0, 3000.0, dist.shape)
    raw = simulate_raw(dist, amp, KINECT, None, noise=False)
    assert raw.shape == (3, 3, 64, 80) and raw.dtype == np.float32
    frame = decode_raw(raw, KINECT)
    rel = np.abs(frame.unwrapped_mm.astype(np.float64) - dist) / dist
    assert rel.max() < 1e-6
    np.testing.assert_allclose(frame.amplitude, np.broadcast_to(amp, (3, 64, 80)), rtol=1e-5)
    np.testing.assert_allclose(frame.ir, 16.0 * amp, rtol=1e-5)
    # Default offset kappa * a / g_f.
    np.testing.assert_allclose(frame.offset, amp / np.asarray(KINECT.gains)[:, None, None],
                               rtol=1e-5)
    assert frame.consistency_rad.max() < 1e-4
    # Inside 500-4500 mm every pixel is valid and its distance exact.
    inside = dist <= 4500.0
    assert np.array_equal(frame.valid, inside)
    np.testing.assert_allclose(frame.distance_mm[inside], dist[inside], rtol=1e-6)
    assert np.all(np.isnan(frame.distance_mm[~inside]))


def test_unwrap_whole_range_including_wraparound():
    dist = np.linspace(0.0, JOINT_MM, 20001)[:-1]
    phase = distance_to_phase(dist[None], FREQS[:, None], wrap=True)
    out, consistency = unwrap_phases(phase, KINECT)
    assert np.all((out >= 0) & (out < JOINT_MM))
    assert circular_error(out, dist, JOINT_MM).max() < 1e-8
    assert consistency.max() < 1e-9
    # Beyond the joint range the distance aliases back by exactly U.
    out2, _ = unwrap_phases(distance_to_phase(dist[None] + JOINT_MM, FREQS[:, None]), KINECT)
    assert circular_error(out2, dist, JOINT_MM).max() < 1e-7


def test_unwrap_picks_the_minimum_residual_over_all_wrap_counts():
    rng = np.random.default_rng(1)
    phase = rng.uniform(0, 2 * np.pi, (3, 3000))
    _, consistency = unwrap_phases(phase, KINECT)
    m = np.array(KINECT.wrap_ratios, dtype=np.float64)
    cycles = phase / (2 * np.pi)
    best = np.full(phase.shape[1], np.inf)
    # Brute force over a window wider than one joint period on every frequency.
    for n in itertools.product(range(-1, 12), range(-1, 4), range(-1, 17)):
        v = cycles + np.array(n, dtype=np.float64)[:, None]
        r = v - np.outer(m, m @ v) / (m @ m)
        best = np.minimum(best, np.sqrt((r * r).sum(axis=0)))
    np.testing.assert_allclose(consistency, 2 * np.pi * best, atol=1e-9)


def test_second_return_phase_shift_closed_form():
    # Two returns: a = 100 at d, r * a at d + delta_d; phase shift atan2(r sin dl, 1 + r cos dl).
    d0, r = 1000.0, 0.3
    extra = np.linspace(0.0, 400.0, 37)
    dist = np.stack([np.full_like(extra, d0), d0 + extra])[:, None, :]
    amp = np.stack([np.full_like(extra, 100.0), np.full_like(extra, 100.0 * r)])[:, None, :]
    frame = decode_raw(simulate_raw(dist, amp, KINECT, None, noise=False), KINECT)
    for f_idx, f in enumerate(FREQS):
        delta = distance_to_phase(extra, f)
        expect = distance_to_phase(d0, f) + np.arctan2(r * np.sin(delta), 1 + r * np.cos(delta))
        got = frame.phase_rad[f_idx, 0].astype(np.float64)
        assert circular_error(got, expect, 2 * np.pi).max() < 1e-5
        expect_amp = 100 * np.abs(1 + r * np.exp(1j * delta))
        np.testing.assert_allclose(frame.amplitude[f_idx, 0], expect_amp, rtol=1e-5)
    # At 120 MHz delta covers 0-2.4 cycles: the largest shift is asin(r).
    shift = frame.phase_rad[2, 0].astype(np.float64) - distance_to_phase(d0, FREQS[2], wrap=True)
    shift = (shift + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(shift).max() <= math.asin(r) + 1e-6
    assert np.abs(shift).max() > 0.97 * math.asin(r)


def test_zero_amplitude_return_with_nan_distance_is_ignored():
    dist = np.stack([np.full((4, 5), 1200.0), np.full((4, 5), np.nan)])
    amp = np.stack([np.full((4, 5), 80.0), np.zeros((4, 5))])
    raw2 = simulate_raw(dist, amp, KINECT, None, noise=False)
    raw1 = simulate_raw(dist[0], amp[0], KINECT, None, noise=False)
    np.testing.assert_array_equal(raw1, raw2)


def test_other_profiles_round_trip():
    # Four non-uniform phase steps and two frequencies (joint range 10 m / 2 = c / (2 * 15 MHz)).
    prof = ToFProfile(freqs_hz=(60e6, 75e6), phase_offsets_rad=(0.0, 1.0, 2.5, 4.0),
                      gains=(1.0, 1.2), valid_range_mm=(100.0, 9000.0))
    assert prof.wrap_ratios == (4, 5)
    dist = np.linspace(200.0, prof.joint_unambiguous_mm - 200.0, 300).reshape(15, 20)
    frame = decode_raw(simulate_raw(dist, np.full(dist.shape, 50.0), prof, None, noise=False), prof)
    np.testing.assert_allclose(frame.unwrapped_mm, dist, rtol=1e-6)
    np.testing.assert_allclose(frame.amplitude, 50.0, rtol=1e-5)
    single = ToFProfile(freqs_hz=(20e6,), gains=(1.0,), valid_range_mm=(0.0, 7400.0))
    d1 = np.linspace(10.0, 7000.0, 50).reshape(5, 10)
    out = decode_raw(simulate_raw(d1, np.full(d1.shape, 50.0), single, None, noise=False), single)
    np.testing.assert_allclose(out.distance_mm, d1, rtol=1e-6, atol=1e-4)
    assert np.all(out.consistency_rad == 0)


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=0.0, max_value=JOINT_MM * (1 - 1e-9)),
       st.floats(min_value=3.0, max_value=16000.0))
def test_property_noise_free_round_trip(distance_mm, amplitude):
    raw = simulate_raw(np.full((1, 2), distance_mm), np.full((1, 2), amplitude), KINECT, None,
                       noise=False)
    frame = decode_raw(raw, KINECT)
    assert circular_error(frame.unwrapped_mm, distance_mm, JOINT_MM).max() <= max(
        1e-6 * distance_mm, 2e-3)
    np.testing.assert_allclose(frame.amplitude, amplitude, rtol=1e-4)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=12), min_size=2, max_size=3, unique=True),
       st.integers(min_value=0, max_value=2**32 - 1))
def test_property_unwrap_any_frequency_ratios(ratios, seed):
    # Frequencies m_f x 5 MHz: exact round trip and the least residual over all wrap counts.
    prof = ToFProfile(freqs_hz=tuple(5e6 * m for m in ratios), gains=(1.0,) * len(ratios))
    g = math.gcd(*ratios)
    assert prof.wrap_ratios == tuple(m // g for m in ratios)
    rng = np.random.default_rng(seed)
    freqs = np.asarray(prof.freqs_hz)[:, None]
    dist = rng.uniform(0.0, prof.joint_unambiguous_mm, 40)
    out, consistency = unwrap_phases(distance_to_phase(dist, freqs, wrap=True), prof)
    assert circular_error(out, dist, prof.joint_unambiguous_mm).max() < 1e-7
    assert consistency.max() < 1e-9
    phase = rng.uniform(0.0, 2 * np.pi, (len(ratios), 40))
    _, consistency = unwrap_phases(phase, prof)
    m = np.asarray(prof.wrap_ratios, dtype=np.float64)
    best = np.full(40, np.inf)
    for n in itertools.product(*(range(-2, int(k) + 3) for k in m)):
        v = phase / (2 * np.pi) + np.array(n, dtype=np.float64)[:, None]
        r = v - np.outer(m, m @ v) / (m @ m)
        best = np.minimum(best, 2 * np.pi * np.sqrt((r * r).sum(axis=0)))
    assert np.all(consistency <= best + 1e-9)


# --- noise ----------------------------------------------------------------


def test_no_wrong_wraps_at_kinect_noise():
    rng = np.random.default_rng(2)
    shape = (4, 64, 80)
    dist = rng.uniform(500.0, 18000.0, shape)
    # Board-like amplitudes: dark stripes behind glass (~10) to bright near returns.
    amp = np.exp(rng.uniform(np.log(10.0), np.log(5000.0), shape))
    wrong_valid = wrong_strong = 0
    for i in range(shape[0]):
        frame = decode_raw(simulate_raw(dist[i], amp[i], KINECT, rng), KINECT)
        err = circular_error(frame.unwrapped_mm, dist[i], JOINT_MM)
        # A wrong wrap moves the distance by hundreds of mm; 150 mm is > 5 sigma at a = 10.
        wrong = err > 150.0
        wrong_strong += int(np.sum(wrong & (amp[i] >= 30.0)))
        wrong_valid += int(np.sum(wrong & ((frame.reason & ~np.uint8(INVALID_RANGE)) == 0)))
    assert wrong_strong == 0
    assert wrong_valid == 0


@pytest.mark.parametrize("amplitude", [30.0, 100.0, 1000.0])
def test_monte_carlo_noise_matches_closed_form(amplitude):
    rng = np.random.default_rng(3)
    shape = (100, 80)
    # Random distances within 1-4 m: the closed form is the average over the phase.
    dist = rng.uniform(1000.0, 4000.0, shape)
    frame = decode_raw(simulate_raw(dist, np.full(shape, amplitude), KINECT, rng), KINECT)
    assert frame.valid.all()
    err = frame.distance_mm.astype(np.float64) - dist
    expect = float(distance_sigma_mm(amplitude))
    assert np.std(err) == pytest.approx(expect, rel=0.10)
    assert abs(np.mean(err)) < 4 * expect / math.sqrt(err.size)
    sig_phi = phase_sigma_rad(amplitude)
    for f_idx, f in enumerate(FREQS):
        dphi = frame.phase_rad[f_idx].astype(np.float64) - distance_to_phase(dist, f)
        dphi = (dphi + np.pi) % (2 * np.pi) - np.pi
        assert np.std(dphi) == pytest.approx(float(sig_phi[f_idx]), rel=0.10)


def test_monte_carlo_noise_with_ambient_offset():
    rng = np.random.default_rng(4)
    shape = (100, 80)
    dist = rng.uniform(1000.0, 4000.0, shape)
    offset = np.array([3000.0, 2500.0, 2000.0])[:, None, None]
    frame = decode_raw(simulate_raw(dist, np.full(shape, 200.0), KINECT, rng, offset=offset),
                       KINECT)
    np.testing.assert_allclose(frame.offset.mean(axis=(1, 2)), offset.ravel(), rtol=1e-3)
    err = frame.distance_mm.astype(np.float64) - dist
    expect = float(distance_sigma_mm(200.0, offset.ravel(), KINECT))
    assert expect > 1.5 * float(distance_sigma_mm(200.0))
    assert np.std(err) == pytest.approx(expect, rel=0.10)


def test_shot_noise_follows_the_sample_value():
    # Pure shot noise (e = 1, no read noise) with B = A: for 3 steps the exact phase variance is
    # 2/(3 A^2) (B - A cos(3 phi) / 2), so it is 3x lower at phi = 0 than at phi = pi / 3.
    prof = ToFProfile(freqs_hz=(16e6,), gains=(1.0,), electrons_per_unit=1.0, read_noise=0.0)
    rng = np.random.default_rng(5)
    a = 400.0
    sig = []
    for phi in (0.0, np.pi / 3):
        d = phase_to_distance(phi, 16e6)
        frame = decode_raw(simulate_raw(np.full((100, 80), d), np.full((100, 80), a), prof, rng),
                           prof)
        dphi = (frame.phase_rad[0].astype(np.float64) - phi + np.pi) % (2 * np.pi) - np.pi
        sig.append(np.std(dphi))
        exact = math.sqrt(2 / (3 * a * a) * (a - a * math.cos(3 * phi) / 2))
        assert sig[-1] == pytest.approx(exact, rel=0.05)
    closed = math.sqrt(2 / 3 / a)
    assert float(phase_sigma_rad(a, None, prof)[0]) == pytest.approx(closed, rel=1e-12)


def test_read_noise_only_closed_form_at_any_phase():
    prof = ToFProfile(electrons_per_unit=math.inf, read_noise=2.0)
    rng = np.random.default_rng(6)
    frame = decode_raw(simulate_raw(np.full((100, 80), 1234.5), np.full((100, 80), 50.0), prof,
                                    rng), prof)
    # sigma_phi = sqrt(2 / K) sigma_r g_f / a.
    expect = math.sqrt(2 / 3) * 2.0 * np.asarray(prof.gains) / 50.0
    np.testing.assert_allclose(phase_sigma_rad(50.0, None, prof), expect, rtol=1e-12)
    err = frame.distance_mm.astype(np.float64) - 1234.5
    assert np.std(err) == pytest.approx(float(distance_sigma_mm(50.0, None, prof)), rel=0.10)


def test_default_noise_matches_lawin_kinect_v2():
    for a in (50.0, 100.0):
        lawin = lawin_sigma_mm(a)
        fused_lawin = math.sqrt(np.sum((KINECT.weights * lawin) ** 2))
        assert float(distance_sigma_mm(a)) == pytest.approx(fused_lawin, rel=0.06)
        per_freq = phase_sigma_rad(a) * SPEED_OF_LIGHT_MM_S / (4 * np.pi * FREQS)
        np.testing.assert_allclose(per_freq, lawin, rtol=0.12)
    # Docstring values.
    np.testing.assert_allclose(distance_sigma_mm(np.array([20.0, 50.0, 100.0, 150.0])),
                               [14.6, 6.1, 3.3, 2.3], atol=0.05)
    sig = distance_sigma_mm(np.full((2, 3), 100.0))
    assert sig.shape == (2, 3)


def test_determinism_for_a_seed():
    dist = np.full((8, 10), 2000.0)
    amp = np.full((8, 10), 60.0)
    a = simulate_raw(dist, amp, KINECT, np.random.default_rng(42))
    b = simulate_raw(dist, amp, KINECT, np.random.default_rng(42))
    c = simulate_raw(dist, amp, KINECT, np.random.default_rng(43))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


# --- validity ---------------------------------------------------------------


def test_low_amplitude_flags():
    amp = np.array([[2.0, 3.2, 20.0]])
    frame = decode_raw(simulate_raw(np.full((1, 3), 1500.0), amp, KINECT, None, noise=False),
                       KINECT)
    # 2 < 3 at every frequency; 3.2 each passes 3 but sums to 9.6 < 10.
    assert list(frame.reason[0] & INVALID_LOW_AMPLITUDE) == [1, 1, 0]
    assert list(frame.valid[0]) == [False, False, True]
    assert np.isnan(frame.distance_mm[0, :2]).all()
    assert frame.distance_mm[0, 2] == pytest.approx(1500)
    assert reason_names(int(frame.reason[0, 0])) == ("low_amplitude",)


def test_saturation_flag_and_ir():
    # A specular glass return 200x the board's saturates (B + A > 32767).
    dist = np.stack([np.full((2, 2), 800.0), np.full((2, 2), 780.0)])
    amp = np.stack([np.full((2, 2), 100.0), np.array([[0.0, 20000.0], [0.0, 20000.0]])])
    raw = simulate_raw(dist, amp, KINECT, np.random.default_rng(7))
    assert raw.max() <= KINECT.saturation_level
    frame = decode_raw(raw, KINECT)
    assert np.array_equal(frame.reason & INVALID_SATURATED != 0, amp[1] > 0)
    assert np.all(frame.ir[:, 1] == KINECT.ir_max)
    assert frame.valid[:, 0].all() and not frame.valid[:, 1].any()


def test_range_flag_on_distance_and_on_z():
    dist = np.array([[450.0, 600.0, 4400.0, 4600.0]])
    frame = decode_raw(simulate_raw(dist, np.full(dist.shape, 200.0), KINECT, None, noise=False),
                       KINECT)
    assert list(frame.reason[0]) == [INVALID_RANGE, 0, 0, INVALID_RANGE]
    # libfreenect2 applies the range to z = d / |(x_u, y_u, 1)|.
    norm = np.array([[1.0, 1.3, 1.0, 1.05]])
    frame_z = decode_raw(simulate_raw(dist, np.full(dist.shape, 200.0), KINECT, None,
                                      noise=False), KINECT, ray_norm=norm)
    assert list(frame_z.reason[0]) == [INVALID_RANGE, INVALID_RANGE, 0, 0]


def test_unwrap_flag_on_inconsistent_frequencies():
    # Each frequency sees a different distance (e.g. mixed returns): no consistent wrap exists.
    dist = np.linspace(1000.0, 2000.0, 40)
    raw = simulate_raw(dist[None], np.full((1, 40), 300.0), KINECT, None, noise=False)
    # 80 MHz half a cycle off (pi rad): the nearest consistent wrap is 0.995 rad away.
    half = KINECT.unambiguous_mm[0] / 2
    raw[0] = simulate_raw(dist[None] + half, np.full((1, 40), 300.0), KINECT, None, noise=False)[0]
    frame = decode_raw(raw, KINECT)
    tol = KINECT.unwrap_tolerance_rad(300.0)
    assert tol == pytest.approx(0.611)
    assert np.all(frame.consistency_rad > tol)
    assert np.all(frame.reason & INVALID_UNWRAP)
    # The tolerance follows 12.89 a^-0.533 between its clamps.
    assert KINECT.unwrap_tolerance_rad(500.0) == pytest.approx(12.89 * 500.0 ** -0.533)
    assert KINECT.unwrap_tolerance_rad(5.0) == pytest.approx(0.611)
    assert KINECT.unwrap_tolerance_rad(2000.0) == pytest.approx(0.349)


def test_nonfinite_raw_is_flagged_without_warnings():
    raw = simulate_raw(np.full((2, 3), 1000.0), np.full((2, 3), 100.0), KINECT, None, noise=False)
    raw[0, 1, 1, 2] = np.nan
    frame = decode_raw(raw, KINECT)
    assert frame.reason[1, 2] == INVALID_NONFINITE
    assert np.isnan(frame.distance_mm[1, 2])
    assert frame.valid.sum() == 5


# --- bad inputs --------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"freqs_hz": (80e6, -16e6, 120e6)},
        {"freqs_hz": (80e6, 80e6, 120e6)},
        {"freqs_hz": (80.5, 16e6, 120e6)},
        {"freqs_hz": (80e6, 16e6, 120e6, 40e6), "gains": (1.0,) * 4},
        {"freqs_hz": (80e6, 16e6 + 1, 120e6)},
        {"phase_offsets_rad": (0.0, np.pi)},
        {"phase_offsets_rad": (0.0, np.pi, 2 * np.pi)},
        {"gains": (1.0, 1.0)},
        {"gains": (1.0, 0.0, 1.0)},
        {"fusion_weights": (1.0, -1.0, 1.0)},
        {"valid_range_mm": (4500.0, 500.0)},
        {"unwrap_tol_range_rad": (0.6,)},
        {"read_noise": -1.0},
        {"electrons_per_unit": 0.0},
        {"saturation_level": float("nan")},
        {"min_amplitude": "3"},
        {"unwrap_tol_exponent": float("inf")},
        {"freqs_hz": "80e6"},
        {"flying_pixel_filter": "yes"},
        {"edge_filter": 1},
        {"flying_max_edge": 0.0},
        {"edge_ir_floor": 0.0},
        {"edge_close_delta_mm": -1.0},
    ],
)
def test_bad_profile_raises(kwargs):
    with pytest.raises(ParameterError, match="ToFProfile") as info:
        ToFProfile(**kwargs)
    # The message names the first field given, the one at fault.
    assert info.value.field == f"ToFProfile.{next(iter(kwargs))}"
    assert info.value.expected.startswith("expected ")


def test_profile_coerces_and_normalises():
    prof = ToFProfile(freqs_hz=[80e6, 16e6, 120e6], fusion_weights=np.array([2, 0, 2]), flying_pixel_filter=np.bool_(0))
    assert prof.freqs_hz == (80e6, 16e6, 120e6) and all(type(f) is float for f in prof.freqs_hz)
    assert prof.fusion_weights == (0.5, 0.0, 0.5)
    assert prof.flying_pixel_filter is False
    assert prof.wrap_ratios == (10, 2, 15)
    with pytest.raises(ParameterError, match=r"ToFProfile\.wavelength_nm: expected a near-infrared emitter wavelength"):
        ToFProfile(wavelength_nm=250.0)
    assert ToFProfile(electrons_per_unit=math.inf).electrons_per_unit == math.inf


def test_raw_samples_checks_against_the_profile():
    raw = np.zeros((3, 3, 2, 2), dtype=np.float64)
    out = KINECT.raw_samples(raw)
    assert out.dtype == np.float32 and out.shape == raw.shape
    with pytest.raises(ParameterError, match=r"raw_mean: expected shape \(F, K, H, W\) with F = 3 frequencies"):
        KINECT.raw_samples(np.zeros((3, 2, 2, 2)), "raw_mean")
    with pytest.raises(ParameterError, match="numeric array, got dtype <U1"):
        KINECT.raw_samples(np.full((3, 3, 1, 1), "a"))


def test_bad_inputs_raise():
    good_d = np.full((4, 5), 1000.0)
    good_a = np.full((4, 5), 100.0)
    rng = np.random.default_rng(0)
    with pytest.raises(GlassgaugeError, match="returns_amplitude"):
        simulate_raw(good_d, np.full((4, 6), 100.0), KINECT, rng)
    with pytest.raises(GlassgaugeError, match="returns_amplitude"):
        simulate_raw(good_d, -good_a, KINECT, rng)
    with pytest.raises(GlassgaugeError, match="returns_distance_mm"):
        simulate_raw(np.full(5, 1000.0), np.full(5, 1.0), KINECT, rng)
    with pytest.raises(GlassgaugeError, match="returns_distance_mm"):
        simulate_raw(np.full((4, 5), np.nan), good_a, KINECT, rng)
    with pytest.raises(GlassgaugeError, match="rng"):
        simulate_raw(good_d, good_a, KINECT, None)
    with pytest.raises(GlassgaugeError, match="offset"):
        simulate_raw(good_d, good_a, KINECT, rng, offset=np.ones((2, 4, 5)))
    with pytest.raises(GlassgaugeError, match="offset"):
        simulate_raw(good_d, good_a, KINECT, rng, offset=-1.0)
    with pytest.raises(GlassgaugeError, match="profile"):
        simulate_raw(good_d, good_a, "kinect", rng)
    raw = simulate_raw(good_d, good_a, KINECT, rng)
    with pytest.raises(GlassgaugeError, match="raw"):
        decode_raw(raw[:2], KINECT)
    with pytest.raises(GlassgaugeError, match="raw"):
        decode_raw(raw[:, :2], KINECT)
    with pytest.raises(GlassgaugeError, match="raw"):
        decode_raw(raw.reshape(9, 4, 5), KINECT)
    with pytest.raises(GlassgaugeError, match="ray_norm"):
        decode_raw(raw, KINECT, ray_norm=np.ones((5, 4)))
    with pytest.raises(GlassgaugeError, match="phase_rad"):
        unwrap_phases(np.zeros((2, 4)), KINECT)
    with pytest.raises(GlassgaugeError, match="freq_hz"):
        phase_to_distance(1.0, 0.0)
    with pytest.raises(GlassgaugeError, match="amplitude"):
        distance_sigma_mm(0.0)
    with pytest.raises(GlassgaugeError, match="offset"):
        distance_sigma_mm(np.ones(4), np.ones(2))


# --- raw expectation and noise ---------------------------------------------------


def test_expectation_plus_noise_is_simulate_raw():
    rng = np.random.default_rng(8)
    dist = np.stack([rng.uniform(600.0, 3000.0, (16, 20)), np.full((16, 20), np.nan)])
    amp = np.stack([rng.uniform(5.0, 400.0, (16, 20)), np.zeros((16, 20))])
    amp[1, 4:9, 5:12] = 30000.0  # a saturating specular spot on a few pixels
    dist[1, 4:9, 5:12] = 700.0
    mean = raw_expectation(dist, amp, KINECT)
    assert mean.dtype == np.float32 and mean.max() > KINECT.saturation_level
    np.testing.assert_array_equal(simulate_raw(dist, amp, KINECT, None, noise=False),
                                  np.clip(mean, -KINECT.saturation_level, KINECT.saturation_level))
    a = simulate_raw(dist, amp, KINECT, np.random.default_rng(9))
    b = add_raw_noise(mean, KINECT, np.random.default_rng(9), sigma=raw_noise_sigma(mean, KINECT))
    np.testing.assert_array_equal(a, b)
    # sigma^2 = max(C, 0) / e + sigma_r^2.
    np.testing.assert_allclose(raw_noise_sigma(mean, KINECT) ** 2,
                               np.maximum(mean, 0) / 108.0 + 1.35**2, rtol=1e-5)


def test_expectation_is_linear_in_the_returns():
    prof = ToFProfile(ambient_offset=250.0)
    rng = np.random.default_rng(10)
    dist = rng.uniform(500.0, 5000.0, (3, 12, 14))
    amp = rng.uniform(0.0, 300.0, (3, 12, 14)) * (rng.random((3, 12, 14)) < 0.4)
    whole = raw_expectation(dist, amp, prof)
    parts = raw_expectation(dist[:1], amp[:1], prof) + raw_expectation(dist[1:], amp[1:], prof, ambient=False)
    np.testing.assert_allclose(parts, whole, rtol=1e-5, atol=1e-3)


def test_box_muller_draws_are_standard_normal():
    z = _standard_normal(np.random.default_rng(11), (3, 3, 101, 67))
    assert z.dtype == np.float32 and z.shape == (3, 3, 101, 67)
    flat = z.astype(np.float64).ravel()
    n = flat.size
    assert abs(flat.mean()) < 5 / math.sqrt(n)
    assert flat.std() == pytest.approx(1.0, abs=5 * math.sqrt(0.5 / n))
    assert abs(stats.skew(flat)) < 5 * math.sqrt(6 / n)
    assert abs(stats.kurtosis(flat)) < 5 * math.sqrt(24 / n)
    assert (np.abs(flat) > 3).mean() == pytest.approx(2 * stats.norm.sf(3), rel=0.15)
    assert stats.kstest(flat, "norm").pvalue > 1e-3
    # The two halves of each Box-Muller pair are uncorrelated.
    half = (n + 1) // 2
    assert abs(np.corrcoef(flat[: n - half], flat[half:])[0, 1]) < 5 / math.sqrt(n / 2)


def test_float32_phases_unwrap_like_float64():
    rng = np.random.default_rng(12)
    dist = rng.uniform(0.0, JOINT_MM, 5000)
    phase = distance_to_phase(dist[None], FREQS[:, None], wrap=True)
    phase += rng.normal(0.0, 0.02, phase.shape)
    d64, c64 = unwrap_phases(phase, KINECT)
    d32, c32 = unwrap_phases(phase.astype(np.float32), KINECT)
    # Same wrap counts: the distances differ by float32 rounding of the phases only.
    assert circular_error(d32, d64, JOINT_MM).max() < 0.01
    np.testing.assert_allclose(c32, c64, atol=1e-5)


def test_decode_ir_is_the_amplitude_part_of_decode_raw():
    rng = np.random.default_rng(13)
    dist = rng.uniform(400.0, 6000.0, (2, 20, 24))
    amp = np.exp(rng.uniform(0.0, np.log(30000.0), (2, 20, 24)))
    raw = simulate_raw(dist, amp, KINECT, rng)
    raw[2, 1, 3, 4] = np.inf
    full, ir_only = decode_raw(raw, KINECT), decode_ir(raw, KINECT)
    np.testing.assert_array_equal(ir_only.ir, full.ir)
    np.testing.assert_array_equal(ir_only.amplitude, full.amplitude)
    mask = np.uint8(INVALID_LOW_AMPLITUDE | INVALID_SATURATED | INVALID_NONFINITE)
    np.testing.assert_array_equal(ir_only.reason, np.where(full.reason == INVALID_NONFINITE, full.reason,
                                                           full.reason & mask))
    assert (ir_only.reason & INVALID_SATURATED).any() and (ir_only.reason & INVALID_LOW_AMPLITUDE).any()
    assert ir_only.reason[3, 4] == INVALID_NONFINITE


# --- flying pixels ----------------------------------------------------------------


def _step_frame(step_mm, profile=KINECT, *, rows=10, cols=13, rng=None):
    """Depth step between columns: left 1000 mm (a = 200), right 1000 + step (a = 100).

    Column 6 sees both surfaces with equal amplitudes (75 each): its phasor sum has
    the mean phase at every frequency, so it reads the midpoint 1000 + step / 2.
    """
    dist = np.zeros((2, rows, cols))
    amp = np.zeros((2, rows, cols))
    dist[0, :, :7], amp[0, :, :6], amp[0, :, 6] = 1000.0, 200.0, 75.0
    dist[1, :, 6:], amp[1, :, 7:], amp[1, :, 6] = 1000.0 + step_mm, 100.0, 75.0
    raw = simulate_raw(dist, amp, profile, rng, noise=rng is not None)
    return filter_flying_pixels(decode_raw(raw, profile), profile), decode_raw(raw, profile)


@pytest.mark.parametrize("step_mm", [150.0, 190.0, 220.0, 400.0, 600.0])
def test_edge_filter_flags_the_mixed_column_of_a_depth_step(step_mm):
    # Edge-aware filter alone (libfreenect2 thresholds): the midpoint pixel is step / 2 from
    # both sides, so it is an edge iff step / 2 > 50, > 30 and > 100 mm: steps above 200 mm.
    prof = ToFProfile(flying_pixel_filter=False)
    frame, unfiltered = _step_frame(step_mm, prof)
    assert unfiltered.valid.all()
    np.testing.assert_allclose(unfiltered.distance_mm[:, 6], 1000.0 + step_mm / 2, atol=0.01)
    flying = (frame.reason & INVALID_FLYING) != 0
    expect = np.zeros_like(flying)
    if step_mm / 2 > 100.0:
        expect[1:-1, 6] = True  # never on the image border
    np.testing.assert_array_equal(flying, expect)
    np.testing.assert_array_equal(frame.valid, ~expect)
    assert np.isnan(frame.distance_mm[expect]).all()
    np.testing.assert_array_equal(frame.distance_mm[~expect], unfiltered.distance_mm[~expect])


@pytest.mark.parametrize("step_mm", [300.0, 450.0, 624.5, 900.0, 1249.0])
def test_max_edge_test_closed_form_at_a_phase_jump(step_mm):
    # A pixel next to the step has 3 neighbours across it (5 for the mixed column's own
    # neighbours aside): e_f = 3 (1 - cos(dphi_f)) / 2; flagged iff max_f e_f >= 2.5.
    prof = ToFProfile(edge_filter=False)
    dist = np.full((9, 12), 1000.0)
    dist[:, 6:] += step_mm
    raw = simulate_raw(dist, np.full(dist.shape, 150.0), prof, None, noise=False)
    frame = filter_flying_pixels(decode_raw(raw, prof), prof)
    dphi = distance_to_phase(step_mm, FREQS)
    flagged = np.max(3 * (1 - np.cos(dphi)) / 2) >= 2.5
    flying = (frame.reason & INVALID_FLYING) != 0
    expect = np.zeros_like(flying)
    expect[1:-1, 5:7] = flagged
    np.testing.assert_array_equal(flying, expect)
    # Half a 120 MHz wavelength (624.5 mm) and about half an 80 MHz one (900 mm) flag.
    assert flagged == (step_mm in (624.5, 900.0))


def test_no_flying_pixels_on_a_smooth_tilted_plane_at_kinect_noise():
    # A plane tilted ~50 degrees along x and 20 along y at 0.9-1.2 m, dim (a = 30) and bright.
    rng = np.random.default_rng(14)
    v, u = np.mgrid[0:64, 0:80].astype(np.float64)
    dist = 900.0 + 3.0 * u + 1.0 * v
    for a in (30.0, 300.0):
        for _ in range(3):
            raw = simulate_raw(dist, np.full(dist.shape, a) * rng.uniform(0.9, 1.1, dist.shape), KINECT, rng)
            frame = filter_flying_pixels(decode_raw(raw, KINECT), KINECT)
            assert not (frame.reason & INVALID_FLYING).any()
            assert frame.valid.all()


def test_flying_filter_with_noise_keeps_both_sides_of_a_step():
    rng = np.random.default_rng(15)
    frame, _ = _step_frame(400.0, rows=30, cols=13, rng=rng)
    flying = (frame.reason & INVALID_FLYING) != 0
    assert flying[1:-1, 6].mean() > 0.9
    assert not flying[:, :5].any() and not flying[:, 8:].any()


def test_flying_filter_switches_ray_norm_and_bad_input():
    frame = _step_frame(400.0)[1]
    off = ToFProfile(flying_pixel_filter=False, edge_filter=False)
    assert filter_flying_pixels(frame, off) is frame
    # The depth thresholds apply to z = d / ray_norm: the 400 mm step becomes 160 mm in z.
    norm = np.full(frame.valid.shape, 2.5)
    edge_only = ToFProfile(flying_pixel_filter=False)
    assert not (filter_flying_pixels(frame, edge_only, ray_norm=norm).reason & INVALID_FLYING).any()
    assert (filter_flying_pixels(frame, edge_only).reason & INVALID_FLYING).any()
    assert reason_names(INVALID_FLYING) == ("flying",)
    with pytest.raises(GlassgaugeError, match="frame"):
        filter_flying_pixels(frame.distance_mm, KINECT)  # type: ignore[arg-type]
    with pytest.raises(GlassgaugeError, match="ray_norm"):
        filter_flying_pixels(frame, KINECT, ray_norm=np.ones((3, 3)))
    with pytest.raises(GlassgaugeError, match="profile"):
        filter_flying_pixels(frame, "kinect")  # type: ignore[arg-type]
    with pytest.raises(GlassgaugeError, match="raw_mean"):
        add_raw_noise(np.zeros((3, 2, 4, 4)), KINECT, np.random.default_rng(0))
    with pytest.raises(GlassgaugeError, match="rng"):
        add_raw_noise(np.zeros((3, 3, 4, 4)), KINECT, None)  # type: ignore[arg-type]
    with pytest.raises(GlassgaugeError, match="sigma"):
        add_raw_noise(np.zeros((3, 3, 4, 4)), KINECT, np.random.default_rng(0), sigma=np.ones((3, 3, 4, 5)))
    assert isinstance(frame, ToFFrame)
