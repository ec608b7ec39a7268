"""Position cues, the position's uncertainty in the thickness, markers, strong lenses.

Light paths come from the independent exact tracer of ``test_reconstruct``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from glassgauge.camera import pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import fit_plane, perpendicular_basis, unit
from glassgauge.reconstruct import SolverParams, detect_markers, reconstruct
from glassgauge.reconstruct.closed_form import plate_closed_form
from glassgauge.reconstruct.front import FrontConstraints, FrontGeometry, gauss_newton
from test_reconstruct import MAT, N_GROUP, N_PHASE, SMALL, curved_scene, light_paths, plate_scene, wedge_scene

EXACT = SolverParams(window=1, iterations=30, edge_margin_px=0)


def _front_range(scene, rays):
    return np.linalg.norm(scene[0].hit(np.zeros(3), rays), axis=-1)


def _coverage(rec, truth):
    err = rec.thickness_mm - truth
    sel = rec.valid & np.isfinite(err)
    return float(np.mean(np.abs(err[sel]) <= 1.96 * rec.uncertainty_mm[sel])), float(np.sqrt(np.mean(err[sel] ** 2)))


# ----------------------------------------------------------------------------- geometry
def test_plane_fit_has_one_sign_convention_and_rejects_outliers():
    rng = np.random.default_rng(0)
    normal = unit(np.array([0.1, -0.2, 1.0]))  # away from the camera on purpose
    e1, e2 = perpendicular_basis(normal)
    pts = 700.0 * normal + rng.normal(0, 50, (200, 1)) * e1 + rng.normal(0, 50, (200, 1)) * e2
    pts[:10] += 40.0 * normal  # outliers
    fitted, d, rms = fit_plane(pts)
    assert fitted[2] < 0
    np.testing.assert_allclose(fitted, -normal, atol=1e-9)
    assert d == pytest.approx(-700.0, abs=1e-6) and rms < 1e-6
    with pytest.raises(GlassgaugeError, match="at least 3"):
        fit_plane(np.full((5, 3), np.nan))


# ----------------------------------------------------------------------------- distance cue
def test_distance_cue_pins_only_the_mode_of_a_wedge():
    # The measured-exit model with a distance: the shape comes from the data, so the
    # exact trace is recovered; the cue used to force a closed-form plate shape instead.
    scene = wedge_scene()
    lp, truth = light_paths(scene)
    s_true = _front_range(scene, lp.rays)
    d = float(np.mean(s_true[lp.valid]))
    rec = reconstruct(lp, MAT, replace(EXACT, position_cue="distance", distance_mm=d, distance_std_mm=0.01))
    assert rec.position_source == "distance" and rec.extra["exit_mode"] == "measured"
    assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 1e-3
    s = np.linalg.norm(rec.front_mm, axis=-1)
    assert np.nanmax(np.abs(s - s_true)[rec.valid]) < 0.05
    cos = np.abs(np.sum(rec.front_normal * scene[0].normal_at(rec.front_mm), -1))[rec.valid]
    assert cos.min() > 1 - 1e-8


def test_wrong_distance_with_its_sigma_moves_the_weakly_fixed_position_on_noisy_data():
    rng = np.random.default_rng(7)
    scene = wedge_scene()
    lp, truth = light_paths(scene, rng=rng, sigma_d=0.3, sigma_b=0.3)
    s_true = _front_range(scene, lp.rays)
    d = float(np.mean(s_true[lp.valid]))
    for offset in (0.0, 1.0):
        rec = reconstruct(lp, MAT, SolverParams(position_cue="distance", distance_mm=d + offset))
        s = np.linalg.norm(rec.front_mm, axis=-1)[rec.valid]
        assert abs(np.mean(s) - (d + offset)) < 2.0
        cov, rmse = _coverage(rec, truth)
        assert rec.thickness_determined and cov > 0.9 and rmse < 0.25


# ----------------------------------------------------------------------------- no cue
def test_noisy_wedge_without_cue_carries_the_position_into_the_uncertainty():
    inside = []
    for seed in range(2):
        lp, truth = light_paths(wedge_scene(), rng=np.random.default_rng(40 + seed), sigma_d=0.3, sigma_b=0.3)
        rec = reconstruct(lp, MAT, SolverParams(position_cue="none"))
        assert not rec.position_determined and rec.position_source == "undetermined"
        assert rec.extra["position_thickness_sigma_median_mm"] > 0
        err = (rec.thickness_mm - truth)[rec.valid]
        inside.append(np.abs(err) <= 1.96 * rec.uncertainty_mm[rec.valid])
        # The front surface is always ahead of the camera.
        assert np.nanmin(rec.front_mm[..., 2]) > 0
    assert np.mean(np.concatenate(inside)) > 0.9


def test_plate_thickness_is_determined_without_any_cue():
    lp, _truth = light_paths(plate_scene())
    rec = reconstruct(lp, MAT, replace(EXACT, position_cue="none"))
    assert rec.thickness_determined and rec.not_determined_reason == ""
    assert not rec.position_determined


def test_weak_lens_without_cue_is_not_determined_and_says_what_would_fix_it():
    lp, truth = light_paths(curved_scene(), rng=np.random.default_rng(3), sigma_d=0.5, sigma_b=0.5)
    rec = reconstruct(lp, MAT, SolverParams(position_cue="none", thickness_tol_mm=0.05))
    assert not rec.thickness_determined
    for word in ("mount", "--front-distance-mm", "markers"):
        assert word in rec.not_determined_reason
    cov, _ = _coverage(rec, truth)
    assert cov > 0.9


# ----------------------------------------------------------------------------- markers
def _with_markers(scene, lp, centres, half=1, rng=None, sigma_d=0.0):
    """Stickers on the front surface: their pixels read the front range and see no board."""
    markers = np.zeros(lp.shape, bool)
    for v, u in centres:
        markers[v - half : v + half + 1, u - half : u + half + 1] = True
    s_front = _front_range(scene, lp.rays)
    d = np.where(markers, s_front, lp.path_mm)
    if rng is not None:
        d = np.where(markers, d + rng.normal(0, sigma_d, d.shape), d)
    return replace(lp, path_mm=d, valid=lp.valid & ~markers, markers=markers)


def test_markers_fix_the_position_of_a_plate_and_a_wedge():
    for scene in (plate_scene(), wedge_scene()):
        lp, truth = light_paths(scene)
        lp = _with_markers(scene, lp, [(20, 20), (44, 60), (20, 60)])
        rec = reconstruct(lp, MAT, EXACT)
        assert rec.position_source == "markers" and rec.position_determined
        s_true = _front_range(scene, lp.rays)
        s = np.linalg.norm(rec.front_mm, axis=-1)
        # The ring's mean range exceeds the range at the marker by the curvature of s in pixel
        # coordinates over the ring (11 px of 5 mm on this test camera): 0.7 mm here.
        assert np.nanmedian(np.abs(s - s_true)[rec.valid]) < 1.0
        assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 0.05


def test_detect_markers_finds_small_blobs_on_the_glass_not_the_mount():
    h, w = 60, 80
    ref = np.full((h, w), 1000.0)
    obj = ref + 12.0  # glass lengthens the path
    glass = np.zeros((h, w), bool)
    glass[10:50, 10:70] = True
    obj[~glass] = 640.0  # a mount around the glass
    obj[20:23, 20:23] = 650.0  # two stickers
    obj[35:39, 50:54] = 651.0
    found = detect_markers(obj, ref, glass)
    assert found[21, 21] and found[36, 51] and found.sum() == 9 + 16
    assert not found[~glass].any()
    with pytest.raises(GlassgaugeError, match="shape"):
        detect_markers(obj, ref[:-1], glass)


def test_markers_cue_without_markers_is_an_error():
    lp, _ = light_paths(plate_scene())
    with pytest.raises(GlassgaugeError, match="marker"):
        reconstruct(lp, MAT, SolverParams(position_cue="markers"))


# ----------------------------------------------------------------------------- strong lens
def _strong_lens(rng=None):
    scene = curved_scene(centre_thickness=25.0, radius=150.0)
    rays = pixel_rays(SMALL)
    # The sphere's outer rays miss it (NaN): the aperture cuts them off.
    with np.errstate(invalid="ignore"):
        a1 = scene[0].hit(np.zeros(3), rays)
        aperture = np.hypot(a1[..., 0], a1[..., 1]) < 57.0  # rim about 13.6 mm thick
        lp, truth = light_paths(scene, rng=rng, sigma_d=0.3, sigma_b=0.3)
    lp = replace(lp, valid=lp.valid & aperture)
    return scene, lp, np.where(lp.valid, truth, np.nan)


def test_strong_lens_is_measured_to_its_rim_without_a_traceback():
    _scene, lp, truth = _strong_lens()
    rec = reconstruct(lp, MAT, replace(EXACT, position_cue="data"))
    assert rec.valid[lp.valid].mean() > 0.95
    assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 1e-3
    assert np.nanmin(rec.thickness_mm) < 14.5


def test_strong_lens_with_a_distance_meets_the_targets():
    scene, lp, truth = _strong_lens(np.random.default_rng(11))
    with np.errstate(invalid="ignore"):
        d = float(np.mean(_front_range(scene, lp.rays)[lp.valid]))
    # The traced lens has no mixed returns at its rim: no edge margin (the test camera's lens is 20 px wide).
    rec = reconstruct(lp, MAT, SolverParams(position_cue="distance", distance_mm=d + 1.0, edge_margin_px=0))
    cov, rmse = _coverage(rec, truth)
    assert rec.valid[lp.valid].mean() > 0.65
    assert rmse < 0.25 and cov > 0.9


@pytest.mark.parametrize("side", [2, 3])
def test_tiny_measured_object_is_solved_or_refused_cleanly(side):
    lp, truth = light_paths(wedge_scene())
    valid = np.zeros(lp.shape, bool)
    valid[30 : 30 + side, 40 : 40 + side] = True
    rec = reconstruct(replace(lp, valid=valid), MAT, replace(EXACT, exit_direction="measured"))
    assert rec.valid.sum() == side * side
    assert np.nanmax(np.abs(rec.thickness_mm - truth)) < 1e-3
    single = np.zeros(lp.shape, bool)
    single[30, 40] = True
    with pytest.raises(GlassgaugeError, match=r"light_paths\.valid"):
        reconstruct(replace(lp, valid=single), MAT)


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"position_cue": "stars"}, "position_cue"),
        ({"distance_std_mm": -1.0}, "distance_std_mm"),
        ({"profile_steps": 0}, "profile_steps"),
        ({"thickness_tol_mm": 0.0}, "thickness_tol_mm"),
    ],
)
def test_solver_params_reject_bad_settings(kwargs, match):
    with pytest.raises(GlassgaugeError, match=match):
        SolverParams(**kwargs)


# ----------------------------------------------------------------------------- summary and verdict
def test_summary_carries_an_undetermined_thickness_to_the_verdict():
    from glassgauge.report import summarize
    from glassgauge.verdict import ExitCode, decide_verdict
    from test_report import make_plate_measurement

    plate = make_plate_measurement()
    rec = replace(plate.reconstruction, thickness_determined=False, not_determined_reason="put a mount in view")
    m = replace(plate, reconstruction=rec)
    summary = summarize(m)
    assert summary["thickness_determined"] is False
    assert summary["not_determined_reason"] == "put a mount in view"
    assert decide_verdict(summary).exit_code == ExitCode.NOT_DETERMINED
    assert summarize(make_plate_measurement())["thickness_determined"] is True


# ----------------------------------------------------------------------------- paper solver
def test_paper_solver_reports_a_wedge_not_determined_and_a_plate_determined():
    # The paper's energy has no cue: on a wedge the position moves the thickness, and the
    # uncertainty must hold that move; on a plate the thickness does not depend on it.
    paper = SolverParams(solver="paper", paper_iterations=60)
    lp, truth = light_paths(wedge_scene(), rng=np.random.default_rng(11), sigma_d=0.3, sigma_b=0.3)
    rec = reconstruct(lp, MAT, paper)
    assert rec.solver == "paper" and not rec.position_determined
    assert not rec.thickness_determined
    for word in ("mount", "--front-distance-mm", "markers", "--solver default"):
        assert word in rec.not_determined_reason
    assert rec.extra["position_thickness_sigma_median_mm"] > paper.thickness_tol_mm
    cov, _ = _coverage(rec, truth)
    assert cov > 0.9
    plate, _ = light_paths(plate_scene())
    rec_plate = reconstruct(plate, MAT, replace(paper, window=1))
    assert rec_plate.thickness_determined and rec_plate.not_determined_reason == ""


# ----------------------------------------------------------------------------- profile solves
def test_a_held_mode_solve_stops_at_a_small_undamped_step_with_the_same_energy():
    """With the mean range held (the energy's profile), Gauss-Newton converges quadratically.

    Stopping once an undamped step moves no range by more than 1e-3 mm leaves
    the energy and the front where the LM's numerical stop (1e-10 of the
    range) puts them, in fewer iterations.
    """
    scene = wedge_scene()
    lp, _ = light_paths(scene, rng=np.random.default_rng(4), sigma_d=0.3, sigma_b=0.3)
    cf = plate_closed_form(lp.rays, lp.board1_mm, lp.path_mm, N_PHASE, N_GROUP)
    geo = FrontGeometry(lp.rays, lp.board1_mm, lp.exit_dir, lp.path_mm, cf, lp.valid).stride(2)
    true_s = _front_range(scene, geo.rays)
    cons = FrontConstraints(mode_mask=geo.mask, mode_target_mm=float(np.mean(true_s[geo.mask])), mode_std_mm=1e-3)
    start = true_s * 1.002
    ref = gauss_newton(geo, start, N_PHASE, N_GROUP, iterations=20, tol=1e-10, constraints=cons)
    fast = gauss_newton(geo, start, N_PHASE, N_GROUP, iterations=20, tol=1e-10, constraints=cons, step_mm=1e-3)
    assert ref.converged and fast.converged
    assert fast.iterations < ref.iterations
    assert fast.energy_mm2 == pytest.approx(ref.energy_mm2, rel=1e-9)
    assert np.nanmax(np.abs(fast.s - ref.s)) < 1e-4
