"""Pinhole camera with Brown-Conrady distortion (OpenCV conventions).

Frames and units follow ``docs/physics.md`` section 1: camera frame
with origin at the optical centre, x right, y down, z forward, lengths in mm,
pixel centres at integer coordinates. Distortion coefficients are in OpenCV
order ``(k1, k2, p1, p2, k3)``.

The forward distortion model maps undistorted normalised coordinates
``(x, y)`` to distorted ones::

    r^2 = x^2 + y^2
    x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
    u = fx x_d + cx,   v = fy y_d + cy

Undistortion inverts it per pixel with Newton's method, which converges to
machine precision where ``cv2.undistortPoints`` with its default 5 fixed-point
iterations is off by about 0.06 px at the Kinect v2 corners.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import validation as check
from glassgauge._types import JSONDict
from glassgauge.errors import GlassgaugeError

__all__ = [
    "KINECT_V2",
    "Intrinsics",
    "distort_normalized",
    "emitter_corrected_range",
    "path_to_zdepth",
    "pixel_grid",
    "pixel_rays",
    "pixels_to_rays",
    "project_points",
    "ray_norm_factor",
    "undistort_normalized",
    "zdepth_to_path",
]

F64 = NDArray[np.float64]

#: Focal length per image size, px/px, of a field of view of 170 to 1 degrees.
_FOCAL_PER_SIZE = (0.5 / np.tan(np.radians(85.0)), 0.5 / np.tan(np.radians(0.5)))


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with Brown-Conrady distortion.

    Parameters
    ----------
    width, height : int
        Image size in pixels; images are ``(height, width)``.
    fx, fy : float
        Focal lengths in pixels, positive.
    cx, cy : float
        Principal point in pixels.
    dist : tuple of 5 floats
        Distortion ``(k1, k2, p1, p2, k3)`` in OpenCV order.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            size = check.integer_in_range(getattr(self, name), f"Intrinsics.{name}", 1, expected="a positive integer")
            object.__setattr__(self, name, size)
        for name in ("fx", "fy"):
            focal = check.positive_number(
                getattr(self, name), f"Intrinsics.{name}", expected="a finite positive focal length"
            )
            object.__setattr__(self, name, focal)
        for name in ("cx", "cy"):
            centre = check.finite_number(getattr(self, name), f"Intrinsics.{name}", expected="a finite value")
            object.__setattr__(self, name, centre)
        dist = check.float_tuple(
            self.dist, "Intrinsics.dist", length=5, expected="5 finite values (k1, k2, p1, p2, k3)"
        )
        object.__setattr__(self, "dist", dist)
        self._check_plausible()

    def _check_plausible(self) -> None:
        """Refuse intrinsics no real camera has: a likely unit or field mix-up.

        Focal length against the image size: a field of view between 1 and
        170 degrees, ``W / (2 tan 85) <= fx <= W / (2 tan 0.5)``, i.e.
        ``0.044 W .. 57 W`` (Kinect v2: 0.71 W). Principal point inside the
        image widened by half its size. Distortion: at the image corners the
        radial factor ``1 + k1 r^2 + k2 r^4 + k3 r^6`` within 0.5-2 and
        ``|p1|, |p2| <= 0.1`` (Kinect v2: 0.94 and 0).
        """
        for name, f, size in (("fx", self.fx, self.width), ("fy", self.fy, self.height)):
            lo, hi = _FOCAL_PER_SIZE[0] * size, _FOCAL_PER_SIZE[1] * size
            if not lo <= f <= hi:
                raise GlassgaugeError(
                    f"Intrinsics.{name}: expected a focal length of {lo:.4g}-{hi:.4g} px for an image "
                    f"{size} px across (a field of view of 1-170 degrees), got {f!r}"
                )
        for name, c, size in (("cx", self.cx, self.width), ("cy", self.cy, self.height)):
            if not -0.5 * size <= c <= 1.5 * size:
                raise GlassgaugeError(
                    f"Intrinsics.{name}: expected a principal point near the image, "
                    f"{-0.5 * size:g}..{1.5 * size:g} px for {size} px, got {c!r}"
                )
        k1, k2, p1, p2, k3 = self.dist
        for name, p in (("p1", p1), ("p2", p2)):
            if abs(p) > 0.1:
                raise GlassgaugeError(f"Intrinsics.dist: expected |{name}| <= 0.1 (tangential), got {p!r}")
        corners_x = np.array([0.0, self.width - 1.0]) - self.cx
        corners_y = np.array([0.0, self.height - 1.0]) - self.cy
        r2 = (corners_x[:, None] / self.fx) ** 2 + (corners_y[None, :] / self.fy) ** 2
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if not (np.all(radial >= 0.5) and np.all(radial <= 2.0)):
            raise GlassgaugeError(
                "Intrinsics.dist: expected a radial distortion factor 1 + k1 r^2 + k2 r^4 + k3 r^6 of "
                f"0.5-2 at the image corners, got {float(radial.min()):.3g}-{float(radial.max()):.3g} "
                f"(k1, k2, k3 = {k1:g}, {k2:g}, {k3:g})"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        return (self.height, self.width)

    @property
    def matrix(self) -> F64:
        """Camera matrix ``K`` of shape ``(3, 3)``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> F64:
        """Distortion vector of shape ``(5,)`` for OpenCV."""
        return np.asarray(self.dist, dtype=np.float64)

    def to_dict(self) -> JSONDict:
        """Plain-JSON form, the inverse of :meth:`from_dict`."""
        k1, k2, p1, p2, k3 = self.dist
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "k1": k1,
            "k2": k2,
            "p1": p1,
            "p2": p2,
            "k3": k3,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> Intrinsics:
        """Build from the mapping written by :meth:`to_dict` (the distortion keys may be left out)."""
        sizes = {
            key: check.integer_in_range(data.get(key), f"intrinsics.{key}", numpy=False, expected="an integer")
            for key in ("width", "height")
        }
        num = {
            key: check.finite_number(data.get(key, default), f"intrinsics.{key}", expected="a number")
            for key, default in _INTRINSICS_NUMBERS.items()
        }
        dist = (num["k1"], num["k2"], num["p1"], num["p2"], num["k3"])
        return cls(sizes["width"], sizes["height"], num["fx"], num["fy"], num["cx"], num["cy"], dist)


#: Number fields of :meth:`Intrinsics.from_dict` and their defaults (None: required).
_INTRINSICS_NUMBERS: dict[str, float | None] = {
    "fx": None,
    "fy": None,
    "cx": None,
    "cy": None,
    "k1": 0.0,
    "k2": 0.0,
    "p1": 0.0,
    "p2": 0.0,
    "k3": 0.0,
}


#: Kinect v2 depth camera, the defaults of docs/physics.md section 2.
KINECT_V2 = Intrinsics(
    width=512,
    height=424,
    fx=365.5,
    fy=365.5,
    cx=257.3,
    cy=210.3,
    dist=(0.0890, -0.2717, 0.0, 0.0, 0.0982),
)


def _as_xy(xy: ArrayLike, name: str) -> F64:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != 2:
        raise GlassgaugeError(f"{name}: expected an array of shape (..., 2), got {arr.shape}")
    return arr


def distort_normalized(xy: ArrayLike, intr: Intrinsics) -> F64:
    """Apply the Brown-Conrady model to undistorted normalised coordinates.

    Parameters
    ----------
    xy : array_like, shape (..., 2)
        Undistorted normalised coordinates ``(x, y) = (X/Z, Y/Z)``.
    intr : Intrinsics
        Camera whose distortion is applied.

    Returns
    -------
    ndarray, shape (..., 2)
        Distorted normalised coordinates ``(x_d, y_d)`` (module docstring).
    """
    xy = _as_xy(xy, "xy")
    k1, k2, p1, p2, k3 = intr.dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_normalized(
    xy_d: ArrayLike, intr: Intrinsics, *, max_iter: int = 20, tol: float = 1e-14
) -> F64:
    """Invert :func:`distort_normalized` by Newton's method.

    Solves ``distort(x, y) = (x_d, y_d)`` with the analytic 2 x 2 Jacobian,
    starting from ``(x_d, y_d)``.

    Parameters
    ----------
    xy_d : array_like, shape (..., 2)
        Distorted normalised coordinates ``((u - cx)/fx, (v - cy)/fy)``.
    intr : Intrinsics
        Camera whose distortion is inverted.
    max_iter : int
        Newton iterations at most.
    tol : float
        Stop when every update is below this (normalised units).

    Returns
    -------
    ndarray, shape (..., 2)
        Undistorted normalised coordinates.
    """
    target = _as_xy(xy_d, "xy_d")
    k1, k2, p1, p2, k3 = intr.dist
    if not any(intr.dist):
        return target.copy()
    xy = target.copy()
    for _ in range(max_iter):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        # d(radial)/d(r2)
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - target[..., 0]
        fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - target[..., 1]
        j11 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        j12 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        j21 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        j22 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        det = j11 * j22 - j12 * j21
        dx = (j22 * fx_ - j12 * fy_) / det
        dy = (j11 * fy_ - j21 * fx_) / det
        xy[..., 0] -= dx
        xy[..., 1] -= dy
        if np.all(np.abs(dx) < tol) and np.all(np.abs(dy) < tol):
            break
    return xy


def pixel_grid(intr: Intrinsics) -> F64:
    """Pixel centre coordinates of the whole image.

    Returns
    -------
    ndarray, shape (H, W, 2)
        ``(u, v)`` per pixel, ``u`` the column and ``v`` the row.
    """
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    return np.stack([u, v], axis=-1)


def pixels_to_rays(uv: ArrayLike, intr: Intrinsics) -> F64:
    """Unit viewing rays of pixels, ``V1 = normalize(x_u, y_u, 1)``.

    Parameters
    ----------
    uv : array_like, shape (..., 2)
        Pixel coordinates ``(u, v)``.
    intr : Intrinsics
        Camera model.

    Returns
    -------
    ndarray, shape (..., 3)
        Unit vectors in the camera frame, ``z > 0``.
    """
    uv = _as_xy(uv, "uv")
    xy_d = np.stack([(uv[..., 0] - intr.cx) / intr.fx, (uv[..., 1] - intr.cy) / intr.fy], axis=-1)
    xy = undistort_normalized(xy_d, intr)
    rays = np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1)
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def pixel_rays(intr: Intrinsics) -> F64:
    """Unit viewing rays of every pixel, shape ``(H, W, 3)`` (a fresh copy of the camera's cached rays)."""
    return _cached_rays(intr).copy()


@functools.lru_cache(maxsize=8)
def _cached_rays(intr: Intrinsics) -> F64:
    # The Newton undistortion of a full frame is costly and a measurement asks for the same rays ~30 times.
    rays = pixels_to_rays(pixel_grid(intr), intr)
    rays.flags.writeable = False
    return rays


def project_points(points_mm: ArrayLike, intr: Intrinsics) -> F64:
    """Project camera-frame points to pixels (with distortion).

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
        Points in the camera frame; ``Z`` must be positive.
    intr : Intrinsics
        Camera model.

    Returns
    -------
    ndarray, shape (..., 2)
        ``(u, v) = (fx x_d + cx, fy y_d + cy)``; NaN where ``Z <= 0``.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.ndim < 1 or pts.shape[-1] != 3:
        raise GlassgaugeError(f"points_mm: expected shape (..., 3), got {pts.shape}")
    z = pts[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where((z > 0)[..., None], pts[..., :2] / z[..., None], np.nan)
    xy_d = distort_normalized(xy, intr)
    return np.stack([intr.fx * xy_d[..., 0] + intr.cx, intr.fy * xy_d[..., 1] + intr.cy], axis=-1)


def ray_norm_factor(intr: Intrinsics) -> F64:
    """Per-pixel factor ``|(x_u, y_u, 1)|`` relating z-depth and range.

    Returns
    -------
    ndarray, shape (H, W)
        ``D / z`` for a point seen straight along the pixel's ray, >= 1.
    """
    # |(x_u, y_u, 1)| is the reciprocal of the unit ray's z component.
    return 1.0 / _cached_rays(intr)[..., 2]


def _check_image(arr: ArrayLike, intr: Intrinsics, name: str) -> NDArray[np.floating]:
    a = np.asarray(arr)
    if a.shape[-2:] != intr.shape:
        raise GlassgaugeError(f"{name}: expected trailing shape (H, W) = {intr.shape}, got {a.shape}")
    return a


def zdepth_to_path(depth_z_mm: ArrayLike, intr: Intrinsics) -> NDArray[np.floating]:
    """Convert a z-depth map to a range (path length) map, ``D = z |(x_u, y_u, 1)|``.

    Invalid depth (0, negative, NaN) stays invalid: 0 maps to 0 and NaN to NaN.

    Parameters
    ----------
    depth_z_mm : array_like, shape (..., H, W)
        z-coordinate of the point seen by each pixel, mm.
    intr : Intrinsics
        Camera model.

    Returns
    -------
    ndarray, shape (..., H, W)
        One-way range along the pixel's ray, mm, in the input's float dtype.
    """
    z = _check_image(depth_z_mm, intr, "depth_z_mm")
    dtype = z.dtype if np.issubdtype(z.dtype, np.floating) else np.float64
    return (z * ray_norm_factor(intr)).astype(dtype, copy=False)


def path_to_zdepth(path_mm: ArrayLike, intr: Intrinsics) -> NDArray[np.floating]:
    """Inverse of :func:`zdepth_to_path`, ``z = D / |(x_u, y_u, 1)|``."""
    d = _check_image(path_mm, intr, "path_mm")
    dtype = d.dtype if np.issubdtype(d.dtype, np.floating) else np.float64
    return (d / ray_norm_factor(intr)).astype(dtype, copy=False)


def emitter_corrected_range(
    measured_mm: ArrayLike, rays: ArrayLike, emitter_baseline_mm: float
) -> F64:
    """Geometric range from a ToF distance measured with an offset emitter.

    With the emitter at ``E = (b, 0, 0)`` the sensor measures the mean of the
    two legs, ``d = (|P - E| + |P|) / 2`` for the point ``P = rho V1``. Solving
    for ``rho`` exactly::

        rho = (4 d^2 - b^2) / (4 d - 2 b V1_x)

    Parameters
    ----------
    measured_mm : array_like, shape (...)
        Measured one-way distance ``d``, mm.
    rays : array_like, shape (..., 3)
        Unit viewing rays ``V1``.
    emitter_baseline_mm : float
        Emitter offset ``b`` along +x, mm (about 45 on a Kinect v2).

    Returns
    -------
    ndarray, shape (...)
        Range ``rho = |P|`` from the optical centre, mm.
    """
    d = np.asarray(measured_mm, dtype=np.float64)
    v = np.asarray(rays, dtype=np.float64)
    b = float(emitter_baseline_mm)
    if v.shape[-1] != 3 or v.shape[:-1] != d.shape:
        raise GlassgaugeError(f"rays: expected shape {(*d.shape, 3)}, got {v.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        return (4.0 * d * d - b * b) / (4.0 * d - 2.0 * b * v[..., 0])
