"""Ray tracing through analytic objects against closed forms (physics.md sections 3, 6)."""

import math

import numpy as np
import pytest

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.simulate import (
    CylinderObject,
    LensObject,
    MarkerSpec,
    MountSpec,
    PlateObject,
    Pose,
    StepObject,
    WedgeObject,
    builtin_scene,
    trace_through_object,
)
from glassgauge.simulate.subrays import _trace_object
from glassgauge.simulate.surfaces import CylinderSurface, PlaneSurface, SphereSurface, StepSurface
from glassgauge.simulate.trace import fresnel_reflectance, refract

N_BK7 = 1.5098
SMALL = Intrinsics(80, 64, 60.0, 60.0, 39.5, 31.5, (0.05, -0.1, 0.0, 0.0, 0.02))


def _tilted_plate(t=30.0):
    return PlateObject(1400.0, 1400.0, t, pose=Pose((10.0, -5.0, 650.0), (7.0, 12.0, 3.0)))


def test_plate_closed_forms_every_pixel():
    """Lateral shift, in-glass path and exit direction of a tilted plate, 1e-6 mm."""
    t = 30.0
    plate = _tilted_plate(t)
    rays = pixel_rays(SMALL)
    res = trace_through_object(np.zeros(3), rays, plate, N_BK7)
    assert res.transmitted.all()
    normal = plate.pose.dirs_to_camera(np.array([0.0, 0.0, 1.0]))
    cos_th = rays @ normal
    sin_th = np.sqrt(1.0 - cos_th**2)
    sin_tt = sin_th / N_BK7
    cos_tt = np.sqrt(1.0 - sin_tt**2)
    shift = t * sin_th * (1.0 - cos_th / np.sqrt(N_BK7**2 - sin_th**2))
    offset = res.exit_origin_mm
    measured_shift = np.linalg.norm(np.cross(offset, rays), axis=-1)
    np.testing.assert_allclose(measured_shift, shift, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.glass_length_mm, t / cos_tt, atol=1e-6, rtol=0)
    # A plane-parallel plate leaves every ray parallel to itself.
    np.testing.assert_allclose(res.exit_dir, rays, atol=1e-12)
    # Fresnel at both faces (same angles): T = (1 - R)^2 with R at the incidence angle.
    r = fresnel_reflectance(cos_th, cos_tt, 1.0, N_BK7)
    np.testing.assert_allclose(res.transmission, (1.0 - r) ** 2, rtol=1e-12)


def test_plate_tof_excess_matches_group_index_closed_form():
    """One-way ToF path D = s + n_g L + t; excess over the straight line E = n_g L - L cos(th - th_t)."""
    t, n_g = 30.0, 1.5249
    plate = _tilted_plate(t)
    rays = pixel_rays(SMALL)
    res = trace_through_object(np.zeros(3), rays, plate, N_BK7)
    s = np.linalg.norm(res.front_mm, axis=-1)
    board_z = 1000.0
    t_after = (board_z - res.exit_origin_mm[..., 2]) / res.exit_dir[..., 2]
    b1 = res.exit_origin_mm + t_after[..., None] * res.exit_dir
    d_tof = s + n_g * res.glass_length_mm + t_after
    p = np.einsum("...i,...i->...", b1, rays)
    normal = plate.pose.dirs_to_camera(np.array([0.0, 0.0, 1.0]))
    th = np.arccos(rays @ normal)
    tt = np.arcsin(np.sin(th) / N_BK7)
    length = t / np.cos(tt)
    np.testing.assert_allclose(d_tof - p, n_g * length - length * np.cos(th - tt), atol=1e-6, rtol=0)
    # physics.md section 4: the in-glass length from (B1, D) alone.
    delta = np.linalg.norm(b1 - p[..., None] * rays, axis=-1)
    e = d_tof - p
    w = (e + n_g * np.sqrt(e**2 - (n_g**2 - 1) * delta**2)) / (n_g**2 - 1)
    np.testing.assert_allclose(np.hypot(w, delta), length, atol=1e-6, rtol=0)


def test_normal_incidence_values():
    plate = PlateObject(100.0, 100.0, 20.0, pose=Pose((0.0, 0.0, 500.0)))
    res = trace_through_object(np.zeros(3), np.array([0.0, 0.0, 1.0]), plate, N_BK7)
    np.testing.assert_allclose(res.front_mm, [0.0, 0.0, 500.0])
    np.testing.assert_allclose(res.back_mm, [0.0, 0.0, 520.0])
    r0 = ((N_BK7 - 1) / (N_BK7 + 1)) ** 2
    np.testing.assert_allclose(res.reflectance_front, r0, rtol=1e-12)
    np.testing.assert_allclose(res.transmission, (1 - r0) ** 2, rtol=1e-12)
    # Normals point away from the camera.
    np.testing.assert_allclose(res.front_normal, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(res.back_normal, [0.0, 0.0, 1.0])


def test_snell_law_and_tir_flag():
    d = np.array([[math.sin(0.3), 0.0, math.cos(0.3)], [math.sin(1.2), 0.0, math.cos(1.2)]])
    nrm = np.array([0.0, 0.0, 1.0])
    dt, tir, _, cos_t = refract(d, np.broadcast_to(nrm, d.shape), 1.5)
    assert tir.tolist() == [False, True]
    np.testing.assert_allclose(1.5 * math.sin(0.3), math.sqrt(1 - cos_t[0] ** 2), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(dt[0]), 1.0, rtol=1e-12)
    assert np.isnan(dt[1]).all()


def test_wedge_total_internal_reflection_without_nan_in_flags():
    # 44 deg wedge at normal incidence: the inner angle 44 deg exceeds the 41.5 deg critical angle.
    wedge = WedgeObject(20.0, 20.0, 30.0, 44.0, pose=Pose((0.0, 0.0, 500.0)))
    rays = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0] / np.linalg.norm([0.3, 0.0, 1.0])])
    res = trace_through_object(np.zeros(3), rays, wedge, N_BK7)
    assert res.tir.tolist() == [True, False]
    assert res.missed.tolist() == [False, True]
    assert not res.transmitted.any()
    for arr in (res.transmission, res.entered, res.edge, res.mount):
        assert np.isfinite(np.asarray(arr, dtype=float)).all()
    assert res.transmission[0] == 0.0 and res.transmission[1] == 1.0
    np.testing.assert_allclose(res.exit_dir[1], rays[1])
    assert np.isnan(res.exit_dir[0]).all()


def test_missed_rays_and_mount():
    plate = PlateObject(100.0, 100.0, 10.0, pose=Pose((0.0, 0.0, 500.0)))
    panels = MountSpec("frame", 30.0, 0.3).panels(plate)
    dirs = np.array([[0.0, 0.0, 1.0], [60.0, 0.0, 500.0], [200.0, 0.0, 500.0]])
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    res = trace_through_object(np.zeros(3), dirs, plate, N_BK7, mount_panels=panels)
    assert res.transmitted.tolist() == [True, False, False]
    assert res.mount.tolist() == [False, True, False]
    assert res.missed.tolist() == [False, False, True]
    np.testing.assert_allclose(res.mount_point_mm[1], [60.0, 0.0, 500.0])
    np.testing.assert_allclose(res.mount_normal[1], [0.0, 0.0, -1.0])


def test_side_walls_are_edges():
    # Plate centred at x = 200: side walls at x = 150 and x = 250, faces at z = 500 and 550.
    plate = PlateObject(100.0, 100.0, 50.0, pose=Pose((200.0, 0.0, 500.0)))
    xs = np.array([149.0, 200.0, 249.9, 130.0])
    d = np.stack([xs, np.zeros(4), np.full(4, 500.0)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    res = trace_through_object(np.zeros(3), d, plate, N_BK7)
    # In through the left wall; through; in by the front, out through the right wall; past.
    assert res.edge.tolist() == [True, False, True, False]
    assert res.transmitted.tolist() == [False, True, False, False]
    assert res.missed.tolist() == [False, False, False, True]
    assert res.entered.tolist() == [False, True, True, False]
    assert (res.transmission[res.edge] == 0).all()


def test_wedge_thickness_along_front_normal_matches_plane_distance():
    alpha = 3.0
    wedge = WedgeObject(160.0, 160.0, 25.0, alpha, pose=Pose((5.0, 0.0, 650.0), (6.0, -4.0, 0.0)))
    rays = pixel_rays(SMALL)
    res = trace_through_object(np.zeros(3), rays, wedge, N_BK7)
    ok = res.entered
    a1 = res.front_mm[ok]
    n1 = res.front_normal[ok]
    tau = wedge.body().thickness_along_normal(wedge.pose.to_local(a1), wedge.pose.dirs_to_local(n1))
    # Independent: distance from A1 to the back plane (camera frame), over cos(alpha).
    ta = math.tan(math.radians(alpha))
    m = wedge.pose.dirs_to_camera(np.array([-ta, 0.0, 1.0]) / math.hypot(ta, 1.0))
    q = wedge.pose.to_camera(np.array([0.0, 0.0, 25.0]))
    dist = (q - a1) @ m
    np.testing.assert_allclose(tau, dist / math.cos(math.radians(alpha)), atol=1e-9)
    assert tau.min() < 25.0 < tau.max()


def test_surfaces_intersections_and_normals():
    o = np.array([[0.0, 0.0, -100.0], [5.0, 3.0, -100.0]])
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    sph = SphereSurface(0.0, 200.0)
    t = sph.intersect(o, d)
    np.testing.assert_allclose(t[0], 100.0)
    p = o + t[:, None] * d
    np.testing.assert_allclose(np.linalg.norm(p - sph.centre, axis=-1), 200.0)
    np.testing.assert_allclose(p[:, 2], sph.z_at(p[:, 0], p[:, 1]))
    nrm = sph.normal(p)
    assert (nrm[:, 2] > 0).all()
    cyl = CylinderSurface(40.0)
    t = cyl.intersect(o, d)
    np.testing.assert_allclose(t[0], 100.0)
    # From inside, the exit is on the far side: the diameter.
    np.testing.assert_allclose(cyl.intersect(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])), 80.0)
    plane = PlaneSurface(10.0, slope_x=0.1)
    p = o + plane.intersect(o, d)[:, None] * d
    np.testing.assert_allclose(p[:, 2], plane.z_at(p[:, 0], p[:, 1]))
    assert np.isnan(plane.intersect(np.zeros(3), np.array([1.0, 0.0, 0.0])))
    step = StepSurface((0.0,), (30.0, 20.0))
    np.testing.assert_allclose(
        step.intersect(np.array([[-1.0, 0, 0], [1.0, 0, 0]]), np.array([0, 0, 1.0])), [30.0, 20.0]
    )
    assert step.crosses_wall(np.array([-1.0, 0.0, 20.0]), np.array([1.0, 0.0, 30.0]))
    assert not step.crosses_wall(np.array([-1.0, 0.0, 0.0]), np.array([1.0, 0.0, 10.0]))


def test_lens_and_cylinder_thickness():
    lens = LensObject(180.0, 30.0, 1200.0, None, pose=Pose((0.0, 0.0, 650.0)))
    res = trace_through_object(np.zeros(3), np.array([0.0, 0.0, 1.0]), lens, N_BK7)
    body = lens.body()
    tau = body.thickness_along_normal(lens.pose.to_local(res.front_mm), lens.pose.dirs_to_local(res.front_normal))
    np.testing.assert_allclose(tau, 30.0, atol=1e-9)
    assert lens.edge_thickness_mm == pytest.approx(30.0 - (1200.0 - math.sqrt(1200.0**2 - 90.0**2)))
    cyl = CylinderObject(80.0, 200.0, pose=Pose((0.0, 0.0, 650.0)))
    d = np.array([[0.0, 0.0, 1.0], [20.0, 0.0, 650.0]])
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    res = trace_through_object(np.zeros(3), d, cyl, N_BK7)
    assert res.transmitted.all()
    tau = cyl.body().thickness_along_normal(cyl.pose.to_local(res.front_mm), cyl.pose.dirs_to_local(res.front_normal))
    np.testing.assert_allclose(tau, 80.0, atol=1e-9)
    step = StepObject(240.0, 200.0, (30.0, 25.0, 20.0), pose=Pose((0.0, 0.0, 650.0)))
    dd = np.array([[-80.0, 0.0, 650.0], [0.0, 0.0, 650.0], [80.0, 0.0, 650.0]])
    dd /= np.linalg.norm(dd, axis=-1, keepdims=True)
    res = trace_through_object(np.zeros(3), dd, step, N_BK7)
    tau = step.body().thickness_along_normal(
        step.pose.to_local(res.front_mm), step.pose.dirs_to_local(res.front_normal)
    )
    np.testing.assert_allclose(tau, [30.0, 25.0, 20.0], atol=1e-9)


def test_bad_inputs():
    plate = PlateObject()
    with pytest.raises(GlassgaugeError, match="n:"):
        trace_through_object(np.zeros(3), np.array([0.0, 0.0, 1.0]), plate, 1.0)
    with pytest.raises(GlassgaugeError, match="shape"):
        trace_through_object(np.zeros(2), np.array([0.0, 1.0]), plate, 1.5)
    with pytest.raises(GlassgaugeError, match="thickness_mm"):
        PlateObject(thickness_mm=-1.0)
    with pytest.raises(GlassgaugeError, match="wedge_deg"):
        WedgeObject(200.0, 200.0, 5.0, 10.0)
    with pytest.raises(GlassgaugeError, match="radius"):
        LensObject(200.0, 30.0, 50.0)
    with pytest.raises(GlassgaugeError, match="radius"):
        SphereSurface(0.0, 0.0)


@pytest.mark.parametrize("name", ["plate30", "curved", "cylinder", "step", "wedge"])
def test_culled_trace_equals_full_trace(name):
    scene = builtin_scene(name).with_options(downsample=8)
    rays = pixel_rays(scene.sensor.camera).reshape(-1, 3)
    culled = _trace_object(scene, scene.object, rays)
    full = trace_through_object(
        np.zeros(3), rays, scene.object, scene.material.n, mount_panels=scene.mount.panels(scene.object)
    )
    assert not culled.missed.all()
    for field in type(full).__dataclass_fields__:
        np.testing.assert_array_equal(getattr(culled, field), getattr(full, field), err_msg=field)


# --- strong lenses, meniscus, markers (issue 12) ---------------------------------


@pytest.mark.parametrize(
    ("scene_name", "r1", "r2"),
    [("lens150", 150.0, None), ("meniscus", 300.0, 500.0)],
)
def test_thick_lens_back_focal_length(scene_name, r1, r2):
    """A paraxial ray parallel to the axis crosses it at the thick-lens back focal length."""
    lens = builtin_scene(scene_name).object
    assert isinstance(lens, LensObject)
    lens = LensObject(lens.diameter_mm, lens.center_thickness_mm, lens.front_radius_mm, lens.back_radius_mm)
    t, n = lens.center_thickness_mm, N_BK7
    inv_r2 = 0.0 if r2 is None else 1.0 / r2
    power = (n - 1) * (1 / r1 - inv_r2 + (n - 1) * t * inv_r2 / (n * r1))
    f = 1.0 / power
    bfl = f * (1 - (n - 1) * t / (n * r1))
    h = 0.2
    res = trace_through_object(np.array([h, 0.0, lens.pose.position_mm[2] - 50.0]), np.array([0.0, 0.0, 1.0]), lens, n)
    assert res.transmitted
    o, d = res.exit_origin_mm, res.exit_dir
    z_cross = o[2] - o[0] / d[0] * d[2]
    back_vertex = lens.pose.position_mm[2] + t
    assert z_cross - back_vertex == pytest.approx(bfl, rel=2e-3)
    if r2 is None:
        assert f == pytest.approx(294.2, abs=0.5)


def test_markers_occlude_the_glass_and_are_seen_on_the_front_surface():
    lens = LensObject(110.0, 25.0, 150.0, None, pose=Pose((0.0, 0.0, 650.0), (4.0, 0.0, 0.0)))
    markers = MarkerSpec(xy_mm=((20.0, 10.0),), size_mm=8.0, shape="disc")
    rays = pixel_rays(Intrinsics(200, 200, 800.0, 800.0, 99.5, 99.5))
    res = trace_through_object(np.zeros(3), rays, lens, N_BK7, markers=markers)
    plain = trace_through_object(np.zeros(3), rays, lens, N_BK7)
    assert res.marker.any() and not plain.marker.any()
    # A marker hides the glass: those rays neither enter nor go on; all others are unchanged.
    assert not (res.marker & (res.entered | res.transmitted | res.missed | res.mount)).any()
    np.testing.assert_array_equal(res.entered | res.marker, plain.entered)
    # The hit is the front-surface point, inside the disc, with a normal facing the camera.
    local = lens.pose.to_local(res.mount_point_mm[res.marker])
    z_front = lens.body().front.z_at(local[:, 0], local[:, 1])
    np.testing.assert_allclose(local[:, 2], z_front, atol=1e-9)
    assert np.all(np.hypot(local[:, 0] - 20.0, local[:, 1] - 10.0) <= 4.0 + 1e-9)
    assert np.all(np.einsum("ij,ij->i", res.mount_normal[res.marker], rays[res.marker]) < 0)


def test_marker_spec_validation():
    with pytest.raises(GlassgaugeError, match="shape"):
        MarkerSpec(xy_mm=((0.0, 0.0),), shape="star")
    with pytest.raises(GlassgaugeError, match="size_mm"):
        MarkerSpec(size_mm=0.0)
    with pytest.raises(GlassgaugeError, match="xy_mm"):
        MarkerSpec(xy_mm=((0.0,),))
    with pytest.raises(GlassgaugeError, match="reflectance"):
        MarkerSpec(reflectance=1.5)
    assert not MarkerSpec().enabled
