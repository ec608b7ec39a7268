"""Refine the tiles' stage offsets from their overlaps, where the data determine them.

A stage reading error moves a tile's points rigidly on the panel. Two kinds
of structure in an overlap of tiles ``j`` and ``k`` reveal it:

- **The front surfaces.** Both tiles measured the same front surface, so the
  height difference ``h_j - h_k`` above the panel plane, fitted by
  ``alpha + beta a + gamma b``, is the difference of the tiles' offsets along
  the normal and of their tilts. It is always there where tiles overlap.
- **The outline.** Where an edge of the panel lies inside both tiles'
  views, both measured up to the same line on the panel. The straight line
  each tile's outline follows there, fitted to its boundary pixels
  (:mod:`glassgauge.mosaic.edges`), locates the edge to a fraction of a
  pixel, and the difference of the two lines is the difference of the
  tiles' offsets across the edge. It fixes the offset across the edge only:
  a straight edge says nothing about a shift along it, a uniform interior
  nothing at all.

A thickness gradient is not used: for a wedge of slope ``g`` the overlap's
mean difference ``b_j - b_k + g . (c_j - c_k)`` mixes the lateral offset with
a tile-wise thickness offset ``b`` (a drift), which one linear gradient
cannot separate; the overlap test reports it instead.

Each overlap gives a relative offset ``Delta_jk`` with an information matrix
``W_jk``; all overlaps are solved jointly by least squares,

    min sum_jk (x_j - x_k - Delta_jk)^T W_jk (x_j - x_k - Delta_jk),

whose normal matrix ``H`` is singular along the common shift of tiles linked
by data: that shift is not observable (it only moves the panel's origin) and
is fixed by the stage readings, the minimum-norm solution ``x = H^+ g`` with
covariance ``H^+``. A parameter whose information ``H_ii`` or whose standard
deviation in ``H^+`` leaves it uncertain by more than half a pixel footprint
is not determined: the stage reading is kept and the summary says so. The
problem is nearly linear but the placement moves the boundary points, so it
is repeated with the tiles moved by the estimate until the update is below
2 % of a footprint; a fit that is still moving after ``max_iterations``
steps determines nothing laterally, and the stage readings are kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic.edges import boundary_points, edge_offsets
from glassgauge.mosaic.stitch import (
    PanelFrame,
    PanelGrid,
    TileMap,
    TileSample,
    fit_panel_frame,
    panel_grid,
    sample_tile,
)

__all__ = ["OffsetRefinement", "RefineParams", "TileCorrection", "refine_offsets"]

F64 = NDArray[np.float64]

#: Closing radius of the outline, pixels: gaps the reconstruction left inside the glass (the board's code
#: transitions, a glare spot) are fixed to the camera and would pull a tile towards an alias.
_OUTLINE_PX = 4

#: Length cut from each end of a shared edge, in outline closing radii (where a view's end or a corner meets it).
_EDGE_TRIM = 4

#: Length over which a tilt is expressed as a height change (keeps the normal equations well scaled), mm.
_TILT_LENGTH_MM = 100.0


@dataclass(frozen=True)
class RefineParams:
    """Settings of :func:`refine_offsets`.

    Parameters
    ----------
    determined_fraction : float
        A correction is applied when its standard deviation is below this
        fraction of the pixel footprint on the panel.
    edge_band_px : float
        Distance from the panel's outermost line, in pixel footprints, within
        which a tile's boundary point belongs to that edge (it bounds the
        rotation of the panel on the stage that the fit still follows).
    min_edge_samples : int
        Boundary points each tile needs on a shared edge, and the shortest
        shared stretch of an edge in pixel footprints.
    max_iterations : int
        Linearised steps at most.
    stage_std_mm : float
        Stated accuracy of the stage readings (one sigma), mm. A lateral
        correction beyond ``4 sqrt(stage_std^2 + std^2)`` is not a stage error
        but a failure of the cue, and the lateral refinement is then rejected.
    """

    determined_fraction: float = 0.5
    edge_band_px: float = 6.0
    min_edge_samples: int = 20
    max_iterations: int = 6
    stage_std_mm: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.determined_fraction) and 0 < self.determined_fraction <= 2):
            raise GlassgaugeError(
                f"RefineParams.determined_fraction: expected (0, 2], got {self.determined_fraction!r}"
            )
        if not (math.isfinite(self.edge_band_px) and 1 <= self.edge_band_px <= 100):
            raise GlassgaugeError(f"RefineParams.edge_band_px: expected [1, 100] footprints, got {self.edge_band_px!r}")
        if not 3 <= int(self.min_edge_samples) <= 100_000:
            raise GlassgaugeError(f"RefineParams.min_edge_samples: expected [3, 100000], got {self.min_edge_samples!r}")
        if not (math.isfinite(self.stage_std_mm) and 0 < self.stage_std_mm <= 100):
            raise GlassgaugeError(f"RefineParams.stage_std_mm: expected (0, 100] mm, got {self.stage_std_mm!r}")
        if not 1 <= int(self.max_iterations) <= 50:
            raise GlassgaugeError(f"RefineParams.max_iterations: expected [1, 50], got {self.max_iterations!r}")


@dataclass(frozen=True)
class TileCorrection:
    """The refinement of one tile's placement, panel coordinates.

    ``lateral_mm`` moves the tile's points along ``e_1`` and ``e_2``;
    ``normal_mm`` along the normal at the tile's centre; ``tilt_mrad`` is the
    height slope added along ``a`` and ``b``. Standard deviations are those
    relative to the tiles it is linked to (their common shift is the stage's);
    ``inf`` where the overlaps carry no information. A component that is not
    ``determined`` is left at the stage reading (its correction is 0).
    """

    name: str
    lateral_mm: tuple[float, float]
    lateral_std_mm: tuple[float, float]
    lateral_determined: tuple[bool, bool]
    normal_mm: float
    normal_std_mm: float
    tilt_mrad: tuple[float, float]
    tilt_std_mrad: tuple[float, float]
    height_determined: bool
    footprint_mm: float

    def translation_mm(self, frame: PanelFrame) -> F64:
        """The applied correction as a camera-frame vector (stage-origin frame), mm."""
        return self.lateral_mm[0] * frame.e1 + self.lateral_mm[1] * frame.e2 + self.normal_mm * frame.normal


@dataclass(frozen=True, eq=False)
class OffsetRefinement:
    """Result of :func:`refine_offsets`.

    ``lateral_cov_mm2`` is the covariance of all lateral corrections, shape
    ``(2K, 2K)`` ordered ``(a_0, b_0, a_1, b_1, ...)``, zero rows for
    components that were not determined; :meth:`relative` reads the offset of
    one tile against another from it.
    """

    corrections: tuple[TileCorrection, ...]
    frame: PanelFrame
    lateral_cov_mm2: F64
    iterations: int
    converged: bool
    edge_overlaps: tuple[tuple[str, str, int], ...]
    lateral_status: str = "applied"

    def relative(self, j: int, k: int, axis: int) -> tuple[float, float]:
        """Correction of tile ``j`` minus that of tile ``k`` along panel axis ``axis`` (0: a, 1: b), with its std."""
        cj, ck = self.corrections[j], self.corrections[k]
        if not (cj.lateral_determined[axis] and ck.lateral_determined[axis]):
            return float("nan"), float("inf")
        i1, i2 = 2 * j + axis, 2 * k + axis
        c = self.lateral_cov_mm2
        var = c[i1, i1] + c[i2, i2] - 2.0 * c[i1, i2]
        return cj.lateral_mm[axis] - ck.lateral_mm[axis], float(np.sqrt(max(var, 0.0)))


@dataclass
class _Pair:
    j: int
    k: int
    delta: F64
    info: F64


def _height_pair(sj: TileSample, sk: TileSample, a: F64, b: F64, pick: NDArray[np.bool_]) -> _Pair | None:
    """Relative offset along the normal and tilt of two tiles from their front heights (module docstring)."""
    diff = (sj.height_mm - sk.height_mm)[pick]
    if diff.size < 10:
        return None
    design = np.column_stack([np.ones(diff.size), a[pick] / _TILT_LENGTH_MM, b[pick] / _TILT_LENGTH_MM])
    coef, *_ = np.linalg.lstsq(design, diff, rcond=None)
    resid = diff - design @ coef
    sigma2 = max(float(resid @ resid) / max(diff.size - 3, 1), 1e-12)
    info = design.T @ design / sigma2
    # Heights of tile j exceed those of tile k by the fit: tile j's correction is lower by it.
    return _Pair(0, 0, -np.asarray(coef, dtype=np.float64), info)


def _edge_pairs(tiles: Sequence[TileMap], frame: PanelFrame, footprints: F64,
                params: RefineParams) -> tuple[list[_Pair], list[tuple[int, int, int]]]:
    """Relative lateral offsets across every panel edge two tiles see (:mod:`glassgauge.mosaic.edges`)."""
    points = [boundary_points(t, frame, _OUTLINE_PX) for t in tiles]
    fp = float(np.max(footprints))
    found = edge_offsets(
        points, footprints, band_mm=params.edge_band_px * fp, trim_mm=_EDGE_TRIM * _OUTLINE_PX * fp,
        min_length_mm=params.min_edge_samples * fp, correlation_px=2 * _OUTLINE_PX + 1,
    )
    pairs, edges = [], []
    for e in found:
        if e.n_points < 2 * params.min_edge_samples:
            continue
        unit = np.eye(2)[e.axis]
        # Tile j sees the edge farther along the axis: its points must move back by the offset.
        pairs.append(_Pair(e.j, e.k, -e.offset_mm * unit, np.outer(unit, unit) / e.std_mm**2))
        edges.append((e.j, e.k, e.n_points))
    return pairs, edges


def _solve(n_tiles: int, dim: int, pairs: Sequence[_Pair], max_std: F64) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Joint least squares of relative offsets with the minimum-norm gauge (module docstring).

    Returns the corrections ``(K, dim)``, their covariance ``(K dim, K dim)``
    and which components are determined ``(K, dim)``.
    """
    n = n_tiles * dim
    hess = np.zeros((n, n))
    grad = np.zeros(n)
    for p in pairs:
        sj, sk = slice(p.j * dim, (p.j + 1) * dim), slice(p.k * dim, (p.k + 1) * dim)
        hess[sj, sj] += p.info
        hess[sk, sk] += p.info
        hess[sj, sk] -= p.info
        hess[sk, sj] -= p.info
        grad[sj] += p.info @ p.delta
        grad[sk] -= p.info @ p.delta
    limit = np.repeat(max_std, dim) if max_std.ndim == 1 else max_std.ravel()
    keep = np.diag(hess) > 1.0 / limit**2
    cov = np.zeros((n, n))
    x = np.zeros(n)
    for _ in range(n):
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            break
        sub = np.linalg.pinv(hess[np.ix_(idx, idx)], rcond=1e-10, hermitian=True)
        std = np.sqrt(np.clip(np.diag(sub), 0.0, None))
        weak = std > limit[idx]
        # A tile alone in its linked set has no relative information (its variance in H^+ is zero).
        if not weak.any():
            cov[np.ix_(idx, idx)] = sub
            x[idx] = sub @ grad[idx]
            break
        keep[idx[weak]] = False
    return x.reshape(n_tiles, dim), cov, keep.reshape(n_tiles, dim)


def _placed(tile: TileMap, frame: PanelFrame, centre_ab: F64, lateral: F64, height: F64) -> TileMap:
    """The tile with the total correction applied: a rotation about its centre and a translation."""
    pivot = frame.to_space(centre_ab[0], centre_ab[1], 0.0)
    tilt_a, tilt_b = height[1] / _TILT_LENGTH_MM, height[2] / _TILT_LENGTH_MM
    # A height slope (tilt_a, tilt_b) is the rotation tilt_b e1 - tilt_a e2 about the centre.
    rotvec = tilt_b * frame.e1 - tilt_a * frame.e2
    normal = height[0] + tilt_a * centre_ab[0] + tilt_b * centre_ab[1]
    shift = lateral[0] * frame.e1 + lateral[1] * frame.e2 + normal * frame.normal
    return replace(tile, rotation=Rotation.from_rotvec(rotvec).as_matrix(), pivot_mm=pivot, correction_mm=shift)


def _height_pairs(samples: Sequence[TileSample], grid: PanelGrid, stride: int) -> list[_Pair]:
    """Height relations (normal offset and tilt) of every overlapping pair of tiles."""
    a, b = grid.coordinates()
    sub = np.zeros((grid.rows, grid.cols), dtype=bool)
    sub[::stride, ::stride] = True
    heights = []
    for j in range(len(samples)):
        for k in range(j + 1, len(samples)):
            both = samples[j].valid & samples[k].valid
            if not both.any():
                continue
            hp = _height_pair(samples[j], samples[k], a, b, both & sub)
            if hp is not None:
                heights.append(replace(hp, j=j, k=k))
    return heights


def refine_offsets(
    tiles: Sequence[TileMap],
    stage_axis: F64,
    *,
    spacing_mm: float = 2.0,
    independent_mm: float = 12.0,
    params: RefineParams | None = None,
) -> tuple[list[TileMap], OffsetRefinement]:
    """Refine the tiles' placement from their overlaps (module docstring).

    Parameters
    ----------
    tiles : sequence of TileMap
        At least 2 tiles placed by their stage readings.
    stage_axis : ndarray, shape (3,)
        First stage axis in the camera frame (orients the panel frame).
    spacing_mm : float
        Panel grid spacing, mm.
    independent_mm : float
        Spacing at which the height errors are close to independent, mm.
    params : RefineParams, optional
        Thresholds and iterations.

    Returns
    -------
    tiles : list of TileMap
        The tiles with the determined corrections applied.
    refinement : OffsetRefinement
        Every tile's correction, its standard deviation and whether it was applied.
    """
    params = RefineParams() if params is None else params
    if len(tiles) < 2:
        raise GlassgaugeError(f"refine offsets: expected at least 2 tiles, got {len(tiles)}")
    frame = fit_panel_frame(np.concatenate([t.panel_points() for t in tiles]), np.asarray(stage_axis, float))
    footprints = np.array([t.footprint_mm for t in tiles])
    if not np.all(np.isfinite(footprints)):
        raise GlassgaugeError("refine offsets: a tile measured no pixel; nothing to place on the panel")
    grid = panel_grid(frame, tiles, spacing_mm)
    centres = np.array([frame.to_panel(t.panel_points()).mean(axis=0) for t in tiles])
    stride = max(1, int(np.ceil(independent_mm / spacing_mm)))
    limit = params.determined_fraction * footprints
    lateral = np.zeros((len(tiles), 2))
    height = np.zeros((len(tiles), 3))
    placed = list(tiles)
    converged = False
    iterations = 0
    while iterations < params.max_iterations:
        iterations += 1
        samples = [sample_tile(t, frame, grid) for t in placed]
        heights = _height_pairs(samples, grid, stride)
        outlines, edges = _edge_pairs(placed, frame, footprints, params)
        dh, cov_h, det_h = _solve(len(tiles), 3, heights, np.repeat(limit, 3).reshape(-1, 3))
        dl, cov_l, det_l = _solve(len(tiles), 2, outlines, limit)
        height += np.where(det_h, dh, 0.0)
        lateral += np.where(det_l, dl, 0.0)
        placed = [
            _placed(t, frame, c, lat, hgt) for t, c, lat, hgt in zip(tiles, centres, lateral, height, strict=True)
        ]
        if np.max(np.abs(dl)) < 0.02 * footprints.min() and np.max(np.abs(dh[:, 0])) < 0.02 * footprints.min():
            converged = True
            break
    status = _lateral_status(converged, lateral, cov_l, det_l, params)
    if status != "applied":
        # A fit that keeps moving, or moves a tile beyond the stage's accuracy, determines nothing laterally.
        lateral[:] = 0.0
        det_l[:] = False
        placed = [
            _placed(t, frame, c, lat, hgt) for t, c, lat, hgt in zip(tiles, centres, lateral, height, strict=True)
        ]
    corrections = _corrections(tiles, centres, lateral, height, cov_l, det_l, cov_h, det_h, footprints)
    placed = [replace(t, lateral_std_mm=c) for t, c in zip(placed, _placement_std(cov_l, det_l, params), strict=True)]
    names = [t.name for t in tiles]
    return placed, OffsetRefinement(
        corrections=corrections,
        frame=frame,
        lateral_cov_mm2=cov_l,
        iterations=iterations,
        converged=converged,
        edge_overlaps=tuple((names[j], names[k], n) for j, k, n in edges),
        lateral_status=status,
    )


def _placement_std(cov: F64, determined: NDArray[np.bool_], params: RefineParams) -> list[tuple[float, float]]:
    """Each tile's lateral placement uncertainty along ``a`` and ``b``, mm.

    A refined component is known relative to the linked tiles, whose common
    shift stays at the stage readings (their mean, ``stage_std / sqrt(K)``);
    a component the data do not determine keeps the stage's stated accuracy.
    """
    k = determined.shape[0]
    rel = np.sqrt(np.clip(np.diag(cov), 0.0, None)).reshape(k, 2)
    std = np.where(determined, np.hypot(rel, params.stage_std_mm / math.sqrt(k)), params.stage_std_mm)
    return [(float(a), float(b)) for a, b in std]


def _lateral_status(
    converged: bool, lateral: F64, cov: F64, determined: NDArray[np.bool_], params: RefineParams
) -> str:
    """``"applied"``, or why the lateral corrections are not (the stage readings are kept)."""
    if not determined.any():
        return "not determined"
    if not converged:
        return f"not converged after {params.max_iterations} steps"
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None)).reshape(lateral.shape)
    bound = 4.0 * np.hypot(params.stage_std_mm, std)
    worst = float(np.max(np.where(determined, np.abs(lateral) - bound, -np.inf)))
    if worst > 0:
        return (
            f"rejected: a correction of {float(np.max(np.abs(lateral[determined]))):.2f} mm exceeds 4 sigma of the "
            f"stage's stated accuracy ({params.stage_std_mm:g} mm), so the outline cue is not trusted"
        )
    return "applied"


def _corrections(tiles: Sequence[TileMap], centres: F64, lateral: F64, height: F64, cov_l: F64,
                 det_l: NDArray[np.bool_], cov_h: F64, det_h: NDArray[np.bool_], footprints: F64,
                 ) -> tuple[TileCorrection, ...]:
    out = []
    inf = float("inf")
    for k, tile in enumerate(tiles):
        var_l = np.diag(cov_l)[2 * k : 2 * k + 2]
        block = cov_h[3 * k : 3 * k + 3, 3 * k : 3 * k + 3]
        # The normal offset at the tile's centre: n + t_a a_c + t_b b_c (tilts per _TILT_LENGTH_MM).
        lever = np.array([1.0, centres[k, 0] / _TILT_LENGTH_MM, centres[k, 1] / _TILT_LENGTH_MM])
        determined = bool(det_h[k].all())
        tilt_std = np.sqrt(np.diag(block)[1:]) / _TILT_LENGTH_MM * 1e3
        out.append(
            TileCorrection(
                name=tile.name,
                lateral_mm=(float(lateral[k, 0]), float(lateral[k, 1])),
                lateral_std_mm=(
                    float(np.sqrt(var_l[0])) if det_l[k, 0] else inf,
                    float(np.sqrt(var_l[1])) if det_l[k, 1] else inf,
                ),
                lateral_determined=(bool(det_l[k, 0]), bool(det_l[k, 1])),
                normal_mm=float(lever @ height[k]),
                normal_std_mm=float(np.sqrt(max(lever @ block @ lever, 0.0))) if determined else inf,
                tilt_mrad=(float(height[k, 1] / _TILT_LENGTH_MM * 1e3), float(height[k, 2] / _TILT_LENGTH_MM * 1e3)),
                tilt_std_mrad=(float(tilt_std[0]), float(tilt_std[1])) if determined else (inf, inf),
                height_determined=determined,
                footprint_mm=float(footprints[k]),
            )
        )
    return tuple(out)
