"""Simulated capture sets: noise statistics, determinism, ground truth, file round trip, CLI."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from glassgauge import tof
from glassgauge.camera import KINECT_V2, pixel_rays, pixels_to_rays, ray_norm_factor
from glassgauge.capture import read_capture, write_capture
from glassgauge.cli import main
from glassgauge.errors import GlassgaugeError
from glassgauge.simulate import (
    MarkerSpec,
    NoiseSpec,
    Pose,
    Scene,
    WedgeObject,
    simulate_capture,
    simulate_frames,
    trace_through_object,
)
from glassgauge.simulate.returns import lens_blur
from glassgauge.simulate.subrays import sub_pixel_rays


@pytest.fixture(scope="module")
def plate_clean(downsampled_scene):
    return simulate_capture(downsampled_scene(noise=False, downsample=4), seed=0)


def test_capture_structure_and_no_nan(plate_clean):
    cap = plate_clean
    assert cap.shape == (106, 128)
    assert [p.name for p in cap.positions] == ["near", "far"]
    assert cap.sensor.depth_convention == "z" and cap.sensor.emitter_baseline_mm == 0.0
    for pos in cap.positions:
        for cond in (pos.reference, pos.object):
            assert cond.depth_mm.dtype == np.float32 and cond.depth_mm.shape == (2, 106, 128)
            assert cond.ir.shape == (cap.board.n_patterns, 106, 128)
            assert np.isfinite(cond.depth_mm).all() and np.isfinite(cond.ir).all()
            assert (cond.depth_mm == 0).any() and (cond.depth_mm > 0).any()
    assert cap.metadata["mount"]["front_face_coplanar_with_object_front"] is True


def test_plate_ground_truth_thickness_and_closed_form_light_path(plate_clean, downsampled_scene):
    gt = plate_clean.ground_truth
    obj = gt.masks["object"]
    assert obj.sum() > 300
    np.testing.assert_allclose(gt.thickness_mm[obj], 30.0, atol=1e-9)
    assert np.isnan(gt.thickness_mm[~obj]).all()
    # physics.md section 4: the in-glass length from B1 and D alone equals t / cos(theta_t).
    scene = downsampled_scene(noise=False, downsample=4)
    rays = pixel_rays(scene.sensor.camera)
    ok = gt.masks["transmitted"] & gt.masks["board_near"]
    b1 = gt.board_points_mm[0][ok]
    v1 = rays[ok]
    d = gt.path_mm[0][ok]
    n_g, n = 1.5249, 1.5098
    p = np.einsum("ij,ij->i", b1, v1)
    delta = np.linalg.norm(b1 - p[:, None] * v1, axis=-1)
    e = d - p
    w = (e + n_g * np.sqrt(e**2 - (n_g**2 - 1) * delta**2)) / (n_g**2 - 1)
    normal = scene.object.pose.dirs_to_camera(np.array([0.0, 0.0, 1.0]))
    sin_th = np.sqrt(1 - (v1 @ normal) ** 2)
    cos_tt = np.sqrt(1 - (sin_th / n) ** 2)
    np.testing.assert_allclose(np.hypot(w, delta), 30.0 / cos_tt, atol=1e-6)
    # A2 - A1 has the same length; normals are unit and consistent.
    seg = np.linalg.norm(gt.back_mm[ok] - gt.front_mm[ok], axis=-1)
    np.testing.assert_allclose(seg, 30.0 / cos_tt, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(gt.front_normal[obj], axis=-1), 1.0, atol=1e-12)


def test_noise_free_depth_matches_true_path(plate_clean):
    gt = plate_clean.ground_truth
    norm = ray_norm_factor(plate_clean.sensor.intrinsics)
    for i, pos in enumerate(plate_clean.positions):
        depth = pos.object.depth_mm[0].astype(np.float64) * norm
        # Away from edges and the specular spot (and the lens blur's reach) the depth is the path.
        ok = (depth > 0) & gt.masks["transmitted"] & ~gt.masks["mixed"] & ~gt.masks["specular"]
        assert ok.sum() > 200
        # The lens blur averages the curved path field: (sigma^2 / 2) Laplacian, 0.04 mm here.
        np.testing.assert_allclose(depth[ok], gt.path_mm[i][ok], atol=0.06, rtol=0)
        ref = pos.reference.depth_mm[0].astype(np.float64) * norm
        board = gt.masks[f"board_{pos.name}"] & (ref > 0) & ~gt.masks["object"] & ~gt.masks["mount"]
        assert board.sum() > 100


def test_noise_free_depth_is_exact_without_blur_and_supersampling(downsampled_scene):
    scene = downsampled_scene(noise=False, downsample=8, frames=1)
    scene = replace(scene, sensor=replace(scene.sensor, supersample=1, lens_blur_sigma_px=0.0))
    cap = simulate_capture(scene)
    gt = cap.ground_truth
    norm = ray_norm_factor(cap.sensor.intrinsics)
    depth = cap.positions[1].object.depth_mm[0].astype(np.float64) * norm
    ok = (depth > 0) & ~gt.masks["specular"] & ~gt.masks["mixed"]
    assert (ok & gt.masks["transmitted"]).sum() > 50 and (ok & gt.masks["mount"]).sum() > 50
    np.testing.assert_allclose(depth[ok], gt.path_mm[1][ok], atol=2e-3, rtol=0)


def test_specular_spot_saturates_inside_the_plate(plate_clean):
    gt = plate_clean.ground_truth
    sat = gt.masks["hole_saturated"]
    assert 0 < sat.sum() < gt.masks["object"].sum() / 4
    assert (sat & ~(gt.masks["object"] | gt.masks["mount"])).sum() == 0
    for pos in plate_clean.positions:
        assert (pos.object.depth_mm[:, sat] == 0).all()
        assert (pos.reference.depth_mm[:, sat] > 0).all()
    assert gt.masks["hole_range"].any()


def test_same_seed_same_bytes_and_seed_changes_noise(downsampled_scene):
    scene = downsampled_scene(frames=2)
    a = simulate_capture(scene, seed=3)
    b = simulate_capture(scene, seed=3)
    c = simulate_capture(scene, seed=4)
    for pa, pb, pc in zip(a.positions, b.positions, c.positions, strict=True):
        for cond in ("reference", "object"):
            x, y, z = (getattr(p, cond) for p in (pa, pb, pc))
            assert x.depth_mm.tobytes() == y.depth_mm.tobytes()
            assert x.ir.tobytes() == y.ir.tobytes()
            assert x.depth_mm.tobytes() != z.depth_mm.tobytes()


def _board_only(ambient, downsampled_scene):
    scene = downsampled_scene()
    return replace(scene, object=None, noise=NoiseSpec(ambient_offset=ambient), name="board")


def test_depth_and_ir_noise_match_the_tof_model(downsampled_scene):
    """Per-pixel spread over 150 frames against tof's closed-form noise model."""
    # A large ambient offset makes the sample variance nearly phase-independent,
    # where tof's phase-averaged formulas are exact.
    ambient = 8000.0
    scene = _board_only(ambient, downsampled_scene)
    frames = simulate_frames(scene, 0, count=150, seed=1)
    dist = np.stack([f.distance_mm for f in frames]).astype(np.float64)
    amp = np.stack([f.amplitude.mean(axis=0) for f in frames]).astype(np.float64)
    ir = np.stack([f.ir for f in frames]).astype(np.float64)
    intr = scene.sensor.camera
    rays = pixel_rays(intr)
    # Board interior, away from its border: facing the camera at 850 mm.
    inner = np.all(np.isfinite(dist), axis=0) & (np.abs(rays[..., 0] / rays[..., 2]) < 0.3)
    inner &= np.abs(rays[..., 1] / rays[..., 2]) < 0.22
    assert inner.sum() > 300
    a_mean = amp.mean(axis=0)[inner]
    # Radiometry: a = a_1m rho cos(beta) (1000 / D)^2 with D = 850 / cos(beta), cos(beta) = V1_z.
    cos_b = rays[inner][:, 2]
    expected = 320.0 * 0.85 * cos_b * (1000.0 * cos_b / 850.0) ** 2
    np.testing.assert_allclose(a_mean, expected, rtol=0.01)
    gains = np.asarray(tof.KINECT_V2_TOF.gains)[:, None]
    offset = a_mean[None] / gains + ambient
    sigma_d = tof.distance_sigma_mm(a_mean, offset)
    ratio_d = dist.std(axis=0, ddof=1)[inner] / sigma_d
    assert np.mean(ratio_d**2) == pytest.approx(1.0, abs=0.04)
    # Mean distance is the true one-way path.
    np.testing.assert_allclose(dist.mean(axis=0)[inner], 850.0 / cos_b, atol=5 * sigma_d.max() / np.sqrt(150))
    # IR = 16 mean_f a_f; each a_f has the noise a sigma_phi_f (I/Q noise along the phasor).
    sig_phi = tof.phase_sigma_rad(a_mean, offset)
    sigma_ir = 16.0 / 3.0 * a_mean * np.sqrt(np.sum(sig_phi**2, axis=0))
    ratio_ir = ir.std(axis=0, ddof=1)[inner] / sigma_ir
    assert np.mean(ratio_ir**2) == pytest.approx(1.0, abs=0.05)


def test_write_read_back_gives_the_scene(tmp_path, plate_clean, downsampled_scene):
    path = write_capture(plate_clean, tmp_path / "cap")
    back = read_capture(path)
    scene = downsampled_scene(noise=False, downsample=4)
    assert back.material.n == scene.material.n and back.material.n_group == scene.material.n_group
    assert back.board == scene.board
    assert [p.stage_mm for p in back.positions] == [p.stage_mm for p in scene.positions]
    assert Scene.from_dict(back.ground_truth.extra["scene"]) == scene
    for pa, pb in zip(plate_clean.positions, back.positions, strict=True):
        np.testing.assert_array_equal(pa.object.depth_mm, pb.object.depth_mm)
        np.testing.assert_array_equal(pa.reference.ir, pb.reference.ir)
    np.testing.assert_array_equal(back.ground_truth.thickness_mm, plate_clean.ground_truth.thickness_mm)
    poses = back.ground_truth.extra["board_poses"]
    origin, _, _, nz = scene.positions[1].frame(scene.board)
    np.testing.assert_allclose(poses["far"]["origin_mm"], origin)
    np.testing.assert_allclose(poses["far"]["normal"], nz)


def test_wedge_ground_truth_closed_form(downsampled_scene):
    scene = downsampled_scene("wedge", noise=False, downsample=8)
    cap = simulate_capture(scene)
    gt = cap.ground_truth
    obj = gt.masks["object"]
    wedge = scene.object
    a1 = wedge.pose.to_local(gt.front_mm[obj])
    expected = 25.0 + np.tan(np.radians(3.0)) * a1[:, 0]
    np.testing.assert_allclose(gt.thickness_mm[obj], expected, atol=1e-9)


def test_tir_scene_outputs_stay_finite(downsampled_scene):
    wedge = WedgeObject(60.0, 60.0, 40.0, 44.0, pose=Pose((0.0, 0.0, 650.0)))
    scene = replace(downsampled_scene(), object=wedge, name="tir")
    cap = simulate_capture(scene)
    gt = cap.ground_truth
    assert gt.masks["tir"].any()
    assert np.isnan(gt.board_points_mm[:, gt.masks["tir"]]).all()
    for pos in cap.positions:
        assert np.isfinite(pos.object.depth_mm).all() and np.isfinite(pos.object.ir).all()


def test_simulate_frames_bad_input(downsampled_scene):
    scene = downsampled_scene()
    with pytest.raises(GlassgaugeError, match="position"):
        simulate_frames(scene, 5)
    with pytest.raises(GlassgaugeError, match="pattern"):
        simulate_frames(scene, pattern="nope")
    with pytest.raises(GlassgaugeError, match="scene"):
        simulate_capture("plate30")  # type: ignore[arg-type]


def test_cli_writes_and_refuses_existing(tmp_path, capsys):
    out = tmp_path / "sim"
    args = ["simulate", "--scene", "step", "--out", str(out), "--downsample", "8", "--frames", "1", "--quiet"]
    assert main(args) == 0
    cap = read_capture(out)
    assert cap.shape == (53, 64) and cap.positions[0].object.n_frames == 1
    assert cap.metadata["scene"] == "step"
    assert main(args) == 2
    assert "exists" in capsys.readouterr().err
    scene_file = tmp_path / "scene.json"
    assert main([*args, "--overwrite", "--seed", "5", "--no-noise", "--save-scene", str(scene_file)]) == 0
    saved = Scene.from_json(scene_file.read_text())
    assert saved.noise.enabled is False and saved.sensor.downsample == 8 and saved.n_frames == 1
    assert read_capture(out).metadata["seed"] == 5
    assert main(["simulate", "--scene", "nosuch", "--out", str(tmp_path / "x"), "--quiet"]) == 2


def _exact(scene):
    """No noise, one ray per pixel, no blur: depth is a function of the returns alone."""
    return replace(
        scene,
        sensor=replace(scene.sensor, supersample=1, lens_blur_sigma_px=0.0),
        noise=replace(scene.noise, enabled=False),
        n_frames=1,
    )


def test_wiggle_error_closed_form(downsampled_scene):
    scene = _exact(downsampled_scene(downsample=8))
    wiggly = replace(scene, noise=replace(scene.noise, wiggle_amplitude_mm=3.0, wiggle_period_mm=700.0))
    cap = simulate_capture(wiggly)
    gt = cap.ground_truth
    norm = ray_norm_factor(cap.sensor.intrinsics)
    depth = cap.positions[0].reference.depth_mm[0].astype(np.float64) * norm
    ok = (depth > 0) & gt.masks["board_near"] & ~gt.masks["object"] & ~gt.masks["mount"]
    true = simulate_capture(scene).positions[0].reference.depth_mm[0].astype(np.float64) * norm
    expected = true + 3.0 * np.sin(2 * np.pi * true / 700.0)
    assert ok.sum() > 100
    np.testing.assert_allclose(depth[ok], expected[ok], atol=2e-3)


def test_multipath_phase_shift_closed_form(downsampled_scene):
    """Board-glass interreflection: a second return r = g R_back rho_white, gap |B - A2| farther."""
    scene = _exact(downsampled_scene(downsample=8))
    gain = 0.5
    cap = simulate_capture(replace(scene, noise=replace(scene.noise, multipath_gain=gain)))
    gt = cap.ground_truth
    norm = ray_norm_factor(cap.sensor.intrinsics)
    depth = cap.positions[0].object.depth_mm[0].astype(np.float64) * norm
    ok = (depth > 0) & gt.masks["transmitted"] & gt.masks["board_near"] & ~gt.masks["specular"]
    ok &= ~gt.masks["mixed"]
    assert ok.sum() > 20

    rays = pixel_rays(cap.sensor.intrinsics)[ok]
    res = trace_through_object(np.zeros(3), rays, scene.object, scene.material.n)
    r = gain * res.reflectance_back * 0.85
    gap = np.linalg.norm(gt.board_points_mm[0][ok] - res.exit_origin_mm, axis=-1)
    prof = tof.KINECT_V2_TOF
    shift = np.zeros(ok.sum())
    for f, w in zip(prof.freqs_hz, prof.weights, strict=True):
        delta = 4 * np.pi * f * gap / tof.SPEED_OF_LIGHT_MM_S
        dphi = np.arctan2(r * np.sin(delta), 1 + r * np.cos(delta))
        shift += w * tof.SPEED_OF_LIGHT_MM_S * dphi / (4 * np.pi * f)
    measured = depth[ok] - gt.path_mm[0][ok]
    assert np.abs(measured).max() > 0.5
    np.testing.assert_allclose(measured, shift, atol=2e-3)


def test_cropped_lens_blur_equals_full_blur():
    rng = np.random.default_rng(0)
    a = np.zeros((40, 50))
    a[3:12, 30:50] = rng.random((9, 20))
    a[0, 31] = 2.0
    ad = a * 900.0
    got_a, got_ad = lens_blur(a, ad, 0.6)
    np.testing.assert_array_equal(got_a, ndimage.gaussian_filter(a, 0.6, mode="nearest", truncate=4.0))
    np.testing.assert_array_equal(got_ad, ndimage.gaussian_filter(ad, 0.6, mode="nearest", truncate=4.0))


def test_board_only_capture_has_empty_object_masks(downsampled_scene):
    cap = simulate_capture(replace(downsampled_scene(frames=1), object=None, name="board"))
    gt = cap.ground_truth
    for name in ("object", "transmitted", "tir", "edge", "mount", "specular"):
        assert not gt.masks[name].any()
    assert np.isnan(gt.thickness_mm).all()
    assert cap.metadata["mount"]["kind"] == "none"
    # Without an object both conditions see the same board: same noise-free path, same mean depth.
    ref, obj = cap.positions[0].reference, cap.positions[0].object
    both = (ref.depth_mm[0] > 0) & (obj.depth_mm[0] > 0)
    assert np.median(np.abs(ref.depth_mm[0][both] - obj.depth_mm[0][both])) < 5.0


def test_driver_filters_remove_flying_pixels_only_where_returns_mix(downsampled_scene):
    """hole_flying comes from tof.filter_flying_pixels: at edges and the specular rim, not in the glass."""
    cap = simulate_capture(downsampled_scene(frames=3, downsample=4), seed=1)
    gt = cap.ground_truth
    flying = gt.masks["hole_flying"]
    mixing = gt.masks["mixed"] | gt.masks["specular"]
    assert flying.sum() > 50
    assert not (flying & ~ndimage.binary_dilation(mixing)).any()
    assert (flying & gt.masks["object"]).any() and not (flying & ~gt.masks["hole"]).any()
    # The plate's interior, away from its outline and the specular spot, keeps its depth.
    inner = ndimage.binary_erosion(gt.masks["object"], iterations=3) & ~ndimage.binary_dilation(mixing)
    assert inner.sum() > 200
    assert not (flying & inner).any()
    for pos in cap.positions:
        assert (pos.object.depth_mm[:, inner] > 0).all()
        # Flying pixels are zero in the depth frames, as the driver writes them.
        assert (pos.object.depth_mm[:, flying] == 0).mean() > 0.5


def test_interpolated_sub_pixel_rays_match_exact_undistortion():
    intr = replace(KINECT_V2, width=128, height=106, fx=91.4, fy=91.4, cx=64.3, cy=52.6)
    rays = sub_pixel_rays(intr, 3)
    off = np.array([-1 / 3, 0.0, 1 / 3])
    du, dv = np.meshgrid(off, off, indexing="xy")
    v, u = np.mgrid[0:106, 0:128].astype(np.float64)
    uv = np.stack([u.reshape(-1, 1) + du.reshape(1, -1), v.reshape(-1, 1) + dv.reshape(1, -1)], axis=-1)
    exact = pixels_to_rays(uv, intr)
    assert rays.shape == exact.shape == (106 * 128, 9, 3)
    # Within 1.5e-4 px of the sample positions (1.6e-6 rad at this focal length).
    assert np.linalg.norm(rays - exact, axis=-1).max() < 1.5e-4 / 91.4
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
    centre = pixels_to_rays(np.stack([u, v], axis=-1), intr).reshape(-1, 3)
    np.testing.assert_array_equal(sub_pixel_rays(intr, 1)[:, 0], centre)


def test_markers_are_seen_directly_and_masked(downsampled_scene):
    """Front-surface markers: the depth reads the front surface, the glass behind them is hidden."""
    scene = downsampled_scene("plate30_nomount", frames=1, noise=False, downsample=4)
    scene = replace(scene, markers=MarkerSpec(xy_mm=((-50.0, -50.0), (50.0, 40.0)), size_mm=40.0))
    cap = simulate_capture(scene, seed=0)
    gt = cap.ground_truth
    marker = gt.masks["marker"]
    assert ndimage.label(marker)[1] == 2
    assert not (marker & (gt.masks["object"] | gt.masks["mount"] | gt.masks["transmitted"])).any()
    # Away from the lens blur's reach of the board beside them.
    core = marker & ~gt.masks["mixed"]
    assert core.sum() >= 2
    # Noise-free depth of a marker's inner pixels: the plane of the plate's front surface.
    obj = scene.object
    normal = obj.pose.dirs_to_camera(np.array([0.0, 0.0, 1.0]))
    rays = pixel_rays(cap.sensor.intrinsics)[core]
    lam = (obj.pose.origin @ normal) / (rays @ normal)
    z_front = lam * rays[:, 2]
    np.testing.assert_allclose(cap.positions[0].object.depth_mm[0][core], z_front, atol=0.5)
    assert "marker" not in simulate_capture(downsampled_scene("plate30_nomount"), seed=0).ground_truth.masks
