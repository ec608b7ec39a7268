"""Tiles on one panel grid: their overlap test, their thickness offsets, their combination.

Each tile's uncertainty at a sample is split (:mod:`glassgauge.mosaic.terms`)
into a pixel part ``p_i``, a tile part ``c_k`` common to the tile's samples
and a station part ``s`` common to all tiles, ``u^2 = p^2 + c^2 + s^2``.

**The overlap test.** In an overlap of tiles ``j`` and ``k`` the differences
``d_i = T_j,i - T_k,i`` at ``N`` samples one solver window apart carry the
pixel parts independently and the tile parts as one common error; the
station part cancels. So the scatter about the mean difference tests the
pixel parts,

    chi^2 = sum_i (d_i - dbar)^2 / (p_j,i^2 + p_k,i^2),   N - 1 degrees of freedom,

and the mean difference tests the tile parts,

    z = dbar / sqrt(mean(p_j^2 + p_k^2) / N + cbar_j^2 + cbar_k^2),

``cbar`` the mean tile part over the overlap (the tile parts of two
captures are independent).

**Tile offsets.** The overlaps resolve the tiles' relative thickness
offsets far better than the tiles' budgets state their tile parts: the
least-squares network of the mean differences,

    min sum_jk (b_j - b_k - dbar_jk)^2 / se_jk^2,   se_jk the noise part alone,

with one datum (the minimum-norm solution ``b = H^+ g``, offsets summing to
0 over linked tiles; covariance ``H^+``) gives each tile's offset against
the others, and its chi-square (``n_pairs - rank H`` degrees of freedom, the
loops of the network) tests whether the differences are tile-wise constants
at all. The offsets are reported, not removed: the errors the tile parts
stand for (a drift plane, a multipath field) vary over a tile's view, and the
overlaps lie at the edges of the views, so an offset measured there is not
the tile's offset elsewhere (docs/mosaic.md gives the measurement).

**Combination.** Tiles are weighted by the inverse of their parts that are
independent between tiles, ``w_k = 1 / (p_k^2 + c_k^2)``, and the combined
variance adds what they share,

    T = sum_k w~_k T_k,   u^2 = sum_k w~_k^2 (p_k^2 + c_k^2) + s^2,   w~ = w / sum w.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

__all__ = [
    "OverlapStats",
    "TileOffsets",
    "TileSample",
    "combine_tiles",
    "overlap_stats",
    "tile_offsets",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: Probability below which an overlap is inconsistent with the stated uncertainties.
P_INCONSISTENT = 1e-3


@dataclass(frozen=True, eq=False)
class TileSample:
    """One tile sampled on the panel grid; NaN and ``valid`` False where it has no measurement.

    ``height_mm`` is the tile's front surface above the panel plane and
    ``support`` the bilinear weight of its measured pixels (1 inside, falling
    to 0 across the edge of what it measured: the outline the refinement of
    the offsets aligns). ``tile_mm`` is the tile part of ``uncertainty_mm``
    at each sample and ``station_mm`` its station part (module docstring).
    """

    thickness_mm: F64
    uncertainty_mm: F64
    valid: Mask
    truth_mm: F64 | None
    name: str
    height_mm: F64
    support: F64
    tile_mm: F64 | None = None
    station_mm: float = 0.0

    @property
    def tile_part_mm(self) -> F64:
        """The tile part at each sample (0 where none was given), NaN where not measured."""
        part = np.zeros(self.valid.shape) if self.tile_mm is None else np.nan_to_num(self.tile_mm)
        return np.where(self.valid, part, np.nan)

    @property
    def pixel_mm(self) -> F64:
        """The pixel part ``sqrt(u^2 - c^2 - s^2)`` (0 where the common parts exceed ``u``), NaN where not measured."""
        rest = self.uncertainty_mm**2 - self.tile_part_mm**2 - self.station_mm**2
        return np.sqrt(np.maximum(rest, 0.0))


@dataclass(frozen=True)
class OverlapStats:
    """Agreement of two tiles where both measured the panel (module docstring).

    ``chi2_reduced`` is ``chi^2 / (n_points - 1)`` of the differences about
    their mean against the pixel parts, ``p_value`` the chance of a larger
    ``chi^2`` under the stated pixel parts; ``mean_difference_mm`` is the
    mean of ``T_j - T_k``, ``mean_difference_std_mm`` its standard
    uncertainty with the tile parts and ``mean_difference_noise_std_mm``
    without them (the standard error of the noise alone); ``mean_p_value``
    the two-sided chance of a larger ``|dbar|``.
    """

    tile_a: str
    tile_b: str
    n_overlap_px: int
    n_points: int
    chi2_reduced: float
    p_value: float
    mean_difference_mm: float
    mean_difference_std_mm: float
    mean_difference_noise_std_mm: float = float("nan")
    mean_p_value: float = float("nan")

    @property
    def consistent(self) -> bool:
        """True unless the scatter or the mean difference is improbable (p < 0.001) under the stated uncertainties."""
        if self.n_points == 0:
            return True
        return not (self.p_value < P_INCONSISTENT or self.mean_p_value < P_INCONSISTENT)


def _pair_stats(sj: TileSample, sk: TileSample, pick: Mask, both: Mask) -> OverlapStats:
    diff = (sj.thickness_mm - sk.thickness_mm)[pick]
    var = (sj.pixel_mm**2 + sk.pixel_mm**2)[pick]
    n = int(pick.sum())
    nan = float("nan")
    if n == 0:
        return OverlapStats(sj.name, sk.name, int(both.sum()), 0, nan, nan, nan, nan, nan, nan)
    mean = float(diff.mean())
    ok = var > 0
    chi2 = float(np.sum((diff[ok] - mean) ** 2 / var[ok]))
    dof = int(ok.sum()) - 1
    cj, ck = float(np.mean(sj.tile_part_mm[pick])), float(np.mean(sk.tile_part_mm[pick]))
    noise = math.sqrt(float(var.mean()) / n)
    total = math.sqrt(noise**2 + cj**2 + ck**2)
    z = abs(mean) / total if total > 0 else (0.0 if mean == 0 else math.inf)
    return OverlapStats(
        tile_a=sj.name,
        tile_b=sk.name,
        n_overlap_px=int(both.sum()),
        n_points=n,
        chi2_reduced=chi2 / dof if dof > 0 else nan,
        p_value=float(stats.chi2.sf(chi2, dof)) if dof > 0 else nan,
        mean_difference_mm=mean,
        mean_difference_std_mm=total,
        mean_difference_noise_std_mm=noise,
        mean_p_value=float(2.0 * stats.norm.sf(z)),
    )


def overlap_stats(samples: Sequence[TileSample], grid_shape: tuple[int, int], stride: int) -> list[OverlapStats]:
    """The overlap test of every pair of overlapping tiles (module docstring).

    Parameters
    ----------
    samples : sequence of TileSample
        The tiles on one panel grid.
    grid_shape : (rows, cols)
        That grid's shape.
    stride : int
        Step between the test's samples (the solver window's footprint in
        grid samples: errors are close to independent that far apart).
    """
    sub = np.zeros(grid_shape, dtype=bool)
    sub[:: max(1, stride), :: max(1, stride)] = True
    out = []
    for j in range(len(samples)):
        for k in range(j + 1, len(samples)):
            both = samples[j].valid & samples[k].valid
            if both.any():
                out.append(_pair_stats(samples[j], samples[k], both & sub, both))
    return out


@dataclass(frozen=True, eq=False)
class TileOffsets:
    """The tiles' relative thickness offsets in their overlaps (module docstring).

    ``offset_mm[k]`` is the offset ``b_k`` of tile ``k`` against the tiles it
    is linked to (the offsets of linked tiles sum to 0), ``covariance_mm2``
    its covariance (0 for a tile in no overlap); ``chi2`` with ``dof``
    degrees of freedom and ``p_value`` test that the overlaps' mean
    differences are tile-wise constants (NaN without a loop).
    """

    names: tuple[str, ...]
    offset_mm: F64
    covariance_mm2: F64
    chi2: float
    dof: int
    p_value: float

    @property
    def std_mm(self) -> F64:
        """Standard deviation of each offset, mm."""
        return np.sqrt(np.clip(np.diag(self.covariance_mm2), 0.0, None))


def tile_offsets(names: Sequence[str], overlaps: Sequence[OverlapStats]) -> TileOffsets:
    """Least-squares network of the tiles' thickness offsets from their overlaps (module docstring)."""
    index = {name: k for k, name in enumerate(names)}
    n = len(names)
    info = np.zeros((n, n))
    grad = np.zeros(n)
    used = [o for o in overlaps if o.n_points > 1 and o.mean_difference_noise_std_mm > 0]
    for o in used:
        e = np.zeros(n)
        e[index[o.tile_a]], e[index[o.tile_b]] = 1.0, -1.0
        w = 1.0 / o.mean_difference_noise_std_mm**2
        info += w * np.outer(e, e)
        grad += w * e * o.mean_difference_mm
    cov = np.asarray(np.linalg.pinv(info, rcond=1e-10, hermitian=True), dtype=np.float64)
    b = cov @ grad
    chi2 = sum(
        ((b[index[o.tile_a]] - b[index[o.tile_b]] - o.mean_difference_mm) / o.mean_difference_noise_std_mm) ** 2
        for o in used
    )
    dof = len(used) - int(np.linalg.matrix_rank(info, hermitian=True)) if used else 0
    p = float(stats.chi2.sf(chi2, dof)) if dof > 0 else float("nan")
    return TileOffsets(tuple(names), b, cov, float(chi2) if dof > 0 else float("nan"), dof, p)


def combine_tiles(samples: Sequence[TileSample]) -> tuple[F64, F64, NDArray[np.int_], F64]:
    """Combination of tiles on one grid (module docstring): ``(thickness, uncertainty, count, weights)``.

    ``weights`` (shape ``(K, rows, cols)``) are the normalised weights
    ``w~_k`` of the tiles at each sample (0 where a tile did not measure).
    """
    k = len(samples)
    shape = samples[0].valid.shape
    w = np.zeros((k, *shape))
    for i, s in enumerate(samples):
        indep = np.where(s.valid, s.pixel_mm**2 + s.tile_part_mm**2, 1.0)
        w[i] = np.where(s.valid, 1.0 / np.maximum(indep, 1e-18), 0.0)
    count = np.sum([s.valid for s in samples], axis=0).astype(np.int_)
    wsum = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(count > 0, w / np.where(wsum > 0, wsum, 1.0), 0.0)
    thickness = np.sum([share[i] * np.nan_to_num(s.thickness_mm) for i, s in enumerate(samples)], axis=0)
    pixel2 = np.sum([share[i] ** 2 * np.nan_to_num(s.pixel_mm) ** 2 for i, s in enumerate(samples)], axis=0)
    tile2 = np.sum([(share[i] * np.nan_to_num(s.tile_part_mm)) ** 2 for i, s in enumerate(samples)], axis=0)
    station = max((s.station_mm for s in samples), default=0.0)
    sigma = np.sqrt(pixel2 + tile2 + station**2)
    nan = np.nan
    return np.where(count > 0, thickness, nan), np.where(count > 0, sigma, nan), count, share
