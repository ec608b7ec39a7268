"""Pixel-to-millimetre mapping of a measurement: coordinates in the plate plane.

The report draws its maps in millimetres on the object, not in camera pixels.
:func:`plate_plane_mapping` fits a plane to the reconstructed front surface
points and expresses each pixel's front point in that plane's coordinates
``(s, t)``, mm: the origin is the centroid of the measured front points, ``s``
is the camera's ``x`` axis projected into the plane, ``t = N x s`` points
along the camera's ``y`` (down the image). A homography fitted by least
squares then carries any pixel ``(row, col)`` to ``(s, t)``:

.. math:: w \\, [s, t, 1]^T = H \\, [\\mathrm{col}, \\mathrm{row}, 1]^T

which is exact for a plane seen by a pinhole camera (lens distortion and a
curved object leave the residual it reports). When the plate's position along the
rays is not determined the surfaces sit at an arbitrary distance, so their
lateral scale is arbitrary too and no mapping is given (maps stay in pixels).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement

__all__ = ["MapAxes", "PlateMapping", "crop_box", "map_axes", "plate_plane_mapping"]

F64 = NDArray[np.float64]

#: Fewest measured front points an affine fit accepts.
_MIN_POINTS = 10


@dataclass(frozen=True)
class PlateMapping:
    """Homography from pixel ``(row, col)`` to plate-plane ``(s, t)`` in mm.

    Parameters
    ----------
    matrix : ndarray, shape (3, 3)
        ``w [s, t, 1] = matrix @ [col, row, 1]``, mm.
    origin_mm : ndarray, shape (3,)
        Camera-frame point of ``(s, t) = (0, 0)``, mm.
    s_axis, t_axis, normal : ndarray, shape (3,)
        Unit vectors of the plane's axes and its normal in the camera frame.
    rms_residual_mm : float
        RMS distance between the fitted and the reconstructed ``(s, t)`` of
        the fitted pixels, mm.
    plane_rms_mm : float
        RMS distance of the front points from the fitted plane, mm (large
        for a lens or a bent plate, whose maps are then approximate).
    """

    matrix: F64
    origin_mm: F64
    s_axis: F64
    t_axis: F64
    normal: F64
    rms_residual_mm: float
    plane_rms_mm: float

    def __post_init__(self) -> None:
        matrix = np.asarray(self.matrix, dtype=np.float64)
        if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
            raise GlassgaugeError(f"PlateMapping.matrix: expected a finite (3, 3) array, got {matrix.shape}")
        object.__setattr__(self, "matrix", matrix)

    def to_mm(self, rows: ArrayLike, cols: ArrayLike) -> tuple[F64, F64]:
        """Plate-plane ``(s, t)`` in mm of pixel coordinates (rows, cols)."""
        r = np.asarray(rows, dtype=np.float64)
        c = np.asarray(cols, dtype=np.float64)
        h = self.matrix
        w = h[2, 0] * c + h[2, 1] * r + h[2, 2]
        return (h[0, 0] * c + h[0, 1] * r + h[0, 2]) / w, (h[1, 0] * c + h[1, 1] * r + h[1, 2]) / w

    def pixel_area_mm2(self, rows: ArrayLike, cols: ArrayLike) -> F64:
        """Plate-plane area of the pixels (rows, cols), mm^2, from their corners' images."""
        r = np.asarray(rows, dtype=np.float64)
        c = np.asarray(cols, dtype=np.float64)
        s00, t00 = self.to_mm(r - 0.5, c - 0.5)
        s01, t01 = self.to_mm(r - 0.5, c + 0.5)
        s11, t11 = self.to_mm(r + 0.5, c + 0.5)
        s10, t10 = self.to_mm(r + 0.5, c - 0.5)
        # Shoelace formula of the quadrilateral.
        return 0.5 * np.abs((s00 * t01 - s01 * t00) + (s01 * t11 - s11 * t01) + (s11 * t10 - s10 * t11)
                            + (s10 * t00 - s00 * t10))

    def area_mm2(self, mask: NDArray[np.bool_]) -> float:
        """Plate-plane area of the pixels of a mask, mm^2."""
        rows, cols = np.nonzero(mask)
        return float(self.pixel_area_mm2(rows, cols).sum())

    def to_json(self) -> dict[str, object]:
        """The mapping as plain JSON types (the exports' sidecar)."""
        return {
            "frame": (
                "plate plane: best-fit plane of the front surface; origin at the centroid of the "
                "measured front points; s along the camera x axis projected into the plane, "
                "t = normal x s (down the image); mm"
            ),
            "equation": (
                "w * [s_mm, t_mm, 1] = matrix @ [col, row, 1] (a homography; row, col: pixel indices, "
                "0-based, pixel centres)"
            ),
            "matrix": self.matrix.tolist(),
            "origin_camera_mm": self.origin_mm.tolist(),
            "s_axis_camera": self.s_axis.tolist(),
            "t_axis_camera": self.t_axis.tolist(),
            "normal_camera": self.normal.tolist(),
            "rms_residual_mm": self.rms_residual_mm,
            "plane_rms_mm": self.plane_rms_mm,
        }


def plate_plane_mapping(m: Measurement) -> PlateMapping | None:
    """Fit the pixel-to-plate-plane mapping of a measurement.

    Parameters
    ----------
    m : Measurement
        Its front surface points at the measured pixels are used.

    Returns
    -------
    PlateMapping or None
        None when the plate's position is not determined (the lateral scale
        is then arbitrary) or fewer than 10 front points are measured.
    """
    if not m.position_determined:
        return None
    use = m.measured & np.all(np.isfinite(m.front_mm), axis=-1)
    if int(use.sum()) < _MIN_POINTS:
        return None
    rows, cols = np.nonzero(use)
    pts = m.front_mm[use]
    origin = pts.mean(axis=0)
    centred = pts - origin
    # The plane's normal is the direction of least spread of the front points.
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[2] if vt[2, 2] < 0 else -vt[2]  # facing the camera (z forward)
    s_axis = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    if np.linalg.norm(s_axis) < 1e-6:
        return None  # a plane seen edge-on along x has no usable map
    s_axis /= np.linalg.norm(s_axis)
    t_axis = np.cross(normal, s_axis)
    if t_axis[1] < 0:
        t_axis = -t_axis
    st = np.stack([centred @ s_axis, centred @ t_axis], axis=1)
    src = np.stack([cols, rows], axis=1).astype(np.float64)
    homography, _ = cv2.findHomography(src, st, 0)
    if homography is None or not np.all(np.isfinite(homography)):
        return None  # degenerate pixel layout (a line)
    mapping = PlateMapping(
        matrix=np.asarray(homography, dtype=np.float64),
        origin_mm=origin,
        s_axis=s_axis,
        t_axis=t_axis,
        normal=normal,
        rms_residual_mm=0.0,
        plane_rms_mm=float(sv[2] / np.sqrt(len(pts))),
    )
    fs, ft = mapping.to_mm(rows, cols)
    rms = float(np.sqrt(np.mean((fs - st[:, 0]) ** 2 + (ft - st[:, 1]) ** 2)))
    return replace(mapping, rms_residual_mm=rms)


def crop_box(region: NDArray[np.bool_], *, margin: float = 0.08, min_margin_px: int = 2) -> tuple[int, int, int, int]:
    """Bounding box ``(r0, c0, r1, c1)`` (half-open) of a region with a margin.

    The margin is ``margin`` times the larger side, at least ``min_margin_px``;
    an empty region gives the whole image.
    """
    mask = np.asarray(region, dtype=bool)
    if mask.ndim != 2:
        raise GlassgaugeError(f"region: expected an (H, W) mask, got shape {mask.shape}")
    h, w = mask.shape
    if not mask.any():
        return (0, 0, h, w)
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    pad = max(min_margin_px, round(margin * max(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1)))
    return (
        max(0, int(rows[0]) - pad),
        max(0, int(cols[0]) - pad),
        min(h, int(rows[-1]) + 1 + pad),
        min(w, int(cols[-1]) + 1 + pad),
    )


@dataclass(frozen=True)
class MapAxes:
    """Where the pixels of a cropped map lie on the page.

    ``corners_x``/``corners_y`` (shape ``(h + 1, w + 1)``) bound each pixel
    (for ``pcolormesh``), ``centres_x``/``centres_y`` (shape ``(h, w)``) are
    the pixel centres (for contours and markers); ``unit`` is ``"mm"`` in the
    plate plane or ``"px"`` when no mapping is known.
    """

    corners_x: F64
    corners_y: F64
    centres_x: F64
    centres_y: F64
    unit: str
    box: tuple[int, int, int, int]
    mapping: PlateMapping | None = None

    def point(self, row: float, col: float) -> tuple[float, float]:
        """Page coordinates ``(x, y)`` of a full-image pixel ``(row, col)``."""
        if self.mapping is None:
            return float(col), float(row)
        s, t = self.mapping.to_mm(row, col)
        return float(s), float(t)


def map_axes(box: tuple[int, int, int, int], mapping: PlateMapping | None) -> MapAxes:
    """Pixel corners and centres of the crop ``box`` in plate-plane mm (or pixels)."""
    r0, c0, r1, c1 = box
    if r1 <= r0 or c1 <= c0:
        raise GlassgaugeError(f"box: expected a non-empty (r0, c0, r1, c1), got {box}")
    rc, cc = np.mgrid[r0 - 0.5 : r1, c0 - 0.5 : c1]
    rm, cm = np.mgrid[r0:r1, c0:c1].astype(np.float64)
    if mapping is None:
        return MapAxes(cc, rc, cm, rm, "px", box)
    xc, yc = mapping.to_mm(rc, cc)
    xm, ym = mapping.to_mm(rm, cm)
    return MapAxes(xc, yc, xm, ym, "mm", box, mapping)
