"""Window filters of the reconstruction: masked means, local polynomial fits, debiasing, chi-square."""

from __future__ import annotations

import numpy as np
import pytest

from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct.filters import (
    debiased_box_mean,
    edge_regions,
    local_plane_fit,
    local_polynomial_fit,
    masked_box_mean,
    plane_from_neighbours,
    window_chi2,
)


def _mask() -> np.ndarray:
    m = np.ones((48, 56), bool)
    m[:, :3] = False
    m[18:23, 25:34] = False  # a hole
    m[40:, 45:] = False  # a corner cut
    return m


def _grid(shape):
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    return uu, vv


def test_polynomial_fit_is_exact_for_its_degree_next_to_holes_and_regions():
    m = _mask()
    uu, vv = _grid(m.shape)
    labels = np.where(uu < 30, 1, 2) * m
    plane = 4.0 + 0.3 * uu - 0.2 * vv
    quad = plane + 0.01 * uu * uu - 0.02 * uu * vv + 0.005 * vv * vv
    values = np.stack([plane, quad], -1)
    fit, lev, rss, count = local_plane_fit(plane, m, 9, labels=labels)
    np.testing.assert_allclose(fit[m], plane[m], atol=1e-9)
    assert np.nanmax(rss[m]) < 1e-9
    assert np.all(lev[m] >= 1.0 / count[m] - 1e-12)
    coef, _, _, mons = local_polynomial_fit(values, m, 9, degree=2, labels=labels)
    np.testing.assert_allclose(coef[..., 1, 0][m], quad[m], atol=1e-8)
    # The gradient and half the Hessian come out as the coefficients.
    assert mons[1:] == [(1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]
    du = coef[..., 1, 1][m]
    np.testing.assert_allclose(du, (0.3 + 0.02 * uu - 0.02 * vv)[m], atol=1e-8)
    np.testing.assert_allclose(coef[..., 1, 3][m], 0.01, atol=1e-9)


def test_plane_leverage_is_the_variance_of_the_fit():
    m = _mask()
    rng = np.random.default_rng(0)
    draws = rng.normal(size=(*m.shape, 150))
    fit, lev, _, _ = local_plane_fit(draws, m, 9)
    for pix in [(25, 40), (0, 3), (17, 30), (47, 10)]:  # interior, corner, hole edge, border
        assert fit[pix].var() == pytest.approx(lev[pix], rel=0.3)


def test_debiased_mean_removes_gradient_and_curvature_bias():
    m = _mask()
    uu, vv = _grid(m.shape)
    f = np.stack([10 + 0.3 * uu - 0.1 * vv + 0.01 * uu * uu - 0.02 * uu * vv, 3 - 0.2 * uu], -1)
    box, _ = masked_box_mean(f, m, 9)
    out, count = debiased_box_mean(f, m, 9)
    assert np.nanmax(np.abs(box - f)[m]) > 1.0
    assert np.nanmax(np.abs(out - f)[m]) < 1e-9
    # Size 1 is the identity.
    same, _ = debiased_box_mean(f, m, 1)
    np.testing.assert_allclose(same[m], f[m])
    assert count.shape == m.shape


def test_cubic_debiasing_is_exact_on_cubics_and_equal_to_quadratic_inside():
    """Where the mask cuts the window the quadratic debias extrapolates a cubic; the cubic one does not."""
    m = _mask()
    uu, vv = _grid(m.shape)
    f = 2.0 + 0.1 * uu + 0.004 * uu * uu * vv - 0.0003 * vv**3 + 0.002 * uu**3 / 10
    quad, _ = debiased_box_mean(f, m, 9)
    cubic, _ = debiased_box_mean(f, m, 9, degree=3)
    np.testing.assert_allclose(cubic[m], f[m], atol=1e-7)
    # A cut window (beside the hole, on the frame's edge) leaves a cubic remainder in the quadratic debias.
    assert abs(quad[17, 28] - f[17, 28]) > 1e-3 and abs(quad[10, 3] - f[10, 3]) > 1e-3
    # Whole, symmetric windows (the mean's and the wide fit's): the cubic monomials' means vanish, the two agree.
    full = np.ones((60, 60), bool)
    uu, vv = _grid(full.shape)
    g = 0.004 * uu * uu * vv - 0.0003 * vv**3
    assert debiased_box_mean(g, full, 9)[0][30, 30] == pytest.approx(g[30, 30], abs=1e-9)


def test_debiased_mean_effective_count_matches_its_variance():
    yy, xx = np.mgrid[0:60, 0:60]
    m = (yy - 30) ** 2 + (xx - 30) ** 2 < 26**2
    rng = np.random.default_rng(1)
    draws = rng.normal(size=(*m.shape, 150))
    est, _ = debiased_box_mean(draws, m, 9)
    _, count = debiased_box_mean(draws[..., 0], m, 9)
    var = est.var(axis=-1)
    box_count = masked_box_mean(np.ones(m.shape), m, 9)[1]
    for pix in [(30, 30), (30, 5), (6, 30), (12, 12)]:
        assert var[pix] == pytest.approx(1.0 / count[pix], rel=0.3)
    # The price of the debiasing: about 6 % in the interior, more on the edge.
    assert 0.85 < count[30, 30] / box_count[30, 30] < 1.0
    assert count[30, 5] < box_count[30, 5]


def test_window_chi2_is_one_for_stated_noise_and_flags_excess_scatter():
    m = _mask()
    uu, _ = _grid(m.shape)
    rng = np.random.default_rng(2)
    f = 5 + 0.2 * uu + rng.normal(0, 0.5, m.shape)
    chi2 = window_chi2(f, np.full(m.shape, 0.25), m, 9)
    assert np.nanmean(chi2[m]) == pytest.approx(1.0, abs=0.05)
    bad = f.copy()
    bad[30:34, 10:14] += rng.normal(0, 2.0, (4, 4))
    chi2_bad = window_chi2(bad, np.full(m.shape, 0.25), m, 9)
    assert chi2_bad[32, 12] > 2.0
    # No stated noise: no evidence either way.
    assert np.all(window_chi2(f, np.zeros(m.shape), m, 9)[m] == 1.0)


def test_edge_regions_split_steps_but_not_slopes():
    m = np.ones((40, 60), bool)
    uu, _ = _grid(m.shape)
    slope = 0.35 * uu  # 0.7 mm over two pixels: above a 0.6 mm jump, but no step
    assert len(np.unique(edge_regions(slope, m, jump=0.6)[m])) == 1
    step = slope + np.where(uu >= 30, 5.0, 0.0)
    labels = edge_regions(step, m, jump=0.6)
    assert labels[5, 10] != labels[5, 50]


def test_filters_reject_bad_window_sizes():
    m = np.ones((8, 8), bool)
    with pytest.raises(GlassgaugeError, match="window size"):
        local_polynomial_fit(np.zeros((8, 8)), m, 4)
    with pytest.raises(GlassgaugeError, match="degree"):
        local_polynomial_fit(np.zeros((8, 8)), m, 3, degree=4)


def test_plane_from_neighbours_extrapolates_a_plane_into_a_hole_and_needs_three_pixels():
    uu, vv = _grid((40, 50))
    plane = 3.0 + 0.2 * uu - 0.7 * vv
    ref = np.ones(plane.shape, bool)
    ref[10:20, 10:15] = False  # the plane at these pixels comes from their neighbours only
    fit, lev = plane_from_neighbours(plane, ref, 9)
    np.testing.assert_allclose(fit, plane, atol=1e-9)
    # Inside full windows the centre's variance is one pixel's over the window's 81.
    assert lev[30, 30] == pytest.approx(1.0 / 81.0)
    assert lev[15, 12] > lev[30, 30]
    lone = np.zeros(plane.shape, bool)
    lone[5, 5] = lone[5, 6] = True
    assert np.isnan(plane_from_neighbours(plane, lone, 9)[0][5, 5])
    with pytest.raises(GlassgaugeError, match="odd"):
        plane_from_neighbours(plane, ref, 4)
