"""Board-glass multipath from the disagreement of the excess path between board positions.

Light scattered by the board, mirrored by the glass's back surface onto the
board again and scattered to the camera arrives with an extra one-way path
equal to the board-glass gap ``t`` and a relative amplitude ``r`` (about
``R_back`` times the board's albedo times a geometric factor: about 1 %). Per
modulation frequency ``f`` the phasor sum shifts the measured distance by
``s_f atan2(r sin(t / s_f), 1 + r cos(t / s_f))`` with ``s_f = c / 4 pi f``;
the fused distance (weights ``w_f``) is off by::

    eps(t; r) = sum_f w_f s_f atan2(r sin(t / s_f), 1 + r cos(t / s_f))
              = r G(t) + O(r^2),   G(t) = sum_f w_f s_f sin(t / s_f)

For a plate the excess path is the same at every board position, so
``m = E_K - E_1 - |B_K - B_1| (1 - V2.n / V1.n)`` (``n`` the board normal;
the last term: a wedge's own geometric difference) measures ``eps(t_K) - eps(t_1)`` with
``t_K = t_1 + |B_K - B_1|``. Where the reconstruction fixed the object's
position, ``t_1 = |B_1 - A_2|`` is known and the strength follows by weighted
least squares (weights: the inverse noise variance of ``m`` from the frame
spread, scaled by the Birge ratio when the scatter exceeds it). ``E_k`` is the
object path minus the reference path of the same pixel (common offsets
cancel), the reference taken as its fitted plane plus the smoothed departure
from it (its noise stays out).

Two strength fields are compared by the Bayesian information criterion: a
constant ``r`` and ``r0 + r1 x_u + r2 y_u`` (the back surface's Fresnel
reflectance and the board's albedo vary slowly over the object); the linear
one is kept only when it lowers the BIC. Since ``G(t_K) - G(t_1)`` is almost
the same at every pixel, a residual offset between the two positions' object
recordings (the drift fits' standard errors) is indistinguishable from ``r``:
its standard uncertainty enters ``u(r)``. ``m`` holds each reference as its
plane plus its departure smoothed over a few pixels: the smoothing takes that
noise out of a pixel but not out of a slowly varying field, so the strength
field is fitted with the references' raw noise variance
(:func:`reference_noise_var_mm2`) added to ``m``'s own; the BIC's choice and
the coefficients' covariance then hold it (before 2026-12-17 it was added to
the mean only, and a 2.5-3.4 sigma gradient of white noise alone was taken as
a varying return on a full-resolution pmma12: a 0.3 mm tilt of the thickness
at coverage 0.58). ``u(r)`` is the RMS over the object of the field's
per-pixel variance ``b^T C b``, or the tile jackknife where that is larger.
The fit's misfit
(the smoothed residual beyond its noise, the references' smoothed noise
included: correlated over the smoothing, it is not in the per-pixel
variance of ``m`` but, smoothed again, keeps half what the objects' white
noise of the same raw variance keeps) has no known cause: where a return
is applied it is carried to the position-1 path as a varying strength, by
``RMS G(t_1) / RMS dG`` (the larger choice), else as half its variance. A
second return only lengthens a
path, so ``r >= 0``; a fit below three standard errors is not applied (the
data say ``r = 0 +- u(r)``), one above is, with the standard deviation of its
posterior truncated to ``r >= 0`` (:func:`constrained_strength`). A common
error of ``t_1`` enters through :func:`gap_sensitivity`; without a determined
position the gap is profiled instead (:mod:`.multipath_profile`). Where a
depth curve was applied, each return is wiggled at its own distance and the
curve acts on the fused one (:func:`~.multipath_model.wiggled_multipath_error_mm`
at both positions); the curve's ``sigma_mm`` enters ``u(r)`` and the gap.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import undistort_normalized
from glassgauge.capture import CaptureSet
from glassgauge.reconstruct.corrections import CorrectionParams, CorrectionReport, drift_offset_sigma_mm
from glassgauge.reconstruct.depth import depth_stack_to_path
from glassgauge.reconstruct.depth_curve import DepthCurve
from glassgauge.reconstruct.multipath_data import (
    fit_pixels,
    position_difference,
    reference_noise_var_mm2,
    reference_smoothed_var_mm2,
)
from glassgauge.reconstruct.multipath_model import (
    ReturnPair,
    curve_wiggle_mm,
    multipath_error_mm,
    multipath_response_mm,
    refitted_error_mm,
    truncated_normal_moments,
)
from glassgauge.reconstruct.multipath_profile import correct_by_profile
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import Reconstruction

__all__ = [
    "MultipathEstimate",
    "constrained_strength",
    "correct_multipath",
    "estimate_multipath",
    "fit_pixels",
    "gap_sensitivity",
    "multipath_error_mm",
    "multipath_response_mm",
    "position_difference",
    "truncated_normal_moments",
]

F64 = NDArray[np.float64]

Mask = NDArray[np.bool_]

def constrained_strength(
    fitted: float, sigma: float, min_significance: float = 3.0, min_strength: float = 3e-4
) -> tuple[float, float]:
    """The strength applied and its standard uncertainty, from a fit ``fitted +- sigma`` and ``r >= 0``.

    Below ``min_significance`` standard errors the data do not show a return:
    nothing is applied and ``sigma`` is the uncertainty of that 0 (the fit
    says ``r = 0 +- sigma`` as well as it says anything). Above it the
    likelihood ``N(fitted, sigma^2)`` with the physical bound ``r >= 0`` gives
    a truncated-normal posterior (mean ``mu``, deviation ``s``,
    :func:`truncated_normal_moments`); its mode ``fitted`` is applied with
    ``sqrt(s^2 + (mu - fitted)^2)`` (about ``sigma``). A significant fit below
    ``min_strength`` (0.03 %: on noise-free captures a model's own geometric
    misfit reaches 1-2e-4) is not applied either; the fit itself then enters
    the uncertainty, ``sqrt(fitted^2 + sigma^2)``.
    """
    if not fitted > min_significance * sigma:
        return 0.0, sigma
    if fitted < min_strength:
        return 0.0, math.hypot(fitted, sigma)
    mu, s = truncated_normal_moments(fitted, sigma)
    return fitted, math.hypot(s, mu - fitted)


@dataclass(frozen=True)
class MultipathEstimate:
    """Fitted relative strength of the board-glass return and what is left.

    Attributes
    ----------
    strength : float
        ``r`` applied (the truncated-normal mean; the field's mean over the
        fit pixels for the linear model).
    strength_sigma : float
        Its standard uncertainty.
    residual_mm : float
        Standard uncertainty of the corrected position-1 path, mm:
        ``u(r)`` times the RMS of ``G(t_1)``, the model's misfit, the gap's
        and the curve's terms.
    correction_mm : ndarray, shape (H, W)
        ``eps(t_1; r)``, subtracted from ``D`` (0 where the gap is unknown).
    n_px : int
        Pixels of the fit.
    uncorrected_mm : float
        Standard uncertainty of the path if it is not corrected:
        ``sqrt(r^2 + u(r)^2)`` times the RMS of ``G(t_1)`` and the misfit, mm.
    fitted : float
        The least-squares strength before the ``r >= 0`` constraint.
    fitted_sigma : float
        Its standard error.
    model : str
        ``"constant"`` or ``"linear"`` (the BIC's choice).
    misfit_mm : float
        RMS of the smoothed fit residual beyond its noise, carried to the
        position-1 path, mm.
    notes : tuple of str
        What the report should say (a depth curve short of the second returns).
    lever : float
        ``RMS G(t_1) / mean dG``: an applied return turns an error of ``m``
        into ``lever`` times that at position 1.
    """

    strength: float
    strength_sigma: float
    residual_mm: float
    correction_mm: F64
    n_px: int
    uncorrected_mm: float = 0.0
    fitted: float = 0.0
    fitted_sigma: float = 0.0
    model: str = "constant"
    misfit_mm: float = 0.0
    notes: tuple[str, ...] = ()
    lever: float = 0.0

    def apply(self, paths: LightPaths) -> LightPaths:
        """Light paths with ``D`` corrected."""
        return replace(paths, path_mm=np.asarray(paths.path_mm) - self.correction_mm)


def _image_coords(capture: CaptureSet) -> tuple[F64, F64]:
    intr = capture.sensor.intrinsics
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    xy = undistort_normalized(np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], axis=-1), intr)
    return xy[..., 0], xy[..., 1]


def _weighted_fit(design: F64, y: F64, w: F64) -> tuple[F64, F64, float]:
    """Weighted least squares: coefficients, their covariance (Birge-scaled) and chi^2."""
    aw = design * w[:, None]
    normal = design.T @ aw
    coef = np.linalg.solve(normal, aw.T @ y)
    res = y - design @ coef
    chi2 = float(res @ (w * res))
    dof = max(y.size - design.shape[1], 1)
    cov = np.linalg.inv(normal) * max(1.0, chi2 / dof)
    return np.asarray(coef, dtype=np.float64), np.asarray(cov, dtype=np.float64), chi2


def _fit_strength(
    pair: ReturnPair, m: F64, var: F64, xy: tuple[F64, F64], n_iter: int = 3
) -> tuple[F64, F64, str, F64]:
    """Strength field by Gauss-Newton on the exact model, constant or linear by BIC.

    Returns the coefficients, their covariance, the model's name and the
    residual ``m - (delta_K - delta_1)`` of the chosen fit.
    """
    w = 1.0 / var
    x_u, y_u = xy
    fits = []
    for name, cols in (("constant", 1), ("linear", 3)):
        basis = np.stack([np.ones_like(x_u), x_u, y_u][:cols], axis=1)
        coef = np.zeros(cols)
        for _ in range(n_iter):
            r = basis @ coef
            h = 1e-4
            pred = pair.difference(r)
            slope = (pair.difference(r + h) - pred) / h
            step, cov, chi2 = _weighted_fit(basis * slope[:, None], m - pred, w)
            coef = coef + step
        res = m - pair.difference(basis @ coef)
        chi2 = float(res @ (w * res))
        fits.append((chi2 + cols * math.log(m.size), coef, cov, name, res))
    _, coef, cov, name, res = min(fits, key=lambda fit: fit[0])
    return coef, cov, name, res


def _block_jackknife_var(pair: ReturnPair, m: F64, var: F64, keep: Mask, n_blocks: int = 4) -> float:
    """Block-jackknife variance of the constant strength over ``n_blocks`` x ``n_blocks`` image tiles.

    Neighbouring pixels share errors the frame spread does not show (mixed
    pixels along the rims, the fill's edges, the reference's smoothing); leaving
    out one tile at a time shows them.
    """
    rows, cols = np.nonzero(keep)
    tile = (rows * n_blocks // keep.shape[0]) * n_blocks + cols * n_blocks // keep.shape[1]
    x = pair.response()
    w = 1.0 / var
    values = []
    for b in np.unique(tile):
        out = tile != b
        if out.sum() < 10 or out.all():
            continue
        values.append(float(np.sum(w[out] * x[out] * m[out]) / np.sum(w[out] * x[out] ** 2)))
    if len(values) < 3:
        return 0.0
    vals = np.asarray(values)
    return float((len(vals) - 1) / len(vals) * np.sum((vals - vals.mean()) ** 2))


def _misfit_var(res: F64, var: F64, ok: Mask, sigma_px: float, correlated_var: F64 | None = None) -> float:
    """Variance of the smoothed residual field beyond what its noise gives (0 when not above it).

    The noise is the pixels' own (``var``, white: its smoothed variance is
    ``sum k^2 v / (sum k)^2``) plus ``correlated_var``, the smoothed variance
    of noise that neighbouring pixels share (the references' smoothed
    departure, :func:`reference_smoothed_var_mm2`), shape (H, W).
    """
    vals = np.zeros(ok.shape)
    vals[ok] = res
    noise = np.zeros(ok.shape)
    noise[ok] = var
    wt = ok.astype(np.float64)
    den = ndimage.gaussian_filter(wt, sigma_px, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = ndimage.gaussian_filter(vals, sigma_px, mode="constant") / den
        # Variance of a normalised Gaussian mean: sum k^2 v / (sum k)^2, k^2 a Gaussian of sigma / sqrt(2).
        k2 = ndimage.gaussian_filter(noise, sigma_px / math.sqrt(2.0), mode="constant") / (4 * math.pi * sigma_px**2)
        noise_smooth = k2 / den**2
    if correlated_var is not None:
        noise_smooth = noise_smooth + correlated_var
    inside = ok & (den > 0.5)
    if inside.sum() < 10:
        return 0.0
    excess = float(np.mean(smooth[inside] ** 2) - np.mean(noise_smooth[inside]))
    # Counted only where it exceeds twice its own sampling error (effective samples: one per kernel area).
    n_eff = max(inside.sum() / (4 * math.pi * sigma_px**2), 1.0)
    return excess if excess > 2.0 * float(np.mean(noise_smooth[inside])) * math.sqrt(2.0 / n_eff) else 0.0


def gap_sensitivity(
    t1: F64,
    sep: F64,
    m: F64,
    var: F64,
    step_mm: float = 1.0,
    *,
    paths_mm: tuple[F64, F64] | None = None,
    curve: DepthCurve | None = None,
) -> float:
    """``d mean(eps(t_1; r(t_1))) / d t_1`` with ``r`` refitted to ``m`` at every gap: path mm per mm of gap.

    To first order ``r = sum w dG m / sum w dG^2`` (``dG = G(t_1 + sep) - G(t_1)``)
    and ``eps = r G(t_1)``, so a common gap error ``dt`` moves the predicted
    error by ``eps (G'/G - dG'/dG) dt``; evaluated by a central difference.
    With ``curve`` (and the direct paths ``paths_mm`` at positions 1 and K)
    ``G`` is the wiggled response (:func:`wiggled_multipath_response_mm`).
    """
    d1, dk = (np.zeros_like(t1), np.zeros_like(t1)) if paths_mm is None else paths_mm
    pair = ReturnPair(t1, t1 + sep, d1, dk, curve)
    ends = [refitted_error_mm(pair.shifted(dt), m, var) for dt in (-step_mm, step_mm)]
    return (ends[1] - ends[0]) / (2.0 * step_mm)


def _gap_everywhere(t1: F64, known: Mask, where: Mask, xy: tuple[F64, F64]) -> F64:
    """``t_1`` where it is known, a plane in ``(x_u, y_u)`` fitted to it elsewhere on ``where``."""
    out = np.where(known, t1, np.nan)
    missing = where & ~known
    if missing.any() and known.sum() >= 3:
        a = np.stack([np.ones(int(known.sum())), xy[0][known], xy[1][known]], axis=1)
        coef = np.linalg.lstsq(a, t1[known], rcond=None)[0]
        out[missing] = coef[0] + coef[1] * xy[0][missing] + coef[2] * xy[1][missing]
    return out


def estimate_multipath(
    capture: CaptureSet,
    paths: LightPaths,
    rec: Reconstruction,
    *,
    measured: Mask | None = None,
    difference: tuple[F64, F64] | None = None,
    offset_sigma_mm: float = 0.0,
    gap_sigma_mm: float = 0.0,
    curve: DepthCurve | None = None,
    min_px: int = 200,
    clip_sigma: float = 4.0,
    misfit_sigma_px: float = 4.0,
) -> MultipathEstimate | None:
    """Fit the second return's strength from a measurement whose object position is determined.

    Parameters
    ----------
    capture : CaptureSet
        The (sensor-corrected) capture; its first and last positions are used.
    paths : LightPaths
        The light paths the reconstruction used (``B_1``, ``B_K``, ``V1``, ``V2``).
    rec : Reconstruction
        Its result: ``valid``, ``back_mm`` (``A_2``), ``position_determined``.
    measured : ndarray of bool, shape (H, W), optional
        Pixels whose position-1 depth was measured, not filled (the fit
        reads the recorded depth, which is wrong in holes); default all.
    difference : (ndarray, ndarray), optional
        :func:`position_difference` of ``capture`` and ``paths``, when already computed.
    offset_sigma_mm : float
        Standard uncertainty of a common offset between the two positions'
        object paths left by the drift correction, mm (enters ``u(r)``).
    gap_sigma_mm : float
        Standard uncertainty of a common error of ``t_1`` (the position's,
        e.g. a distance cue's), mm; enters the residual through
        ``d eps(t_1; r(t_1)) / d t_1`` (:func:`gap_sensitivity`).
    curve : DepthCurve, optional
        The depth curve applied to the capture: both returns are then
        wiggled at their own distances and the curve acts on the fused
        distance (:func:`wiggled_multipath_error_mm`); its ``sigma_mm``
        enters ``u(r)`` (four distances in ``m``) and the gap (two).
    min_px : int
        Fewest usable pixels.
    clip_sigma : float
        Pixels whose normalised residual exceeds this are left out of the fit
        (rims, specular rings, mixed pixels).
    misfit_sigma_px : float
        Smoothing of the residual field for the model's misfit, pixels.

    Returns
    -------
    MultipathEstimate or None
        None when the position is not determined, fewer than ``min_px``
        pixels are usable, or ``G(t_K) - G(t_1)`` is too small to separate
        ``r`` from the noise.
    """
    if not bool(rec.position_determined):
        return None
    m, var = position_difference(capture, paths) if difference is None else difference
    full = _pair_of(capture, paths, rec, curve)
    ok = np.asarray(rec.valid, bool) & np.isfinite(m) & np.isfinite(full.response())
    ok &= np.isfinite(var) & (var > 0)
    if measured is not None:
        ok &= np.asarray(measured, dtype=bool)
    if ok.sum() < min_px:
        return None
    dg = full.response()
    keep = fit_pixels(m, var, ok, clip_sigma)
    # Below 1 mm of dG per unit strength the positions cannot tell a 1 % return from the noise.
    if keep.sum() < min_px or float(np.sqrt(np.mean(dg[keep] ** 2))) < 1.0:
        return None
    xy = _image_coords(capture)
    pair = ReturnPair(full.t1[keep], full.tk[keep], full.d1[keep], full.dk[keep], curve, full.outside_mm)
    mk, vk, xyk = m[keep], var[keep], (xy[0][keep], xy[1][keep])
    # A slowly varying field sees the references' raw noise (their smoothing passes low frequencies whole):
    # with it in the weights the coefficients' covariance, and the BIC's choice of field, hold it.
    v_fit = vk + reference_noise_var_mm2(capture)[keep]
    coef, cov, model, res = _fit_strength(pair, mk, v_fit, xyk)
    basis = np.stack([np.ones_like(xyk[0]), xyk[0], xyk[1]], axis=1)[:, : coef.size]
    fitted = float(np.mean(basis @ coef))
    jackknife = _block_jackknife_var(pair, mk, v_fit, keep) if model == "constant" else 0.0
    mean_dg = max(abs(float(np.mean(dg[keep]))), 1e-9)
    # Per pixel the field's variance is b^T C b: its RMS over the object (a linear field's gradient is
    # uncertain too); the tile jackknife, where larger, holds what neighbouring pixels share. Common
    # offsets between the positions (drift fits, the curve's error at four distances) look like r mean(dG).
    sig_stat2 = max(float(np.mean(np.einsum("ij,jk,ik->i", basis, cov, basis))), jackknife)
    curve_sigma = 0.0 if curve is None else float(curve.sigma_mm)
    sig_off = math.hypot(offset_sigma_mm, _curve_mean_sigma_mm(pair, paths, keep, vk)) / mean_dg
    fitted_sigma = math.sqrt(sig_stat2 + sig_off**2)
    strength, strength_sigma = constrained_strength(fitted, fitted_sigma)
    g_typ = float(np.sqrt(np.mean(full.response(last=False)[ok] ** 2)))
    # The misfit of m: its cause is not known, so an applied return's is carried as a varying strength (by
    # G / dG, the larger; half its variance left pmma12 at coverage 0.909 with an exact curve), else as half.
    lever = g_typ / max(float(np.sqrt(np.mean(dg[keep] ** 2))), 1e-9) if strength > 0 else math.sqrt(0.5)
    shared = reference_smoothed_var_mm2(capture, misfit_sigma_px)
    misfit = math.sqrt(_misfit_var(res, vk, keep, misfit_sigma_px, shared)) * lever
    # A common error of the gap (and of W(D + t) - W(D), the curve's at two distances) moves the strength the
    # fit finds and the error it predicts (applied fits only).
    gap_sigma = math.hypot(gap_sigma_mm, math.sqrt(2.0) * curve_sigma)
    ends = [refitted_error_mm(pair.shifted(dt), mk, vk) for dt in (-1.0, 1.0)] if strength > 0 else [0.0, 0.0]
    gap_term = abs(ends[1] - ends[0]) / 2.0 * gap_sigma
    beyond, notes = _beyond_curve(pair, mk, vk)
    residual = math.hypot(math.hypot(strength_sigma * g_typ, misfit), math.hypot(gap_term, beyond))
    uncorrected = math.hypot(math.hypot(strength, strength_sigma) * g_typ, math.hypot(misfit, beyond))
    field = np.full(m.shape, strength)
    if model == "linear" and strength > 0:
        field = coef[0] + coef[1] * xy[0] + coef[2] * xy[1]
    valid = np.asarray(rec.valid, bool)
    region = np.isfinite(np.asarray(paths.path_mm)) & valid
    gap_known = _gap_everywhere(full.t1, np.isfinite(full.t1) & valid, region, xy)
    gap = np.nan_to_num(gap_known)
    at_1 = replace(full, t1=gap, d1=np.nan_to_num(full.d1)).error(field)
    # A direct path beyond the curve's range: the error without the interaction.
    at_1 = np.where(np.isfinite(at_1), at_1, multipath_error_mm(gap, field))
    return MultipathEstimate(
        strength=strength,
        strength_sigma=strength_sigma,
        residual_mm=residual,
        correction_mm=np.where(np.isfinite(gap_known), at_1, 0.0),
        n_px=int(keep.sum()),
        uncorrected_mm=uncorrected,
        fitted=fitted,
        fitted_sigma=fitted_sigma,
        model=model,
        misfit_mm=misfit,
        notes=notes,
        lever=g_typ / mean_dg,
    )


def _pair_of(capture: CaptureSet, paths: LightPaths, rec: Reconstruction, curve: DepthCurve | None) -> ReturnPair:
    """Every pixel's gaps ``t_1 = |B_1 - A_2|`` and ``t_K = t_1 + |B_K - B_1|``, direct paths and the curve.

    Where a second return's path is beyond the curve, its wiggle is taken as
    the middle of the curve's values (:func:`_beyond_curve` bounds the rest).
    """
    b1 = np.asarray(paths.board1_mm)
    sep = np.linalg.norm(np.asarray(paths.board_mm)[-1] - b1, axis=-1)
    t1 = np.linalg.norm(b1 - np.asarray(rec.back_mm), axis=-1)
    d1 = np.asarray(paths.path_mm, dtype=np.float64)
    if curve is None:
        return ReturnPair(t1, t1 + sep, d1, np.zeros_like(d1))
    dk = depth_stack_to_path(capture.positions[-1].object.depth_mm, capture.sensor)[0]
    middle = 0.5 * (float(np.max(curve.error_mm)) + float(np.min(curve.error_mm)))
    return ReturnPair(t1, t1 + sep, d1, np.asarray(dk, dtype=np.float64), curve, middle)


def _curve_mean_sigma_mm(pair: ReturnPair, paths: LightPaths, keep: Mask, var: F64) -> float:
    """The curve's own error in the fit's weighted mean of ``m``, mm: four paths per pixel, object and reference.

    The references' paths are taken as the board points' ranges (within a
    few mm of the rays' own: far below the error's correlation length).
    """
    if pair.curve is None:
        return 0.0
    refs = [np.linalg.norm(np.asarray(b)[keep], axis=-1) for b in (paths.board1_mm, np.asarray(paths.board_mm)[-1])]
    terms = [(1.0, pair.dk), (-1.0, refs[1]), (-1.0, pair.d1), (1.0, refs[0])]
    return pair.curve.combination_sigma_mm(terms, pair.response() / var)


def _beyond_curve(pair: ReturnPair, m: F64, var: F64) -> tuple[float, tuple[str, ...]]:
    """Standard uncertainty of the position-1 error where second returns lie beyond the curve, mm, and a note.

    There ``W(D + t)`` is unknown; a range-periodic error beyond the
    calibrated range is taken to stay within the curve's values: ``W`` is
    the middle of them, +- half their range (rectangular), and the
    first-order refit at both ends gives the position-1 error's range.
    """
    curve = pair.curve
    if curve is None or pair.outside_mm is None:
        return 0.0, ()
    hi = curve.range_mm[1]
    far = np.isnan(curve_wiggle_mm(curve, pair.dk + pair.tk)) | np.isnan(curve_wiggle_mm(curve, pair.d1 + pair.t1))
    if not far.any():
        return 0.0, ()
    half = 0.5 * (float(np.max(curve.error_mm)) - float(np.min(curve.error_mm)))
    ends = [refitted_error_mm(replace(pair, outside_mm=pair.outside_mm + s * half), m, var) for s in (-1.0, 1.0)]
    bound = abs(ends[1] - ends[0]) / (2.0 * math.sqrt(3.0))
    longest = float(np.percentile((pair.dk + pair.tk)[far], 95))
    note = (
        f"the depth curve ends at {hi:.0f} mm, short of the second return's path (up to {longest:.0f} mm) at "
        f"{float(np.mean(far)):.0%} of the multipath fit's pixels: its wiggling there is taken as the curve's "
        f"middle +- {half:.2f} mm, +-{bound:.3f} mm of path in the budget (a sweep over the longer paths removes it)"
    )
    return bound, (note,)


def correct_multipath(
    solve: Callable[[LightPaths], Reconstruction],
    capture: CaptureSet,
    rec: Reconstruction,
    unfilled: LightPaths,
    paths: LightPaths,
    report: CorrectionReport,
    params: CorrectionParams,
) -> tuple[Reconstruction, LightPaths, LightPaths]:
    """Fit the board-glass multipath, correct both sets of light paths and solve again; the gap refined once.

    Where the position is not determined the gap is profiled over the
    position mode instead (:mod:`glassgauge.reconstruct.multipath_profile`):
    the correction is the best fit's position-1 error, the budget gets the
    largest departure from it over 1.96 (the whole range in the 95 % interval) and
    ``report.multipath_model`` is ``"profile"``.

    The gap ``t_1`` comes from the reconstruction, which the uncorrected error
    biases: the fit is repeated with the corrected reconstruction and solved
    again when its correction moved by more than a fifth of its own
    uncertainty. The report gets the strength, its uncertainty, the model and
    the path uncertainty left (``residual_path_mm["multipath"]``; the fitted
    error itself where ``params.multipath`` is off).

    Parameters
    ----------
    solve : callable
        Light paths -> reconstruction (the measurement's solver settings).
    capture : CaptureSet
        The sensor-corrected capture.
    rec : Reconstruction
        The solve of ``paths``.
    unfilled, paths : LightPaths
        The light paths before and after the hole fill.
    report : CorrectionReport
        Updated in place.
    params : CorrectionParams

    Returns
    -------
    (Reconstruction, LightPaths, LightPaths)
        The final solve and the corrected ``unfilled`` and ``paths``.
    """
    inputs = (np.isfinite(np.asarray(unfilled.path_mm)), position_difference(capture, paths))
    if not bool(rec.position_determined):
        return correct_by_profile(solve, capture, rec, (unfilled, paths), report, params, inputs)
    mp = _fit_into_report(capture, paths, rec, report, params, inputs)
    if mp is None or not np.any(mp.correction_mm):
        return rec, unfilled, paths
    rec = solve(mp.apply(paths))
    again = _fit_into_report(capture, paths, rec, report, params, inputs)
    if again is not None and float(np.max(np.abs(again.correction_mm - mp.correction_mm))) > 0.2 * again.residual_mm:
        mp = again
        rec = solve(mp.apply(paths))
    return rec, mp.apply(unfilled), mp.apply(paths)


def _fit_into_report(
    capture: CaptureSet,
    paths: LightPaths,
    rec: Reconstruction,
    report: CorrectionReport,
    params: CorrectionParams,
    inputs: tuple[Mask, tuple[F64, F64]],
) -> MultipathEstimate | None:
    """:func:`estimate_multipath` with what it found written to the report; None where nothing is to be applied."""
    offset = drift_offset_sigma_mm(capture, report)
    gap_sigma = float(rec.position_std_mm) if math.isfinite(float(rec.position_std_mm)) else 0.0
    mp = estimate_multipath(
        capture,
        paths,
        rec,
        measured=inputs[0],
        difference=inputs[1],
        offset_sigma_mm=offset,
        gap_sigma_mm=gap_sigma,
        curve=report.depth_curve,
    )
    if mp is None:
        if not any(note.startswith("multipath not fitted") for note in report.notes):
            report.notes.append("multipath not fitted (too few pixels, or G(t_K) - G(t_1) too small for the noise)")
        return None
    report.multipath_strength = mp.strength
    report.multipath_strength_sigma = mp.strength_sigma
    report.multipath_model = mp.model
    # The refit's notes replace the first fit's (same opening, numbers of the refined gap).
    report.notes[:] = [n for n in report.notes if not any(n[:40] == note[:40] for note in mp.notes)] + list(mp.notes)
    if not params.multipath:
        # Not corrected: the fitted error itself (and its uncertainty) goes to the budget.
        report.residual_path_mm["multipath"] = max(mp.uncorrected_mm, report.residual_path_mm.get("multipath", 0.0))
        return None
    report.residual_path_mm["multipath"] = mp.residual_mm
    report.applied["multipath"] = bool(np.any(mp.correction_mm))
    # An error of position 1 alone is in m too: the applied return adds lever times it, with the same sign.
    report.first_position_gain = math.sqrt(1.0 + 2.0 * mp.lever) if mp.strength > 0 else 1.0
    return mp
