"""Which pixels see the board through the object: a region test on the excess path.

Glass lengthens the optical path: a pixel seen through a plate of thickness
``T`` has the excess path ``E = D - B1.V1 ~ (n_g - 1) T`` (docs/physics.md
section 4), the bare board none. A per-pixel test ``E > max(1 mm, 5 sigma)``
is exact for thick objects but, where ``E`` of a thin plate is near the
threshold (2 mm of glass: ``E ~ 1.05 mm`` against 1.2 mm), it keeps only the
pixels whose noise raised ``E``: a selection bias of the thickness (+0.45 mm
at 2 mm). The test here decides on regions instead (:func:`object_region`):

1. **Per pixel** (thick objects, unchanged): ``E > max(strong_mm, 5 sigma)``.
2. **Window median** ``M`` of ``E`` over ``window_px`` (a hysteresis): seeds
   ``M > max(seed_mm, 5 sigma_M)``, grown into connected pixels with
   ``M > max(grow_mm, 5 sigma_M)``; a two-sided cut ``|E - M| <= max(5
   sqrt(sigma^2 + sigma_M^2), grow_mm)`` drops mixed pixels without
   favouring the ones whose noise raised ``E``.
3. **Is the region an object?** Each connected region of the union must show
   the same excess directly: at the same pixels the object condition must read
   *farther* than the reference, ``X = D_obj - D_ref``, with the region's
   median ``X`` above ``5 sigma`` of that median, and ``X`` must agree with
   ``E``: ``|median(X - E)| <= direct_tolerance median(E) + 5 sigma``. For
   glass ``X - E = B1.V1 - D_ref = -Delta.V1`` is the board-plane shift
   ``Delta`` of the exit ray projected on the ray, small against ``E``. A
   smooth excess of the calibration (a biased board plane, swapped
   reference and object recordings: there ``X`` is negative inside the
   object and the mount's hundreds of mm beside it) has no such direct
   counterpart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError

__all__ = ["RegionParams", "attenuating_regions", "object_region", "window_median_excess"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


@dataclass(frozen=True)
class RegionParams:
    """Thresholds of :func:`object_region` (mm unless stated).

    Parameters
    ----------
    strong_mm : float
        Per-pixel excess that marks a pixel as seen through the object on its own.
    seed_mm : float
        Smallest window-median excess that seeds a region.
    grow_mm : float
        Smallest window-median excess into which a region grows (a floor
        under ``5 sigma_M`` for offsets that do not average down).
    window_px : int
        Side of the median window, pixels (odd, >= 3).
    direct_tolerance : float
        Largest disagreement ``|median(X - E)|`` of the direct excess
        ``X = D_obj - D_ref`` with the excess path, as a fraction of the
        region's median ``E``, in ``(0, 1)``.
    n_sigma : float
        Significance of every test, in standard deviations.
    max_ir_ratio : float
        Largest median IR ratio (object over reference condition) of a region
        seen through glass, in ``(0, 1]`` (:func:`attenuating_regions`).
    """

    strong_mm: float = 1.0
    seed_mm: float = 0.5
    grow_mm: float = 0.25
    window_px: int = 7
    direct_tolerance: float = 0.5
    n_sigma: float = 5.0
    max_ir_ratio: float = 0.98

    def __post_init__(self) -> None:
        for name in ("strong_mm", "seed_mm", "grow_mm", "n_sigma"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise GlassgaugeError(f"{name}: expected a finite value >= 0, got {value!r}")
        if not self.grow_mm <= self.seed_mm:
            raise GlassgaugeError(
                f"grow_mm, seed_mm: expected grow_mm <= seed_mm, got {self.grow_mm}, {self.seed_mm}"
            )
        w = self.window_px
        if isinstance(w, bool) or int(w) != w or w < 3 or w % 2 == 0:
            raise GlassgaugeError(f"window_px: expected an odd integer >= 3, got {w!r}")
        if not (0.0 < self.max_ir_ratio <= 1.0):
            raise GlassgaugeError(f"max_ir_ratio: expected a value in (0, 1], got {self.max_ir_ratio!r}")
        if not (0.0 < self.direct_tolerance < 1.0):
            raise GlassgaugeError(f"direct_tolerance: expected a value in (0, 1), got {self.direct_tolerance!r}")


def window_median_excess(
    excess_mm: ArrayLike, sigma_mm: ArrayLike, usable: ArrayLike, window_px: int
) -> tuple[F64, F64]:
    """Window median ``M`` of the excess path and its standard deviation ``sigma_M``.

    Unusable pixels take the normalised Gaussian mean of their usable
    neighbours first, so that they neither open nor cut a region. With ``N``
    usable pixels of mean variance ``s^2`` in the window::

        sigma_M = sqrt(pi/2 * s^2 / N)          (the median's efficiency loss pi/2)

    Parameters
    ----------
    excess_mm, sigma_mm : array_like, shape (H, W)
        Per-pixel excess path and its standard uncertainty, mm.
    usable : array_like of bool, shape (H, W)
        Pixels with a finite excess and sigma.
    window_px : int
        Odd window side, pixels.

    Returns
    -------
    median_mm, sigma_median_mm : ndarray, shape (H, W)
        ``sigma_median_mm`` is inf where the window holds no usable pixel.
    """
    e = np.asarray(excess_mm, dtype=np.float64)
    ok = np.asarray(usable, dtype=bool)
    if e.ndim != 2 or ok.shape != e.shape or np.shape(sigma_mm) != e.shape:
        raise GlassgaugeError(
            f"excess_mm, sigma_mm, usable: expected equal (H, W) shapes, got {e.shape}, "
            f"{np.shape(sigma_mm)}, {ok.shape}"
        )
    s2 = np.where(ok, np.asarray(sigma_mm, dtype=np.float64) ** 2, 0.0)
    w = ok.astype(np.float64)
    num = ndimage.gaussian_filter(np.where(ok, e, 0.0), window_px / 2.0, mode="nearest")
    den = ndimage.gaussian_filter(w, window_px / 2.0, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        filled = np.where(ok, e, np.where(den > 1e-3, num / den, 0.0))
    med = ndimage.median_filter(filled, size=window_px, mode="nearest")
    n = ndimage.uniform_filter(w, window_px, mode="nearest") * window_px**2
    var_sum = ndimage.uniform_filter(s2, window_px, mode="nearest") * window_px**2
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma_med = np.where(n >= 0.5, np.sqrt(0.5 * np.pi * var_sum / np.maximum(n, 1.0) ** 2), np.inf)
    return med, sigma_med


def _median_sigma(var: F64) -> float:
    """Standard deviation of the median of values with variances ``var``: ``sqrt(pi/2 mean(var) / n)``."""
    return float(np.sqrt(0.5 * np.pi * np.mean(var) / max(var.size, 1)))


def _confirmed(
    candidate: Mask, excess: F64, var_e: F64, direct: F64, var_x: F64, params: RegionParams
) -> tuple[Mask, Mask]:
    """Connected regions of ``candidate`` whose direct excess confirms their excess path, and the others."""
    labels, _ = ndimage.label(candidate, structure=np.ones((3, 3), bool))
    keep = np.zeros(candidate.shape, dtype=bool)
    k = params.n_sigma
    for idx, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        region = labels[sl] == idx
        x, vx = direct[sl][region], var_x[sl][region]
        e, ve = excess[sl][region], var_e[sl][region]
        fin = np.isfinite(x) & np.isfinite(vx)
        if not fin.any():
            continue
        med_x = float(np.median(x[fin]))
        med_e = float(np.median(e))
        # X - E does not contain the object recording's noise; both variances bound its sigma.
        diff = float(np.median(x[fin] - e[fin]))
        diff_sigma = _median_sigma(vx[fin] + ve[fin])
        farther = med_x > k * _median_sigma(vx[fin])
        agrees = abs(diff) <= params.direct_tolerance * med_e + k * diff_sigma
        if farther and agrees:
            keep[sl] |= region
    return keep, candidate & ~keep


def attenuating_regions(mask: ArrayLike, ir_ratio: ArrayLike, max_ratio: float) -> tuple[Mask, Mask]:
    """Connected regions of ``mask`` that dim the board as glass does, and the others.

    The board seen through glass loses the Fresnel reflections of the surfaces
    twice, ``tau = (1 - R)^4``: about 0.85 of the bare board's IR for uncoated
    glass at normal incidence (R = 4 %), less through absorbing or tilted
    glass. A region whose median IR ratio (object over reference condition,
    the mean of the pattern stack) exceeds ``max_ratio`` shows the board as
    bright as without the object: no glass is in the way (beside a mount in
    swapped recordings the bare board reads up to 1.5 mm farther, like a thin
    plate, at an IR ratio of 1.01; so does the whole bare board under an
    uncorrected depth drift between the recordings). An anti-reflection coated
    part transmits up to about 0.98: raise ``max_ratio`` for one.

    Parameters
    ----------
    mask : array_like of bool, shape (H, W)
        Candidate object pixels.
    ir_ratio : array_like, shape (H, W)
        IR of the object condition over the reference condition (NaN where unknown).
    max_ratio : float
        Largest median ratio of a region kept.

    Returns
    -------
    kept, dropped : ndarray of bool, shape (H, W)
    """
    m = np.asarray(mask, dtype=bool)
    ratio = np.asarray(ir_ratio, dtype=np.float64)
    if ratio.shape != m.shape:
        raise GlassgaugeError(f"ir_ratio: expected shape {m.shape}, got {ratio.shape}")
    labels, _ = ndimage.label(m, structure=np.ones((3, 3), bool))
    kept = np.zeros(m.shape, dtype=bool)
    for idx, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        region = labels[sl] == idx
        values = ratio[sl][region]
        values = values[np.isfinite(values)]
        if values.size and float(np.median(values)) <= max_ratio:
            kept[sl] |= region
    return kept, m & ~kept


def object_region(
    excess_mm: ArrayLike,
    sigma_mm: ArrayLike,
    usable: ArrayLike,
    direct_excess_mm: ArrayLike,
    direct_sigma_mm: ArrayLike,
    params: RegionParams | None = None,
) -> tuple[Mask, Mask]:
    """Pixels seen through the object (module docstring: per pixel, window median, confirmation).

    Parameters
    ----------
    excess_mm : array_like, shape (H, W)
        ``E = D - B1.V1`` at position 1, mm.
    sigma_mm : array_like, shape (H, W)
        Standard uncertainty of ``E`` (of the averaged frames), mm.
    usable : array_like of bool, shape (H, W)
        Pixels that decode at every position with finite ``E`` and sigma.
    direct_excess_mm : array_like, shape (H, W)
        ``X = D_obj - D_ref`` at position 1, the same pixel's path with and
        without the object, mm (NaN where either is missing).
    direct_sigma_mm : array_like, shape (H, W)
        Standard uncertainty of ``X``, mm.
    params : RegionParams, optional

    Returns
    -------
    mask : ndarray of bool, shape (H, W)
        The confirmed object pixels.
    rejected : ndarray of bool, shape (H, W)
        Candidate pixels left out because their region's direct excess does
        not confirm it (a calibration artefact, swapped recordings, noise).
    """
    params = RegionParams() if params is None else params
    e = np.asarray(excess_mm, dtype=np.float64)
    sig = np.asarray(sigma_mm, dtype=np.float64)
    ok = np.asarray(usable, dtype=bool) & np.isfinite(e) & np.isfinite(sig)
    x = np.asarray(direct_excess_mm, dtype=np.float64)
    sx = np.asarray(direct_sigma_mm, dtype=np.float64)
    if x.shape != e.shape or sx.shape != e.shape:
        raise GlassgaugeError(
            f"direct_excess_mm, direct_sigma_mm: expected shape {e.shape}, got {x.shape}, {sx.shape}"
        )
    k = params.n_sigma
    strong = ok & (e > np.maximum(params.strong_mm, k * sig))
    med, sig_med = window_median_excess(e, sig, ok, params.window_px)
    seeds = ok & (med > np.maximum(params.seed_mm, k * sig_med))
    grow = ok & (med > np.maximum(params.grow_mm, k * sig_med))
    grown = ndimage.binary_propagation(seeds, mask=grow)
    # A two-sided cut (no bias): a pixel far from its window's median mixes in another return (glare, a rim).
    spread = np.maximum(k * np.hypot(sig, sig_med), params.grow_mm)
    grown &= np.abs(e - med) <= spread
    return _confirmed(strong | grown, e, sig * sig, x, sx * sx, params)
