"""The data of the board-glass multipath fit: ``m = E_K - E_1 - geo`` and what its noise leaves common.

See :mod:`glassgauge.reconstruct.multipath` for the model and the estimator.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.capture import CaptureSet, Condition
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.reconstruct.depth import depth_stack_to_path
from glassgauge.reconstruct.paths import LightPaths

__all__ = [
    "fit_pixels",
    "position_difference",
    "reference_mean_sigma_mm",
    "reference_noise_var_mm2",
    "reference_smoothed_var_mm2",
]

#: Gaussian width of the references' smoothed departure from their planes, pixels.
REFERENCE_SMOOTHING_PX = 4.0

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


def _smooth_reference(ref_mm: F64, rays: F64, sigma_px: float = REFERENCE_SMOOTHING_PX) -> tuple[F64, F64 | None]:
    """The reference path without its noise (its fitted board plane plus the smoothed departure), and the normal."""
    ok = np.isfinite(ref_mm)
    if ok.sum() < 100:
        return ref_mm, None
    normal, d_mm, _ = fit_plane_robust(ref_mm[ok, None] * rays[ok])
    with np.errstate(invalid="ignore", divide="ignore"):
        plane = d_mm / (rays @ normal)
    dep = np.where(ok, ref_mm - plane, 0.0)
    num = ndimage.gaussian_filter(dep, sigma_px, mode="nearest")
    den = ndimage.gaussian_filter(ok.astype(np.float64), sigma_px, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok & (den > 1e-3), plane + num / den, np.nan), np.asarray(normal, dtype=np.float64)


def _reference_sigmas(capture: CaptureSet) -> list[F64]:
    """Frame-spread standard deviation of the first and last positions' reference paths, mm (NaN invalid)."""
    out = []
    for pos in (capture.positions[0], capture.positions[-1]):
        path, sigma, _ = depth_stack_to_path(pos.reference.depth_mm, capture.sensor)
        out.append(np.where(np.isfinite(path) & np.isfinite(sigma), sigma, np.nan))
    return out


def reference_mean_sigma_mm(capture: CaptureSet, region: Mask, sigma_px: float = REFERENCE_SMOOTHING_PX) -> float:
    """Standard uncertainty of the mean over ``region`` of ``E_K - E_1`` from the smoothed references' noise, mm.

    The smoothed departure is ``sum_j K_ij n_j / den_i``; its mean over the
    region ``sum_j c_j n_j`` with ``c = K * (1_region / den) / N`` has the
    variance ``sum_j c_j^2 sigma_j^2`` (``sigma_j`` the reference's frame
    spread). The per-pixel variance of ``m`` does not hold it; a tile
    jackknife over tiles much wider than the smoothing does (each tile's
    share is independent). The two positions add.
    """
    n, total = int(region.sum()), 0.0
    for sigma in _reference_sigmas(capture):
        ok = np.isfinite(sigma)
        den = ndimage.gaussian_filter(ok.astype(np.float64), sigma_px, mode="nearest")
        inv = np.where(region & (den > 1e-3), 1.0 / np.where(den > 1e-3, den, 1.0), 0.0)
        coef = ndimage.gaussian_filter(inv, sigma_px, mode="nearest") / max(n, 1)
        total += float(np.sum((coef * np.where(ok, sigma, 0.0)) ** 2))
    return math.sqrt(total)


def reference_noise_var_mm2(capture: CaptureSet) -> F64:
    """The two references' per-pixel noise variance, summed, mm^2 (0 where a reference is missing).

    ``m`` holds each reference as its plane plus its smoothed departure: the
    smoothing takes the noise out of a pixel but not out of a slowly varying
    fit, whose coefficients see the raw noise variance (the kernel passes
    the low frequencies whole). So a constant or linear strength field is
    fitted with this added to ``m``'s own variance.
    """
    return np.asarray(sum(np.nan_to_num(sigma) ** 2 for sigma in _reference_sigmas(capture)), dtype=np.float64)


def reference_smoothed_var_mm2(
    capture: CaptureSet, extra_sigma_px: float, sigma_px: float = REFERENCE_SMOOTHING_PX
) -> F64:
    """Variance the smoothed references' noise leaves in ``m`` smoothed once more by ``extra_sigma_px``, mm^2.

    The references enter ``m`` through their smoothed departure (kernel
    ``sigma_px``), so their noise is correlated over a few pixels: smoothed
    again by a Gaussian of ``extra_sigma_px`` it keeps, per pixel, about
    ``[G_{s / sqrt 2} * sigma^2] / (4 pi s^2)`` with ``s^2 = sigma_px^2 +
    extra_sigma_px^2`` (the two kernels compose), far more than white noise
    of the same per-pixel variance would. The two positions add. Where a
    reference is missing its neighbours' variance stands in.
    """
    s2 = sigma_px**2 + extra_sigma_px**2
    total: F64 | None = None
    for sigma in _reference_sigmas(capture):
        ok = np.isfinite(sigma)
        v = np.where(ok, sigma, 0.0) ** 2
        num = ndimage.gaussian_filter(v, math.sqrt(s2 / 2.0), mode="nearest")
        den = ndimage.gaussian_filter(ok.astype(np.float64), math.sqrt(s2 / 2.0), mode="nearest")
        part = np.where(den > 1e-3, num / np.where(den > 1e-3, den, 1.0), 0.0) / (4.0 * math.pi * s2)
        total = part if total is None else total + part
    return np.asarray(total, dtype=np.float64)


def _excess(obj: Condition, ref: Condition, capture: CaptureSet, rays: F64) -> tuple[F64, F64, F64 | None]:
    """Object minus smoothed reference path of one position, the object path's noise variance, the board normal."""
    path, sigma, _ = depth_stack_to_path(obj.depth_mm, capture.sensor)
    smooth, normal = _smooth_reference(depth_stack_to_path(ref.depth_mm, capture.sensor)[0], rays)
    return np.asarray(path - smooth, dtype=np.float64), np.asarray(sigma**2), normal


def position_difference(capture: CaptureSet, paths: LightPaths) -> tuple[F64, F64]:
    """``m = E_K - E_1 - |B_K - B_1| (1 - V2.n / V1.n)`` and its noise variance (module docstring), mm and mm^2.

    ``n`` is the normal of position 1's fitted reference plane (``V1`` where
    too few reference pixels are there): the exit ray crosses the boards'
    gap along ``V2``, the reference ray along ``V1``. Until 2026-12-17 the
    term was ``|B_K - B_1| (1 - V1.V2)``, right only where ``V1`` is the
    board normal: on the ``wedge`` (ds 2, 1 % return) the linear strength
    field took what it left for a return varying across the object, and the
    correction ran from 0.9 to 2.3 mm (true 1.6-1.7 mm).

    Parameters
    ----------
    capture : CaptureSet
        The (sensor-corrected) capture; its first and last positions are used.
    paths : LightPaths
        ``B_1``, ``B_K``, ``V1``, ``V2``.

    Returns
    -------
    m, var : ndarray, shape (H, W)
        NaN where either position's depth is missing.
    """
    first, last = capture.positions[0], capture.positions[-1]
    rays = np.asarray(paths.rays)
    e1, v1, normal = _excess(first.object, first.reference, capture, rays)
    e2, v2, _ = _excess(last.object, last.reference, capture, rays)
    b1 = np.asarray(paths.board1_mm)
    sep = np.linalg.norm(np.asarray(paths.board_mm)[-1] - b1, axis=-1)
    exit_dir = np.asarray(paths.exit_dir)
    # The exit ray crosses the gap between the boards along V2, the reference ray along V1.
    if normal is None:
        ratio = np.einsum("...i,...i->...", rays, exit_dir)
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = (exit_dir @ normal) / (rays @ normal)
    return e2 - e1 - sep * (1.0 - ratio), v1 + v2


def fit_pixels(m: F64, var: F64, ok: Mask, clip_sigma: float = 4.0) -> Mask:
    """``ok`` less the outliers of ``m`` (rims, specular rings): beyond ``clip_sigma`` robust sigmas of own noise."""
    if not ok.any():
        return ok
    z = (m - np.median(m[ok])) / np.sqrt(np.where(ok, var, 1.0))
    return ok & (np.abs(z - np.median(z[ok])) <= clip_sigma * 1.4826 * float(np.median(np.abs(z[ok]))) + 1e-9)
