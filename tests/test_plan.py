"""The planning model (glassgauge.plan): closed-form limits, geometry, search, the CLI, one simulated check."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.cli import main
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.plan import (
    ObjectSpec,
    SearchSpace,
    StationSpec,
    camera_model,
    plan_station,
    plate_geometry,
    predict,
    tile_layout,
)
from glassgauge.plan.decodability import decode_check
from glassgauge.plan.model import board_sigma_mm, mtf, region_detection, thickness_jacobian
from glassgauge.reconstruct.closed_form import plate_closed_form_from_offsets
from glassgauge.reconstruct.object_region import RegionParams
from glassgauge.simulate import builtin_scene, simulate_capture
from glassgauge.simulate.objects import PlateObject

CAM2 = camera_model("kinect_v2", 4)  # 128 x 106: fast
CAM_B2 = camera_model("kinect_v2", 2)  # the planning sweep's binning, where the default board decodes


def test_geometry_recovers_thickness_through_the_closed_form() -> None:
    obj = ObjectSpec(thickness_mm=12.0, tilt_deg=15.0, n=1.5, n_group=1.53)
    geo = plate_geometry(CAM2, obj, StationSpec())
    sol = plate_closed_form_from_offsets(geo.rays, geo.offset_mm, geo.excess_mm, obj.n, obj.n_group)
    t = sol.thickness_mm[geo.usable]
    assert t.size > 50
    np.testing.assert_allclose(t, 12.0, atol=1e-9)


def test_normal_incidence_jacobian_is_one_over_ng_minus_one() -> None:
    # At normal incidence T = E / (n_g - 1): dT/dE = 1 / (n_g - 1), dT/dn_g = -T / (n_g - 1).
    obj = ObjectSpec(thickness_mm=20.0, tilt_deg=0.0)
    geo = plate_geometry(CAM2, obj, StationSpec())
    h, w = geo.rays.shape[:2]
    centre = np.zeros((h, w), bool)
    # The pixel nearest the optical axis.
    k = int(np.argmax(geo.rays[..., 2]))
    centre.flat[k] = True
    jac = thickness_jacobian(geo, obj, centre)
    assert jac["dT/dE"][0, 0] == pytest.approx(1.0 / (obj.n_group - 1.0), rel=2e-3)
    assert jac["dT/dn_g"][0, 0] == pytest.approx(-20.0 / (obj.n_group - 1.0), rel=5e-3)


def test_depth_term_scales_as_one_over_sqrt_frames_and_board_term_does_not() -> None:
    obj = ObjectSpec(thickness_mm=10.0)
    a = predict(CAM2, obj, StationSpec(n_frames=10))
    b = predict(CAM2, obj, StationSpec(n_frames=40))
    assert b.depth_term_mm == pytest.approx(a.depth_term_mm / 2.0, rel=1e-9)
    assert b.board_term_mm == pytest.approx(a.board_term_mm, rel=1e-9)
    assert a.depth_term_1frame_mm == pytest.approx(a.depth_term_mm * math.sqrt(10), rel=1e-9)


def test_noise_terms_barely_depend_on_thickness_but_the_index_term_is_proportional() -> None:
    obj = ObjectSpec(n_std=1e-3, n_group_std=1e-3)
    thin = predict(CAM2, replace(obj, thickness_mm=5.0), StationSpec())
    thick = predict(CAM2, replace(obj, thickness_mm=40.0), StationSpec())
    # dT/dE is about 1/(n_g - 1) whatever the thickness: the depth term is thickness-independent.
    assert thick.depth_term_mm == pytest.approx(thin.depth_term_mm, rel=0.05)
    assert thick.index_term_mm == pytest.approx(8.0 * thin.index_term_mm, rel=0.02)
    assert thin.rmse_mm**2 == pytest.approx(thin.rmse_noise_mm**2 + thin.index_term_mm**2, rel=1e-9)


def test_wider_window_averages_more() -> None:
    obj = ObjectSpec(thickness_mm=10.0)
    w3 = predict(CAM2, obj, StationSpec(window_px=3))
    w9 = predict(CAM2, obj, StationSpec(window_px=9))
    assert w9.depth_term_mm < w3.depth_term_mm / 2.0


def test_mtf_and_finer_fringes_cost_modulation() -> None:
    assert float(mtf(0.0, 0.6)) == pytest.approx(1.0)
    assert float(mtf(0.25, 0.6)) < float(mtf(0.1, 0.6))
    obj = ObjectSpec()
    geo = plate_geometry(CAM2, obj, StationSpec())
    coarse = board_sigma_mm(CAM2, StationSpec(bits_x=6, bits_y=6), geo)
    fine = board_sigma_mm(CAM2, StationSpec(bits_x=6, bits_y=6, phase_steps=16), geo)
    sel = geo.usable
    # More fringe steps lower the noise part (sqrt(2/K)), never below the model floor 0.01 w.
    assert np.all(fine[:, sel] <= coarse[:, sel] + 1e-12)
    assert np.all(fine[0, sel] >= 0.01 * StationSpec(bits_x=6).stripe_x_mm - 1e-12)


def test_thick_blocks_lose_the_glass_whose_ray_leaves_through_a_side() -> None:
    thin = predict(CAM2, ObjectSpec(thickness_mm=5.0, tilt_deg=20.0), StationSpec(near_mm=900, far_mm=1050))
    thick = predict(CAM2, ObjectSpec(thickness_mm=100.0, tilt_deg=20.0), StationSpec(near_mm=900, far_mm=1050))
    assert thin.lost_exit == 0.0
    assert thick.lost_exit > 0.02
    assert thick.coverage < thin.coverage


def test_small_board_limits_the_coverage_of_a_large_panel() -> None:
    obj = ObjectSpec(width_mm=1200.0, height_mm=800.0, thickness_mm=10.0)
    small = predict(CAM2, obj, StationSpec(board_width_mm=320, board_height_mm=240))
    large = predict(CAM2, obj, StationSpec(board_width_mm=1280, board_height_mm=960))
    assert small.lost_board > large.lost_board
    assert small.coverage < large.coverage


def test_tile_layout_covers_the_panel_with_overlap() -> None:
    obj = ObjectSpec(width_mm=1200.0, height_mm=800.0, thickness_mm=10.0)
    layout = tile_layout(CAM2, obj, StationSpec(), overlap=0.2)
    assert layout.count >= 4
    for size, tile, step, n in (
        (1200.0, layout.tile_width_mm, layout.step_x_mm, layout.nx),
        (800.0, layout.tile_height_mm, layout.step_y_mm, layout.ny),
    ):
        assert tile + (n - 1) * step == pytest.approx(size)
        assert step <= 0.8 * tile + 1e-9
    one = tile_layout(CAM2, replace(obj, width_mm=100.0, height_mm=100.0), StationSpec())
    assert one.count == 1


def test_region_test_keeps_thin_and_thick_plates_and_needs_the_ir_dimming() -> None:
    params = RegionParams()
    s = np.full(400, 0.25)  # one frame-averaged path sigma, mm
    tau = np.full(400, 0.845)
    # 1 mm of glass (E ~ 0.52 mm) is below the per-pixel test but the window median seeds and grows it.
    thin, ok = region_detection(np.full(400, 0.52), s, tau, params)
    assert ok and np.all(thin > 0.99)
    thick, ok = region_detection(np.full(400, 40.0), s, tau, params)
    assert ok and np.all(thick == pytest.approx(1.0))
    # No excess at all: neither the per-pixel test nor a window median passes.
    none, _ = region_detection(np.zeros(400), s, tau, params)
    assert np.all(none < 1e-6)
    # A region that does not dim the board (tau above max_ir_ratio) is not glass.
    _, coated = region_detection(np.full(400, 5.0), s, np.full(400, 0.99), params)
    assert not coated
    p1 = predict(CAM2, ObjectSpec(thickness_mm=1.0), StationSpec())
    assert p1.detect_fraction > 0.99
    assert p1.measured_fraction == pytest.approx(p1.coverage * p1.detect_fraction * p1.decoded_fraction)


def test_usable_pixels_keep_clear_of_the_mixed_outline() -> None:
    # The outline's pixels straddle glass and frame (mixed); the solver's margin counts from them.
    obj = ObjectSpec(thickness_mm=5.0)
    bare = plate_geometry(CAM2, obj, StationSpec(edge_margin_px=0))
    depth = ndimage.distance_transform_cdt(bare.on_board, metric="chessboard")
    # Without the solver's margin: exactly the pixels whose 8 neighbours all see the board through glass.
    np.testing.assert_array_equal(bare.usable, bare.on_board & (depth >= 2))
    geo = plate_geometry(CAM2, obj, StationSpec(edge_margin_px=2))
    assert geo.usable.any()
    assert depth[geo.usable].min() == 3
    assert not (geo.usable & ~bare.usable).any()


def test_glare_is_in_view_while_the_plates_normal_points_at_its_glass() -> None:
    # 200 mm at 650 mm subtends +-8.7 deg: the ray along the normal of a plate tilted less meets the glass.
    st = StationSpec()
    assert predict(CAM_B2, ObjectSpec(tilt_deg=0.0), st).glare_on_glass
    assert predict(CAM_B2, ObjectSpec(tilt_deg=5.0), st).glare_on_glass
    assert not predict(CAM_B2, ObjectSpec(tilt_deg=12.0), st).glare_on_glass
    assert not predict(CAM_B2, ObjectSpec(tilt_deg=20.0), st).glare_on_glass


def test_footprint_on_a_fronto_parallel_board_is_z_over_f() -> None:
    # A pinhole camera: the board point of pixel u is z (u - cx) / fx, so the footprint is z / f everywhere.
    cam = replace(CAM2, intrinsics=replace(CAM2.intrinsics, dist=(0.0, 0.0, 0.0, 0.0, 0.0)))
    geo = plate_geometry(cam, ObjectSpec(width_mm=1.0, height_mm=1.0, distance_mm=600.0), StationSpec())
    foot = geo.pixel_mm_at_board[0][~geo.glass]
    f = math.sqrt(cam.camera.fx * cam.camera.fy)
    np.testing.assert_allclose(foot, 850.0 / f, rtol=1e-6)


def test_the_decoder_on_the_models_stack_refuses_a_board_too_far_for_its_stripes() -> None:
    # Binning 2: the default board's 3.75 mm stripes decode at 1000 mm (footprint 5.5 mm), not at 1100 mm.
    fpx = 0.5 * (CAM_B2.camera.fx + CAM_B2.camera.fy)
    spec = BoardPatternSpec()
    out = {}
    for z in (1000.0, 1100.0):
        a = CAM_B2.amplitude_at_1m * (1000.0 / z) ** 2
        out[z] = decode_check(spec, z / fpx, CAM_B2.lens_blur_sigma_px, (0.85 * a, 0.08 * a), CAM_B2.tof)
    assert out[1000.0].decodes and out[1000.0].valid_fraction > 0.9 and out[1000.0].fringe_fraction > 0.9
    assert not out[1100.0].decodes and out[1100.0].valid_fraction == 0.0 and "ir:" in out[1100.0].reason
    # A coarser board (6 bits: stripes twice as wide) decodes at 1100 mm.
    a = CAM_B2.amplitude_at_1m * (1000.0 / 1100.0) ** 2
    coarse = decode_check(BoardPatternSpec(bits_x=6, bits_y=6), 1100.0 / fpx, CAM_B2.lens_blur_sigma_px,
                          (0.85 * a, 0.08 * a), CAM_B2.tof)
    assert coarse.decodes
    with pytest.raises(GlassgaugeError, match="footprint_mm"):
        decode_check(spec, 0.0, 0.6, (1.0, 0.1), CAM_B2.tof)


def test_unreadable_fringes_leave_the_gray_position() -> None:
    obj = ObjectSpec()
    geo = plate_geometry(CAM2, obj, StationSpec())
    # 16-step fringes of one stripe (3.75 mm) at a 10.8 mm footprint: blurred out, the Gray error 0.12 w is left.
    fine = board_sigma_mm(CAM2, StationSpec(phase_period_stripes=1), geo)
    assert np.all(fine[1, geo.usable] >= 0.12 * StationSpec().stripe_y_mm - 1e-12)


def test_plan_station_meets_the_accuracy_or_says_why() -> None:
    obj = ObjectSpec(width_mm=300.0, height_mm=300.0)
    space = SearchSpace(board_sizes_mm=((800.0, 600.0),), bits=(7,), phase_steps=(4,), spacings_mm=(150.0,),
                        near_offsets_mm=(150.0,))
    plan = plan_station(CAM_B2, obj, [5.0, 20.0], 0.2, space=space)
    assert plan.feasible and plan.station is not None
    # 4x binning: the finest stripes of every candidate board are too small to decode.
    coarse = plan_station(CAM2, obj, [5.0], 0.2, space=space)
    assert not coarse.feasible and "decodes" in coarse.reason
    assert all(p.rmse_mm <= 0.2 for p in plan.predictions)
    strict = plan_station(CAM_B2, replace(obj, n_group_std=0.003), [20.0], 0.05, space=space)
    assert not strict.feasible
    assert "index" in strict.reason
    with pytest.raises(GlassgaugeError, match="accuracy_mm"):
        plan_station(CAM_B2, obj, [5.0], -1.0)


def test_specs_refuse_implausible_values() -> None:
    with pytest.raises(GlassgaugeError, match="far_mm"):
        StationSpec(near_mm=1000, far_mm=900)
    with pytest.raises(GlassgaugeError, match="window_px"):
        StationSpec(window_px=4)
    with pytest.raises(GlassgaugeError, match="n_group"):
        ObjectSpec(n_group=0.9)
    with pytest.raises(GlassgaugeError, match="camera"):
        camera_model("nope")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "glassgauge", "plan", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_json_and_bad_input() -> None:
    ok = _cli(
        "--object-width-mm", "300", "--object-height-mm", "200", "--thickness-mm", "5:20",
        "--accuracy-mm", "0.2", "--json",
    )
    assert ok.returncode == 0, ok.stderr
    out = json.loads(ok.stdout)
    assert out["feasible"] is True
    assert len(out["predictions"]) == 5
    assert out["station"]["n_frames"] >= 1
    bad = _cli("--object-width-mm", "300", "--object-height-mm", "200", "--thickness-mm", "25:2",
               "--accuracy-mm", "0.07")
    assert bad.returncode == 2
    assert "--thickness-mm" in bad.stderr


def test_cli_bad_options_name_the_option(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["plan", "--object-height-mm", "200", "--thickness-mm", "5", "--accuracy-mm", "0.07"]
    for extra, option in (
        (["--object-width-mm", "-3"], "--object-width-mm"),
        (["--object-width-mm", "300", "--material", "unobtainium"], "--material"),
        (["--object-width-mm", "300", "--camera", "webcam"], "--camera"),
        (["--object-width-mm", "300", "--window-px", "4"], "--window-px"),
    ):
        assert main(base + extra) == 2
        assert option in capsys.readouterr().err


def test_prediction_matches_a_small_simulation() -> None:
    """Predicted against simulated RMSE of a 10 mm plate at 2x binning, 10 frames (the bench does the sweep)."""
    scene = builtin_scene("plate30").with_options(downsample=2, n_frames=10)
    obj = scene.object
    assert isinstance(obj, PlateObject)
    scene = replace(scene, object=replace(obj, thickness_mm=10.0), sensor=replace(scene.sensor, supersample=2))
    capture = simulate_capture(scene, seed=3)
    m = measure(capture, MeasureParams(seed=3))
    truth = capture.ground_truth
    assert truth is not None
    err = np.where(m.measured, m.thickness_mm - truth.thickness_mm, np.nan)
    err = err[np.isfinite(err)]
    assert err.size > 50
    sim = float(np.sqrt(np.mean(err**2)))
    cam = replace(CAM_B2, lens_blur_sigma_px=scene.sensor.lens_blur_sigma_px)
    pred = predict(cam, ObjectSpec(thickness_mm=10.0, tilt_deg=5.0), StationSpec(n_frames=10))
    assert 0.5 < pred.rmse_noise_mm / sim < 1.5


@pytest.mark.slow
def test_simulated_far_board_is_refused_where_the_model_says() -> None:
    """Binning 2, far board at 1100 mm: predicted refused, and the measurement refuses the capture's stack."""
    scene = builtin_scene("plate30").with_options(downsample=2, n_frames=2)
    near, far = scene.positions[0], scene.positions[1]
    stage = None if far.stage_mm is None or near.stage_mm is None else near.stage_mm + 250.0
    scene = replace(scene, positions=(near, replace(far, distance_mm=near.distance_mm + 250.0, stage_mm=stage)))
    cam = replace(CAM_B2, lens_blur_sigma_px=scene.sensor.lens_blur_sigma_px)
    pred = predict(cam, ObjectSpec(thickness_mm=30.0, tilt_deg=5.0), StationSpec(far_mm=1100.0, n_frames=2))
    assert not pred.decodes and pred.measured_fraction == 0.0
    capture = simulate_capture(scene, seed=0)
    with pytest.raises(GlassgaugeError, match="ir: "):
        measure(capture, MeasureParams(seed=0))
