"""An idealised camera view of the board, for tests and benchmarks of decoding.

This is not the physical simulator (:mod:`glassgauge.simulate` traces light
through objects and models the ToF sensor); it renders the board seen
directly by a pinhole camera with lens blur and Gaussian intensity noise, so
decoding and calibration can be checked against exact board coordinates::

    X(u, v) = V1 (n . O) / (n . V1)                  ray-plane intersection
    (x, y)  = ((X - O) . ex, (X - O) . ey)           board coordinates, mm
    I       = box_s(G_sigma * (black + (white - black) R(x, y))) + noise
    noise   ~ N(0, (noise_rel I)^2 + noise_abs^2)

with ``R`` the pattern (:func:`~glassgauge.patterns.board_reflectance`),
``G_sigma`` a Gaussian of ``blur_sigma_px`` pixels applied on an ``s x s``
supersampled grid and ``box_s`` the average over each pixel's ``s x s``
samples (the pixel's area).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixels_to_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.board import BoardCalibration
from glassgauge.patterns.render import board_reflectance
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = ["board_pose", "intersect_board", "view_board"]

F64 = NDArray[np.float64]


def board_pose(
    spec: BoardPatternSpec,
    distance_mm: float,
    *,
    tilt_x_deg: float = 0.0,
    tilt_y_deg: float = 0.0,
    shift_mm: tuple[float, float] = (0.0, 0.0),
) -> BoardCalibration:
    """A board pose with the board centre at ``(shift, distance_mm)`` on the z axis.

    The board starts fronto-parallel (``ex = +x``, ``ey = +y``) and is turned by
    ``tilt_x_deg`` about the camera x axis, then by ``tilt_y_deg`` about y.

    Returns
    -------
    BoardCalibration
        Pose only (``scale = 1``, no residuals).
    """
    ax, ay = np.deg2rad(tilt_x_deg), np.deg2rad(tilt_y_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rot = ry @ rx
    ex, ey = rot[:, 0], rot[:, 1]
    centre = np.array([shift_mm[0], shift_mm[1], float(distance_mm)])
    origin = centre - 0.5 * spec.width_mm * ex - 0.5 * spec.height_mm * ey
    return BoardCalibration(origin_mm=origin, ex=ex, ey=ey)


def intersect_board(rays: F64, pose: BoardCalibration) -> tuple[F64, F64, F64]:
    """Board coordinates and range where rays from the origin meet the board plane.

    Parameters
    ----------
    rays : ndarray, shape (..., 3)
        Unit rays from the optical centre.
    pose : BoardCalibration
        The board's plane and in-plane frame.

    Returns
    -------
    x_mm, y_mm, range_mm : ndarray, shape (...)
        NaN where a ray is parallel to the board or meets it behind the camera.
    """
    rays = np.asarray(rays, dtype=np.float64)
    n = pose.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = float(n @ pose.origin_mm) / (rays @ n)
    rho = np.where(rho > 0, rho, np.nan)
    rel = rays * rho[..., None] - pose.origin_mm
    return (rel @ pose.ex) / pose.scale, (rel @ pose.ey) / pose.scale, rho


def view_board(
    spec: BoardPatternSpec,
    intr: Intrinsics,
    pose: BoardCalibration,
    *,
    names: tuple[str, ...] | None = None,
    supersample: int = 3,
    blur_sigma_px: float = 0.7,
    white: float = 2000.0,
    black: float = 200.0,
    noise_rel: float = 0.02,
    noise_abs: float = 5.0,
    rng: np.random.Generator | None = None,
) -> tuple[NDArray[np.float32], F64, F64]:
    """Render the IR stack of the board seen by a camera (module docstring).

    Parameters
    ----------
    spec : BoardPatternSpec
        The board.
    intr : Intrinsics
        The camera; the stack has its shape ``(H, W)``.
    pose : BoardCalibration
        Where the board is, camera frame.
    names : tuple of str, optional
        Patterns to render, default ``spec.pattern_names()`` (capture order).
    supersample : int
        Samples per pixel along each axis, >= 1.
    blur_sigma_px : float
        Lens blur, pixels (0 for none).
    white, black : float
        IR level of pattern intensity 1 and 0.
    noise_rel, noise_abs : float
        Noise standard deviation ``sqrt((noise_rel I)^2 + noise_abs^2)``; no
        noise is added when ``rng`` is None.
    rng : numpy.random.Generator, optional
        Source of the noise.

    Returns
    -------
    ir : ndarray of float32, shape (P, H, W)
    x_mm, y_mm : ndarray of float64, shape (H, W)
        Exact board coordinates seen along each pixel centre's ray.
    """
    if isinstance(supersample, bool) or not isinstance(supersample, int) or supersample < 1:
        raise GlassgaugeError(f"supersample: expected a positive integer, got {supersample!r}")
    if not blur_sigma_px >= 0:
        raise GlassgaugeError(f"blur_sigma_px: expected >= 0, got {blur_sigma_px!r}")
    names = spec.pattern_names() if names is None else tuple(names)
    s = supersample
    h, w = intr.shape
    # Sub-pixel centres of pixel (u, v) are u + (j + 0.5)/s - 0.5, j = 0..s-1.
    offs = (np.arange(s) + 0.5) / s - 0.5
    u = (np.arange(w)[:, None] + offs[None, :]).ravel()
    v = (np.arange(h)[:, None] + offs[None, :]).ravel()
    uv = np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1)
    xs, ys, _ = intersect_board(pixels_to_rays(uv, intr), pose)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    x_mm, y_mm, _ = intersect_board(pixels_to_rays(np.stack([uu, vv], axis=-1), intr), pose)
    ir = np.empty((len(names), h, w), dtype=np.float32)
    for i, name in enumerate(names):
        fine = black + (white - black) * np.nan_to_num(board_reflectance(spec, name, xs, ys), nan=0.0)
        if blur_sigma_px > 0:
            fine = ndimage.gaussian_filter(fine, blur_sigma_px * s, mode="nearest")
        ir[i] = fine.reshape(h, s, w, s).mean(axis=(1, 3))
    if rng is not None:
        sigma = np.sqrt((noise_rel * ir) ** 2 + noise_abs**2)
        ir += (sigma * rng.standard_normal(ir.shape)).astype(np.float32)
    return ir, x_mm, y_mm
