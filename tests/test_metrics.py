"""Closed-form checks of glassgauge.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glassgauge.errors import GlassgaugeError
from glassgauge.metrics import (
    coverage,
    pixel_area_mm2,
    relative_error_percent,
    sample_point_grid,
    sample_points,
    thickness_error_stats,
    tolerance_check,
)

# --- thickness_error_stats -----------------------------------------------------------------


def test_error_stats_closed_form() -> None:
    truth = np.full((2, 3), 30.0)
    measured = truth + np.array([[1.0, -1.0, 3.0], [-3.0, np.nan, 0.0]])
    mask = np.array([[True, True, True], [True, True, False]])
    s = thickness_error_stats(measured, truth, mask)
    # Errors compared: 1, -1, 3, -3 (NaN and the masked pixel left out).
    assert s["n_pixels"] == 4
    assert s["bias_mm"] == 0.0
    assert s["rmse_mm"] == pytest.approx(math.sqrt(5.0))
    assert s["std_mm"] == pytest.approx(math.sqrt(5.0))
    assert s["mae_mm"] == 2.0
    assert s["max_abs_mm"] == 3.0
    assert s["p95_abs_mm"] == 3.0


@settings(max_examples=30, deadline=None)
@given(bias=st.floats(-5, 5), scale=st.floats(0.01, 2), seed=st.integers(0, 2**16))
def test_error_stats_bias_variance_decomposition(bias: float, scale: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = 25.0 + rng.random((8, 9))
    measured = truth + bias + scale * rng.standard_normal((8, 9))
    s = thickness_error_stats(measured, truth)
    # rmse^2 = bias^2 + std^2 for the population statistics.
    assert s["rmse_mm"] ** 2 == pytest.approx(s["bias_mm"] ** 2 + s["std_mm"] ** 2, rel=1e-9)
    assert s["mae_mm"] <= s["rmse_mm"] + 1e-12 and s["p95_abs_mm"] <= s["max_abs_mm"]


def test_error_stats_constant_offset_and_empty() -> None:
    truth = np.full((4, 4), 30.0)
    s = thickness_error_stats(truth + 0.25, truth)
    assert s["rmse_mm"] == pytest.approx(0.25) and s["bias_mm"] == pytest.approx(0.25)
    assert s["std_mm"] == pytest.approx(0.0, abs=1e-12)
    empty = thickness_error_stats(np.full((4, 4), np.nan), truth)
    assert empty["n_pixels"] == 0 and math.isnan(empty["rmse_mm"])


def test_error_stats_bad_input() -> None:
    with pytest.raises(GlassgaugeError, match="truth_mm"):
        thickness_error_stats(np.zeros((3, 3)), np.zeros((3, 4)))
    with pytest.raises(GlassgaugeError, match="mask"):
        thickness_error_stats(np.zeros((3, 3)), np.zeros((3, 3)), np.ones((3, 3)))
    with pytest.raises(GlassgaugeError, match="measured_mm"):
        thickness_error_stats(np.zeros(9), np.zeros(9))


# --- relative_error_percent ----------------------------------------------------------------


def test_relative_error_reproduces_paper_table_2() -> None:
    assert relative_error_percent(0.2586, 30.0) == pytest.approx(0.862)
    assert relative_error_percent(0.3417, 25.0) == pytest.approx(1.3668)
    assert math.isnan(relative_error_percent(float("nan"), 30.0))
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(GlassgaugeError, match="nominal_mm"):
            relative_error_percent(0.1, bad)


# --- tolerance_check -----------------------------------------------------------------------


def test_tolerance_check_closed_form() -> None:
    t = np.array([[30.0, 30.5, 29.5, 30.6], [29.4, np.nan, 30.1, 30.0]])
    result = tolerance_check(t, 30.0, 0.5)
    # |t - 30| = 0.5 is in tolerance; 0.6 is not; NaN is not checked.
    expected = np.array([[False, False, False, True], [True, False, False, False]])
    np.testing.assert_array_equal(result.failing, expected)
    assert result.failing_fraction == pytest.approx(2 / 7)
    assert result.passed is False
    assert tolerance_check(t, 30.0, 0.5, max_failing_fraction=0.3).passed is True
    assert tolerance_check(t, 30.0, 0.7).passed is True
    masked = tolerance_check(t, 30.0, 0.5, mask=~expected)
    assert masked.passed is True and masked.failing_fraction == 0.0
    passed, failing, fraction = result  # unpacks as a 3-tuple
    assert passed is False and failing.dtype == bool and fraction == result.failing_fraction


def test_tolerance_check_nothing_measured_does_not_pass() -> None:
    result = tolerance_check(np.full((3, 3), np.nan), 30.0, 0.5)
    assert result.passed is False and math.isnan(result.failing_fraction)
    assert not result.failing.any()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"nominal_mm": 0.0}, "nominal_mm"),
        ({"tolerance_mm": -0.1}, "tolerance_mm"),
        ({"tolerance_mm": float("nan")}, "tolerance_mm"),
        ({"max_failing_fraction": 1.0}, "max_failing_fraction"),
    ],
)
def test_tolerance_check_bad_input(kwargs: dict, match: str) -> None:
    args = {"nominal_mm": 30.0, "tolerance_mm": 0.5} | kwargs
    with pytest.raises(GlassgaugeError, match=match):
        tolerance_check(np.zeros((2, 2)), **args)


# --- coverage ------------------------------------------------------------------------------


def test_coverage_deterministic_quantiles() -> None:
    truth = np.zeros((5, 5))
    sigma = np.full((5, 5), 0.2)
    measured = (
        truth + 1.5 * sigma
    )  # 1.5 sigma: inside the 95 % (1.96) interval, outside 80 % (1.28)
    assert coverage(measured, truth, sigma, 0.95) == 1.0
    assert coverage(measured, truth, sigma, 0.80) == 0.0
    # k(0.6827) = 1.0000: errors of 0.999 sigma are covered, 1.001 sigma not.
    assert coverage(truth + 0.999 * sigma, truth, sigma, 0.6827) == 1.0
    assert coverage(truth + 1.001 * sigma, truth, sigma, 0.6827) == 0.0


def test_coverage_of_gaussian_errors_matches_level() -> None:
    rng = np.random.default_rng(3)
    sigma = rng.uniform(0.05, 0.5, (200, 200))
    truth = np.full(sigma.shape, 30.0)
    measured = truth + sigma * rng.standard_normal(sigma.shape)
    for level in (0.5, 0.9, 0.95):
        # Binomial sigma of the estimate is below 0.0025 for 40000 pixels.
        assert coverage(measured, truth, sigma, level) == pytest.approx(level, abs=0.01)
    # Understated uncertainty (half the true sigma) covers far less.
    assert coverage(measured, truth, sigma / 2, 0.95) < 0.75


def test_coverage_bad_input_and_empty() -> None:
    z = np.zeros((3, 3))
    assert math.isnan(coverage(z, z, np.full((3, 3), np.nan)))
    with pytest.raises(GlassgaugeError, match="level"):
        coverage(z, z, z, 1.0)
    with pytest.raises(GlassgaugeError, match="sigma_mm"):
        coverage(z, z, -np.ones((3, 3)))
    with pytest.raises(GlassgaugeError, match="sigma_mm"):
        coverage(z, z, np.ones((3, 4)))


# --- sample points -------------------------------------------------------------------------


@pytest.mark.parametrize("k", [1, 4, 10, 25])
def test_sample_point_grid_inside_and_spread(k: int) -> None:
    mask = np.zeros((40, 60), bool)
    mask[5:35, 8:52] = True
    mask[15:25, 25:35] = False  # a hole in the middle
    rows, cols = sample_point_grid(mask, k, window=5)
    assert rows.shape == cols.shape == (k,)
    assert len(set(zip(rows.tolist(), cols.tolist(), strict=True))) == k
    for r, c in zip(rows, cols, strict=True):
        assert mask[r - 2 : r + 3, c - 2 : c + 3].all()  # the whole window lies in the region
    again = sample_point_grid(mask, k, window=5)
    np.testing.assert_array_equal(again[0], rows)
    np.testing.assert_array_equal(again[1], cols)
    if k >= 10:
        # Spread: points in each half of the region, both ways.
        assert (rows < 20).any() and (rows >= 20).any()
        assert (cols < 30).any() and (cols >= 30).any()


def test_sample_point_grid_bad_input() -> None:
    small = np.zeros((10, 10), bool)
    small[2:6, 2:6] = True  # 4 x 4: no 5 x 5 window fits
    with pytest.raises(GlassgaugeError, match="mask"):
        sample_point_grid(small, 1, window=5)
    assert len(sample_point_grid(small, 4, window=3)[0]) == 4
    with pytest.raises(GlassgaugeError, match="window"):
        sample_point_grid(small, 1, window=4)
    with pytest.raises(GlassgaugeError, match="k"):
        sample_point_grid(small, 0)
    with pytest.raises(GlassgaugeError, match="mask"):
        sample_point_grid(small.astype(int), 1)


def test_sample_points_window_mean_of_a_linear_map() -> None:
    # The mean of a linear function over a symmetric window is its centre value.
    v, u = np.mgrid[0:30, 0:40].astype(float)
    thickness = 30.0 + 0.01 * u - 0.02 * v
    thickness[0, :] = np.nan  # outside the sampled windows: must not matter
    mask = np.zeros((30, 40), bool)
    mask[3:27, 3:37] = True
    rows, cols, values = sample_points(thickness, mask, 10, window=5)
    np.testing.assert_allclose(values, 30.0 + 0.01 * cols - 0.02 * rows, rtol=0, atol=1e-12)
    # NaN inside a window is skipped, not averaged as zero.
    holed = thickness.copy()
    holed[rows[0], cols[0]] = np.nan
    _, _, values2 = sample_points(holed, mask, 10, window=5)
    assert values2[0] == pytest.approx(values[0], abs=1e-12)
    # Without a mask the finite pixels are the region.
    r3, _, _ = sample_points(thickness, None, 3, window=3)
    assert (r3 >= 2).all()


# --- pixel_area_mm2 ------------------------------------------------------------------------


def test_pixel_area_of_planes() -> None:
    v, u = np.mgrid[0:6, 0:7].astype(float)
    flat = np.stack([0.5 * u, 0.25 * v, np.full(u.shape, 600.0)], axis=-1)
    np.testing.assert_allclose(pixel_area_mm2(flat), 0.125)
    # Tilt about the y axis by 30 degrees: the area grows by 1 / cos(30 deg).
    tilted = np.stack([0.5 * u, 0.25 * v, 600.0 + 0.5 * u * np.tan(np.pi / 6)], axis=-1)
    np.testing.assert_allclose(pixel_area_mm2(tilted), 0.125 / np.cos(np.pi / 6))
    flat[2, 3] = np.nan
    area = pixel_area_mm2(flat)
    assert np.isnan(area[2, 3]) and np.isnan(area[1, 3]) and np.isfinite(area[0, 0])
    with pytest.raises(GlassgaugeError, match="points_mm"):
        pixel_area_mm2(np.zeros((5, 3)))
