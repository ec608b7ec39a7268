"""Coarse-to-fine Levenberg-Marquardt of the measured-exit front, one solve per unlinked part under a cue.

The pair energy (:mod:`.front`) links only 4-neighbour pixels: holes, glare
and the cleaning's margins can cut the measured pixels into parts that no
pair links, and every part then has its own position mode. A cue on the
mean range of the whole mask (one measured distance) fixes one mode only;
the others are free, and a free part can run off by hundreds of mm while
the mean drags the rest the other way (issue 12). Here every part is held
at its mean from the joint start (one quadric through all parts at the
cue's range), and the offset of that mean from the cue is returned as the
part's own position uncertainty (docs/solver.md, "Position mode").
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.geometry import F64, Mask
from glassgauge.reconstruct.front import FrontConstraints, FrontFit, FrontGeometry, gauss_newton, upsample
from glassgauge.reconstruct.result import SolverParams

__all__ = ["coarse_to_fine", "part_targets", "settle_tol_mm", "solve_parts", "strides_for"]


def settle_tol_mm(params: SolverParams) -> float:
    """Largest last step (mm) of a front that counts as settled: a hundredth of the position tolerance.

    The LM's own ``tol`` (relative, 1e-10) is a numerical stop; a step a
    hundred times below what the position is wanted to moves no thickness
    that matters, so such a front has settled for the cues that need it.
    """
    return 0.01 * float(params.position_tol_mm)


def strides_for(shape: tuple[int, int], levels: int) -> tuple[int, list[int]]:
    """The coarsest stride (about 24 samples across) and the strides of ``levels`` levels, coarse first."""
    coarse = max(1, shape[1] // 24)
    strides = sorted({coarse, *[max(1, coarse // 2**k) for k in range(1, levels)], 1}, reverse=True)
    return coarse, strides


def coarse_to_fine(
    geo: FrontGeometry, s: F64, s_stride: int, n: float, n_group: float, params: SolverParams,
    cons: FrontConstraints, passes: list[int],
) -> tuple[F64, int, FrontFit | None]:
    """Levenberg-Marquardt over the strides in ``passes`` (coarse first), upsampling in between."""
    iterations, fit = 0, None
    for stride in passes:
        g = geo.stride(stride)
        if stride != s_stride:
            s = upsample(s, s_stride / stride, g.mask.shape)
        fit = gauss_newton(
            g, s, n, n_group, iterations=params.iterations if stride == 1 else 8, tol=params.tol,
            constraints=cons.stride(stride),
        )
        s, s_stride = fit.s, stride
        iterations += fit.iterations
    return s, iterations, fit


def part_targets(s_start: F64, mask: Mask, labels: NDArray[np.int64], target_mm: float) -> list[float]:
    """Each part's mean front range from the joint start, their pixel-weighted mean held at ``target_mm``.

    ``t_k = mean_k(s_start) c`` with ``c = target sum_k n_k / sum_k n_k mean_k(s_start)``: the
    start places the parts relative to each other, the cue fixes the whole.
    """
    n_parts = int(labels.max())
    means = np.asarray(ndimage.mean(s_start, labels=np.where(mask, labels, 0), index=np.arange(1, n_parts + 1)))
    sizes = np.bincount(labels[mask], minlength=n_parts + 1)[1:].astype(np.float64)
    scale = target_mm * float(sizes.sum()) / float(np.sum(sizes * means))
    return [float(m * scale) for m in means]


def solve_parts(
    geo: FrontGeometry, s: F64, s_stride: int, n: float, n_group: float, params: SolverParams,
    cons: FrontConstraints, strides: list[int],
) -> tuple[F64, int, FrontFit | None, bool, F64 | None]:
    """Coarse to fine under a cue on the whole mask's mean range, one solve per 4-connected part.

    Returns
    -------
    s : ndarray
        Front ranges on the full grid.
    iterations : int
    fit : FrontFit or None
        The largest part's last fit.
    settled : bool
        Whether every part's last pass converged.
    offset_mm : ndarray or None
        ``|t_k - target|`` on the pixels of part ``k`` (:func:`part_targets`):
        how far the start alone moved the part from the cue; None for one part
        (or a cue that is not on the whole mask's mean).
    """
    labels, n_parts = ndimage.label(geo.mask)
    if n_parts > 1 and _held_per_part(cons, geo.mask, labels, n_parts):
        # Markers: each part held at the mean of its own markers' targets.
        target_map = np.asarray(cons.mode_target_map_mm)
        held = [np.asarray(cons.mode_mask) & (labels == k) & np.isfinite(target_map) for k in range(1, n_parts + 1)]
        per_part = [replace(cons, mode_mask=h, mode_target_mm=float(np.mean(target_map[h]))) for h in held]
        return (*_solve_each_part(geo, s, s_stride, n, n_group, params, strides, labels, per_part), None)
    if n_parts <= 1 or cons.mode_mask is None or not np.array_equal(cons.mode_mask & geo.mask, geo.mask):
        s_out, it, fit = coarse_to_fine(geo, s, s_stride, n, n_group, params, cons, strides)
        return s_out, it, fit, fit is not None and fit.settled(settle_tol_mm(params)), None
    targets = part_targets(upsample(s, float(s_stride), geo.mask.shape), geo.mask, labels, cons.mode_target_mm)
    per_part = [replace(cons, mode_mask=labels == k, mode_target_mm=t) for k, t in enumerate(targets, start=1)]
    offset = np.full(geo.mask.shape, np.nan)
    for k, target in enumerate(targets, start=1):
        offset[labels == k] = abs(target - cons.mode_target_mm)
    return (*_solve_each_part(geo, s, s_stride, n, n_group, params, strides, labels, per_part), offset)


def _solve_each_part(
    geo: FrontGeometry, s: F64, s_stride: int, n: float, n_group: float, params: SolverParams,
    strides: list[int], labels: NDArray[np.int64], per_part: list[FrontConstraints],
) -> tuple[F64, int, FrontFit | None, bool]:
    """Coarse to fine on each labelled part (``k`` = 1, 2, ...) under its own constraints ``per_part[k - 1]``.

    Returns the front on the full grid, the iterations, the largest part's
    last fit and whether every part settled (:func:`settle_tol_mm`).
    """
    out = np.full(geo.mask.shape, np.nan)
    iterations, fit, settled = 0, None, True
    largest = int(np.argmax(np.bincount(labels[geo.mask])))
    for k, cons_k in enumerate(per_part, start=1):
        part = labels == k
        g = FrontGeometry(geo.rays, geo.board1, geo.exit_dir, geo.path, geo.cf, part)
        # Strides at which the part still has pixels to fit; the full grid always.
        passes = [st for st in strides if st == 1 or int(part[::st, ::st].sum()) >= 16] or [1]
        s_k, it, fit_k = coarse_to_fine(g, s, s_stride, n, n_group, params, cons_k, passes)
        out[part] = s_k[part]
        iterations += it
        settled = settled and fit_k is not None and fit_k.settled(settle_tol_mm(params))
        fit = fit_k if k == largest or fit is None else fit
    return out, iterations, fit, settled


def _held_per_part(cons: FrontConstraints, mask: Mask, labels: NDArray[np.int64], n_parts: int) -> bool:
    """Whether the cue gives per-pixel mode targets (markers) and every part has some of them."""
    if cons.mode_target_map_mm is None or cons.mode_mask is None:
        return False
    held = cons.mode_mask & mask & np.isfinite(cons.mode_target_map_mm)
    return bool(np.all(np.bincount(labels[held], minlength=n_parts + 1)[1:] > 0))
