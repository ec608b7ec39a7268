"""Tests of the pinhole + Brown-Conrady camera model against closed forms and OpenCV."""

import cv2
import numpy as np
import pytest

from glassgauge.camera import (
    KINECT_V2,
    Intrinsics,
    distort_normalized,
    emitter_corrected_range,
    path_to_zdepth,
    pixel_grid,
    pixel_rays,
    pixels_to_rays,
    project_points,
    ray_norm_factor,
    undistort_normalized,
    zdepth_to_path,
)
from glassgauge.errors import GlassgaugeError

# Tangential terms too, so every Jacobian entry of the Newton inverse is exercised.
TANGENTIAL = Intrinsics(
    width=80, height=64, fx=60.0, fy=62.0, cx=40.0, cy=31.0, dist=(0.09, -0.27, 0.004, -0.003, 0.1)
)
# cv2.undistortPoints iterated to convergence instead of its default 5 fixed steps.
CONVERGED = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)


def cv2_undistort(uv, intr, criteria=CONVERGED):
    pts = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    if criteria is None:
        out = cv2.undistortPoints(pts, intr.matrix, intr.dist_coeffs)
    else:
        out = cv2.undistortPoints(pts, intr.matrix, intr.dist_coeffs, criteria=criteria)
    return out.reshape(-1, 2)


@pytest.mark.parametrize("intr", [KINECT_V2, TANGENTIAL], ids=["kinect", "tangential"])
def test_pixel_ray_pixel_round_trip_whole_image(intr):
    uv = pixel_grid(intr)
    assert uv.shape == (intr.height, intr.width, 2)
    rays = pixel_rays(intr)
    assert rays.shape == (intr.height, intr.width, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-15)
    assert np.all(rays[..., 2] > 0)
    # Any positive range along the ray projects back to the same pixel, corners included.
    back = project_points(rays * 1234.5, intr)
    assert np.abs(back - uv).max() < 1e-6
    corners = uv[[0, 0, -1, -1], [0, -1, 0, -1]]
    np.testing.assert_allclose(back[[0, 0, -1, -1], [0, -1, 0, -1]], corners, atol=1e-6)


@pytest.mark.parametrize("intr", [KINECT_V2, TANGENTIAL], ids=["kinect", "tangential"])
def test_rays_agree_with_cv2_undistort_points(intr):
    uv = pixel_grid(intr).reshape(-1, 2)
    rays = pixels_to_rays(uv, intr)
    xy = rays[:, :2] / rays[:, 2:]
    assert np.abs(cv2_undistort(uv, intr) - xy).max() < 1e-6
    np.testing.assert_allclose(undistort_normalized(distort_normalized(xy, intr), intr), xy,
                               atol=1e-12)


def test_cv2_default_undistort_is_off_at_kinect_corners():
    # Why camera.py iterates itself: OpenCV's default 5 fixed-point steps leave ~0.1 px.
    uv = np.array([[0.0, 0.0], [511.0, 423.0], [257.0, 210.0]])
    xy = pixels_to_rays(uv, KINECT_V2)
    xy = xy[:, :2] / xy[:, 2:]
    err_px = np.abs(cv2_undistort(uv, KINECT_V2, criteria=None) - xy) * KINECT_V2.fx
    assert err_px[:2].max() > 0.02
    assert err_px[2].max() < 1e-6


@pytest.mark.parametrize("intr", [KINECT_V2, TANGENTIAL], ids=["kinect", "tangential"])
def test_project_points_agrees_with_cv2(intr):
    rng = np.random.default_rng(0)
    # Points inside the field of view at 0.5-4 m.
    uv = rng.uniform([0, 0], [intr.width - 1, intr.height - 1], (2000, 2))
    pts = pixels_to_rays(uv, intr) * rng.uniform(500.0, 4000.0, (2000, 1))
    ours = project_points(pts, intr)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), intr.matrix, intr.dist_coeffs)
    assert np.abs(ours - ref.reshape(-1, 2)).max() < 1e-6
    assert np.abs(ours - uv).max() < 1e-6


def test_project_points_behind_camera_is_nan():
    out = project_points(np.array([[0.0, 0.0, -1.0], [10.0, 0.0, 0.0], [0.0, 0.0, 100.0]]),
                         KINECT_V2)
    assert np.isnan(out[:2]).all()
    np.testing.assert_allclose(out[2], [KINECT_V2.cx, KINECT_V2.cy])


def test_no_distortion_is_pinhole():
    intr = Intrinsics(width=8, height=6, fx=10.0, fy=12.0, cx=4.0, cy=3.0)
    rays = pixel_rays(intr)
    uv = pixel_grid(intr)
    np.testing.assert_allclose(rays[..., 0] / rays[..., 2], (uv[..., 0] - 4.0) / 10.0)
    np.testing.assert_allclose(rays[..., 1] / rays[..., 2], (uv[..., 1] - 3.0) / 12.0)
    assert ray_norm_factor(intr)[3, 4] == 1.0


def test_zdepth_path_closed_form_and_round_trip():
    intr = KINECT_V2
    rng = np.random.default_rng(1)
    z = rng.uniform(500.0, 4500.0, intr.shape)
    # D = z |(x_u, y_u, 1)| with (x_u, y_u) from OpenCV, independent of camera.py.
    xy = cv2_undistort(pixel_grid(intr).reshape(-1, 2), intr).reshape(intr.height, intr.width, 2)
    expect = z * np.sqrt(xy[..., 0] ** 2 + xy[..., 1] ** 2 + 1.0)
    path = zdepth_to_path(z, intr)
    np.testing.assert_allclose(path, expect, rtol=1e-12)
    np.testing.assert_allclose(path_to_zdepth(path, intr), z, rtol=1e-12)
    assert ray_norm_factor(intr).min() >= 1.0
    # The path is the range of the 3D point z (x_u, y_u, 1).
    pts = z[..., None] * np.concatenate([xy, np.ones((*intr.shape, 1))], axis=-1)
    np.testing.assert_allclose(path, np.linalg.norm(pts, axis=-1), rtol=1e-12)


def test_zdepth_path_keeps_invalid_and_dtype():
    z = np.full((2, *KINECT_V2.shape), 1000.0, dtype=np.float32)
    z[0, 0, 0] = 0.0
    z[1, 5, 7] = np.nan
    path = zdepth_to_path(z, KINECT_V2)
    assert path.dtype == np.float32 and path.shape == z.shape
    assert path[0, 0, 0] == 0.0 and np.isnan(path[1, 5, 7])
    assert zdepth_to_path(np.ones(KINECT_V2.shape, dtype=np.int32), KINECT_V2).dtype == np.float64


def test_emitter_corrected_range_exact():
    rng = np.random.default_rng(2)
    rays = pixels_to_rays(rng.uniform([0, 0], [511, 423], (500, 2)), KINECT_V2)
    rho = rng.uniform(300.0, 5000.0, 500)
    for b in (45.0, -45.0, 0.0):
        pts = rho[:, None] * rays
        emitter = np.array([b, 0.0, 0.0])
        measured = 0.5 * (np.linalg.norm(pts - emitter, axis=-1) + np.linalg.norm(pts, axis=-1))
        np.testing.assert_allclose(emitter_corrected_range(measured, rays, b), rho, rtol=1e-12)
    # Without a baseline the measured distance is the range; with 45 mm it is not.
    np.testing.assert_allclose(measured, rho, rtol=1e-12)
    pts = rho[:, None] * rays
    measured = 0.5 * (np.linalg.norm(pts - [45.0, 0, 0], axis=-1) + rho)
    assert np.abs(measured - rho).max() > 10.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"fx": 0.0},
        {"fx": -365.5},
        {"fy": float("nan")},
        {"fx": float("inf")},
        {"cx": float("nan")},
        {"cy": float("inf")},
        {"width": 0},
        {"height": 424.0},
        {"width": True},
        {"dist": (0.1, 0.2, 0.0, 0.0)},
        {"dist": (0.1, 0.2, 0.0, 0.0, float("nan"))},
        {"fx": "365.5"},
        {"cx": None},
        {"dist": None},
        {"dist": ("a", 0, 0, 0, 0)},
    ],
)
def test_bad_intrinsics_raise(kwargs):
    params = KINECT_V2.to_dict()
    base = {k: params[k] for k in ("width", "height", "fx", "fy", "cx", "cy")}
    base["dist"] = KINECT_V2.dist
    base.update(kwargs)
    with pytest.raises(GlassgaugeError, match="Intrinsics"):
        Intrinsics(**base)


def test_dict_round_trip_and_bad_dict():
    assert Intrinsics.from_dict(KINECT_V2.to_dict()) == KINECT_V2
    data = KINECT_V2.to_dict()
    del data["k3"]
    assert Intrinsics.from_dict(data).dist[4] == 0.0
    for key, value in (("fx", "365"), ("width", 512.0), ("cy", None)):
        bad = KINECT_V2.to_dict()
        bad[key] = value
        with pytest.raises(GlassgaugeError, match=key):
            Intrinsics.from_dict(bad)


def test_bad_shapes_raise():
    with pytest.raises(GlassgaugeError, match="uv"):
        pixels_to_rays(np.zeros((5, 3)), KINECT_V2)
    with pytest.raises(GlassgaugeError, match="points_mm"):
        project_points(np.zeros((5, 2)), KINECT_V2)
    with pytest.raises(GlassgaugeError, match="depth_z_mm"):
        zdepth_to_path(np.zeros((424, 511)), KINECT_V2)
    with pytest.raises(GlassgaugeError, match="path_mm"):
        path_to_zdepth(np.zeros((512, 424)), KINECT_V2)
    with pytest.raises(GlassgaugeError, match="rays"):
        emitter_corrected_range(np.ones(4), np.ones((5, 3)), 45.0)
    with pytest.raises(GlassgaugeError, match="rays"):
        emitter_corrected_range(np.ones(4), np.ones((4, 2)), 45.0)
    with pytest.raises(GlassgaugeError, match="xy"):
        distort_normalized(np.zeros(3), KINECT_V2)
