"""Masked, edge-aware window means for regularising the linear quantities.

Noise in the board points biases thickness through ``delta = |o|``, the norm of
a noisy vector (docs/physics.md section 4). Averaging the linear quantities (offset
vectors, excess path, exit directions) over a window *before* the non-linear
closed form removes that bias. The mean ignores pixels outside the mask::

    mean(x)_i = sum_{j in W(i), m_j, r_j = r_i} x_j / #{j in W(i), m_j, r_j = r_i}

where ``r`` labels the regions between detected edges, so that the window never
averages across a thickness step.

The mean is the value at the pixel only for data that vary linearly over a
symmetric window. :func:`debiased_box_mean` removes the first-order bias
where the mask cuts the window and the second-order (curvature) bias, with
derivatives from a wider local quadratic fit (:func:`local_polynomial_fit`);
:func:`window_chi2` measures whether the scatter about a local plane agrees
with the stated noise.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError

__all__ = [
    "debiased_box_mean",
    "edge_regions",
    "local_polynomial_fit",
    "masked_box_mean",
    "plane_from_neighbours",
    "window_chi2",
]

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


def _shift(x: NDArray[Any], k: int, axis: int, fill: float | bool = np.nan) -> NDArray[Any]:
    """``x`` moved so that ``out[i] = x[i + k]`` along ``axis``; ``fill`` where that is outside."""
    out = np.full_like(x, fill)
    n = x.shape[axis]
    src = [slice(None)] * x.ndim
    dst = [slice(None)] * x.ndim
    if k >= 0:
        src[axis], dst[axis] = slice(k, n), slice(0, n - k)
    else:
        src[axis], dst[axis] = slice(0, n + k), slice(-k, n)
    out[tuple(dst)] = x[tuple(src)]
    return out


def edge_regions(
    guide: ArrayLike, mask: ArrayLike, *, jump: float, median_size: int = 5, min_region: int = 25
) -> NDArray[np.int64]:
    """Label the regions of ``mask`` separated by jumps in a guide image.

    The guide (e.g. the per-pixel closed-form thickness) is median filtered
    over the mask; a pixel is an edge pixel when the guide differs by more than
    ``jump`` across it (central difference ``d2`` over 2 pixels along a row or
    column) and also by more than ``jump`` from the local trend,
    ``|d2 - d_2k / k| > jump`` with ``d_2k`` the difference over ``2k`` pixels
    for the largest ``k <= 4`` whose two ends are on the mask, or at the
    mask's edge the slope over the two pixels beyond the neighbour on the side
    that is on the mask (a smooth slope is not a step; a step of height ``H``
    leaves at least ``H / 2``). The mask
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
    for axis in (1, 0):
        d2 = _shift(med, 1, axis) - _shift(med, -1, axis)
        ok2 = _shift(m, 1, axis, False) & _shift(m, -1, axis, False)
        # The local trend, from the widest symmetric pair up to 8 pixels apart that
        # lies on the mask, is not a step: a smooth slope must not split the object.
        trend = np.zeros(med.shape)
        known = np.zeros(m.shape, bool)
        for k in (4, 3, 2):
            okk = _shift(m, k, axis, False) & _shift(m, -k, axis, False) & ~known
            dk = (_shift(med, k, axis) - _shift(med, -k, axis)) / k
            trend = np.where(okk, dk, trend)
            known |= okk
        # At the mask's edge: the slope on the one side that is on the mask.
        for a, b in ((3, 1), (-1, -3)):
            okk = _shift(m, a, axis, False) & _shift(m, b, axis, False) & ~known
            trend = np.where(okk, _shift(med, a, axis) - _shift(med, b, axis), trend)
            known |= okk
        excess = np.abs(d2 - trend)
        edge |= m & ok2 & (np.abs(d2) > jump) & (excess > jump)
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


def _monomials(degree: int) -> list[tuple[int, int]]:
    """Exponents ``(a, b)`` of ``du^a dv^b`` up to total ``degree``, constant first."""
    return [(a, t - a) for t in range(degree + 1) for a in range(t, -1, -1)]


def _offset_kernel(size: int, a: int, b: int) -> tuple[F64, F64]:
    """Separable kernel ``du^a dv^b`` of a ``size x size`` window: (row factor, column factor)."""
    d = np.arange(size, dtype=np.float64) - size // 2
    return d**a, d**b


def _window_sum(x: F64, kernel: tuple[F64, F64]) -> F64:
    """``sum_d du^a dv^b x(i + d)`` over the window (a correlation), zero outside the image."""
    return np.asarray(
        cv2.sepFilter2D(x, cv2.CV_64F, kernel[0], kernel[1], borderType=cv2.BORDER_CONSTANT),
        dtype=np.float64,
    )


def local_polynomial_fit(
    values: ArrayLike,
    mask: ArrayLike,
    size: int,
    *,
    degree: int = 1,
    labels: ArrayLike | None = None,
    with_rss: bool = True,
    full_inverse: bool = False,
) -> tuple[F64, F64, F64, list[tuple[int, int]]]:
    """Least-squares polynomial in the pixel offsets over each pixel's window.

    In the ``size x size`` window ``W(i)`` of pixel ``i`` (masked pixels of its
    region ``r_i`` only) each channel is fitted by

        f_j ~ sum_k beta_k du_j^a_k dv_j^b_k,        (du_j, dv_j) = j - i,

    with all monomials up to ``degree`` (constant first), from the normal
    equations ``(X^T X) beta = X^T f`` whose entries are window sums of
    ``m_j du^a dv^b`` and ``m_j f_j du^a dv^b``. ``beta_0`` is the fit at the
    centre, ``beta`` of ``du``, ``dv`` its gradient and of ``du^2``, ``du dv``,
    ``dv^2`` half its second derivatives. Where the window does not determine
    the polynomial (fewer pixels than monomials, or nearly collinear pixels:
    reciprocal condition number of the scaled normal matrix below 1e-8), the
    mean is returned and the other coefficients are zero.

    Parameters
    ----------
    values : array_like, shape (H, W) or (H, W, C)
    mask : array_like of bool, shape (H, W)
    size : int
        Odd window width, pixels.
    degree : int
        Polynomial degree, 1 (plane), 2 (quadric) or 3 (cubic).
    labels : array_like of int, shape (H, W), optional
        Region labels; windows do not mix regions.
    with_rss : bool
        Compute the residual sum of squares (else it is returned as 0).
    full_inverse : bool
        Return all of ``(X^T X)^-1`` (shape ``(H, W, K, K)``) as ``row0``.

    Returns
    -------
    coef : ndarray, shape (H, W, C, K)
        Coefficients per channel (``C = 1`` for 2-D input); NaN off the mask.
    row0 : ndarray, shape (H, W, K)
        First row of ``(X^T X)^-1``: the fit at the centre is
        ``sum_j w_j f_j`` with ``w_j = row0 . x_j``, so ``row0[..., 0]`` is the
        centre's leverage (its variance in units of one pixel's variance).
    rss : ndarray, shape (H, W)
        Residual sum of squares summed over the channels.
    monomials : list of (int, int)
        Exponents ``(a, b)`` of ``du^a dv^b`` in the order of ``coef``.
    """
    if isinstance(size, bool) or not isinstance(size, int) or size < 1 or size % 2 == 0:
        raise GlassgaugeError(f"window size: expected an odd positive integer, got {size!r}")
    if degree not in (1, 2, 3):
        raise GlassgaugeError(f"degree: expected 1, 2 or 3, got {degree!r}")
    x = np.asarray(values, dtype=np.float64)
    x3 = x[..., None] if x.ndim == 2 else x
    if x3.shape[:2] != np.shape(mask):
        raise GlassgaugeError(f"values: expected leading shape {np.shape(mask)}, got {x.shape}")
    m = np.asarray(mask, dtype=bool) & np.isfinite(x3).all(axis=-1)
    mons = _monomials(degree)
    k = len(mons)
    pairs = sorted({(a1 + a2, b1 + b2) for a1, b1 in mons for a2, b2 in mons})
    kernels = {ab: _offset_kernel(size, *ab) for ab in set(pairs) | set(mons)}
    # Offsets in units of the half width keep the normal matrix well scaled.
    half = max(size // 2, 1)
    scale = np.array([float(half) ** (a + b) for a, b in mons])
    coef = np.full((*m.shape, x3.shape[-1], k), np.nan)
    row0 = np.full((*m.shape, k, k) if full_inverse else (*m.shape, k), np.nan)
    rss_out = np.full(m.shape, np.nan)
    lab = np.zeros(m.shape, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    for r in np.unique(lab[m]):
        mr = m & (lab == r)
        wgt = mr.astype(np.float64)
        mom = {ab: _window_sum(wgt, kernels[ab])[mr] for ab in pairs}
        a_mat = np.stack(
            [np.stack([mom[(a1 + a2, b1 + b2)] for a2, b2 in mons], -1) for a1, b1 in mons], -2
        ) / (scale[:, None] * scale[None, :])
        count = a_mat[:, 0, 0]
        ok = count >= k
        inv = np.zeros_like(a_mat)
        if ok.any():
            # Reciprocal condition number in the 1-norm, from the inverse itself.
            with np.errstate(all="ignore"):
                try:
                    sub = np.linalg.inv(a_mat[ok])
                except np.linalg.LinAlgError:
                    # Some window is exactly singular (collinear pixels): the pseudo-inverse
                    # keeps the others, and the condition test below rejects it.
                    sub = np.linalg.pinv(a_mat[ok], hermitian=True)
            norm_a = np.abs(a_mat[ok]).sum(axis=-2).max(axis=-1)
            norm_i = np.abs(sub).sum(axis=-2).max(axis=-1)
            good = np.isfinite(norm_i) & (1.0 / np.maximum(norm_a * norm_i, 1e-300) > 1e-8)
            idx = np.flatnonzero(ok)
            inv[idx[good]] = sub[good]
            ok[idx[~good]] = False
        inv[~ok, 0, 0] = 1.0 / np.maximum(count[~ok], 1.0)
        inv /= scale[:, None] * scale[None, :]
        refs = np.array([np.median(x3[..., ch][mr]) for ch in range(x3.shape[-1])])
        # Subtracting the region's median keeps the sums of squares well conditioned.
        f = np.where(mr[..., None], x3 - refs, 0.0)
        rhs = np.stack(
            [np.stack([_window_sum(f[..., ch], kernels[ab])[mr] for ab in mons], -1) for ch in range(f.shape[-1])],
            -2,
        )
        # inv is symmetric: beta_c = inv rhs_c for every channel at once.
        beta = np.matmul(rhs, inv)
        rss = np.zeros(len(count))
        if with_rss:
            for ch in range(f.shape[-1]):
                rss += _window_sum(f[..., ch] ** 2, kernels[(0, 0)])[mr] - np.einsum(
                    "ni,ni->n", rhs[:, ch], beta[:, ch]
                )
        beta[:, :, 0] += refs
        coef[mr] = beta
        row0[mr] = inv if full_inverse else inv[:, 0, :]
        rss_out[mr] = np.maximum(rss, 0.0)
    return coef, row0, rss_out, mons


def debiased_box_mean(
    values: ArrayLike,
    mask: ArrayLike,
    size: int,
    *,
    labels: ArrayLike | None = None,
    wide: int | None = None,
    degree: int = 2,
) -> tuple[F64, F64]:
    """Window mean with its bias from the local shape of the data removed.

    The masked mean of :func:`masked_box_mean` is the value at the pixel
    only where the data vary linearly and the window is symmetric. For a
    smooth ``f`` with gradient ``g`` and Hessian ``H`` at pixel ``i``::

        mean_W(f)_i = f_i + g . c_i + 1/2 sum_(a,b) H_ab M_ab,i + O(d^3)

    with ``c_i`` the mean offset of the window's pixels from ``i`` (non-zero
    where the window is cut by the mask or by a region boundary) and ``M_i``
    their mean second moments. The gradient and Hessian come from a quadratic
    fit (:func:`local_polynomial_fit`) over a ``wide x wide`` window (default
    ``3 size``); with ``beta`` its coefficients and ``mu_k`` the window means of
    its monomials (``du``, ``dv``, ``du^2``, ``du dv``, ``dv^2``)::

        f_hat_i = mean_W(f)_i - sum_(k >= 1) beta_k,i mu_k,i

    Exact for data that are quadratic over the wide window (``degree`` 3: cubic,
    the same with the third-order monomials as well). The estimate is
    linear in the data, ``f_hat_i = sum_j w_ij f_j``; for independent pixels
    of equal variance ``var`` its variance is ``var sum_j w_ij^2`` with::

        sum_j w_ij^2 = 1/n_i - mu^T A^-1 mu - 2 mu^T A^-1 e_0

    (``A = X^T X`` of the wide fit, ``mu_0 = 0``), returned as the effective
    count ``1 / sum_j w_ij^2`` (the count of the mean in the interior, times
    about 0.94; about 0.6 of it on the mask's edge).

    Parameters
    ----------
    values : array_like, shape (H, W) or (H, W, C)
    mask : array_like of bool, shape (H, W)
    size : int
        Odd window width of the mean, pixels.
    labels : array_like of int, shape (H, W), optional
        Region labels; neither window mixes regions.
    wide : int, optional
        Odd window width of the quadratic fit (default ``3 size``).
    degree : int
        Degree of the wide fit, 2 or 3.

    Returns
    -------
    mean : ndarray, same shape as ``values``
        Debiased window mean, NaN outside the mask.
    count : ndarray, shape (H, W)
        Effective number of independent pixels, ``1 / sum_j w_ij^2``.
    """
    x = np.asarray(values, dtype=np.float64)
    mean, count = masked_box_mean(x, mask, size, labels=labels)
    if size == 1:
        return mean, count
    wide = 3 * size if wide is None else int(wide)
    m = np.asarray(mask, dtype=bool) & np.isfinite(x.reshape((*x.shape[:2], -1))).all(axis=-1)
    coef, inv, _, mons = local_polynomial_fit(
        x, m, wide, degree=degree, labels=labels, with_rss=False, full_inverse=True
    )
    lab = np.zeros(m.shape, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    bias = np.zeros(coef.shape[:3])
    mu = np.zeros((*m.shape, len(mons)))
    for r in np.unique(lab[m]):
        mr = m & (lab == r)
        wgt = mr.astype(np.float64)
        n = np.maximum(_box_sum(wgt, size), 1.0)
        for kk, (a, b) in enumerate(mons):
            if a + b > 0:
                mu[..., kk] = np.where(mr, _window_sum(wgt, _offset_kernel(size, a, b)) / n, mu[..., kk])
    bias = np.einsum("hwck,hwk->hwc", np.nan_to_num(coef), mu)
    with np.errstate(invalid="ignore"):
        inv = np.nan_to_num(inv)
        a_mu = np.einsum("hwij,hwj->hwi", inv, mu)
        factor = 1.0 / np.maximum(count, 1.0) - np.einsum("hwi,hwi->hw", mu, a_mu) - 2.0 * a_mu[..., 0]
    eff = np.where(m, 1.0 / np.maximum(factor, 1e-12), count)
    out = mean - (bias[..., 0] if x.ndim == 2 else bias)
    return out, eff


def local_plane_fit(
    values: ArrayLike,
    mask: ArrayLike,
    size: int,
    *,
    labels: ArrayLike | None = None,
) -> tuple[F64, F64, F64, F64]:
    """Plane fit at the centre of each window (:func:`local_polynomial_fit`, degree 1).

    Returns
    -------
    fit : ndarray, same shape as ``values``
        The plane at the centre pixel, NaN off the mask.
    leverage : ndarray, shape (H, W)
        ``[(X^T X)^-1]_00``: the variance of ``fit`` in units of one pixel's.
    rss : ndarray, shape (H, W)
        Residual sum of squares, summed over the channels.
    count : ndarray, shape (H, W)
        Pixels in the window.
    """
    x = np.asarray(values, dtype=np.float64)
    coef, row0, rss, _ = local_polynomial_fit(x, mask, size, degree=1, labels=labels)
    fit = coef[..., 0]
    m = np.isfinite(row0[..., 0])
    lab = np.zeros(m.shape, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    count = np.zeros(m.shape)
    for r in np.unique(lab[m]):
        mr = m & (lab == r)
        count = np.where(mr, _box_sum(mr.astype(np.float64), size), count)
    return (fit[..., 0] if x.ndim == 2 else fit), row0[..., 0], rss, count


def plane_from_neighbours(values: ArrayLike, ref: ArrayLike, size: int) -> tuple[F64, F64]:
    """Plane fitted to the ``ref`` pixels of each pixel's window, evaluated at the pixel (in ``ref`` or not).

    In the ``size x size`` window of pixel ``i`` the plane ``f ~ b0 + b1 du +
    b2 dv`` is fitted by least squares to the finite ``ref`` pixels; ``b0`` is
    its value at ``i``, an extrapolation where ``i`` lies outside ``ref`` (a
    ring beside a depth hole, tested against the pixels beyond it).

    Returns
    -------
    fit : ndarray, shape (H, W)
        ``b0``; NaN where the window holds fewer than 3 ``ref`` pixels or
        they are nearly collinear (reciprocal condition number below 1e-8).
    leverage : ndarray, shape (H, W)
        ``[(X^T X)^-1]_00``: the variance of ``fit`` in units of one pixel's.
    """
    if isinstance(size, bool) or not isinstance(size, int) or size < 3 or size % 2 == 0:
        raise GlassgaugeError(f"window size: expected an odd integer >= 3, got {size!r}")
    x = np.asarray(values, dtype=np.float64)
    m = np.asarray(ref, dtype=bool) & np.isfinite(x)
    mons = _monomials(1)
    half = float(size // 2)
    # Offsets in units of the half width keep the normal matrix well scaled.
    sums = {
        (a, b): _window_sum(m.astype(np.float64), _offset_kernel(size, a, b)) / half ** (a + b)
        for a, b in ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
    }
    xtx = np.stack([np.stack([sums[(a1 + a2, b1 + b2)] for a2, b2 in mons], -1) for a1, b1 in mons], -2)
    xm = np.where(m, x, 0.0)
    xty = np.stack([_window_sum(xm, _offset_kernel(size, a, b)) / half ** (a + b) for a, b in mons], -1)
    ok = sums[(0, 0)] >= 3
    with np.errstate(invalid="ignore", divide="ignore"):
        ok &= 1.0 / np.linalg.cond(np.where(ok[..., None, None], xtx, np.eye(3))) > 1e-8
    safe = np.where(ok[..., None, None], xtx, np.eye(3))
    inv = np.linalg.inv(safe)
    fit = np.einsum("...j,...j->...", inv[..., 0, :], xty)
    return np.where(ok, fit, np.nan), np.where(ok, inv[..., 0, 0], np.nan)


def window_chi2(
    values: ArrayLike,
    variance: ArrayLike,
    mask: ArrayLike,
    size: int,
    *,
    labels: ArrayLike | None = None,
    min_dof: int = 6,
) -> F64:
    """Reduced chi-square of the residuals of the local plane fit in each window.

    With ``RSS_i`` the residual sum of squares of :func:`local_plane_fit` in
    the window of pixel ``i`` (summed over the channels) and ``sigma^2_i`` the
    window mean of the expected per-pixel variance (``variance``, summed over
    the channels)::

        chi2_i = RSS_i / ((n_i - 3) sigma^2_i)

    About 1 (standard deviation ``sqrt(2 / (n - 3))``) where the scatter of the
    data agrees with their stated noise; larger where the window holds errors
    the noise model does not (mixed or contaminated returns, a shape the plane
    does not follow). Pixels with fewer than ``min_dof`` degrees of freedom
    get 1 (no evidence either way).

    Parameters
    ----------
    values : array_like, shape (H, W) or (H, W, C)
    variance : array_like, shape (H, W)
        Expected variance of one pixel, summed over the channels.
    mask : array_like of bool, shape (H, W)
    size : int
        Odd window width, pixels.
    labels : array_like of int, shape (H, W), optional
        Region labels; windows do not mix regions.
    min_dof : int
        Smallest ``n - 3`` for which the statistic is computed.

    Returns
    -------
    ndarray, shape (H, W)
        ``chi2`` on the mask, NaN elsewhere.
    """
    var = np.asarray(variance, dtype=np.float64)
    m = np.asarray(mask, dtype=bool) & np.isfinite(var)
    _, _, rss, n = local_plane_fit(values, m, size, labels=labels)
    lab = np.zeros(m.shape, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    vsum = np.zeros(m.shape)
    for r in np.unique(lab[m]):
        mr = m & (lab == r)
        vsum = np.where(mr, _box_sum(np.where(mr, var, 0.0), size), vsum)
    dof = n - 3.0
    with np.errstate(invalid="ignore", divide="ignore"):
        chi2 = rss / (dof * vsum / np.maximum(n, 1.0))
    # No stated noise (exact data) or too few pixels: no evidence either way.
    out = np.where((dof >= min_dof) & (vsum > 0) & np.isfinite(chi2), chi2, 1.0)
    return np.where(m & np.isfinite(rss), out, np.nan)
