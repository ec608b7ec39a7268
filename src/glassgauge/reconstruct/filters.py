"""Masked, edge-aware window means for regularising the linear quantities.

Noise in the board points biases thickness through ``delta = |o|``, the norm of
a noisy vector (physics.md section 4). Averaging the linear quantities (offset
vectors, excess path, exit directions) over a window *before* the non-linear
closed form removes that bias. The mean ignores pixels outside the mask::

    mean(x)_i = sum_{j in W(i), m_j, r_j = r_i} x_j / #{j in W(i), m_j, r_j = r_i}

where ``r`` labels the regions between detected edges, so that the window never
averages across a thickness step.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError

__all__ = ["edge_regions", "masked_box_mean"]

F64 = NDArray[np.float64]


def _box_sum(x: F64, size: int) -> F64:
    # Zero padding: pixels outside the image contribute nothing to the sums.
    return np.asarray(
        cv2.boxFilter(x, cv2.CV_64F, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT),
        dtype=np.float64,
    )


def masked_box_mean(
    values: ArrayLike,
    mask: ArrayLike,
    size: int,
    *,
    labels: ArrayLike | None = None,
) -> tuple[F64, F64]:
    """Mean over a ``size x size`` window of the masked pixels of the same region.

    Parameters
    ----------
    values : array_like, shape (H, W) or (H, W, C)
        Quantity to average; values outside ``mask`` are ignored (may be NaN).
    mask : array_like of bool, shape (H, W)
        Pixels that contribute and that receive a value.
    size : int
        Odd window width in pixels; 1 returns the input on the mask.
    labels : array_like of int, shape (H, W), optional
        Region labels (:func:`edge_regions`); the window only averages pixels
        with the centre pixel's label.

    Returns
    -------
    mean : ndarray, same shape as ``values``
        Window mean, NaN outside ``mask``.
    count : ndarray, shape (H, W)
        Number of pixels averaged (the effective number of independent
        samples for uncorrelated noise).
    """
    if isinstance(size, bool) or not isinstance(size, int) or size < 1 or size % 2 == 0:
        raise GlassgaugeError(f"window size: expected an odd positive integer, got {size!r}")
    x = np.asarray(values, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if x.shape[:2] != m.shape:
        raise GlassgaugeError(f"values: expected leading shape {m.shape}, got {x.shape}")
    squeeze = x.ndim == 2
    x3 = x[..., None] if squeeze else x
    m = m & np.isfinite(x3).all(axis=-1)
    out = np.full(x3.shape, np.nan)
    count = np.zeros(m.shape)
    lab = np.zeros(m.shape, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    for r in np.unique(lab[m]):
        mr = m & (lab == r)
        wgt = mr.astype(np.float64)
        cnt = _box_sum(wgt, size)
        for ch in range(x3.shape[-1]):
            s = _box_sum(np.where(mr, x3[..., ch], 0.0), size)
            out[..., ch] = np.where(mr, s / np.maximum(cnt, 1.0), out[..., ch])
        count = np.where(mr, cnt, count)
    return (out[..., 0] if squeeze else out), count


def edge_regions(
    guide: ArrayLike, mask: ArrayLike, *, jump: float, median_size: int = 5, min_region: int = 25
) -> NDArray[np.int64]:
    """Label the regions of ``mask`` separated by jumps in a guide image.

    The guide (e.g. the per-pixel closed-form thickness) is median filtered
    over the mask; a pixel is an edge pixel when the guide differs by more than
    ``jump`` across it (central differences along rows or columns). The mask
    without edge pixels is split into connected components; edge pixels and
    components smaller than ``min_region`` join the nearest large component.

    Parameters
    ----------
    guide : array_like, shape (H, W)
        Image whose steps separate regions; NaN pixels of the mask are
        labelled by proximity only.
    mask : array_like of bool, shape (H, W)
        Pixels to label.
    jump : float
        Step size (in guide units) that counts as an edge; ``inf`` disables.
    median_size : int
        Median filter width applied first, pixels.
    min_region : int
        Smallest region kept on its own, pixels.

    Returns
    -------
    ndarray of int64, shape (H, W)
        Labels ``>= 1`` on the mask, 0 elsewhere.
    """
    m_all = np.asarray(mask, dtype=bool)
    g = np.asarray(guide, dtype=np.float64)
    m = m_all & np.isfinite(g)
    if not np.isfinite(jump) or not m.any():
        return m_all.astype(np.int64)
    fill = np.where(m, g, np.nanmedian(g[m]) if m.any() else 0.0)
    med = ndimage.median_filter(fill, size=median_size, mode="nearest")
    edge = np.zeros_like(m)
    dx = np.abs(med[:, 2:] - med[:, :-2]) > jump
    dy = np.abs(med[2:, :] - med[:-2, :]) > jump
    edge[:, 1:-1] |= dx & m[:, 2:] & m[:, :-2]
    edge[1:-1, :] |= dy & m[2:, :] & m[:-2, :]
    core = m & ~edge
    lab, n_lab = ndimage.label(core)
    if n_lab == 0:
        return m_all.astype(np.int64)
    sizes = ndimage.sum_labels(core, lab, index=np.arange(1, n_lab + 1))
    small = np.isin(lab, np.flatnonzero(sizes < min_region) + 1)
    lab[small] = 0
    if not (lab > 0).any():
        return m_all.astype(np.int64)
    # Every unlabelled mask pixel takes the label of the nearest labelled one.
    _, (iy, ix) = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    out = np.where(m_all, lab[iy, ix], 0)
    return out.astype(np.int64)
