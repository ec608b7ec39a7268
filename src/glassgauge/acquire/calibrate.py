"""Camera intrinsics from chessboard or ChArUco images (OpenCV), as a file a capture can use.

For cameras whose factory intrinsics are missing or poor (a Kinect v2's
factory values are approximate): record 15-30 IR images of a flat
calibration target in different poses (tilted up to about 45 degrees, filling
different parts of the image), then :func:`calibrate_intrinsics` detects the
inner corners (:func:`cv2.findChessboardCorners` refined by
:func:`cv2.cornerSubPix`, or the ChArUco corners of
:class:`cv2.aruco.CharucoDetector`) and solves :func:`cv2.calibrateCamera`
for ``fx, fy, cx, cy`` and the five Brown-Conrady coefficients
``k1, k2, p1, p2, k3`` of capture-set v1; when the views leave ``k3``
unconstrained and the free fit bends back before the image corners
(:func:`radial_monotonic_to_corners`), it is held at 0. IR images of any dtype are
stretched to 8 bits between their 0.5 and 99.5 percentiles first (ToF IR
has a large dynamic range).

:func:`write_intrinsics` writes the result as JSON (``format:
"glassgauge-intrinsics"``); :func:`read_intrinsics` reads it (or a bare
``Intrinsics.to_dict()`` mapping) for ``glassgauge acquire --intrinsics``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.camera import Intrinsics
from glassgauge.errors import GlassgaugeError

__all__ = [
    "CalibrationResult",
    "TargetSpec",
    "calibrate_intrinsics",
    "detect_corners",
    "radial_monotonic_to_corners",
    "read_intrinsics",
    "to_uint8",
    "write_intrinsics",
]

INTRINSICS_FORMAT = "glassgauge-intrinsics"


@dataclass(frozen=True)
class TargetSpec:
    """A calibration target.

    Parameters
    ----------
    kind : {"chessboard", "charuco"}
        Plain chessboard, or ChArUco (chessboard with ArUco markers in the white squares).
    cols, rows : int
        Squares across and down (a chessboard of ``cols x rows`` squares has
        ``(cols - 1) x (rows - 1)`` inner corners).
    square_mm : float
        Side of a square, mm.
    marker_mm : float
        ChArUco marker side, mm (smaller than ``square_mm``).
    dictionary : str
        ChArUco marker dictionary, a ``cv2.aruco`` name such as ``"DICT_5X5_100"``.
    """

    kind: Literal["chessboard", "charuco"] = "chessboard"
    cols: int = 10
    rows: int = 7
    square_mm: float = 25.0
    marker_mm: float = 18.0
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("chessboard", "charuco"):
            raise GlassgaugeError(f"target kind: expected 'chessboard' or 'charuco', got {self.kind!r}")
        for name in ("cols", "rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 3:
                raise GlassgaugeError(f"target {name}: expected an integer number of squares >= 3, got {v!r}")
        if not self.square_mm > 0:
            raise GlassgaugeError(f"target square_mm: expected > 0, got {self.square_mm!r}")
        if self.kind == "charuco":
            if not 0 < self.marker_mm < self.square_mm:
                raise GlassgaugeError(
                    f"target marker_mm: expected 0 < marker_mm < square_mm = {self.square_mm}, got {self.marker_mm!r}"
                )
            if not hasattr(cv2.aruco, self.dictionary):
                raise GlassgaugeError(f"target dictionary: {self.dictionary!r} is not a cv2.aruco dictionary")

    @property
    def inner_corners(self) -> tuple[int, int]:
        """``(cols - 1, rows - 1)`` inner corners of the chessboard."""
        return (self.cols - 1, self.rows - 1)

    def object_points(self) -> NDArray[np.float32]:
        """Chessboard inner corners in the target plane (z = 0), mm, row by row."""
        nx, ny = self.inner_corners
        grid = np.mgrid[0:nx, 0:ny].T.reshape(-1, 2) * self.square_mm
        return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ``CharucoBoard`` (square and marker sizes in mm)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm, dictionary)

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {"kind": self.kind, "cols": self.cols, "rows": self.rows, "square_mm": self.square_mm,
                "marker_mm": self.marker_mm, "dictionary": self.dictionary}


def to_uint8(image: ArrayLike) -> NDArray[np.uint8]:
    """An image of any real dtype as 8-bit grey, stretched between its 0.5 and 99.5 percentiles."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise GlassgaugeError(f"image: expected a 2-d greyscale (or 3-channel) image, got shape {img.shape}")
    if img.dtype == np.uint8:
        return img
    f = img.astype(np.float64)
    finite = f[np.isfinite(f)]
    if finite.size == 0:
        raise GlassgaugeError("image: no finite pixel values")
    lo, hi = np.percentile(finite, [0.5, 99.5])
    if not hi > lo:
        hi = lo + 1.0
    return np.clip(np.round(255.0 * (np.nan_to_num(f, nan=lo) - lo) / (hi - lo)), 0, 255).astype(np.uint8)


def detect_corners(image: ArrayLike, target: TargetSpec) -> tuple[NDArray[np.float32], NDArray[np.float32]] | None:
    """Object points (mm, z = 0) and image points (px) of one view, or None when not found."""
    gray = to_uint8(image)
    if target.kind == "chessboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray, target.inner_corners, flags=flags)
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
        return target.object_points(), corners.reshape(-1, 2).astype(np.float32)
    board = target.charuco_board()
    ch_corners, ch_ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ch_ids is None or len(ch_ids) < 6:
        return None
    # The stubs ask for a sequence of corners; cv2 takes the (N, 1, 2) array detectBoard returns.
    obj, img = board.matchImagePoints(ch_corners, ch_ids)  # type: ignore[call-overload]
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Intrinsics from :func:`calibrate_intrinsics` and how well they fit.

    Attributes
    ----------
    intrinsics : Intrinsics
    rms_px : float
        Rms reprojection error over all corners, pixels.
    per_view_rms_px : list of float
        Per used view.
    used : list of int
        Indices of the images whose corners were found.
    k3_fixed : bool
        Whether ``k3`` was held at 0 (asked for, or because the free fit folded
        over inside the image).
    coverage : float
        Largest radius of a detected corner over the radius of the image
        corners (normalised coordinates); below about 0.9 the lens model is
        extrapolated towards the corners.
    """

    intrinsics: Intrinsics
    rms_px: float
    per_view_rms_px: list[float]
    used: list[int]
    k3_fixed: bool = False
    coverage: float = 1.0


def _corner_radius(intr: Intrinsics) -> float:
    corners = np.array([[0.0, 0.0], [intr.width - 1.0, 0.0], [0.0, intr.height - 1.0],
                        [intr.width - 1.0, intr.height - 1.0]])
    return float(np.max(np.hypot((corners[:, 0] - intr.cx) / intr.fx, (corners[:, 1] - intr.cy) / intr.fy)))


def radial_monotonic_to_corners(intr: Intrinsics) -> bool:
    """Whether the radial model ``r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` still grows at the image corners.

    A fit from views that do not reach the corners can bend back (``dr_d/dr < 0``)
    before the corners' distorted radius; the lens model is then meaningless there.
    """
    k1, k2, _, _, k3 = intr.dist
    rc = _corner_radius(intr)
    r = np.linspace(0.0, 3.0 * rc, 3001)
    slope = 1.0 + 3.0 * k1 * r**2 + 5.0 * k2 * r**4 + 7.0 * k3 * r**6
    rd = r * (1.0 + k1 * r**2 + k2 * r**4 + k3 * r**6)
    bad = np.flatnonzero(slope <= 0)
    reach = rd[bad[0] - 1] if bad.size else rd[-1]
    return bool(reach >= rc)


def calibrate_intrinsics(
    images: Sequence[ArrayLike], target: TargetSpec, *, fix_k3: bool = False, min_views: int = 3
) -> CalibrationResult:
    """Intrinsics of one camera from views of a flat target.

    Parameters
    ----------
    images : sequence of (H, W) arrays
        Views of the target, all of one size.
    target : TargetSpec
        The target.
    fix_k3 : bool
        Hold ``k3 = 0`` (fewer views, or a lens with little distortion).
    min_views : int
        Fewest views with corners found.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    GlassgaugeError
        Images of different sizes, or too few views with corners found.
    """
    if len(images) == 0:
        raise GlassgaugeError("images: expected at least one calibration image")
    shape = np.asarray(images[0]).shape[:2]
    obj_pts, img_pts, used = [], [], []
    for i, im in enumerate(images):
        if np.asarray(im).shape[:2] != shape:
            raise GlassgaugeError(f"images[{i}]: expected the size {shape} of the first image, got "
                                  f"{np.asarray(im).shape[:2]}")
        found = detect_corners(im, target)
        if found is not None:
            obj_pts.append(found[0])
            img_pts.append(found[1])
            used.append(i)
    if len(used) < min_views:
        raise GlassgaugeError(
            f"images: the {target.kind} target ({target.cols} x {target.rows} squares) was found in {len(used)} of "
            f"{len(images)} images, at least {min_views} are needed: check --cols/--rows (squares, not corners), "
            "light the target evenly and keep it whole in view"
        )
    h, w = shape
    result = _solve(obj_pts, img_pts, (w, h), used, fix_k3)
    if not fix_k3 and not radial_monotonic_to_corners(result.intrinsics):
        # The views do not pin k3 down: the free fit bends back before the corners.
        result = _solve(obj_pts, img_pts, (w, h), used, True)
    if not radial_monotonic_to_corners(result.intrinsics):
        raise GlassgaugeError(
            "the fitted lens distortion folds over inside the image: record more views with the target "
            "reaching the image corners"
        )
    return result


def _solve(
    obj_pts: list[NDArray[np.float32]],
    img_pts: list[NDArray[np.float32]],
    size: tuple[int, int],
    used: list[int],
    fix_k3: bool,
) -> CalibrationResult:
    w, h = size
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, (w, h), None, None, flags=flags)
    per_view = []
    for o, p, r, t in zip(obj_pts, img_pts, rvecs, tvecs, strict=True):
        proj = cv2.projectPoints(o, r, t, k, dist)[0].reshape(-1, 2)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - p) ** 2, axis=1)))))
    d = np.zeros(5)
    flat = np.asarray(dist).ravel()
    d[: min(5, flat.size)] = flat[:5]
    intr = Intrinsics(width=int(w), height=int(h), fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]),
                      cy=float(k[1, 2]), dist=(float(d[0]), float(d[1]), float(d[2]), float(d[3]), float(d[4])))
    pts = np.concatenate(img_pts)
    r_obs = float(np.max(np.hypot((pts[:, 0] - intr.cx) / intr.fx, (pts[:, 1] - intr.cy) / intr.fy)))
    return CalibrationResult(intr, float(rms), per_view, used, fix_k3, r_obs / _corner_radius(intr))


def write_intrinsics(
    result: CalibrationResult,
    path: str | os.PathLike[str],
    *,
    target: TargetSpec | None = None,
    sources: Sequence[str] = (),
    overwrite: bool = False,
) -> Path:
    """Write the intrinsics JSON atomically; refuses to replace a file unless ``overwrite``."""
    out = Path(path)
    if out.exists() and not overwrite:
        raise GlassgaugeError(f"--out: {out} exists; choose a new file or pass --overwrite")
    doc = {
        "format": INTRINSICS_FORMAT,
        "version": 1,
        "intrinsics": result.intrinsics.to_dict(),
        "rms_px": result.rms_px,
        "per_view_rms_px": result.per_view_rms_px,
        "views_used": len(result.used),
        "k3_fixed": result.k3_fixed,
        "coverage": result.coverage,
        "target": None if target is None else target.to_dict(),
        "sources": [sources[i] for i in result.used] if sources else [],
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, out)
    return out


def read_intrinsics(path: str | os.PathLike[str]) -> Intrinsics:
    """Intrinsics from :func:`write_intrinsics` output (or a bare ``Intrinsics.to_dict()`` JSON)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GlassgaugeError(f"--intrinsics {p}: expected a readable JSON file ({exc})") from exc
    if isinstance(data, dict) and data.get("format") == INTRINSICS_FORMAT:
        data = data.get("intrinsics")
    if not isinstance(data, dict):
        raise GlassgaugeError(f"--intrinsics {p}: expected a JSON object with width, height, fx, fy, cx, cy")
    try:
        return Intrinsics.from_dict(data)
    except GlassgaugeError as exc:
        raise GlassgaugeError(f"--intrinsics {p}: {exc}") from exc
