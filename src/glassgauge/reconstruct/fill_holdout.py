"""Hold-out uncertainty of the light-path fill (:func:`fill_sigma`).

A filled pixel carries no measurement of its own. Its path sigma is the error
the same fill makes on copies of its hole placed on measured pixels: the
copies of every hole are hidden together, one fill per copy round, so the
hold-out costs ``2 * copies + 1`` fills whatever the number of holes. The
error is binned by the distance to the nearest measured pixel
(:data:`FILL_SIGMA_BINS_PX`) and read back at each filled pixel's distance;
the border ring's offset (the rim of the hole against the fill's level) adds
in quadrature. Used by :func:`glassgauge.reconstruct.fill.fill_light_paths`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

__all__ = ["FILL_SIGMA_BINS_PX", "FieldFill", "fill_sigma"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]
#: ``fill_field(values, hide) -> values`` with the pixels of ``hide`` filled (float64 in and out).
FieldFill = Callable[[F64, Mask], F64]

#: Edges (px) of the bins of distance to the nearest measured pixel.
FILL_SIGMA_BINS_PX = (0.0, 2.0, 4.0, 8.0, 16.0)


def _correlate_valid(image: Mask, kernel: Mask) -> F64:
    """``sum(image[r:r+h, c:c+w] * kernel)`` for every top-left corner ``(r, c)`` (FFT)."""
    h, w = kernel.shape
    shape = (image.shape[0] + h, image.shape[1] + w)
    spec = np.fft.rfft2(image.astype(np.float64), shape) * np.conj(np.fft.rfft2(kernel.astype(np.float64), shape))
    full = np.fft.irfft2(spec, shape)
    return np.asarray(full[: image.shape[0] - h + 1, : image.shape[1] - w + 1], dtype=np.float64)


def _copy_positions(
    comp: Mask, measured: Mask, blocked: Mask, outside: Mask, margin: int, band: int, n_copies: int
) -> list[Mask]:
    """Masks of up to ``n_copies`` disjoint copies of ``comp`` on measured, unblocked pixels.

    Copies are the component translated and turned by multiples of 90
    degrees, at least ``margin`` px apart. The ones whose border band
    (``band`` px wide) holds off-object pixels (``outside``) in the same
    proportion as the component's own band are taken first, so a hole at the
    rim is validated by copies at the rim (one-sided extrapolation) and an
    inner hole by copies away from it.
    """
    rows, cols = np.nonzero(comp)
    shape = comp[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    own_ring = ndimage.binary_dilation(comp, iterations=band) & ~comp
    own = float(outside[own_ring].mean()) if own_ring.any() else 0.0
    padded_outside = np.pad(outside, band)
    turns: list[Mask] = []
    score, at_r, at_c, turn = [], [], [], []
    for k in range(4):
        cm = np.rot90(shape, k)
        turns.append(cm)
        padded = np.pad(cm, band)
        rg = ndimage.binary_dilation(padded, iterations=band) & ~padded
        on = _correlate_valid(measured, cm)
        bad = _correlate_valid(blocked, cm)
        touch = _correlate_valid(padded_outside, rg)
        r, c = np.nonzero((on > float(cm.sum()) - 0.5) & (bad < 0.5))
        score.append(np.abs(touch[r, c] / float(rg.sum()) - own))
        at_r.append(r)
        at_c.append(c)
        turn.append(np.full(r.size, k))
    order = np.argsort(np.concatenate(score), kind="stable")
    rr, cc, kk = np.concatenate(at_r)[order], np.concatenate(at_c)[order], np.concatenate(turn)[order]
    chosen: list[Mask] = []
    used = np.zeros_like(measured)
    for r, c, k in zip(rr, cc, kk, strict=True):
        if len(chosen) >= n_copies:
            break
        cm = turns[k]
        box = (slice(r, r + cm.shape[0]), slice(c, c + cm.shape[1]))
        if (used[box] & cm).any():
            continue
        m = np.zeros_like(measured)
        m[box] = cm
        chosen.append(m)
        used |= ndimage.binary_dilation(m, iterations=margin)
    return chosen


def fill_sigma(
    excess: F64,
    sigma: F64,
    measured: Mask,
    target: Mask,
    fill_field: FieldFill,
    window_px: int,
    *,
    copies: int = 4,
    max_components: int = 8,
    fallback: float = 0.0,
) -> F64:
    """Path sigma of the filled pixels from hold-out copies of their holes.

    The ``max_components`` largest components of ``target`` are copied
    (translated, turned) onto measured pixels, the copies are hidden and
    filled with the same method, and the residual ``r = fill - E`` is binned
    by the distance to the nearest measured pixel. The fill variance of a bin
    is ``mean(r^2) - mean(sigma^2)`` (the measured pixels' own noise removed),
    at least zero and non-decreasing with distance; the smaller components
    take the curve pooled over all copies. A fill error is common to the
    solver's whole averaging window, so ``r`` and the noise are window means
    over the object, as the solver takes them (the noise variance falls by
    the pixel count, the fill error does not).

    The copies sit on clean data; the hole's own border may not (the biased
    ring around a specular spot, the plate's rim). So the border
    (``window_px // 2`` px) of every hole is hidden and filled from further
    out as well, the same is done around every copy, and the border's excess
    over the copies' ``mean(r^2) - mean(sigma^2)`` is spread to the hole's
    pixels by a Gaussian-weighted mean (scale ``window_px``) and added.

    Budget: copies of different holes keep ``3 * (window_px // 2)`` px apart
    and are hidden together, so the whole hold-out is ``2 * copies + 1``
    calls of ``fill_field`` (copies, their borders, the holes' borders),
    whatever the number of holes.

    Parameters
    ----------
    excess : ndarray, shape (h, w)
        The filled quantity (``E``), finite on ``measured``.
    sigma : ndarray, shape (h, w)
        Its per-pixel standard uncertainty on ``measured``.
    measured, target : ndarray of bool, shape (h, w)
        Measured pixels and the filled holes.
    fill_field : callable
        ``fill_field(values, hide)``: ``values`` with ``hide`` filled.
    window_px : int
        Width of the solver's averaging window.
    copies, max_components : int
        Hold-out copies per hole; holes (largest first) that get their own.
    fallback : float
        Least sigma of a hole where no copy fits.

    Returns
    -------
    ndarray, shape (h, w)
        ``sqrt(var * window_px^2)`` on ``target``, NaN elsewhere.
    """
    out = np.full(target.shape, np.nan)
    labels, n_comp = ndimage.label(target)
    if n_comp == 0:
        return out
    edges = np.asarray(FILL_SIGMA_BINS_PX[1:], dtype=np.float64)
    area = float(window_px**2)
    width = max(window_px // 2, 1)
    # Object pixels per solver window (the window means below average over them).
    count = np.maximum(ndimage.uniform_filter((measured | target).astype(np.float64), window_px) * area, 1.0)

    def held_out(hidden: Mask, on: Mask) -> tuple[F64, F64]:
        """Squared window-mean residual of the fill of ``hidden`` and its noise part, as maps (valid on ``on``)."""
        resid = np.where(on, fill_field(excess, ~measured | hidden) - excess, 0.0)
        # Window means over the object, as the solver averages (the other pixels keep their data, residual 0).
        mean_r = ndimage.uniform_filter(resid, window_px) * area / count
        mean_s2 = ndimage.uniform_filter(np.where(on, sigma, 0.0) ** 2, window_px) * area / count**2
        return mean_r**2, mean_s2

    sizes = np.bincount(labels.ravel())[1:]
    sampled = [int(i) + 1 for i in np.argsort(-sizes, kind="stable")[:max_components]]
    rounds = _place_copies(labels, sampled, measured, target, width, window_px, copies)
    # Per sampled component: (squared residual, noise, distance) of its copies, and its copies' border error.
    stats: dict[int, list[tuple[F64, F64, F64]]] = {i: [] for i in sampled}
    ring_clean: dict[int, list[float]] = {i: [] for i in sampled}
    for placed in rounds:
        hidden = np.zeros_like(target)
        for _, m in placed:
            hidden |= m
        res, noise = held_out(hidden, hidden)
        dist = ndimage.distance_transform_edt(~(measured & ~hidden))
        rings = [(i, ndimage.binary_dilation(m, iterations=width) & measured & ~m) for i, m in placed]
        ring_all = np.zeros_like(target)
        for (i, m), (_, rc) in zip(placed, rings, strict=True):
            stats[i].append((res[m], noise[m], dist[m]))
            if rc.sum() >= 10:
                ring_all |= rc
        if ring_all.any():
            # The same hold-out of the copies' borders: what a clean border's fill error is.
            res_r, noise_r = held_out(ring_all | hidden, ring_all)
            for i, rc in rings:
                if rc.sum() >= 10:
                    ring_clean[i].append(float(np.mean(res_r[rc]) - np.mean(noise_r[rc])))
    pooled = [s for i in sampled for s in stats[i]]
    pooled_var = _binned_variance(pooled, edges)
    own_rings = ndimage.binary_dilation(target, iterations=width) & measured
    res_o, noise_o = held_out(own_rings, own_rings)
    dist_target = ndimage.distance_transform_edt(~measured)
    clean_all = [v for i in sampled for v in ring_clean[i]]
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        grow = 4 * window_px + width
        box = tuple(slice(max(s.start - grow, 0), s.stop + grow) for s in sl)
        comp = labels[box] == i
        var = _binned_variance(stats[i], edges) if i in stats else pooled_var
        clean_list = ring_clean.get(i) or clean_all
        var_ring = _border_excess(comp, measured[box], res_o[box] - noise_o[box], clean_list, width, window_px)
        if np.isnan(var).all():
            # No copy fits: the border's hold-out alone, at least ``fallback``.
            out[box][comp] = np.maximum(np.sqrt(var_ring * area), fallback)
            continue
        b_t = np.searchsorted(edges, dist_target[box][comp])
        out[box][comp] = np.sqrt((var[b_t] + var_ring) * area)
    return out


def _place_copies(
    labels: NDArray[np.int32], sampled: list[int], measured: Mask, target: Mask, width: int, band: int, copies: int
) -> list[list[tuple[int, Mask]]]:
    """Rounds of hold-out copies: round ``k`` holds copy ``k`` of every sampled component.

    Copies of different components keep ``3 * width`` px apart (their
    borders and the solver's window do not meet), so each round is one fill.
    """
    outside = ~measured & ~target
    blocked = ndimage.binary_dilation(target, iterations=width)
    rounds: list[list[tuple[int, Mask]]] = [[] for _ in range(copies)]
    for i in sampled:
        chosen = _copy_positions(labels == i, measured, blocked, outside, width, band, copies)
        for k, m in enumerate(chosen):
            rounds[k].append((i, m))
            blocked = blocked | ndimage.binary_dilation(m, iterations=3 * width)
    return [r for r in rounds if r]


def _binned_variance(samples: list[tuple[F64, F64, F64]], edges: F64) -> F64:
    """Fill variance per distance bin: ``mean(r^2) - mean(s^2)``, >= 0, non-decreasing; NaN without data."""
    n_bins = len(edges) + 1
    var = np.full(n_bins, np.nan)
    if not samples:
        return var
    res = np.concatenate([s[0] for s in samples])
    noise = np.concatenate([s[1] for s in samples])
    bins = np.searchsorted(edges, np.concatenate([s[2] for s in samples]))
    for b in range(n_bins):
        sel = bins == b
        if sel.sum() >= 10:
            var[b] = max(float(np.mean(res[sel]) - np.mean(noise[sel])), 0.0)
    if np.isnan(var).all():
        return var
    # Bins without copy pixels take the nearest lower one (or the first filled one).
    var = np.maximum.accumulate(np.where(np.isnan(var), -np.inf, var))
    return np.where(np.isfinite(var), var, var[np.isfinite(var)][0])


def _border_excess(
    comp: Mask, measured: Mask, excess_var: F64, clean: list[float], width: int, window_px: int
) -> F64:
    """Variance the hole's own border adds, spread to the hole's pixels (Gaussian, scale ``window_px``).

    ``excess_var`` is the border's hold-out ``r^2 - s^2``; the copies' border
    error (``clean``: a clean border filled from further out) is taken off.
    """
    ring = ndimage.binary_dilation(comp, iterations=width) & measured
    if ring.sum() < 10:
        return np.zeros(int(comp.sum()))
    base = float(np.mean(clean)) if clean else 0.0
    excess_r = np.zeros(ring.shape)
    excess_r[ring] = np.maximum(excess_var[ring] - base, 0.0)
    num = ndimage.gaussian_filter(excess_r, window_px, mode="constant")
    den = ndimage.gaussian_filter(ring.astype(np.float64), window_px, mode="constant")
    far = float(np.mean(excess_r[ring]))
    return np.asarray(np.where(den[comp] > 1e-6, num[comp] / np.maximum(den[comp], 1e-6), far), dtype=np.float64)
