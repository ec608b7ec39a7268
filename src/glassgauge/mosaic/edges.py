"""The panel's straight edges in each tile, located to a fraction of a pixel: the lateral cue of the refinement.

A uniform panel shows a lateral offset only through its outline. Where an
edge of the panel lies inside two tiles' views, both tiles measured up to
the same line on the panel; the line each tile sees, fitted to many boundary
pixels, locates the edge far below one pixel footprint, and the difference
of the two fitted lines across the edge is the difference of the tiles'
placement errors across it (nothing along it).

Which edges: the panel's edges are its outermost boundary in the panel
frame, aligned with the stage axes (the panel lies square on the stage, up
to a small rotation that the common slope of the fit absorbs). For each of
the four candidates (``a`` or ``b`` at the lowest or highest value that the
tiles' outlines reach) a tile's boundary points within ``band_mm`` of it
belong to it. The edge of a view (where a tile's image ends) is not an edge
of the glass and is left out (the image border counts as inside), and both
ends of a shared edge are trimmed where another boundary (the end of a view,
a corner) meets it.

For two tiles ``j``, ``k`` sharing an edge, ``y = c_j + m x`` and
``y = c_k + m x`` (``y`` across, ``x`` along the edge) are fitted jointly by
least squares with a 3-MAD clip; ``c_j - c_k`` is the misplacement of ``j``
against ``k`` across the edge. Its variance is the fit's, with the boundary
correlated over the outline's closing radius, plus a floor of
``(f_j^2 + f_k^2) / 12`` (a binary mask places an edge to a pixel; on an
edge parallel to the pixel rows the rounding does not average).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import pixel_rays
from glassgauge.geometry import fit_plane
from glassgauge.mosaic.stitch import PanelFrame, TileMap, outline_mask

__all__ = ["EdgeOffset", "boundary_points", "edge_offsets"]

F64 = NDArray[np.float64]


def boundary_points(tile: TileMap, frame: PanelFrame, outline_px: int) -> F64:
    """Panel coordinates ``(a, b)`` of the boundary pixels of a tile's outline, shape (N, 2).

    The outline is :func:`glassgauge.mosaic.stitch.outline_mask` of the
    measured pixels; a pixel on the image border is not a boundary (the
    view ends there, not the glass). Each boundary pixel's ray meets the
    tile's front plane (a least-squares plane of its front points: the
    boundary pixels themselves may hold no front point).
    """
    mask = outline_mask(tile.valid, outline_px)
    edge = mask & ~ndimage.binary_erosion(mask, border_value=1)
    pts = tile.front_mm[tile.valid]
    if not edge.any() or len(pts) < 3:
        return np.zeros((0, 2))
    normal = fit_plane(pts, rejections=0)[0]
    centre = pts.mean(axis=0)
    rays = pixel_rays(tile.intrinsics)[edge]
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = (centre @ normal) / (rays @ normal)
    ok = np.isfinite(scale) & (scale > 0)
    return frame.to_panel(tile.to_stage(rays[ok] * scale[ok, None]))


@dataclass(frozen=True)
class EdgeOffset:
    """Misplacement of tile ``j`` against tile ``k`` across one panel edge (module docstring).

    ``axis`` is the panel coordinate across the edge (0: ``a``, 1: ``b``),
    ``offset_mm`` is ``c_j - c_k`` (tile ``j`` sees the edge that much farther
    along ``axis``), ``std_mm`` its standard deviation, ``n_points`` the
    boundary points of both tiles used.
    """

    j: int
    k: int
    axis: int
    offset_mm: float
    std_mm: float
    n_points: int


def _joint_line(xj: F64, yj: F64, xk: F64, yk: F64) -> tuple[float, float, F64, F64]:
    """``y = c_j + m x`` and ``y = c_k + m x`` with a 3-MAD clip: ``c_j - c_k``, its variance, the kept masks."""
    keep_j, keep_k = np.ones(xj.size, bool), np.ones(xk.size, bool)
    diff, var = 0.0, math.inf
    for _ in range(5):
        x = np.concatenate([xj[keep_j], xk[keep_k]])
        y = np.concatenate([yj[keep_j], yk[keep_k]])
        design = np.zeros((x.size, 3))
        design[: keep_j.sum(), 0] = 1.0
        design[keep_j.sum() :, 1] = 1.0
        design[:, 2] = x - x.mean()
        coef, *_ = np.linalg.lstsq(design, y, rcond=None)
        resid = y - design @ coef
        sigma2 = float(resid @ resid) / max(x.size - 3, 1)
        cov = sigma2 * np.linalg.inv(design.T @ design)
        diff, var = float(coef[0] - coef[1]), float(cov[0, 0] + cov[1, 1] - 2.0 * cov[0, 1])
        scale = 1.4826 * float(np.median(np.abs(resid))) + 1e-9
        slope_x = coef[2] * (xj - x.mean())
        keep_j = np.abs(yj - coef[0] - slope_x) <= 3.0 * scale
        keep_k = np.abs(yk - coef[1] - coef[2] * (xk - x.mean())) <= 3.0 * scale
        if keep_j.sum() < 3 or keep_k.sum() < 3:
            return math.nan, math.inf, keep_j, keep_k
    return diff, var, keep_j, keep_k


def edge_offsets(
    points: Sequence[F64], footprints_mm: F64, *, band_mm: float, trim_mm: float, min_length_mm: float,
    correlation_px: float,
) -> list[EdgeOffset]:
    """Relative misplacements across every panel edge that two tiles see (module docstring).

    Parameters
    ----------
    points : sequence of ndarray, shape (N_k, 2)
        Each tile's boundary points in panel coordinates (:func:`boundary_points`).
    footprints_mm : ndarray, shape (K,)
        Each tile's pixel footprint on the panel, mm.
    band_mm : float
        Distance from the panel's extreme line within which a boundary point
        belongs to that edge, mm.
    trim_mm : float
        Length cut from each end of the part of an edge both tiles see, mm.
    min_length_mm : float
        Shortest shared stretch of an edge that counts, mm.
    correlation_px : float
        Boundary pixels closer than this many footprints share their error
        (the outline's closing radius): the fit's variance is scaled by it.
    """
    if not points or all(len(p) == 0 for p in points):
        return []
    union = np.concatenate([p for p in points if len(p)])
    out = []
    for axis in (0, 1):
        for extreme in (np.percentile(union[:, axis], 0.1), np.percentile(union[:, axis], 99.9)):
            near = [np.abs(p[:, axis] - extreme) < band_mm if len(p) else np.zeros(0, bool) for p in points]
            for j in range(len(points)):
                for k in range(j + 1, len(points)):
                    found = _shared(points, near, j, k, axis, trim_mm, min_length_mm)
                    if found is None:
                        continue
                    (xj, yj, xk, yk) = found
                    diff, var, kj, kk = _joint_line(xj, yj, xk, yk)
                    if not math.isfinite(diff):
                        continue
                    floor = (footprints_mm[j] ** 2 + footprints_mm[k] ** 2) / 12.0
                    std = math.sqrt(var * max(correlation_px, 1.0) + floor)
                    out.append(EdgeOffset(j, k, axis, diff, std, int(kj.sum() + kk.sum())))
    return out


def _shared(points: Sequence[F64], near: Sequence[NDArray[np.bool_]], j: int, k: int, axis: int, trim_mm: float,
            min_length_mm: float) -> tuple[F64, F64, F64, F64] | None:
    """The two tiles' points on one edge over the stretch both see, trimmed; None when too short."""
    pj, pk = points[j][near[j]], points[k][near[k]]
    if len(pj) < 3 or len(pk) < 3:
        return None
    along = 1 - axis
    lo = max(float(pj[:, along].min()), float(pk[:, along].min())) + trim_mm
    hi = min(float(pj[:, along].max()), float(pk[:, along].max())) - trim_mm
    if hi - lo < min_length_mm:
        return None
    sj = (pj[:, along] > lo) & (pj[:, along] < hi)
    sk = (pk[:, along] > lo) & (pk[:, along] < hi)
    if sj.sum() < 3 or sk.sum() < 3:
        return None
    return pj[sj, along], pj[sj, axis], pk[sk, along], pk[sk, axis]
