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
bilinearly where all four neighbouring pixels were measured. Where tiles
overlap they are tested against each other, their relative thickness
offsets are estimated from the overlaps and they are combined
(:mod:`glassgauge.mosaic.overlaps`), each part of their uncertainty with its
own correlation (:mod:`glassgauge.mosaic.terms`).

A stage reading that the data do not correct leaves the tile misplaced by up
to the stage's accuracy ``sigma_s``; on a panel whose thickness varies this
is a thickness error ``grad(T) . delta`` common to the tile's samples, so
``|d T / d a| sigma_a`` and ``|d T / d b| sigma_b`` (the gradient of the
combined map smoothed over the solver window) join the tile part.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import Intrinsics, project_points
from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import fit_plane
from glassgauge.mosaic.overlaps import (
    OverlapStats,
    TileOffsets,
    TileSample,
    combine_tiles,
    overlap_stats,
    tile_offsets,
)

__all__ = [
    "OverlapStats",
    "PanelFrame",
    "PanelGrid",
    "PanelMap",
    "TileMap",
    "TileSample",
    "combine_tiles",
    "fit_panel_frame",
    "lateral_term",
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
    tile_mm, station_mm, mean_only_mm : float
        The parts of ``uncertainty_mm`` common to the tile's pixels
        (:class:`glassgauge.mosaic.terms.TileParts`); 0 when not known.
    lateral_std_mm : 2 floats
        Standard uncertainty of the tile's placement along ``e_1`` and
        ``e_2`` (the stage's accuracy where the data do not refine it), mm.
    rotation, pivot_mm, correction_mm
        The refinement's placement (:meth:`to_stage`).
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
    tile_mm: float = 0.0
    station_mm: float = 0.0
    mean_only_mm: float = 0.0
    lateral_std_mm: tuple[float, float] = (0.0, 0.0)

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
        parts = (self.tile_mm, self.station_mm, self.mean_only_mm, *self.lateral_std_mm)
        if len(self.lateral_std_mm) != 2 or not all(math.isfinite(v) and v >= 0 for v in parts):
            raise GlassgaugeError(
                f"TileMap {self.name!r}: expected finite standard uncertainties >= 0 (tile, station, mean-only, "
                "two lateral)"
            )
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
        tile_mm=np.where(valid, tile.tile_mm, nan),
        station_mm=tile.station_mm,
    )


@dataclass(frozen=True, eq=False)
class PanelMap:
    """The stitched panel: maps on a :class:`PanelGrid` in the :class:`PanelFrame`.

    ``tile_count`` is the number of tiles that measured each sample; ``truth_mm``
    the ground truth resampled the same way (None when any tile lacks it);
    ``tile_valid`` (shape ``(K, rows, cols)``) where each tile measured.
    ``overlaps`` is the overlap test and ``tile_offsets`` the tiles' relative
    offsets in the overlaps. The parts of ``uncertainty_mm`` by correlation
    (:mod:`glassgauge.mosaic.overlaps`): ``pixel_mm`` the combined pixel part,
    ``tile_share`` the tiles' weights ``w~_k`` and ``tile_part_mm`` their
    tile parts (both ``(K, rows, cols)``, independent between tiles),
    ``station_mm`` and ``mean_only_mm`` the station's parts.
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
    pixel_mm: F64 | None = None
    tile_share: F64 | None = None
    tile_part_mm: F64 | None = None
    station_mm: float = 0.0
    mean_only_mm: float = 0.0
    tile_offsets: TileOffsets | None = None

    @property
    def valid(self) -> Mask:
        """Samples measured by at least one tile."""
        return self.tile_count > 0


def _combine_truth(samples: Sequence[TileSample]) -> F64 | None:
    if any(s.truth_mm is None for s in samples):
        return None
    stack = np.stack([s.truth_mm for s in samples if s.truth_mm is not None])
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(stack)
        total = np.where(finite, stack, 0.0).sum(axis=0)
        n = finite.sum(axis=0)
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def lateral_term(thickness_mm: F64, spacing_mm: float, smoothing_mm: float, std_mm: tuple[float, float]) -> F64:
    """Thickness error of a tile misplaced by ``std_mm`` along ``a`` and ``b``: ``hypot(T_a s_a, T_b s_b)``, mm.

    The gradient is that of the map smoothed by a Gaussian of
    ``smoothing_mm`` (normalised over the measured samples, so an edge adds
    no step; within two widths of it the slope is that of the one-sided
    mean); the noise of one window does not make a gradient.
    """
    measured = np.isfinite(thickness_mm)
    if not measured.any() or (std_mm[0] == 0 and std_mm[1] == 0):
        return np.where(measured, 0.0, np.nan)
    sigma = max(smoothing_mm / spacing_mm, 0.5)
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = ndimage.gaussian_filter(
            np.where(measured, thickness_mm, 0.0), sigma, mode="constant"
        ) / ndimage.gaussian_filter(measured.astype(np.float64), sigma, mode="constant")
    grad_b, grad_a = np.gradient(np.where(measured, smooth, np.nan), spacing_mm)
    term = np.hypot(np.nan_to_num(grad_a) * std_mm[0], np.nan_to_num(grad_b) * std_mm[1])
    return np.where(measured, term, np.nan)


def _with_lateral(sample: TileSample, term: F64) -> TileSample:
    """The sample with the lateral term added to its uncertainty and to its tile part."""
    extra = np.where(sample.valid, np.nan_to_num(term), 0.0)
    return replace(
        sample,
        uncertainty_mm=np.hypot(sample.uncertainty_mm, extra),
        tile_mm=np.hypot(sample.tile_part_mm, extra),
    )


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
        Spacing of the overlap test's points (:func:`overlap_stats`) and
        smoothing of the gradient of the lateral term, mm.
    """
    if len(tiles) < 2:
        raise GlassgaugeError(f"stitch: expected at least 2 tiles, got {len(tiles)}")
    empty = [t.name for t in tiles if t.valid.sum() < 3]
    if empty:
        raise GlassgaugeError(f"stitch: tiles {empty} measured fewer than 3 pixels; nothing to place on the panel")
    frame = fit_panel_frame(np.concatenate([t.panel_points() for t in tiles]), np.asarray(stage_axis, float))
    grid = panel_grid(frame, tiles, spacing_mm)
    samples = [sample_tile(t, frame, grid) for t in tiles]
    first = combine_tiles(samples)[0]
    samples = [
        _with_lateral(s, lateral_term(first, spacing_mm, independent_mm, t.lateral_std_mm))
        for s, t in zip(samples, tiles, strict=True)
    ]
    stride = max(1, int(np.ceil(independent_mm / spacing_mm)))
    overlaps = overlap_stats(samples, (grid.rows, grid.cols), stride)
    thickness, sigma, count, share = combine_tiles(samples)
    covered = count > 0
    coverage = np.array([s.valid.sum() / max(int(covered.sum()), 1) for s in samples])
    pixel2 = np.sum([share[i] ** 2 * np.nan_to_num(s.pixel_mm) ** 2 for i, s in enumerate(samples)], axis=0)
    return PanelMap(
        thickness_mm=thickness,
        uncertainty_mm=sigma,
        tile_count=count,
        frame=frame,
        grid=grid,
        overlaps=overlaps,
        truth_mm=_combine_truth(samples),
        tile_names=tuple(t.name for t in tiles),
        tile_coverage=coverage,
        tile_valid=np.stack([s.valid for s in samples]),
        pixel_mm=np.where(covered, np.sqrt(pixel2), np.nan),
        tile_share=share,
        tile_part_mm=np.stack([np.nan_to_num(s.tile_part_mm) for s in samples]),
        station_mm=max(t.station_mm for t in tiles),
        mean_only_mm=max(t.mean_only_mm for t in tiles),
        tile_offsets=tile_offsets([t.name for t in tiles], overlaps),
    )
