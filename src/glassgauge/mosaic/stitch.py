"""Stitch tile thickness maps into one panel map in panel coordinates (mm).

Each tile was measured with the panel displaced by ``d_k`` (camera frame,
from the stage). A front-surface point ``p`` measured in tile ``k`` belongs
to the panel point ``q = p - d_k`` in the frame of the stage origin. A plane
fitted to every tile's ``q`` defines the panel frame: origin ``c``, normal
``n`` (away from the camera), in-plane axes ``e_1`` (the first stage axis
projected into the plane) and ``e_2 = n x e_1``; the panel coordinates of
``q`` are ``(a, b) = ((q - c) . e_1, (q - c) . e_2)``.

The panel map samples a regular ``(a, b)`` grid. For each grid point and
tile the front-surface point ``c + a e_1 + b e_2 + h n + d_k`` (``h`` the
tile's own height of the front above the plane there) is projected into the
tile's image and the tile's thickness and uncertainty are interpolated
bilinearly where all four neighbouring pixels were measured. Tiles are
combined by inverse-variance weighting,

    T = sum_k w_k T_k / sum_k w_k,   u = (sum_k w_k)^(-1/2),   w_k = u_k^-2,

which is the best linear unbiased estimate for independent tile errors (each
tile is its own capture, with its own noise). Where tiles overlap, their
disagreement is tested with

    chi^2 = sum_i (T_j,i - T_k,i)^2 / (u_j,i^2 + u_k,i^2)

over points spaced by at least the correlation length of the maps (the
solver's averaging window), so that the terms are close to independent; its
reduced value is about 1 when the stated uncertainties are right, and a
tile-wise systematic error (drift, a wrong offset) shows as a larger one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, stats

from glassgauge.camera import Intrinsics, project_points
from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import fit_plane

__all__ = [
    "OverlapStats",
    "PanelFrame",
    "PanelGrid",
    "PanelMap",
    "TileMap",
    "TileSample",
    "combine_tiles",
    "fit_panel_frame",
    "outline_mask",
    "overlap_stats",
    "panel_grid",
    "robust_front",
    "sample_tile",
    "stitch_tiles",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: Interpolation weight above which all four neighbours of a sample were measured.
_FULL_SUPPORT = 1.0 - 1e-6


@dataclass(frozen=True, eq=False)
class TileMap:
    """One tile's measurement, as the stitcher needs it.

    Parameters
    ----------
    thickness_mm, uncertainty_mm : ndarray, shape (H, W)
        Thickness and its one-sigma uncertainty, NaN where not measured.
    front_mm : ndarray, shape (H, W, 3)
        Front-surface points in the tile's camera frame, mm.
    valid : ndarray of bool, shape (H, W)
        Measured pixels.
    intrinsics : Intrinsics
        The tile's camera model (``W x H``).
    displacement_mm : ndarray, shape (3,)
        Camera-frame displacement of the panel in this tile (``MosaicSpec.displacement_mm``).
    truth_mm : ndarray, shape (H, W), optional
        Ground-truth thickness (simulated tiles), NaN outside the glass.
    name : str
        Tile name.
    """

    thickness_mm: F64
    uncertainty_mm: F64
    front_mm: F64
    valid: Mask
    intrinsics: Intrinsics
    displacement_mm: F64
    truth_mm: F64 | None = None
    name: str = ""
    rotation: F64 = field(default_factory=lambda: np.eye(3))
    pivot_mm: F64 = field(default_factory=lambda: np.zeros(3))
    correction_mm: F64 = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        hw = (self.intrinsics.height, self.intrinsics.width)
        for label, arr, shape in (
            ("thickness_mm", self.thickness_mm, hw),
            ("uncertainty_mm", self.uncertainty_mm, hw),
            ("front_mm", self.front_mm, (*hw, 3)),
            ("valid", self.valid, hw),
        ):
            if np.shape(arr) != shape:
                raise GlassgaugeError(f"TileMap {self.name!r}.{label}: expected shape {shape}, got {np.shape(arr)}")
        if self.truth_mm is not None and np.shape(self.truth_mm) != hw:
            raise GlassgaugeError(f"TileMap {self.name!r}.truth_mm: expected shape {hw}, got {np.shape(self.truth_mm)}")
        for label, vec in (("displacement_mm", self.displacement_mm), ("pivot_mm", self.pivot_mm),
                           ("correction_mm", self.correction_mm)):
            if np.shape(vec) != (3,) or not np.all(np.isfinite(vec)):
                raise GlassgaugeError(f"TileMap {self.name!r}.{label}: expected 3 finite numbers")
        rot = np.asarray(self.rotation, dtype=np.float64)
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9):
            raise GlassgaugeError(f"TileMap {self.name!r}.rotation: expected a 3 x 3 rotation matrix")
        usable = self.valid & np.isfinite(self.thickness_mm) & (self.uncertainty_mm > 0)
        usable &= np.all(np.isfinite(self.front_mm), axis=-1)
        object.__setattr__(self, "valid", usable)

    def to_stage(self, p_mm: F64) -> F64:
        """Camera-frame points of this tile moved to the stage origin, ``x = c + R (p - d - o) + o``.

        ``d`` is the stage displacement, ``R`` and ``c`` the refinement's
        rotation about the pivot ``o`` and translation (identity and zero
        when the stage readings are used as given).
        """
        return self.pivot_mm + (p_mm - self.displacement_mm - self.pivot_mm) @ self.rotation.T + self.correction_mm

    def to_camera(self, x_mm: F64) -> F64:
        """Inverse of :meth:`to_stage`: ``p = R^T (x - c - o) + o + d``."""
        return self.pivot_mm + (x_mm - self.correction_mm - self.pivot_mm) @ self.rotation + self.displacement_mm

    def panel_points(self) -> F64:
        """Front points of the measured pixels moved back to the stage origin, shape (N, 3)."""
        return self.to_stage(self.front_mm[self.valid])

    @property
    def footprint_mm(self) -> float:
        """Median pixel footprint on the panel, ``z / f_x`` over the measured pixels, mm."""
        z = self.front_mm[..., 2][self.valid]
        return float(np.median(z)) / self.intrinsics.fx if z.size else float("nan")


def robust_front(front_mm: F64, valid: Mask, *, k: float = 4.0) -> F64:
    """The front surface with its outliers moved along their rays onto the tile's robust plane.

    A reconstruction's front points can be off by centimetres at a few pixels
    (the rim of the glass, a depth hole); the stitcher reads the front height
    to find where a panel point lies in the image, so such a pixel would move
    the sample by a fraction of its error. A plane is fitted to the measured
    front points with rejection beyond ``k`` robust standard deviations
    (MAD), and the points farther than that from it are replaced by the
    intersection of their ray with the plane; the thickness is untouched.

    Parameters
    ----------
    front_mm : ndarray, shape (H, W, 3)
        Front points in the camera frame, mm.
    valid : ndarray of bool, shape (H, W)
        Measured pixels.
    k : float
        Rejection threshold in robust standard deviations.
    """
    pts = front_mm[valid]
    if len(pts) < 10:
        return front_mm
    inlier = np.ones(len(pts), dtype=bool)
    for _ in range(4):
        centre = np.median(pts[inlier], axis=0)
        normal = fit_plane(pts[inlier], rejections=0)[0]
        dist = (pts - centre) @ normal
        sigma = 1.4826 * float(np.median(np.abs(dist[inlier] - np.median(dist[inlier])))) + 1e-6
        inlier = np.abs(dist - np.median(dist[inlier])) <= k * sigma
    out = front_mm.copy()
    bad = np.zeros(valid.shape, dtype=bool)
    bad[valid] = ~inlier
    rays = front_mm[bad]
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = (centre @ normal) / (rays @ normal)
    out[bad] = rays * scale[:, None]
    return out


@dataclass(frozen=True)
class PanelFrame:
    """The panel plane: origin, in-plane axes and normal (away from the camera), camera frame of the stage origin."""

    origin_mm: F64
    e1: F64
    e2: F64
    normal: F64

    def to_panel(self, q_mm: F64) -> F64:
        """Panel coordinates ``(a, b)`` of points ``q`` (..., 3), mm."""
        rel = q_mm - self.origin_mm
        return np.stack([rel @ self.e1, rel @ self.e2], axis=-1)

    def height(self, q_mm: F64) -> F64:
        """Height of points above the plane along the normal, mm."""
        return (q_mm - self.origin_mm) @ self.normal

    def to_space(self, a_mm: F64, b_mm: F64, h_mm: F64 | float = 0.0) -> F64:
        """Points ``c + a e_1 + b e_2 + h n``, shape (..., 3)."""
        return (
            self.origin_mm
            + np.asarray(a_mm)[..., None] * self.e1
            + np.asarray(b_mm)[..., None] * self.e2
            + np.asarray(h_mm)[..., None] * self.normal
        )


def fit_panel_frame(points_mm: F64, stage_axis: F64) -> PanelFrame:
    """Least-squares plane through the panel's front points, oriented by the first stage axis.

    Parameters
    ----------
    points_mm : ndarray, shape (N, 3)
        Front points in the stage-origin frame (``TileMap.panel_points``), N >= 3.
    stage_axis : ndarray, shape (3,)
        First stage axis in the camera frame; ``e_1`` is its projection into the plane.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise GlassgaugeError(f"panel frame: expected at least 3 front points (N, 3), got shape {pts.shape}")
    centre = pts.mean(axis=0)
    # Plain least squares (no rejection): a panel's own bow is not an outlier. The normal points away from the camera.
    normal = -fit_plane(pts, rejections=0)[0]
    e1 = stage_axis - (stage_axis @ normal) * normal
    norm = float(np.linalg.norm(e1))
    if norm < 0.5:
        raise GlassgaugeError("panel frame: the first stage axis is within 30 degrees of the panel normal")
    e1 = e1 / norm
    e2 = np.cross(normal, e1)
    return PanelFrame(centre, e1, e2, normal)


@dataclass(frozen=True)
class PanelGrid:
    """A regular grid of panel coordinates: ``a = a0 + j h``, ``b = b0 + i h``, shape ``(rows, cols)``."""

    a0_mm: float
    b0_mm: float
    spacing_mm: float
    rows: int
    cols: int

    def coordinates(self) -> tuple[F64, F64]:
        """``(a, b)`` of every grid point, each shape (rows, cols)."""
        a = self.a0_mm + self.spacing_mm * np.arange(self.cols)
        b = self.b0_mm + self.spacing_mm * np.arange(self.rows)
        return np.meshgrid(a, b)


def panel_grid(frame: PanelFrame, tiles: Sequence[TileMap], spacing_mm: float, margin_mm: float = 0.0) -> PanelGrid:
    """The smallest grid at ``spacing_mm`` that covers every tile's measured pixels and ``margin_mm`` around them."""
    ab = np.concatenate([frame.to_panel(t.panel_points()) for t in tiles])
    lo = np.floor((ab.min(axis=0) - margin_mm) / spacing_mm) * spacing_mm
    hi = np.ceil((ab.max(axis=0) + margin_mm) / spacing_mm) * spacing_mm
    cols, rows = (np.round((hi - lo) / spacing_mm).astype(int) + 1).tolist()
    if rows * cols > 50_000_000:
        raise GlassgaugeError(f"panel grid: {rows} x {cols} samples at {spacing_mm} mm; choose a larger grid_mm")
    return PanelGrid(float(lo[0]), float(lo[1]), spacing_mm, rows, cols)


@dataclass(frozen=True, eq=False)
class TileSample:
    """One tile sampled on the panel grid; NaN and ``valid`` False where it has no measurement.

    ``height_mm`` is the tile's front surface above the panel plane and
    ``support`` the bilinear weight of its measured pixels (1 inside, falling
    to 0 across the edge of what it measured: the outline the refinement of
    the offsets aligns).
    """

    thickness_mm: F64
    uncertainty_mm: F64
    valid: Mask
    truth_mm: F64 | None
    name: str
    height_mm: F64
    support: F64


def _bilinear(image: F64, support: F64, uv: F64) -> tuple[F64, F64]:
    """Support-normalised bilinear samples of ``image`` at pixel coordinates ``uv`` (..., 2)."""
    coords = np.stack([uv[..., 1].ravel(), uv[..., 0].ravel()])
    weight = ndimage.map_coordinates(support, coords, order=1, mode="constant", cval=0.0)
    value = ndimage.map_coordinates(np.where(support > 0, image, 0.0), coords, order=1, mode="constant", cval=0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = value / weight
    return out.reshape(uv.shape[:-1]), weight.reshape(uv.shape[:-1])


def outline_mask(valid: Mask, radius_px: int) -> Mask:
    """The region a tile measured without its interior gaps: closed by a disk of ``radius_px``, holes filled.

    Lines and spots the reconstruction rejected inside the glass (code
    transitions of the board, glare) are fixed to the camera, not to the
    panel; the outline keeps only the edges of the glass and of the view.
    """
    if radius_px <= 0:
        return valid
    yy, xx = np.mgrid[-radius_px : radius_px + 1, -radius_px : radius_px + 1]
    disk = xx**2 + yy**2 <= radius_px**2
    padded = np.pad(valid, radius_px + 1)
    inner = (slice(radius_px + 1, -radius_px - 1),) * 2
    closed = ndimage.binary_closing(padded, structure=disk)[inner]
    return np.asarray(ndimage.binary_fill_holes(closed | valid), dtype=bool)


def sample_tile(tile: TileMap, frame: PanelFrame, grid: PanelGrid, *, outline_px: int = 0) -> TileSample:
    """Sample one tile's maps on the panel grid (module docstring).

    The front point of each grid sample is found in two steps: the plane point
    is projected into the image, the tile's own front height there is read,
    and the point at that height is projected again (the parallax of a
    non-flat front). ``support`` is sampled from :func:`outline_mask` of the
    measured pixels with ``outline_px`` (0: the measured pixels themselves).
    """
    a, b = grid.coordinates()
    support = tile.valid.astype(np.float64)
    height_img = np.where(tile.valid, frame.height(tile.to_stage(tile.front_mm)), 0.0)
    h: F64 = np.zeros_like(a)
    for _ in range(2):
        uv = project_points(tile.to_camera(frame.to_space(a, b, h)), tile.intrinsics)
        uv = np.where(np.isfinite(uv), uv, -10.0)
        h_new, weight = _bilinear(height_img, support, uv)
        h = np.where(weight > 0, h_new, h)
    thickness, weight = _bilinear(np.nan_to_num(tile.thickness_mm), support, uv)
    sigma, _ = _bilinear(np.nan_to_num(tile.uncertainty_mm), support, uv)
    valid = weight > _FULL_SUPPORT
    if outline_px > 0:
        outline = outline_mask(tile.valid, outline_px).astype(np.float64)
        _, weight = _bilinear(outline, outline, uv)
    truth = None
    if tile.truth_mm is not None:
        truth_support = np.isfinite(tile.truth_mm).astype(np.float64)
        truth, truth_weight = _bilinear(np.nan_to_num(tile.truth_mm), truth_support, uv)
        truth = np.where(truth_weight > _FULL_SUPPORT, truth, np.nan)
    nan = np.nan
    return TileSample(
        thickness_mm=np.where(valid, thickness, nan),
        uncertainty_mm=np.where(valid, sigma, nan),
        valid=valid,
        truth_mm=truth,
        name=tile.name,
        height_mm=np.where(valid, h, nan),
        support=weight,
    )


@dataclass(frozen=True)
class OverlapStats:
    """Agreement of two tiles where both measured the panel.

    ``chi2_reduced`` is ``chi^2 / n_points`` over points at least the
    correlation length apart; ``p_value`` the chance of a larger ``chi^2`` if
    the stated uncertainties were right; ``mean_difference_mm`` the mean of
    ``T_j - T_k`` with its standard error ``mean_difference_std_mm``.
    """

    tile_a: str
    tile_b: str
    n_overlap_px: int
    n_points: int
    chi2_reduced: float
    p_value: float
    mean_difference_mm: float
    mean_difference_std_mm: float

    @property
    def consistent(self) -> bool:
        """True unless the disagreement is improbable (p < 0.001) under the stated uncertainties."""
        return self.n_points == 0 or self.p_value >= 1e-3


def overlap_stats(samples: Sequence[TileSample], grid: PanelGrid, independent_mm: float) -> list[OverlapStats]:
    """Chi-square agreement of every pair of overlapping tiles (module docstring).

    Parameters
    ----------
    samples : sequence of TileSample
        The tiles on one panel grid.
    grid : PanelGrid
        That grid.
    independent_mm : float
        Spacing at which map errors are close to independent (the solver's
        window footprint on the panel), mm.
    """
    stride = max(1, int(np.ceil(independent_mm / grid.spacing_mm)))
    sub = np.zeros((grid.rows, grid.cols), dtype=bool)
    sub[::stride, ::stride] = True
    out = []
    for j in range(len(samples)):
        for k in range(j + 1, len(samples)):
            sj, sk = samples[j], samples[k]
            both = sj.valid & sk.valid
            if not both.any():
                continue
            pick = both & sub
            diff = (sj.thickness_mm - sk.thickness_mm)[pick]
            var = (sj.uncertainty_mm**2 + sk.uncertainty_mm**2)[pick]
            n = int(pick.sum())
            chi2 = float(np.sum(diff**2 / var)) if n else float("nan")
            out.append(
                OverlapStats(
                    tile_a=sj.name,
                    tile_b=sk.name,
                    n_overlap_px=int(both.sum()),
                    n_points=n,
                    chi2_reduced=chi2 / n if n else float("nan"),
                    p_value=float(stats.chi2.sf(chi2, n)) if n else float("nan"),
                    mean_difference_mm=float(diff.mean()) if n else float("nan"),
                    mean_difference_std_mm=float(np.sqrt(var.mean() / n)) if n else float("nan"),
                )
            )
    return out


@dataclass(frozen=True, eq=False)
class PanelMap:
    """The stitched panel: maps on a :class:`PanelGrid` in the :class:`PanelFrame`.

    ``tile_count`` is the number of tiles that measured each sample; ``truth_mm``
    the ground truth resampled the same way (None when any tile lacks it);
    ``tile_valid`` (shape ``(K, rows, cols)``) where each tile measured.
    """

    thickness_mm: F64
    uncertainty_mm: F64
    tile_count: NDArray[np.int_]
    frame: PanelFrame
    grid: PanelGrid
    overlaps: list[OverlapStats]
    truth_mm: F64 | None
    tile_names: tuple[str, ...]
    tile_coverage: F64
    tile_valid: NDArray[np.bool_] | None = None

    @property
    def valid(self) -> Mask:
        """Samples measured by at least one tile."""
        return self.tile_count > 0


def combine_tiles(samples: Sequence[TileSample]) -> tuple[F64, F64, NDArray[np.int_]]:
    """Inverse-variance combination of tiles on one grid: ``(thickness, uncertainty, count)``."""
    shape = samples[0].valid.shape
    wsum = np.zeros(shape)
    tsum = np.zeros(shape)
    count = np.zeros(shape, dtype=np.int_)
    for s in samples:
        w = np.where(s.valid, 1.0 / np.where(s.valid, s.uncertainty_mm, 1.0) ** 2, 0.0)
        wsum += w
        tsum += w * np.nan_to_num(s.thickness_mm)
        count += s.valid
    with np.errstate(invalid="ignore", divide="ignore"):
        thickness = np.where(count > 0, tsum / wsum, np.nan)
        sigma = np.where(count > 0, 1.0 / np.sqrt(wsum), np.nan)
    return thickness, sigma, count


def _combine_truth(samples: Sequence[TileSample]) -> F64 | None:
    if any(s.truth_mm is None for s in samples):
        return None
    stack = np.stack([s.truth_mm for s in samples if s.truth_mm is not None])
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(stack)
        total = np.where(finite, stack, 0.0).sum(axis=0)
        n = finite.sum(axis=0)
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def stitch_tiles(
    tiles: Sequence[TileMap], stage_axis: F64, *, spacing_mm: float = 2.0, independent_mm: float = 12.0
) -> PanelMap:
    """Stitch tile maps into one panel map (module docstring).

    Parameters
    ----------
    tiles : sequence of TileMap
        At least 2 measured tiles.
    stage_axis : ndarray, shape (3,)
        First stage axis in the camera frame (orients the panel's ``a`` axis).
    spacing_mm : float
        Panel grid spacing, mm.
    independent_mm : float
        Spacing of the overlap test's points (:func:`overlap_stats`), mm.
    """
    if len(tiles) < 2:
        raise GlassgaugeError(f"stitch: expected at least 2 tiles, got {len(tiles)}")
    empty = [t.name for t in tiles if t.valid.sum() < 3]
    if empty:
        raise GlassgaugeError(f"stitch: tiles {empty} measured fewer than 3 pixels; nothing to place on the panel")
    frame = fit_panel_frame(np.concatenate([t.panel_points() for t in tiles]), np.asarray(stage_axis, float))
    grid = panel_grid(frame, tiles, spacing_mm)
    samples = [sample_tile(t, frame, grid) for t in tiles]
    thickness, sigma, count = combine_tiles(samples)
    covered = count > 0
    coverage = np.array([s.valid.sum() / max(int(covered.sum()), 1) for s in samples])
    return PanelMap(
        thickness_mm=thickness,
        uncertainty_mm=sigma,
        tile_count=count,
        frame=frame,
        grid=grid,
        overlaps=overlap_stats(samples, grid, independent_mm),
        truth_mm=_combine_truth(samples),
        tile_names=tuple(t.name for t in tiles),
        tile_coverage=coverage,
        tile_valid=np.stack([s.valid for s in samples]),
    )
