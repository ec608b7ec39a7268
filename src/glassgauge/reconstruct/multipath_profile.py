"""Board-glass multipath where the object's position along the rays is not determined.

Without a mount (or another cue) a plate's thickness does not fix where it
stands between camera and board, so the board-glass gap ``t_1`` is unknown.
The position mode is one scalar: the front ranges ``s -> k s``; for each
``k`` the gap follows, ``t_1(x; k) = |A_2 B_1|`` from the exit distance of
the front ``k s`` (:func:`glassgauge.reconstruct.paths.solve_exit_distance`).
Over the physically possible ``k`` (front ahead of the camera, back before
board 1, for at least 90 % of the pixels) the strength ``r`` of a constant
field is fitted to ``m = eps(t_1 + sep; r) - eps(t_1; r)``
(:mod:`glassgauge.reconstruct.multipath`) with ``0 <= r <= r_max``.

Profile likelihood: for each ``k`` and each ``r`` of a grid over
``[0, r_max]`` (quadratic spacing, fine near 0), ``chi^2(k, r)`` is the
weighted misfit of ``m - c - (eps(t_1 + sep; r) - eps(t_1; r))`` with the
common offset ``c`` between the positions marginalised (``c ~ N(0,
u_off^2)``, ``u_off`` from the drift fits and the references: where ``dG``
changes sign over the object the offset cannot stand in for ``r``). The
exact model is a power series in ``r``, ``atan2(r sin p, 1 + r cos p) =
sum_n (-1)^(n+1) r^n sin(n p) / n``, so ``chi^2`` over the whole ``r``
grid comes from a few moments per position: no linearisation, and the
bound ``r >= 0`` is exact (the former Gauss-Newton step from the
unconstrained least squares diverged where ``G(t_K) - G(t_1)`` nearly
vanishes, and its curvature there inflated the accepted range from 0.8 to
2.9 mm on an ideal plate). With ``B`` the larger of the Birge ratio and the
tile jackknife's ratio to the formal variance of ``r`` (neighbouring pixels
share errors), a pair ``(k, r)`` is accepted where ``(chi^2(k, r) -
chi^2_min) / B <= q`` (``q = 3.84``, 95 % for one parameter). The
correction is the best pair's ``eps(t_1; r)`` where no return (``r = 0``)
is rejected at 3 sigma (``chi^2`` 9 above the best at every position), and
none otherwise (the best fit of the noise moved an ideal plate tilted by 20
degrees by 0.33 mm); the largest departure
from it over the accepted pairs, divided by 1.96, is its standard
uncertainty, so that the 95 % interval holds every accepted pair (the
convention of the solver's bounded position, ``solver_default._spread``;
the middle of a one-sided range, as on a capture without a return, would
move the thickness by half the range). ``eps(t_1; r)`` is monotone in
``r`` at fixed ``k`` for ``r`` small, so the range over each position's
accepted interval is that of its two ends.

Where ``dG = G(t_1 + sep) - G(t_1)`` vanishes on average over the object
(a gap of about 235 mm for boards 300 mm apart, 305 mm for 150 mm), only
its variation across the object constrains ``r``: a plate that may stand
there keeps a bound of a few tenths of a millimetre on an ideal capture.
That is the data's limit without a cue, not the method's.

``r_max`` is the physical ceiling of a single-surface return: the
hemispherical (diffuse) reflectance of the glass surface (the board's light
reaches it from every direction), times an albedo and a geometric factor of
at most 1 (the mirrored board fills at most the hemisphere).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from glassgauge.capture import CaptureSet
from glassgauge.reconstruct.corrections import CorrectionParams, CorrectionReport, drift_offset_sigma_mm
from glassgauge.reconstruct.multipath_data import fit_pixels, reference_mean_sigma_mm
from glassgauge.reconstruct.multipath_model import (
    multipath_error_mm,
    multipath_harmonics_mm,
    multipath_response_mm,
    series_order,
)
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import Reconstruction

__all__ = [
    "GapGeometry", "PositionProfile", "correct_by_profile", "diffuse_reflectance", "gap_determination", "profile_gap",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: 95 % quantile of chi^2 with one degree of freedom.
_Q95 = 3.841

#: chi^2 rise of no return (r = 0) over the best fit above which a return counts as seen (3 sigma, one parameter).
_Q_SIGNIFICANT = 9.0

#: A path correction below this (mm; a twentieth of the smallest depth-noise term) is not applied.
_NEGLIGIBLE_PATH_MM = 0.002


def diffuse_reflectance(n: float, n_angles: int = 2001) -> float:
    """Hemispherical reflectance of a dielectric surface for Lambertian light, ``int R(theta) sin 2 theta``.

    ``R`` is the unpolarised Fresnel reflectance from the outside at
    incidence ``theta`` (index ``n`` against air); about 0.09 for n = 1.5.
    """
    theta = np.linspace(0.0, 0.5 * math.pi, n_angles)
    cos_i = np.cos(theta)
    cos_t = np.sqrt(np.clip(1.0 - (np.sin(theta) / n) ** 2, 0.0, None))
    rs = ((cos_i - n * cos_t) / (cos_i + n * cos_t)) ** 2
    rp = ((cos_t - n * cos_i) / (cos_t + n * cos_i)) ** 2
    return float(np.trapezoid(0.5 * (rs + rp) * np.sin(2.0 * theta), theta))


@dataclass(frozen=True)
class PositionProfile:
    """What the profile over the position mode leaves of the position-1 multipath error.

    Attributes
    ----------
    correction_mm : ndarray, shape (H, W)
        ``eps(t_1; r)`` of the best fit (least chi^2 over the accepted set), mm (0 where unknown).
    deviation_mm : ndarray, shape (H, W)
        The largest departure of ``eps(t_1; r)`` from it over the accepted set, mm.
    bound_mm : float
        RMS of ``deviation_mm`` over the fit pixels, mm.
    strength : float
        The best fit's ``r`` (the one applied).
    strength_range : (float, float)
        Accepted strengths.
    gap_range_mm : (float, float)
        Accepted mean gaps ``t_1``, mm.
    max_strength : float
        ``r_max``.
    n_px : int
        Pixels of the fit.
    n_accepted : int
        Positions of the grid accepted.
    n_positions : int
        Positions of the grid (the physically possible ones).
    """

    correction_mm: F64
    deviation_mm: F64
    bound_mm: float
    strength: float
    strength_range: tuple[float, float]
    gap_range_mm: tuple[float, float]
    max_strength: float
    n_px: int
    n_accepted: int
    n_positions: int


@dataclass(frozen=True, eq=False)
class GapGeometry:
    """What the gap ``t_1`` follows from, per pixel, shapes (H, W, 3) and (H, W).

    Attributes
    ----------
    rays : ndarray
        Unit camera rays ``V1``.
    board1_mm, board_last_mm : ndarray
        Board points ``B_1`` and ``B_K`` seen through the object, mm.
    front_mm, back_mm : ndarray
        The reconstruction's ``A_1`` and ``A_2`` (window averages), mm.
    valid : ndarray of bool
        Pixels of the reconstruction.
    """

    rays: F64
    board1_mm: F64
    board_last_mm: F64
    front_mm: F64
    back_mm: F64
    valid: Mask

    @classmethod
    def from_solution(cls, paths: LightPaths, rec: Reconstruction) -> GapGeometry:
        """The geometry of a light-path set and its reconstruction."""
        return cls(
            np.asarray(paths.rays), np.asarray(paths.board1_mm), np.asarray(paths.board_mm)[-1],
            np.asarray(rec.front_mm), np.asarray(rec.back_mm), np.asarray(rec.valid, dtype=bool),
        )


def _gaps(geo: GapGeometry, scales: F64, where: Mask | None = None) -> tuple[F64, Mask]:
    """``t_1 = |B_1 - A_2(k)|``, ``A_2(k) = k A_1 + (A_2 - A_1)``, per scale ``k``, and feasibility.

    Shape (K, H, W), or (K, N) at the ``N`` pixels of ``where``. The
    reconstruction's surfaces are the solver's window averages: a gap from
    each pixel's own path would carry that path's noise, which ``m`` shares.
    """
    pick = (lambda a: a) if where is None else (lambda a: a[where])
    front, rays, board = pick(geo.front_mm), pick(geo.rays), pick(geo.board1_mm)
    # B_1 - A_2(k) = (B_1 - A_2 + A_1) - k A_1: two fixed vectors, so |.|^2 is a quadratic in k.
    base = board - pick(geo.back_mm) + front
    aa = np.einsum("...i,...i->...", base, base)
    ab = np.einsum("...i,...i->...", base, front)
    bb = np.einsum("...i,...i->...", front, front)
    along_base, along_front = np.einsum("...i,...i->...", base, rays), np.einsum("...i,...i->...", front, rays)
    k = np.asarray(scales, dtype=np.float64).reshape(-1, *([1] * aa.ndim))
    ok = along_base - k * along_front > 0
    t = np.sqrt(np.clip(aa - 2.0 * k * ab + k * k * bb, 0.0, None))
    feas = ok & np.isfinite(t)
    return np.where(feas, t, np.nan), feas


@dataclass(frozen=True)
class _Moments:
    """Weighted moments of ``m`` and the series terms ``D_n`` of one position (:func:`_chi2`)."""

    sw: float
    swm: float
    swmm: float
    p: F64
    q: F64
    big_q: F64


def _moments(t1: F64, sep: F64, m: F64, w: F64, order: int) -> _Moments:
    """``sum w``, ``sum w m``, ``sum w m^2``, ``sum w D_n``, ``sum w m D_n``, ``sum w D_n D_n'``.

    ``D_n = H_n(t_1 + sep) - H_n(t_1)`` (:func:`.multipath_model.multipath_harmonics_mm`), so that the
    modelled difference is ``d(r) = eps(t_1 + sep; r) - eps(t_1; r) = sum_n r^n D_n``.
    """
    d = multipath_harmonics_mm(t1 + sep, order) - multipath_harmonics_mm(t1, order)
    wd = d * w
    return _Moments(
        float(np.sum(w)), float(np.sum(w * m)), float(np.sum(w * m * m)), wd.sum(axis=1), wd @ m, wd @ d.T
    )


def _chi2(mom: _Moments, strengths: F64, prior: float) -> F64:
    """``chi^2(r) = min_c sum w (m - c - d(r))^2 + prior c^2`` for each ``r`` of ``strengths``.

    A polynomial in ``r`` from the moments (exact to the series' tolerance);
    the common offset ``c`` is eliminated in closed form,
    ``chi^2 = S_ee - S_e^2 / (sum w + prior)``; ``prior = inf``: no offset.
    """
    powers = strengths[:, None] ** np.arange(1, mom.p.size + 1)
    s_ee = mom.swmm - 2.0 * powers @ mom.q + np.einsum("ri,ij,rj->r", powers, mom.big_q, powers)
    if math.isinf(prior):
        return np.asarray(s_ee, dtype=np.float64)
    s_e = mom.swm - powers @ mom.p
    return np.asarray(s_ee - s_e**2 / (mom.sw + prior), dtype=np.float64)


def _jackknife_ratio(t1: F64, sep: F64, m: F64, w: F64, rows: NDArray[np.intp], cols: NDArray[np.intp],
                     shape: tuple[int, int], n_blocks: int = 4) -> float:
    """Block-jackknife over formal variance of the first-order strength (at least 1; tiles of the image)."""
    x = multipath_response_mm(t1 + sep) - multipath_response_mm(t1)
    tile = (rows * n_blocks // shape[0]) * n_blocks + cols * n_blocks // shape[1]
    values = []
    for b in np.unique(tile):
        keep = tile != b
        if keep.sum() >= 10 and not keep.all():
            values.append(float(np.sum(w[keep] * x[keep] * m[keep]) / np.sum(w[keep] * x[keep] ** 2)))
    if len(values) < 3:
        return 1.0
    vals = np.asarray(values)
    jack = (len(vals) - 1) / len(vals) * float(np.sum((vals - vals.mean()) ** 2))
    return max(1.0, jack * float(np.sum(w * x**2)))


def profile_gap(
    geo: GapGeometry,
    difference: tuple[F64, F64],
    fit_px: Mask,
    max_strength: float,
    *,
    offset_sigma_mm: float = 0.0,
    n_scales: int = 120,
    n_strengths: int = 801,
    min_px: int = 200,
) -> PositionProfile | None:
    """Range of the position-1 multipath error over the positions and strengths the data allow (module docstring).

    Parameters
    ----------
    geo : GapGeometry
        Rays, board points and the reconstruction's surfaces.
    difference : (ndarray, ndarray)
        ``m`` and its noise variance (:func:`glassgauge.reconstruct.multipath.position_difference`).
    fit_px : ndarray of bool, shape (H, W)
        Pixels of the fit (measured, outliers left out).
    max_strength : float
        ``r_max`` (:func:`diffuse_reflectance` of the glass's index).
    offset_sigma_mm : float
        Standard uncertainty of a common offset between the two positions' object paths, mm.
    n_scales : int
        Scales ``k`` of the front ranges tried between camera and board.
    n_strengths : int
        Strengths ``r`` of the grid in ``[0, r_max]`` (quadratic spacing).
    min_px : int
        Fewest pixels feasible at every accepted scale.

    Returns
    -------
    PositionProfile or None
        None where fewer than ``min_px`` pixels or no scale are usable.
    """
    m, var = difference
    sep = np.linalg.norm(geo.board_last_mm - geo.board1_mm, axis=-1)
    s0 = np.linalg.norm(geo.front_mm, axis=-1)
    fit = fit_px & geo.valid & np.isfinite(s0) & np.isfinite(sep) & (s0 > 0) & np.isfinite(m) & (var > 0)
    if fit.sum() < min_px:
        return None
    r_max = float(max_strength)
    board = float(np.median(np.einsum("...i,...i->...", geo.board1_mm, geo.rays)[fit]))
    scales = np.linspace(0.01, 0.999, n_scales) * board / float(np.mean(s0[fit]))
    # Only the reconstruction's pixels matter (the fit's and those corrected): gaps there, as (K, N).
    where = np.asarray(geo.valid, dtype=bool)
    gaps, feas = _gaps(geo, scales, where)
    on_fit = fit[where]
    # Physically possible: the front ahead of the camera and the back before the board for 90 % of the pixels.
    possible = feas[:, on_fit].mean(axis=1) >= 0.9
    use = on_fit & feas[possible].all(axis=0) if possible.any() else on_fit & False
    if use.sum() < min_px:
        return None
    gaps = gaps[possible]
    px = np.zeros_like(fit)
    px[where] = use
    w, mm, sp = 1.0 / var[px], m[px], sep[px]
    order = series_order(r_max)
    moments = [_moments(g[use], sp, mm, w, order) for g in gaps]
    # Quadratic spacing: fine steps near r = 0, where an ideal capture's interval lies.
    strengths = r_max * np.linspace(0.0, 1.0, n_strengths) ** 2
    # The scatter about the best fit with the offset free (a common offset is not noise).
    free = np.array([_chi2(mom, strengths, 0.0) for mom in moments])
    k_best, j_best = np.unravel_index(int(np.argmin(free)), free.shape)
    birge = max(1.0, float(free[k_best, j_best]) / max(int(px.sum()) - 3, 1))
    rows, cols = np.nonzero(px)
    scale = max(birge, _jackknife_ratio(gaps[k_best][use], sp, mm, w, rows, cols, px.shape))
    # A common offset c ~ N(0, u_off^2) between the positions, marginalised (B scales the noise, not the prior).
    prior = scale / offset_sigma_mm**2 if offset_sigma_mm > 0 else math.inf
    chi2 = np.array([_chi2(mom, strengths, prior) for mom in moments])
    return _accepted_range(gaps, (where, use), (strengths, chi2 / scale), r_max)


def _accepted_range(
    gaps: F64, pixels: tuple[Mask, Mask], table: tuple[F64, F64], r_max: float,
) -> PositionProfile | None:
    """Per-pixel range of ``eps(t_1; r)`` over the accepted ``(k, r)`` of a ``chi^2 / B`` table (module docstring).

    ``gaps`` (K, N) at the ``N`` pixels of ``pixels[0]`` (H, W); ``pixels[1]`` (N,) marks the fit's.
    """
    where, use = pixels
    strengths, chi2 = table
    delta = chi2 - float(np.min(chi2))
    ok = delta <= _Q95
    accepted = ok.any(axis=1)
    # The accepted strengths at each position (an interval: chi^2 is close to quadratic in r).
    r_lo = np.where(ok, strengths, np.inf).min(axis=1)[accepted]
    r_hi = np.where(ok, strengths, -np.inf).max(axis=1)[accepted]
    g_acc = gaps[accepted]
    has = np.isfinite(g_acc)
    ends = [multipath_error_mm(np.nan_to_num(g_acc), r[:, None]) for r in (r_lo, r_hi)]
    lo = np.min(np.where(has, np.fmin(*ends), np.inf), axis=0)
    hi = np.max(np.where(has, np.fmax(*ends), -np.inf), axis=0)
    best = np.unravel_index(int(np.argmin(chi2)), chi2.shape)
    k_best, j_best = int(best[0]), int(best[1])
    if float(np.min(delta[:, 0])) < _Q_SIGNIFICANT:
        # No return is seen (r = 0 fits at some position within 3 sigma): nothing is corrected, and the
        # range from 0 is the uncertainty (a best fit of the noise moved a tilted ideal plate by 0.33 mm).
        k_best, j_best = int(np.argmin(chi2[:, 0])), 0
    gap_best = gaps[k_best]
    at_best = multipath_error_mm(np.nan_to_num(gap_best), strengths[j_best])
    known = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(gap_best)
    # The largest departure from the best fit's error over the accepted set (as the solver's bounded position).
    dev_v = np.where(known, np.fmax(np.where(known, hi, 0.0) - at_best, at_best - np.where(known, lo, 0.0)), 0.0)
    on_px = use & known
    # Pixels without a gap at any accepted position take the fit pixels' median.
    centre_v = np.where(known, at_best, float(np.median(at_best[on_px])))
    dev_v = np.where(known, dev_v, float(np.median(dev_v[on_px])))
    centre, dev = np.zeros(where.shape), np.zeros(where.shape)
    centre[where], dev[where] = centre_v, dev_v
    mean_gap = np.array([float(np.mean(g[use])) for g in g_acc])
    return PositionProfile(
        correction_mm=np.asarray(centre, dtype=np.float64),
        deviation_mm=np.asarray(dev, dtype=np.float64),
        bound_mm=float(np.sqrt(np.mean(dev_v[use] ** 2))),
        strength=float(strengths[j_best]),
        strength_range=(float(np.min(r_lo)), float(np.max(r_hi))),
        gap_range_mm=(float(mean_gap.min()), float(mean_gap.max())),
        max_strength=r_max,
        n_px=int(use.sum()),
        n_accepted=int(accepted.sum()),
        n_positions=len(gaps),
    )


def gap_determination(rec: Reconstruction, multipath_mm: float, tol_mm: float) -> Reconstruction:
    """``rec`` reported not determined where the profile's multipath term exceeds ``tol_mm`` (thickness mm).

    The gap's range left by the profile over the position is the same kind of
    not-determined as the position's own (``SolverParams.thickness_tol_mm``).
    """
    if not rec.thickness_determined or not multipath_mm > tol_mm:
        return rec
    reason = (
        f"nothing fixes the object's distance along the rays, so the board-glass multipath gap is unknown: its "
        f"possible error moves the thickness by {multipath_mm:.2f} mm (1 sigma); put a mount or markers in view, give "
        "the front distance, a rough one will do (--front-distance-mm with --front-distance-std-mm 20), "
        "or use a retroreflective board"
    )
    return replace(rec, thickness_determined=False, not_determined_reason=reason)


def correct_by_profile(
    solve: Callable[[LightPaths], Reconstruction],
    capture: CaptureSet,
    rec: Reconstruction,
    both: tuple[LightPaths, LightPaths],
    report: CorrectionReport,
    params: CorrectionParams,
    inputs: tuple[Mask, tuple[F64, F64]],
) -> tuple[Reconstruction, LightPaths, LightPaths]:
    """The profile over the position mode, written to the report and (``params.multipath``) corrected and solved.

    ``both`` are the light paths before and after the hole fill, ``inputs``
    the measured (unfilled) pixels and the positions' difference ``m`` with
    its variance (:func:`glassgauge.reconstruct.multipath_data.position_difference`).
    Returns the final solve and both sets of paths, corrected.
    """
    unfilled, paths = both
    m, var = inputs[1]
    valid = np.asarray(rec.valid, bool)
    fit = fit_pixels(m, var, valid & inputs[0] & np.isfinite(m) & np.isfinite(var) & (var > 0))
    offset = math.hypot(drift_offset_sigma_mm(capture, report), reference_mean_sigma_mm(capture, fit))
    cap = params.multipath_max_strength
    r_max = diffuse_reflectance(float(rec.n)) if cap is None else float(cap)
    geo = GapGeometry.from_solution(paths, rec)
    prof = profile_gap(geo, inputs[1], fit, r_max, offset_sigma_mm=offset)
    if prof is None:
        report.notes.append("multipath not fitted (position not determined and too few pixels for its profile)")
        return rec, unfilled, paths
    lo, hi = prof.strength_range
    report.multipath_strength = prof.strength
    report.multipath_strength_sigma = max(hi - prof.strength, prof.strength - lo) / 1.96
    report.multipath_model = "profile"
    report.notes.append(
        f"multipath with the position not determined: the data allow a mean gap of {prof.gap_range_mm[0]:.0f}-"
        f"{prof.gap_range_mm[1]:.0f} mm and r = {lo:.4f}-{hi:.4f} (r_max {prof.max_strength:.3f}); the position-1 "
        f"path error is corrected by the best fit's, +-{prof.bound_mm:.2f} mm (RMS) the 95 % bound of the rest"
    )
    if not params.multipath:
        worst = (np.abs(prof.correction_mm) + prof.deviation_mm)[valid]
        report.residual_path_mm["multipath"] = float(np.sqrt(np.mean(worst**2))) / 1.96 if worst.size else 0.0
        return rec, unfilled, paths
    report.residual_path_mm["multipath"] = prof.bound_mm / 1.96
    if float(np.max(np.abs(prof.correction_mm))) < _NEGLIGIBLE_PATH_MM:
        # The best fit moves no path by a resolvable amount: solving again would give the same thickness.
        return rec, unfilled, paths
    report.applied["multipath"] = True
    fixed = replace(paths, path_mm=np.asarray(paths.path_mm) - prof.correction_mm)
    return solve(fixed), replace(unfilled, path_mm=np.asarray(unfilled.path_mm) - prof.correction_mm), fixed
