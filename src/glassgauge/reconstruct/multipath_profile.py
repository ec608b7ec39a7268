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

Profile likelihood: with ``chi^2(k)`` the fit's minimum and ``B`` the larger
of the Birge ratio and the tile jackknife's ratio to the formal variance of
``r`` (neighbouring pixels share errors), a pair ``(k, r)`` is accepted
where ``(chi^2(k) - chi^2_min) / B + (r - r_hat(k))^2 / u_r(k)^2 <= q``
(``q = 3.84``, 95 % for one parameter); ``u_r^2 = B / I(k)`` with the
information ``I`` less what a common offset between the positions takes
(``u_off``: the drift fits and the references; marginalised,
``I -> I - (sum w dG)^2 / (sum w + B / u_off^2)``: where ``dG`` changes
sign over the object the offset cannot stand in for ``r``). The path error
at position 1, ``eps(t_1(x; k); r)``, is monotone in ``r`` at fixed ``k``,
so its range over the accepted set is that over the accepted ``k`` of the
two ends of each ``r`` interval. The correction is the best fit's ``eps``,
and the largest departure from it over the range, divided by 1.96, is its
standard uncertainty, so that the 95 % interval holds every accepted pair
(the convention of the solver's bounded position, ``solver_default._spread``;
the middle of a one-sided range, as on a capture without a return, would
move the thickness by half the range).

``r_max`` is the physical ceiling of a single-surface return: the
hemispherical (diffuse) reflectance of the glass surface (the board's light
reaches it from every direction), times an albedo and a geometric factor of
at most 1 (the mirrored board fills at most the hemisphere).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from glassgauge.reconstruct.multipath_model import multipath_error_mm, multipath_response_mm
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import Reconstruction

__all__ = ["GapGeometry", "PositionProfile", "diffuse_reflectance", "gap_determination", "profile_gap"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: 95 % quantile of chi^2 with one degree of freedom.
_Q95 = 3.841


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


def _gaps(geo: GapGeometry, scales: F64) -> tuple[F64, Mask]:
    """``t_1 = |B_1 - A_2(k)|``, ``A_2(k) = k A_1 + (A_2 - A_1)``, per scale ``k`` (shape (K, H, W)), and feasibility.

    The reconstruction's surfaces are the solver's window averages: a gap from
    each pixel's own path would carry that path's noise, which ``m`` shares.
    """
    segment = geo.back_mm - geo.front_mm
    out, feas = [], []
    for k in scales:
        to_board = geo.board1_mm - (k * geo.front_mm + segment)
        ok = np.einsum("...i,...i->...", to_board, geo.rays) > 0
        t = np.linalg.norm(to_board, axis=-1)
        out.append(np.where(ok, t, np.nan))
        feas.append(ok & np.isfinite(t))
    return np.asarray(out), np.asarray(feas)


def _difference_model(t1: F64, sep: F64, r: float) -> F64:
    """``eps(t_1 + sep; r) - eps(t_1; r)``."""
    return np.asarray(multipath_error_mm(t1 + sep, r) - multipath_error_mm(t1, r))


def _fit_constant(t1: F64, sep: F64, m: F64, w: F64, r_max: float, n_iter: int = 1) -> tuple[float, float, float]:
    """Exact-model strength: ``r_hat``, its information, chi^2 at ``r_hat`` in ``[0, r_max]``.

    Starts from the first-order least squares (``m = r dG``) and takes
    ``n_iter`` Gauss-Newton steps on the exact model (its second order is
    ``r^2``: one step leaves ``O(r^3)``).
    """
    x = multipath_response_mm(t1 + sep) - multipath_response_mm(t1)
    r, info = float(np.sum(w * x * m)) / max(float(np.sum(w * x * x)), 1e-300), 0.0
    for _ in range(n_iter):
        pred = _difference_model(t1, sep, r)
        slope = (_difference_model(t1, sep, r + 1e-4) - pred) / 1e-4
        info = float(np.sum(w * slope**2))
        r += float(np.sum(w * slope * (m - pred))) / max(info, 1e-300)
    r_b = min(max(r, 0.0), r_max)
    res = m - _difference_model(t1, sep, r_b)
    return r, info, float(np.sum(w * res**2))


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
    gaps, feas = _gaps(geo, scales)
    # Physically possible: the front ahead of the camera and the back before the board for 90 % of the pixels.
    possible = feas[:, fit].mean(axis=1) >= 0.9
    px = fit & feas[possible].all(axis=0) if possible.any() else fit & False
    if px.sum() < min_px:
        return None
    w = 1.0 / var[px]
    fits = np.array([_fit_constant(gaps[i][px], sep[px], m[px], w, r_max) for i in np.flatnonzero(possible)])
    best = int(np.argmin(fits[:, 2]))
    birge = max(1.0, float(fits[best, 2]) / max(int(px.sum()) - 2, 1))
    rows, cols = np.nonzero(px)
    i_best = np.flatnonzero(possible)[best]
    scale = max(birge, _jackknife_ratio(gaps[i_best][px], sep[px], m[px], w, rows, cols, px.shape))
    # A common offset c ~ N(0, u_off^2) between the positions, marginalised: the information on r loses
    # (sum w dG)^2 / (sum w + B / u_off^2) (the Schur complement; B scales the noise, not the prior).
    prior = scale / offset_sigma_mm**2 if offset_sigma_mm > 0 else math.inf
    lost = [float(np.sum(w * (multipath_response_mm(g[px] + sep[px]) - multipath_response_mm(g[px])))) ** 2
            / (float(np.sum(w)) + prior) for g in gaps[possible]]
    fits[:, 1] = np.maximum(fits[:, 1] - np.asarray(lost), 1e-300)
    return _accepted_range(gaps[possible], px, fits, scale, r_max, geo.valid)


def _accepted_range(
    gaps: F64, px: Mask, fits: F64, scale: float, r_max: float, valid: Mask,
) -> PositionProfile | None:
    """Per-pixel range of ``eps(t_1; r)`` over the accepted ``(k, r)`` (module docstring)."""
    r_hat, info, chi2 = fits.T
    r_b = np.clip(r_hat, 0.0, r_max)
    delta = (chi2 - float(np.min(chi2))) / scale
    var_r = scale / np.maximum(info, 1e-300)
    # chi^2 is quadratic in r about r_hat: the r with (r - r_hat)^2 <= (r_b - r_hat)^2 + (q - delta) u_r^2.
    accepted = delta <= _Q95
    half = np.sqrt((r_b - r_hat) ** 2 + np.clip(_Q95 - delta, 0.0, None) * var_r)
    r_lo, r_hi = np.clip(r_hat - half, 0.0, r_max), np.clip(r_hat + half, 0.0, r_max)
    # Only the reconstruction's pixels are corrected: the range is evaluated there, all positions at once.
    g_acc = gaps[accepted][:, valid]
    has = np.isfinite(g_acc)
    ends = [multipath_error_mm(np.nan_to_num(g_acc), r[accepted][:, None]) for r in (r_lo, r_hi)]
    lo = np.min(np.where(has, np.fmin(*ends), np.inf), axis=0)
    hi = np.max(np.where(has, np.fmax(*ends), -np.inf), axis=0)
    best = int(np.argmin(chi2))
    gap_best = gaps[best][valid]
    at_best = multipath_error_mm(np.nan_to_num(gap_best), r_b[best])
    known = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(gap_best)
    # The largest departure from the best fit's error over the accepted set (as the solver's bounded position).
    dev_v = np.where(known, np.fmax(np.where(known, hi, 0.0) - at_best, at_best - np.where(known, lo, 0.0)), 0.0)
    centre_v = np.where(known, at_best, 0.0)
    on_px = px[valid] & known
    # Pixels without a gap at any accepted position take the fit pixels' median.
    centre_v = np.where(known, centre_v, float(np.median(centre_v[on_px])))
    dev_v = np.where(known, dev_v, float(np.median(dev_v[on_px])))
    centre, dev = np.zeros(px.shape), np.zeros(px.shape)
    centre[valid], dev[valid] = centre_v, dev_v
    mean_gap = np.array([float(np.mean(g[px])) for g in gaps[accepted]])
    return PositionProfile(
        correction_mm=np.asarray(centre, dtype=np.float64),
        deviation_mm=np.asarray(dev, dtype=np.float64),
        bound_mm=float(np.sqrt(np.mean(dev[px] ** 2))),
        strength=float(r_b[best]),
        strength_range=(float(np.min(r_lo[accepted])), float(np.max(r_hi[accepted]))),
        gap_range_mm=(float(mean_gap.min()), float(mean_gap.max())),
        max_strength=r_max,
        n_px=int(px.sum()),
        n_accepted=int(accepted.sum()),
        n_positions=len(fits),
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
