"""Which pixels are clean measurements of the glass (docs/solver.md, "Masking").

Mixed returns at object edges, beside depth holes and beside step walls, and
flying pixels bias every window mean they enter; these tests drop them
before the linear quantities are averaged.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.geometry import F64, Mask
from glassgauge.reconstruct.filters import local_plane_fit
from glassgauge.reconstruct.result import SolverParams

__all__ = ["clean_mask", "clip_excess", "empty_mask_reason", "region_margin"]


def _outliers(thickness_mm: F64, mask: Mask, k: float, size: int = 5) -> Mask:
    """Pixels whose per-pixel closed-form thickness is far from its neighbours' median.

    Mixed returns at object edges and flying pixels give depth errors of
    centimetres; averaging them into the window would bias every neighbour.
    A pixel is an outlier when ``|T - median(T)| > k sigma`` with ``sigma``
    1.4826 x the median absolute deviation over the mask, for a ``size`` and a
    ``3 size`` median window. Pixels without a closed-form root are left to the
    solver.
    """
    finite = mask & np.isfinite(thickness_mm)
    if finite.sum() < 10:
        return np.zeros_like(mask)
    fill = np.where(finite, thickness_mm, np.nan)
    h, w = mask.shape
    out = np.zeros_like(finite)
    # Two passes: the second median no longer sees the first pass's outliers.
    for _ in range(2):
        keep = finite & ~out
        # Masked median: pad what is not kept with the global median so it does not pull.
        padded = np.where(keep, fill, np.nanmedian(fill[keep]))
        med = ndimage.median_filter(padded, size=size, mode="nearest")
        # A 3x wider median (on a 3x subsampled grid) catches bands wider than half the window.
        wide = ndimage.median_filter(padded[::3, ::3], size=size, mode="nearest")
        wide = np.repeat(np.repeat(wide, 3, axis=0), 3, axis=1)[:h, :w]
        for ref in (med, wide):
            resid = np.abs(fill - ref)
            sigma = 1.4826 * float(np.median(resid[keep]))
            out = out | (finite & (resid > k * max(sigma, 1e-12)))
    return out


def clip_excess(
    excess_mm: F64, var_mm2: F64, mask: Mask, size: int, labels: NDArray[np.int64], k: float, passes: int = 3
) -> Mask:
    """Drop pixels whose excess path is more than ``k`` sigma from the local plane fit.

    With ``E_hat_j`` the :func:`local_plane_fit` of the kept pixels in the
    window of ``j`` and ``h_j`` its leverage, pixel ``j`` is dropped when
    ``|E_j - E_hat_j| > k sqrt(var_j (1 - h_j))``; repeated ``passes`` times.
    """
    keep = mask.copy()
    for _ in range(passes):
        fit, lev, _, _ = local_plane_fit(excess_mm, keep, size, labels=labels)
        with np.errstate(invalid="ignore"):
            resid = np.abs(excess_mm - fit)
            # Pixels without a stated noise (var 0: exact data) are not tested.
            bad = keep & (var_mm2 > 0) & (resid > k * np.sqrt(var_mm2 * np.clip(1.0 - lev, 0.0, 1.0)))
        if not bad.any():
            break
        keep &= ~bad
    return keep


def clean_mask(
    mask: Mask,
    thickness_mm: F64,
    excess_mm: F64,
    path_mm: F64,
    params: SolverParams,
    *,
    measured: Mask | None = None,
) -> Mask:
    """Drop pixels whose depth is not a clean measurement of the glass.

    Removes pixels with ``E <= 0`` (glass only lengthens the path), pixels
    within ``params.hole_margin_px`` of a depth hole (their phase mixes with
    the hole's saturated return), pixels within ``params.edge_margin_px`` of a
    pixel that reads another surface (finite depth outside ``measured``: the
    mount, the board seen beside the object; the lens blur mixes that return
    in) and, when ``params.window > 1``, outliers of the per-pixel thickness
    and of the excess path (:func:`_outliers`).

    Parameters
    ----------
    mask : ndarray of bool, shape (H, W)
    thickness_mm, excess_mm, path_mm : ndarray, shape (H, W)
        Per-pixel closed-form thickness, excess path ``E`` and ``D``.
    params : SolverParams
    measured : ndarray of bool, shape (H, W), optional
        Every pixel seen through the object (``LightPaths.valid``); default
        ``mask``.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    out = mask & (excess_mm > 0)
    square = np.ones((3, 3), bool)
    if params.hole_margin_px > 0:
        near = ndimage.binary_dilation(~np.isfinite(path_mm), structure=square, iterations=params.hole_margin_px)
        out &= ~near
    if params.edge_margin_px > 0:
        seen = mask if measured is None else measured
        other = np.isfinite(path_mm) & ~seen
        if other.any():
            out &= ~ndimage.binary_dilation(other, structure=square, iterations=params.edge_margin_px)
    if params.window > 1:
        # The excess path is tested too: it is finite where the closed form has no root.
        for quantity in (thickness_mm, excess_mm):
            out &= ~_outliers(quantity, out, params.outlier_k, size=params.outlier_size_px)
    return out


def region_margin(labels: NDArray[np.int64], margin: int) -> Mask:
    """Pixels within ``margin`` (chessboard) of a boundary between two regions."""
    edge = np.zeros(labels.shape, bool)
    for axis in (0, 1):
        a = labels.take(np.arange(labels.shape[axis] - 1), axis=axis)
        b = labels.take(np.arange(1, labels.shape[axis]), axis=axis)
        cut = (a != b) & (a > 0) & (b > 0)
        pad_lo = [(0, 0), (0, 0)]
        pad_hi = [(0, 0), (0, 0)]
        pad_lo[axis] = (0, 1)
        pad_hi[axis] = (1, 0)
        edge |= np.pad(cut, pad_lo) | np.pad(cut, pad_hi)
    if not edge.any() or margin <= 0:
        return edge
    return np.asarray(ndimage.binary_dilation(edge, structure=np.ones((3, 3), bool), iterations=margin))



def empty_mask_reason(n_seen: int, cleaned_any: bool, params: SolverParams) -> str:
    """Why no pixel is left to reconstruct: the cleaning's margins took them all, or no pixel has a path."""
    if n_seen > 0 and not cleaned_any:
        return (
            f"reconstruction: the cleaning left none of the {n_seen} pixel(s) seen through the object: each lies "
            f"within hole_margin_px={params.hole_margin_px} of a depth hole (glare) or "
            f"edge_margin_px={params.edge_margin_px} of another surface, or fails the outlier tests (an object "
            "only a few pixels across at this resolution: image it larger, or from closer)"
        )
    return (
        "reconstruction: no pixel has a physical light path (excess path too small for the lateral offset); "
        "check n, n_group and the board calibration"
    )
