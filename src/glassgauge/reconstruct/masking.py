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
from glassgauge.reconstruct.filters import local_plane_fit, plane_from_neighbours
from glassgauge.reconstruct.result import SolverParams

__all__ = ["clean_mask", "clip_excess", "contaminated_rings", "empty_mask_reason", "region_margin", "wall_rings"]

#: Fewest pixels of a ring for its consistency test; a smaller ring ends the test.
MIN_RING_PX = 20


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


def contaminated_rings(
    data: F64, keep: Mask, source: Mask, size: int, k: float, max_rings: int, fallback_rings: int = 0,
    first_ring: int = 1,
) -> tuple[Mask, list[tuple[int, int, float, float]]]:
    """Rings around ``source`` whose data disagree with the pixels beyond them.

    A mixed pixel's phase is the amplitude-weighted sum of its own return and
    the light that the lens blur and the pixel footprint bring in from
    ``source`` (a glare, the board beside the object), and its decoded board
    point mixes the two board points alike, so its excess path ``E`` and its
    per-pixel thickness are pulled towards the source's; the share falls off
    with the distance. Ring ``d`` (chessboard distance ``d`` to ``source``)
    is tested against the plane ``x_hat`` fitted in each ``size`` window to
    the kept pixels beyond ring ``d + 1`` (the next ring shares most of ring
    ``d``'s mixing; :func:`~glassgauge.reconstruct.filters.plane_from_neighbours`):
    with ``r_j = x_j - x_hat_j`` over the ring's ``n`` pixels, the ring is
    contaminated when, for any channel of ``data``,

        |median(r)| > k sqrt(pi / 2) 1.4826 MAD(r) / sqrt(n).

    Rings are tested outwards from ``d = first_ring`` and the test stops at
    the first consistent ring (the contamination decreases with the distance)
    or after ``max_rings``. A ring of fewer than :data:`MIN_RING_PX` pixels cannot be
    tested: it and the rings out to ``fallback_rings`` are dropped (the reach
    assumed without data) and the test stops.

    Parameters
    ----------
    data : ndarray, shape (H, W) or (H, W, C)
        Smooth per-pixel quantities, mm: ``E`` first (it decides whether a
        ring can be tested), then e.g. the per-pixel thickness (NaN where it
        has no root), which a mixed board point moves through the offset.

    Returns
    -------
    drop : ndarray of bool, shape (H, W)
        The pixels of the contaminated rings.
    rings : list of (d, n, median_mm, se_mm)
        Each tested ring, its channel of largest ``|median| / se``.
    """
    x = data[..., None] if data.ndim == 2 else data
    dist = ndimage.distance_transform_cdt(~source, metric="chessboard")
    drop = np.zeros_like(keep)
    rings: list[tuple[int, int, float, float]] = []
    for d in range(first_ring, max_rings + 1):
        ring = keep & (dist == d)
        worst = (0, 0.0, 0.0, 0.0)
        for c in range(x.shape[-1]):
            # The next ring shares most of this one's mixing: the reference starts beyond it.
            fit, _ = plane_from_neighbours(x[..., c], keep & (dist > d + 1), size)
            res = (x[..., c] - fit)[ring]
            res = res[np.isfinite(res)]
            if res.size < MIN_RING_PX:
                # The first channel decides whether the ring can be tested; a later one may lack roots.
                worst = (res.size, 0.0, 0.0, -1.0) if c == 0 else worst
                if c == 0:
                    break
                continue
            med = float(np.median(res))
            se = float(np.sqrt(np.pi / 2.0) * 1.4826 * np.median(np.abs(res - med)) / np.sqrt(res.size))
            t = abs(med) / max(se, 1e-12)
            if t >= worst[3]:
                worst = (res.size, med, se, t)
        if worst[3] < 0:
            drop |= keep & (dist >= d) & (dist <= fallback_rings)
            break
        rings.append((d, worst[0], worst[1], worst[2]))
        if worst[3] <= k:
            break
        drop |= keep & (dist == d)
    return drop, rings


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
    the glare's return) and within ``params.edge_margin_px`` of a pixel that
    reads another surface (finite depth outside ``measured``: the mount, the
    board beside the object; the lens blur mixes that return in); both
    margins also keep the solver's windows cut by the mask off the edge,
    where they err on clean data. Beyond the edge margin, the rings whose
    data still disagree with the pixels beyond them (:func:`contaminated_rings`,
    when ``params.ring_test_k > 0`` and ``params.window > 1``) and, when
    ``params.window > 1``, outliers of the per-pixel thickness and of the
    excess path (:func:`_outliers`).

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
    seen = mask if measured is None else measured
    # E and the per-pixel thickness: a mixed board point moves the thickness through the offset.
    data = np.stack([excess_mm, thickness_mm], axis=-1)
    other = np.isfinite(path_mm) & ~seen
    margin = params.edge_margin_px
    if other.any() and margin > 0:
        out &= ~ndimage.binary_dilation(other, structure=square, iterations=margin)
    if other.any() and params.ring_test_k > 0 and params.window > 1:
        # Beyond the margin (which also keeps the solver's cut windows off the outline) the data decide.
        k, size = params.ring_test_k, params.window
        out &= ~contaminated_rings(data, out, other, size, k, max_rings=size + margin, first_ring=margin + 1)[0]
    if params.hole_margin_px > 0:
        # Not tested: beside a glare the solver's cut windows err on clean data (lens150, -0.6 mm, coverage 0.65).
        out &= ~ndimage.binary_dilation(~np.isfinite(path_mm), structure=square, iterations=params.hole_margin_px)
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



def wall_rings(data: F64, keep: Mask, labels: NDArray[np.int64], params: SolverParams) -> Mask:
    """Pixels beside a step's wall (a boundary between edge-separated regions) whose returns mix across it.

    The pixels within ``params.edge_margin_px`` of the wall
    (:func:`region_margin`) and, with ``params.ring_test_k > 0``, each
    region's rings beyond them whose data (``E``, or ``E`` and the per-pixel
    thickness: shape (H, W) or (H, W, C)) disagree with that region's own
    pixels farther out (:func:`contaminated_rings`).
    """
    margin = params.edge_margin_px
    drop = region_margin(labels, margin - 1) & keep if margin > 0 else np.zeros_like(keep)
    regions = np.unique(labels[keep & ~drop & (labels > 0)])
    if params.ring_test_k <= 0 or regions.size < 2:
        return drop
    size, k = params.window, params.ring_test_k
    for r in regions:
        own, other = keep & ~drop & (labels == r), (labels > 0) & (labels != r)
        drop |= contaminated_rings(data, own, other, size, k, max_rings=size + margin, first_ring=margin + 1)[0]
    return drop


def empty_mask_reason(n_seen: int, cleaned_any: bool, params: SolverParams) -> str:
    """Why no pixel is left to reconstruct: the cleaning's margins took them all, or no pixel has a path."""
    if n_seen > 0 and not cleaned_any:
        return (
            f"reconstruction: the cleaning left none of the {n_seen} pixel(s) seen through the object: each lies "
            f"within hole_margin_px={params.hole_margin_px} of a depth hole (glare) or "
            f"edge_margin_px={params.edge_margin_px} of another surface, in a ring beyond whose data disagree "
            "(ring test), or fails the outlier tests (an object "
            "only a few pixels across at this resolution: image it larger, or from closer)"
        )
    return (
        "reconstruction: no pixel has a physical light path (excess path too small for the lateral offset); "
        "check n, n_group and the board calibration"
    )
