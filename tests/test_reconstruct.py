"""Reconstruction: exact traces through analytic objects set up here, both solvers, bad input.

The tracer below is independent of the package: planes and spheres, Snell's
law in vector form with the phase index, ToF length with the group index.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct import (
    LightPaths,
    Material,
    SolverParams,
    compute_light_paths,
    estimate_index,
    plate_closed_form,
    prepare_depth,
    reconstruct,
    solve_exit_distance,
    solve_front_distance,
    solve_segment,
)

N_PHASE, N_GROUP = 1.5098, 1.5249
SMALL = Intrinsics(width=80, height=64, fx=120.0, fy=120.0, cx=39.5, cy=31.5, dist=(0.05, -0.1, 0, 0, 0.02))


# ----------------------------------------------------------------------------- exact tracer
def _unit(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _refract(d, normal, eta):
    """Refract unit directions d at a surface with unit normal (any side), eta = n_from / n_to."""
    nn = np.where((np.sum(normal * d, -1) > 0)[..., None], -normal, normal)
    cos_i = -np.sum(nn * d, -1)
    sin2_t = eta**2 * (1 - cos_i**2)
    cos_t = np.sqrt(1 - sin2_t)
    return _unit(eta * d + (eta * cos_i - cos_t)[..., None] * nn)


class Plane:
    def __init__(self, point, normal):
        self.point = np.asarray(point, float)
        self.normal = _unit(np.asarray(normal, float))

    def hit(self, origin, d):
        lam = np.sum((self.point - origin) * self.normal, -1) / np.sum(d * self.normal, -1)
        return origin + lam[..., None] * d

    def normal_at(self, x):
        return np.broadcast_to(self.normal, x.shape)


class Sphere:
    """Sphere surface; the hit is the near (first) intersection ahead of the origin."""

    def __init__(self, centre, radius, near=True):
        self.c = np.asarray(centre, float)
        self.r = float(radius)
        self.near = near

    def hit(self, origin, d):
        oc = origin - self.c
        b = np.sum(oc * d, -1)
        disc = b * b - (np.sum(oc * oc, -1) - self.r**2)
        lam = -b - np.sqrt(disc) if self.near else -b + np.sqrt(disc)
        return origin + lam[..., None] * d

    def normal_at(self, x):
        return _unit(x - self.c)


def trace(front, back, boards, rays, n=N_PHASE, n_g=N_GROUP):
    """Exact paths: A1, A2, board points (K, H, W, 3), D, ground-truth thickness along N1."""
    a1 = front.hit(np.zeros(3), rays)
    u = _refract(rays, front.normal_at(a1), 1.0 / n)
    a2 = back.hit(a1, u)
    v2 = _refract(u, back.normal_at(a2), n)
    bpts = np.stack([b.hit(a2, v2) for b in boards])
    d = np.linalg.norm(a1, axis=-1) + n_g * np.linalg.norm(a2 - a1, axis=-1)
    d = d + np.linalg.norm(bpts[0] - a2, axis=-1)
    n1 = front.normal_at(a1)
    truth = np.linalg.norm(back.hit(a1, np.where((np.sum(n1 * rays, -1) < 0)[..., None], -n1, n1)) - a1, axis=-1)
    return a1, a2, bpts, d, truth


def _tilt(deg_x, deg_y=0.0):
    ax, ay = np.radians(deg_x), np.radians(deg_y)
    return _unit(np.array([np.sin(ay), np.sin(ax), -np.cos(ax) * np.cos(ay)]))


def plate_scene(thickness=30.0, tilt=(12.0, 5.0), front_z=650.0):
    nrm = _tilt(*tilt)
    front = Plane([0, 0, front_z], nrm)
    back = Plane(np.array([0, 0, front_z]) - thickness * nrm, nrm)
    return front, back


def wedge_scene(thickness=25.0, wedge_deg=3.0, front_z=650.0):
    nf = _tilt(8.0, 4.0)
    nb = _tilt(8.0 + wedge_deg, 4.0)
    front = Plane([0, 0, front_z], nf)
    back = Plane(np.array([0, 0, front_z]) - thickness * nf, nb)
    return front, back


def curved_scene(centre_thickness=30.0, radius=2000.0, front_z=640.0):
    # Plano-convex: spherical front, flat back tilted by 2 degrees.
    front = Sphere([0, 0, front_z + radius], radius, near=True)
    back = Plane([0, 0, front_z + centre_thickness], _tilt(2.0, 0.0))
    return front, back


BOARDS = [Plane([0, 0, 800.0], [0.02, -0.01, -1.0]), Plane([0, 0, 900.0], [0.02, -0.01, -1.0])]


def light_paths(scene, *, boards=BOARDS, intr=SMALL, rng=None, sigma_d=0.0, sigma_b=0.0, mount_px=0):
    """Light paths of a traced scene; an opaque mount on the front plane fills a border of mount_px."""
    rays = pixel_rays(intr)
    _, _, bpts, d, truth = trace(*scene, boards, rays)
    if rng is not None:
        d = d + rng.normal(0, sigma_d, d.shape)
        # Decoded board points move within the board plane (its depth is fitted over many pixels).
        noise = rng.normal(0, sigma_b, bpts.shape)
        nb = boards[0].normal
        bpts = bpts + noise - np.sum(noise * nb, -1)[..., None] * nb
    mount = None
    if mount_px:
        mount = np.ones(d.shape, bool)
        mount[mount_px:-mount_px, mount_px:-mount_px] = False
        front = scene[0]
        d = np.where(mount, np.linalg.norm(front.hit(np.zeros(3), rays), axis=-1), d)
        if rng is not None:
            d = np.where(mount, d + rng.normal(0, sigma_d, d.shape), d)
    lp = compute_light_paths(
        rays, bpts, d, sigma_path_mm=sigma_d, sigma_board_mm=sigma_b,
        valid=None if mount is None else ~mount, mount=mount,
    )
    return lp, np.where(lp.valid, truth, np.nan)


MAT = Material(N_PHASE, N_GROUP)
# Exact traces have no mixed returns beside the mount: no margin around it.
EXACT = SolverParams(window=1, iterations=30, edge_margin_px=0)


# ----------------------------------------------------------------------------- eq. 7 and its dual
def test_segment_at_normal_incidence_matches_closed_form():
    # P on the ray at distance p: s = (n_g p - L) / (n_g - 1).
    v = np.array([[0.0, 0.0, 1.0]])
    p, ell = 700.0, 720.0
    s, ok = solve_segment(p * v, v, np.array([ell]), N_GROUP)
    assert ok[0]
    assert s[0] == pytest.approx((N_GROUP * p - ell) / (N_GROUP - 1.0), abs=1e-9)


@pytest.mark.parametrize("scene", [plate_scene(), wedge_scene(), curved_scene()], ids=["plate", "wedge", "curved"])
def test_front_and_exit_distance_invert_exact_trace(scene):
    rays = pixel_rays(SMALL)
    a1, a2, bpts, d, _ = trace(*scene, BOARDS, rays)
    v2 = _unit(bpts[1] - bpts[0])
    t_true = np.linalg.norm(bpts[0] - a2, axis=-1)
    s_true = np.linalg.norm(a1, axis=-1)
    s, ok = solve_front_distance(t_true, rays, bpts[0], v2, d, N_GROUP)
    t, ok2 = solve_exit_distance(s_true, rays, bpts[0], v2, d, N_GROUP)
    good = truth_ok = np.isfinite(d)
    assert ok[truth_ok].mean() > 0.99 and ok2[truth_ok].mean() > 0.99
    good = ok & ok2
    np.testing.assert_allclose(s[good], s_true[good], atol=1e-8)
    np.testing.assert_allclose(t[good], t_true[good], atol=1e-8)


def test_infeasible_path_is_flagged_not_clamped():
    v = np.array([[0.0, 0.0, 1.0]])
    # Optical length shorter than the straight distance: no physical root.
    s, ok = solve_segment(700.0 * v, v, np.array([650.0]), N_GROUP)
    assert not ok[0] and np.isnan(s[0])


# ----------------------------------------------------------------------------- closed form
def test_plate_closed_form_matches_exact_trace_with_separate_indices():
    rays = pixel_rays(SMALL)
    scene = plate_scene(thickness=30.0, tilt=(20.0, 0.0))
    _, _, bpts, d, truth = trace(*scene, BOARDS, rays)
    cf = plate_closed_form(rays, bpts[0], d, N_PHASE, N_GROUP)
    assert cf.feasible.all()
    np.testing.assert_allclose(cf.thickness_mm, truth, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(cf.normal * scene[0].normal, -1)), 1.0, atol=1e-12)


def test_plate_closed_form_flags_second_root_and_infeasible():
    v1 = np.array([[[0.0, 0.0, 1.0]]])
    b1 = np.array([[[5.0, 0.0, 700.0]]])
    # n_g delta > E: both roots positive.
    cf = plate_closed_form(v1, b1, np.array([[700.0 + 7.0]]), N_PHASE, N_GROUP)
    assert cf.feasible[0, 0] and cf.ambiguous[0, 0]
    # E^2 < (n_g^2 - 1) delta^2: no root.
    cf = plate_closed_form(v1, b1, np.array([[700.0 + 2.0]]), N_PHASE, N_GROUP)
    assert not cf.feasible[0, 0] and np.isnan(cf.thickness_mm[0, 0])


# ----------------------------------------------------------------------------- depth preparation
def test_prepare_depth_excludes_invalid_frames():
    stack = np.array([[[100.0, 0.0]], [[102.0, np.nan]], [[0.0, -5.0]]], dtype=np.float32)
    mean, std, count = prepare_depth(stack)
    assert mean[0, 0] == pytest.approx(101.0)
    assert std[0, 0] == pytest.approx(np.std([100.0, 102.0], ddof=1))
    assert count.tolist() == [[2, 0]]
    assert np.isnan(mean[0, 1]) and np.isnan(std[0, 1])


def test_prepare_depth_rejects_wrong_shape():
    with pytest.raises(GlassgaugeError, match="depth stack"):
        prepare_depth(np.ones((4, 5)))


# ----------------------------------------------------------------------------- default solver, noise free
@pytest.mark.parametrize(
    "scene,mount_px",
    [(plate_scene(), 4), (wedge_scene(), 0), (curved_scene(), 0)],
    ids=["plate+mount", "wedge", "curved"],
)
def test_default_solver_recovers_noise_free_truth(scene, mount_px):
    lp, truth = light_paths(scene, mount_px=mount_px)
    # Without a mount the wedge and the lens fix their position through the normal consistency.
    rec = reconstruct(lp, MAT, EXACT if mount_px else SolverParams(window=1, iterations=30, position_cue="data"))
    assert rec.converged, rec.message
    assert rec.valid[lp.valid].mean() > 0.99
    err = rec.thickness_mm - truth
    assert np.nanmax(np.abs(err)) < 1e-3
    a1 = scene[0].hit(np.zeros(3), lp.rays)
    front_err = np.linalg.norm(rec.front_mm - a1, axis=-1)[rec.valid]
    assert rec.position_determined
    assert front_err.max() < 1e-3
    cos = np.abs(np.sum(rec.front_normal * scene[0].normal_at(a1), -1))[rec.valid]
    assert cos.min() > 1 - 1e-9


def test_plate_position_is_undetermined_without_a_cue():
    lp, truth = light_paths(plate_scene())
    rec = reconstruct(lp, MAT, EXACT)
    assert not rec.position_determined and rec.position_source == "undetermined"
    assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 1e-9


def test_data_position_is_only_claimed_when_asked_for():
    lp, truth = light_paths(wedge_scene())
    rec = reconstruct(lp, MAT, EXACT)
    assert not rec.position_determined and rec.position_source == "undetermined"
    err = np.abs(rec.thickness_mm - truth)
    # The position may be anywhere physically possible: the uncertainty holds every such position.
    assert np.all(err[rec.valid] <= 1.96 * rec.uncertainty_mm[rec.valid])
    data = reconstruct(lp, MAT, replace(EXACT, position_cue="data"))
    assert data.position_determined and data.position_source == "data"
    assert np.isfinite(data.position_std_mm) and data.thickness_determined
    assert np.nanmax(np.abs(data.thickness_mm - truth)) < 1e-3


def test_distance_cue_sets_mean_front_range():
    lp, _ = light_paths(plate_scene())
    rec = reconstruct(lp, MAT, SolverParams(window=1, position_cue="distance", distance_mm=612.0))
    assert rec.position_source == "distance"
    s = np.linalg.norm(rec.front_mm, axis=-1)[rec.valid]
    assert np.mean(s) == pytest.approx(612.0, abs=1e-9)


def test_mount_cue_without_mount_pixels_is_an_error():
    lp, _ = light_paths(plate_scene())
    with pytest.raises(GlassgaugeError, match="mount"):
        reconstruct(lp, MAT, SolverParams(position_cue="mount"))


# ----------------------------------------------------------------------------- noise
def test_window_on_linear_quantities_removes_norm_bias_and_uncertainty_covers():
    rng = np.random.default_rng(3)
    scene = plate_scene(thickness=30.0, tilt=(10.0, 5.0))
    lp, truth = light_paths(scene, rng=rng, sigma_d=0.3, sigma_b=1.0, mount_px=4)
    raw = reconstruct(lp, MAT, SolverParams(window=1))
    smooth = reconstruct(lp, MAT, SolverParams(window=9))
    bias_raw = np.nanmean(raw.thickness_mm - truth)
    err = smooth.thickness_mm - truth
    # Board noise inflates |o| and so biases the per-pixel closed form.
    assert bias_raw < -0.05
    assert abs(np.nanmean(err)) < 0.05
    assert np.sqrt(np.nanmean(err**2)) < 0.5 * np.sqrt(np.nanmean((raw.thickness_mm - truth) ** 2))
    inside = np.abs(err) <= 1.96 * smooth.uncertainty_mm
    assert 0.8 < inside[smooth.valid].mean() <= 1.0


def _pooled_coverage(make, params=None, seeds=4):
    """Coverage of the 95 % interval over several noise draws (one draw's pixels are correlated)."""
    inside, zs = [], []
    for seed in range(seeds):
        lp, truth = make(np.random.default_rng(100 + seed))
        rec = reconstruct(lp, MAT, SolverParams() if params is None else params)
        z = ((rec.thickness_mm - truth) / rec.uncertainty_mm)[rec.valid]
        inside.append(np.abs(z) <= 1.96)
        zs.append(z)
    return float(np.concatenate(inside).mean()), float(np.concatenate(zs).std()), rec


def test_measured_model_uncertainty_covers_on_a_noisy_wedge():
    # The wedge takes the measured-exit model: its thickness uncertainty is the
    # linearisation of that model (not the plate closed form) with the
    # debiased window's effective count. The old closed-form sigma covered 0.57 here.
    cov, zstd, rec = _pooled_coverage(
        lambda rng: light_paths(wedge_scene(), rng=rng, sigma_d=0.1, sigma_b=0.05, mount_px=4), seeds=3
    )
    assert rec.extra["exit_mode"] == "measured"
    assert 0.92 < cov < 0.985
    assert 0.85 < zstd < 1.15


def _contaminated_plate(rng, ring_bias_mm=0.0, outlier_fraction=0.0):
    """A noisy plate whose depth has the simulator's contamination: a mixed ring next to
    the mount (the lens blur mixes the mount's shorter return in) and sparse short
    returns of 4-5.5 sigma, below the 6 sigma outlier test (a specular halo)."""
    sigma_d = 0.3
    lp, truth = light_paths(plate_scene(), rng=rng, sigma_d=sigma_d, sigma_b=0.05, mount_px=4)
    d = lp.path_mm.copy()
    assert lp.mount is not None
    ring = ndimage.binary_dilation(lp.mount, iterations=2) & ~lp.mount
    d[ring] -= ring_bias_mm
    hit = (rng.random(d.shape) < outlier_fraction) & lp.valid
    d[hit] -= rng.uniform(4 * sigma_d, 5.5 * sigma_d, d.shape)[hit]
    bad = compute_light_paths(
        lp.rays, lp.board_mm, d, sigma_path_mm=sigma_d, sigma_board_mm=0.05, valid=lp.valid, mount=lp.mount
    )
    return bad, truth


def test_mixed_ring_next_to_the_mount_is_not_measured():
    # Without the edge margin the ring biases every window that reaches it (coverage 0.76 before).
    cov, _, rec = _pooled_coverage(lambda rng: _contaminated_plate(rng, ring_bias_mm=0.3))
    assert 0.93 < cov < 0.975
    lp, _ = _contaminated_plate(np.random.default_rng(0), ring_bias_mm=0.3)
    assert lp.mount is not None
    ring = ndimage.binary_dilation(lp.mount, iterations=2) & ~lp.mount
    assert not rec.valid[ring].any()
    cov_off, _, _ = _pooled_coverage(
        lambda rng: _contaminated_plate(rng, ring_bias_mm=0.3), SolverParams(edge_margin_px=0)
    )
    assert cov_off < cov - 0.05


def test_sparse_contaminated_returns_are_clipped():
    # 4 % of the pixels read 4-5.5 sigma short: the 3 sigma clip against the local plane
    # removes them (coverage 0.66 without it, in the code before).
    cov, _, _ = _pooled_coverage(lambda rng: _contaminated_plate(rng, outlier_fraction=0.04))
    assert 0.93 < cov < 0.975
    cov_off, _, _ = _pooled_coverage(
        lambda rng: _contaminated_plate(rng, outlier_fraction=0.04), SolverParams(clip_sigma=0.0)
    )
    assert cov_off < cov - 0.05


def test_window_debiasing_makes_the_measured_model_exact_on_noise_free_data():
    # The window mean is biased where the mask cuts the window (first order) and by the
    # data's curvature (second order); the measured model needs D, B1, V2 consistent.
    lp, truth = light_paths(wedge_scene(), mount_px=4)
    params = SolverParams(window=9, iterations=30, edge_margin_px=0)
    rec = reconstruct(lp, MAT, params)
    assert rec.extra["exit_mode"] == "measured"
    # Exact for data quadratic over the 27 px wide window; the coarse test camera (5 mm
    # pixels) leaves higher orders of 0.01-0.02 mm. The plain window mean is 7 mm off.
    assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 0.03
    plain = reconstruct(lp, MAT, replace(params, debias_window=False))
    assert np.nanmax(np.abs(plain.thickness_mm - truth)) > 0.5


def test_lm_derivatives_are_the_finite_differences():
    from glassgauge.reconstruct.front import FrontGeometry, PixelModel

    lp, _ = light_paths(wedge_scene())
    geo = FrontGeometry(lp.rays, lp.board1_mm, lp.exit_dir, lp.path_mm, None, lp.valid)  # type: ignore[arg-type]
    model = PixelModel(geo, lp.valid, N_PHASE, N_GROUP)
    s = np.linalg.norm(wedge_scene()[0].hit(np.zeros(3), lp.rays), axis=-1)[lp.valid]
    _, _, sn1, sn2, ok, u, length = model.evaluate(s)
    analytic = model.derivatives(u, length, sn1, sn2)
    h = 1e-4
    plus, minus = model.evaluate(s + h), model.evaluate(s - h)
    for k in range(4):
        numeric = (plus[k] - minus[k]) / (2 * h)
        np.testing.assert_allclose(analytic[k][ok], numeric[ok], atol=1e-6)


# ----------------------------------------------------------------------------- paper solver
TINY = Intrinsics(width=32, height=24, fx=48.0, fy=48.0, cx=15.5, cy=11.5)


def test_paper_solver_runs_and_reports_non_convergence():
    lp, truth = light_paths(plate_scene(thickness=20.0, tilt=(8.0, 3.0)), intr=TINY)
    rec = reconstruct(lp, MAT, SolverParams(solver="paper", paper_iterations=150))
    assert rec.solver == "paper"
    assert rec.extra["energy"] < rec.extra["energy_start"]
    assert np.nanmedian(np.abs(rec.thickness_mm - truth)) < 0.5
    short = reconstruct(lp, MAT, SolverParams(solver="paper", paper_iterations=2))
    assert not short.converged and "before the gradient" in short.message


def test_bad_depth_pixels_do_not_leak_into_the_window():
    rng = np.random.default_rng(5)
    lp, truth = light_paths(plate_scene(), rng=rng, sigma_d=0.2, sigma_b=0.3, mount_px=4)
    d = lp.path_mm.copy()
    d[30, 40] -= 90.0  # a mixed return far too short
    d[20, 20] += 40.0
    d[44:47, 50:53] = np.nan  # a hole: its neighbours are not measured
    bad = compute_light_paths(
        lp.rays, lp.board_mm, d, sigma_path_mm=0.2, sigma_board_mm=0.3, valid=lp.valid, mount=lp.mount
    )
    rec = reconstruct(bad, MAT, SolverParams(window=9, hole_margin_px=2))
    assert not rec.valid[30, 40] and not rec.valid[20, 20]
    assert not rec.valid[42:49, 48:55].any()
    err = rec.thickness_mm - truth
    assert np.nanmax(np.abs(err[25:35, 35:45])) < 0.3


# ----------------------------------------------------------------------------- refractive index
def test_index_from_known_thickness_region():
    lp, _ = light_paths(plate_scene(thickness=30.0))
    region = np.zeros(lp.shape, bool)
    region[20:40, 20:50] = True
    est = estimate_index(lp, 30.0, region, window=1, dispersion=N_GROUP - N_PHASE)
    assert est.n_group == pytest.approx(N_GROUP, abs=1e-6)
    rec = reconstruct(
        lp, Material(None, None), SolverParams(window=1, index_dispersion=N_GROUP - N_PHASE),
        known_thickness_mm=30.0, known_region=region,
    )
    assert rec.n == pytest.approx(N_PHASE, abs=1e-6) and rec.n_std >= 0


def test_index_uncertainty_is_consistent_with_noise():
    rng = np.random.default_rng(11)
    lp, _ = light_paths(plate_scene(thickness=30.0), rng=rng, sigma_d=0.3, sigma_b=0.3)
    region = np.ones(lp.shape, bool)
    est = estimate_index(lp, 30.0, region, window=9, dispersion=N_GROUP - N_PHASE)
    assert 0 < est.n_group_std < 0.01
    assert abs(est.n_group - N_GROUP) < 4 * est.n_group_std + 1e-4


# ----------------------------------------------------------------------------- bad input
def test_fewer_than_two_board_positions():
    lp, _ = light_paths(plate_scene())
    with pytest.raises(GlassgaugeError, match="K >= 2"):
        compute_light_paths(lp.rays, lp.board_mm[:1], lp.path_mm)


def test_coincident_board_points():
    lp, _ = light_paths(plate_scene())
    same = np.stack([lp.board1_mm, lp.board1_mm])
    with pytest.raises(GlassgaugeError, match="coincides"):
        compute_light_paths(lp.rays, same, lp.path_mm)
    # A few coincident pixels are masked, not an error.
    part = lp.board_mm.copy()
    part[1, :5] = part[0, :5]
    ok = compute_light_paths(lp.rays, part, lp.path_mm)
    assert not ok.valid[:5].any() and ok.valid[5:].all()


def test_index_not_above_one():
    lp, _ = light_paths(plate_scene())
    with pytest.raises(GlassgaugeError):
        reconstruct(lp, Material(1.0, 1.5))
    with pytest.raises(GlassgaugeError, match="n_group"):
        solve_segment(np.ones((1, 3)), np.ones((1, 3)), np.ones(1), 0.9)


def test_missing_index_without_known_region():
    lp, _ = light_paths(plate_scene())
    with pytest.raises(GlassgaugeError, match="no refractive index"):
        reconstruct(lp, Material(None, None))


def test_nan_depth_is_masked():
    lp, truth = light_paths(plate_scene())
    d = lp.path_mm.copy()
    d[10:14, 30:40] = np.nan
    d[0, 0] = 0.0
    lp2 = compute_light_paths(lp.rays, lp.board_mm, d)
    assert not lp2.valid[10:14, 30:40].any() and not lp2.valid[0, 0]
    rec = reconstruct(lp2, MAT, EXACT)
    assert np.isnan(rec.thickness_mm[10:14, 30:40]).all()
    assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 1e-9


def test_mismatched_sizes():
    lp, _ = light_paths(plate_scene())
    with pytest.raises(GlassgaugeError, match="path_mm"):
        compute_light_paths(lp.rays, lp.board_mm, lp.path_mm[:-1])
    with pytest.raises(GlassgaugeError, match="board_mm"):
        compute_light_paths(lp.rays, lp.board_mm[:, :-1], lp.path_mm)


def test_solver_params_validation():
    with pytest.raises(GlassgaugeError, match="solver"):
        SolverParams(solver="magic")
    with pytest.raises(GlassgaugeError, match="window"):
        SolverParams(window=4)
    with pytest.raises(GlassgaugeError, match="distance_mm"):
        SolverParams(position_cue="distance")
    with pytest.raises(GlassgaugeError, match="edge_margin_px"):
        SolverParams(edge_margin_px=-1)
    with pytest.raises(GlassgaugeError, match="clip_sigma"):
        SolverParams(clip_sigma=-3.0)


def test_light_paths_type_is_checked():
    with pytest.raises(GlassgaugeError, match="LightPaths"):
        reconstruct({"rays": None}, MAT)  # type: ignore[arg-type]


def test_exit_line_fit_with_three_positions():
    rays = pixel_rays(SMALL)
    scene = wedge_scene()
    boards = [*BOARDS, Plane([0, 0, 1000.0], [0.02, -0.01, -1.0])]
    _, _, bpts, _, _ = trace(*scene, boards, rays)
    from glassgauge.reconstruct import fit_exit_lines

    v2 = fit_exit_lines(bpts, rays)
    np.testing.assert_allclose(v2, _unit(bpts[2] - bpts[0]), atol=1e-9)
    assert isinstance(compute_light_paths(rays, bpts, np.full(rays.shape[:2], 900.0)), LightPaths)


def test_depth_stack_to_path_converts_z_and_keeps_uncertainty_of_the_mean():
    from glassgauge.camera import ray_norm_factor
    from glassgauge.capture import SensorInfo
    from glassgauge.reconstruct import depth_stack_to_path

    rng = np.random.default_rng(2)
    z = (700.0 + rng.normal(0, 1.0, (6, SMALL.height, SMALL.width))).astype(np.float32)
    z[0, 3, 4] = 0.0  # one invalid frame at one pixel
    path, sigma, count = depth_stack_to_path(z, SensorInfo(SMALL))
    z = z.astype(np.float64)
    k = ray_norm_factor(SMALL)
    assert count[3, 4] == 5 and count[0, 0] == 6
    np.testing.assert_allclose(path[3, 4], z[1:, 3, 4].mean() * k[3, 4], rtol=1e-6)
    np.testing.assert_allclose(sigma[3, 4], z[1:, 3, 4].std(ddof=1) * k[3, 4] / np.sqrt(5), rtol=1e-5)


def test_single_frame_uncertainty_comes_from_the_sensor_noise_model():
    from glassgauge.camera import ray_norm_factor
    from glassgauge.capture import SensorInfo
    from glassgauge.reconstruct import depth_stack_to_path
    from glassgauge.tof import axial_noise_mm

    z = np.full((1, SMALL.height, SMALL.width), 1000.0, np.float32)
    path, sigma, count = depth_stack_to_path(z, SensorInfo(SMALL))
    k = ray_norm_factor(SMALL)
    assert (count == 1).all() and np.isfinite(sigma).all()
    # Fankhauser et al.: 1.5 - 0.5 + 0.3 = 1.3 mm at 1 m, scaled from z to path.
    np.testing.assert_allclose(axial_noise_mm(1000.0), 1.3)
    np.testing.assert_allclose(sigma, 1.3 * k, rtol=1e-12)
    np.testing.assert_allclose(path, 1000.0 * k, rtol=1e-6)


def test_box_correlation_is_the_overlap_of_the_window_means():
    from glassgauge.reconstruct.filters import masked_box_mean
    from glassgauge.reconstruct.uncertainty import box_correlation as _box_correlation

    rng = np.random.default_rng(3)
    m = np.zeros((60, 60), bool)
    m[:, 15:] = True  # an edge at column 15
    means = np.array([masked_box_mean(rng.standard_normal(m.shape), m, 9)[0] for _ in range(400)])
    for col in (15, 17, 30):
        for dv, du in ((0, 1), (1, 1), (0, 2), (2, 3)):
            a, b = means[:, 20:40, col], means[:, 20 + dv:40 + dv, col + du]
            emp = np.mean(a * b) / np.sqrt(np.mean(a * a) * np.mean(b * b))
            va, ua = np.array([30]), np.array([col])
            rho = _box_correlation(m, None, 9, va, ua, va + dv, ua + du)[0]
            assert abs(rho - emp) < 0.03, (col, dv, du, rho, emp)
    # Different regions share no pixels.
    lab = np.where(np.arange(60)[None, :] < 40, 1, 2) * np.ones((60, 1), np.int64)
    assert _box_correlation(m, lab, 9, np.array([30]), np.array([39]), np.array([30]), np.array([40]))[0] == 0.0


def test_refined_measured_sigma_matches_the_spread_of_the_refined_thickness():
    # The refined thickness samples the back-point map between pixels, whose
    # window means are correlated but not identical: with the front range fixed,
    # the sigma propagated through the bilinear footprint matches a Monte Carlo
    # of window-mean depth noise; the pointwise sigma overstates it (about 9 %).
    from glassgauge import geometry as geom
    from glassgauge.reconstruct import solver_default as sd
    from glassgauge.reconstruct.filters import masked_box_mean
    from glassgauge.reconstruct.paths import solve_exit_distance
    from glassgauge.reconstruct.surfaces import thickness_along_normal

    captured = {}
    original = sd.measured_sigma

    def spy(*args, **kwargs):
        captured["args"], captured["kwargs"] = args, kwargs
        return original(*args, **kwargs)

    lp, _ = light_paths(wedge_scene(), rng=np.random.default_rng(100), sigma_d=0.1, sigma_b=0.05, mount_px=4)
    sd.measured_sigma = spy
    try:
        reconstruct(lp, MAT, SolverParams())
    finally:
        sd.measured_sigma = original
    s, rays, b1, v2, path, n, n_g, sep, bn = captured["args"]
    kw = captured["kwargs"]
    wmask, labels, refined = kw["window_mask"], kw["labels"], kw["refined"]
    _, count = masked_box_mean(np.zeros(wmask.shape), wmask, 9, labels=labels)
    var_d = np.where(wmask, 1.0 / np.maximum(count, 1.0), np.nan)
    zero = np.zeros(wmask.shape)
    common = dict(var_path_mm2=var_d, var_b1_mm2=zero, var_b2_mm2=zero)
    pointwise = original(s, rays, b1, v2, path, n, n_g, sep, bn, **common)
    # The depth channel alone, for the solved front range held fixed.
    refined_sigma = original(
        s, rays, b1, v2, path, n, n_g, sep, bn, **common,
        refined=refined, window_mask=wmask, labels=labels, window=9, front_scatter=False,
    )
    a1 = s[..., None] * rays

    def thickness(p):
        t, _ = solve_exit_distance(s, rays, b1, v2, p, n_g)
        a2 = b1 - t[..., None] * v2
        u = geom.unit(a2 - a1)
        n1, n2 = geom.unit(rays - n * u), geom.unit(n * u - v2)
        n1 *= np.where(geom.dot(n1, rays) > 0, -1.0, 1.0)[..., None]
        n2 *= np.where(geom.dot(n2, rays) > 0, -1.0, 1.0)[..., None]
        return thickness_along_normal(a1, n1, a2, n2, refined)

    rng = np.random.default_rng(5)
    t0, eps = thickness(path), 1e-2
    draws = []
    for _ in range(80):
        z, _ = masked_box_mean(rng.standard_normal(wmask.shape), wmask, 9, labels=labels)
        draws.append((thickness(path + eps * np.nan_to_num(z)) - t0) / eps)
    emp = np.std(np.array(draws), axis=0)
    assert refined.sum() > 500
    ok = refined & (emp > 0)
    assert 1.04 < np.median(pointwise[ok] / emp[ok]) < 1.15
    assert 0.96 < np.median(refined_sigma[ok] / emp[ok]) < 1.04


def test_per_pixel_mode_targets_hold_each_part_at_its_own():
    """Markers beside a glare: each part of the mask is held at the mean of its own markers' targets.

    One mean over the rings of several parts fixes only their weighted sum
    (full-resolution lens150_markers: RMSE 1.09 mm at coverage 0.63; held per
    part 0.13 mm at 0.94).
    """
    from glassgauge.reconstruct.closed_form import plate_closed_form
    from glassgauge.reconstruct.front import FrontConstraints, FrontGeometry
    from glassgauge.reconstruct.front_parts import solve_parts

    scene = wedge_scene()
    lp, _ = light_paths(scene, rng=np.random.default_rng(2), sigma_d=0.3, sigma_b=0.3)
    true_s = np.linalg.norm(scene[0].hit(np.zeros(3), lp.rays), axis=-1)
    cols = np.arange(lp.shape[1])[None, :] * np.ones(lp.shape)
    used = np.flatnonzero(lp.valid.any(axis=0))
    mid = (used[0] + used[-1]) // 2
    mask = lp.valid & (np.abs(cols - mid) > 2)  # two parts that no neighbour pair links
    ring = mask & (cols % 9 == 0)
    cf = plate_closed_form(lp.rays, lp.board1_mm, lp.path_mm, N_PHASE, N_GROUP)
    geo = FrontGeometry(lp.rays, lp.board1_mm, lp.exit_dir, lp.path_mm, cf, mask)
    start = true_s * np.where(cols < mid, 1.03, 0.97)  # the parts placed 3 % off, opposite ways
    cons = FrontConstraints(
        mode_mask=ring, mode_target_mm=float(np.mean(true_s[ring])), mode_std_mm=1e-3,
        mode_target_map_mm=np.where(ring, true_s, np.nan),
    )
    s, *_ = solve_parts(geo, start, 1, N_PHASE, N_GROUP, SolverParams(), cons, [1])
    # Measured: within 1e-5 mm; one mean over both parts' rings left the first 57 mm off.
    for part in (mask & (cols < mid), mask & (cols > mid)):
        assert abs(float(np.mean(s[part & ring])) - float(np.mean(true_s[part & ring]))) < 0.1
