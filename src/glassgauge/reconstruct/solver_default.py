"""The project's default solver (docs/solver.md), as a sequence of named stages.

1. :func:`smooth_data` - clean the mask (:mod:`.masking`) and regularise the
   linear quantities: offset vector ``o = B1 - (B1.V1) V1``, excess path
   ``E = D - B1.V1``, board range ``p = B1.V1`` and exit deviation
   ``V2 - V1`` are averaged over a window inside edge-separated regions.
2. :func:`choose_exit_model` - parallel exit (``V2 = V1``, plane-parallel
   locally) or measured exit (wedges, lenses) from the significance of
   ``V2 - V1``; the measured model debiases the window means.
3. Closed-form plate start (docs/physics.md section 4): in-glass segment ``L_g u``
   and front Snell normal ``N1 = normalize(V1 - n u)`` per pixel, and its
   linearised uncertainty (:mod:`.uncertainty`).
4. The front surface under a position cue (:mod:`.cues`): for a parallel
   exit the integrated front ``s = c s_hat`` with ``c`` from the cue; for a
   measured exit Levenberg-Marquardt on both surfaces' normal consistency
   (:mod:`.front`), coarse to fine, with the cue's constraint on the mode
   (a distance: per part that no neighbour pair links, :mod:`.front_parts`).
   Without an external cue the energy's profile along the mode gives the
   position and its standard deviation (:func:`profile_position`), bounded
   by the physically possible range (front ahead of the camera, back before
   the board).
5. Back surface, normals, thickness along the front normal and its
   uncertainty: the data term plus the position's own uncertainty carried
   through the thickness (:func:`position_thickness_sigma`); when that makes
   the uncertainty meaningless the thickness is reported not determined.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.optimize import minimize_scalar

from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import F64, Mask, dot, fit_plane, unit
from glassgauge.reconstruct.closed_form import PlateSolution, plate_closed_form_from_offsets
from glassgauge.reconstruct.cues import PositionCue, choose_cue
from glassgauge.reconstruct.front import (
    FrontConstraints,
    FrontGeometry,
    gauss_newton,
    initial_front,
    upsample,
)
from glassgauge.reconstruct.front_parts import coarse_to_fine, settle_tol_mm, solve_parts, strides_for
from glassgauge.reconstruct.masking import clean_mask, empty_mask_reason
from glassgauge.reconstruct.paths import LightPaths, solve_exit_distance
from glassgauge.reconstruct.result import ExitName, Reconstruction, SolverParams
from glassgauge.reconstruct.smoothing import SmoothedData, choose_exit_model, debiased_data, smooth_data
from glassgauge.reconstruct.surfaces import integrate_log_range, thickness_along_normal
from glassgauge.reconstruct.uncertainty import closed_form_sigma, measured_sigma

__all__ = [
    "SmoothedData", "choose_exit_model", "clean_mask", "closed_form_sigma", "feasible_range", "fit_plane",
    "not_determined_reason", "position_thickness_sigma", "profile_position", "smooth_data", "solve_default",
]


def _plate_start(data: SmoothedData, lp: LightPaths, n: float, n_group: float) -> tuple[PlateSolution, F64]:
    """Stage 3: the plate closed form on the smoothed data and its linearised uncertainty."""
    cf = plate_closed_form_from_offsets(data.rays, data.offset_mm, data.excess_mm, n, n_group)
    var_mean = data.var_mean_path_mm2
    sigma = closed_form_sigma(
        data.rays, data.offset_mm, data.excess_mm, n, n_group, var_path_mm2=var_mean,
        var_board_mm2=data.var_b1_mm2 / np.maximum(data.n_indep, 1.0), board_normal=data.board_normal,
        floor_mm=lp.sigma_board_floor_mm,
    )
    # Where the closed form has no root (strong deflection) its linearisation is
    # unavailable; the ToF term alone, sigma_D / (n_g - 1), stands in.
    fallback = np.sqrt(np.clip(var_mean, 0.0, None)) / (n_group - 1.0)
    return cf, np.where(np.isfinite(sigma), sigma, fallback)


@dataclass(frozen=True)
class _Front:
    """Stage 4's result: the front ranges and what fixed their position."""

    s: F64
    iterations: int
    converged: bool
    position_std_mm: float
    bounded: bool
    mode_curvature: float = 0.0
    start_spread_mm: float = float("inf")
    thickness_shift_mm: F64 | None = None
    range_mm: tuple[float, float] | None = None
    part_offset_mm: F64 | None = None


def _parallel_front(data: SmoothedData, cf: PlateSolution, mask: Mask, cue: PositionCue) -> _Front:
    """Plane-parallel: the front normals are final; integrate once, scale by the cue."""
    s_hat = np.exp(integrate_log_range(data.rays, cf.normal, mask))
    # Without a cue: a nominal placement halfway between camera and board.
    nominal = 0.5 * (float(np.median(data.board_range_mm[mask])) - float(np.median(cf.inglass_mm[mask])))
    s = cue.scale(s_hat, mask, nominal) * s_hat
    return _Front(s, 1, True, cue.std_mm if cue.external else float("nan"), not cue.external)


def _measured_front(
    data: SmoothedData, cf: PlateSolution, geo: FrontGeometry, cue: PositionCue, n: float, n_group: float,
    params: SolverParams,
) -> _Front:
    """Measured exit: start, then LM coarse to fine under the cue (the profile without one)."""
    mask = geo.mask
    if int(mask.sum()) < 4:
        raise GlassgaugeError(
            f"reconstruction: {int(mask.sum())} clean pixel(s) through the object; the measured-exit model "
            "needs a surface of at least 4 neighbouring pixels (a larger object or a smaller window)"
        )
    coarse, strides = strides_for(mask.shape, params.levels)
    while coarse > 1 and int(mask[::coarse, ::coarse].sum()) < 16:
        # A small object: a finer start grid, so that the start has pixels to fit.
        coarse //= 2
        strides = [s for s in strides if s <= coarse] or [1]
    strides = sorted({coarse, *strides}, reverse=True)
    start_range, start_normal = cue.start(mask)
    s, spread = initial_front(
        geo.stride(coarse), n, n_group, cf.normal[::coarse, ::coarse],
        start_range_mm=start_range, start_normal=start_normal,
    )
    std, bounded, shift, ends = cue.std_mm, False, None, (float("nan"), float("nan"))
    cons, target_full, offset = FrontConstraints(), float("nan"), None
    if cue.external:
        cons = cue.constraints(None, mask, params)
    else:
        # No external cue: the energy's profile along the mode fixes (or bounds) the mean range.
        g = geo.stride(coarse)
        s, target, std, bounded, profile = profile_position(g, s, n, n_group, params, coarse)
        lo, hi = feasible_range(g, s, n_group)
        if cue.source != "data" or bounded or std >= params.position_tol_mm:
            # Nothing claims the position: it may lie anywhere in the physically possible interval.
            std, bounded, ends = (hi - lo) / np.sqrt(12.0), True, (lo, hi)
        else:
            ends = (max(target - std, lo), min(target + std, hi))
        inside = [front for m, front in profile if ends[0] <= m <= ends[1]] if bounded else []
        shift = _profile_thickness_shift(g, s, target, ends, bounded, n, n_group, mask.shape, coarse, inside)
        # The profile's mean is over the coarse pixels: carry it to the full grid's pixels.
        s_full = upsample(s, float(coarse), mask.shape)
        target_full = float(np.mean(s_full[mask & np.isfinite(s_full)]))
        if bounded and not ends[0] <= target_full <= ends[1]:
            # The profile's best left the physically possible interval: start at its middle instead.
            mid = 0.5 * (ends[0] + ends[1])
            s, target_full = s * (mid / target_full), mid
        # Determined: the data keep the position; bounded only: hold it at the profile's best.
        if bounded:
            cons = FrontConstraints(mode_mask=mask, mode_target_mm=target_full, mode_std_mm=std)
    if cue.external:
        s, iterations, fit, settled, offset = solve_parts(geo, s, coarse, n, n_group, params, cons, strides)
    else:
        s, iterations, fit = coarse_to_fine(geo, s, coarse, n, n_group, params, cons, strides)
        settled = fit is not None and fit.settled(settle_tol_mm(params))
    if not cue.external and bounded:
        s = _within(s, mask, ends, target_full)
    if cue.touch_pass:
        s, it, fit, settled, _ = solve_parts(geo, s, 1, n, n_group, params, cue.constraints(s, mask, params), [1])
        iterations += it
    if fit is None:  # pragma: no cover - strides is never empty
        raise GlassgaugeError("reconstruction: no solver pass ran")
    return _Front(
        s, iterations, settled, std, bounded, mode_curvature=fit.mode_curvature, start_spread_mm=spread,
        thickness_shift_mm=shift, range_mm=None if shift is None else ends, part_offset_mm=offset,
    )


def _within(s: F64, mask: Mask, ends: tuple[float, float], best_mm: float) -> F64:
    """``s`` moved along the mode to the profile's best mean range where the fit left the feasible interval.

    Held only weakly (the position is not determined), the optimiser can run
    the front off along the mode, where no pixel keeps a physical path; the
    interval's ends already bound the thickness uncertainty, so the front
    returns to the profile's best.
    """
    sel = mask & np.isfinite(s)
    mean = float(np.mean(s[sel])) if sel.any() else float("nan")
    lo, hi = ends
    if np.isfinite(mean) and lo <= mean <= hi:
        return s
    return s * (best_mm / mean) if np.isfinite(mean) and mean > 0 and np.isfinite(best_mm) else s


def feasible_range(geo: FrontGeometry, s: F64, n_group: float) -> tuple[float, float]:
    """Mean front ranges (the mode ``s -> c s``) at which most pixels keep a physical path.

    At least 90 % of the pixels, or, where no position reaches that (pixels
    whose data have no physical path at all), within 10 points of the best
    fraction; the whole camera-board interval when nothing is feasible.
    """
    m = geo.mask & np.isfinite(s)
    return _feasible_means(s[m], geo.rays[m], geo.board1[m], geo.exit_dir[m], geo.path[m], n_group)


def _feasible_means(
    s: F64, rays: F64, board1_mm: F64, exit_dir: F64, path_mm: F64, n_group: float
) -> tuple[float, float]:
    """:func:`feasible_range` on the pixels given as flat arrays (``s`` shape (N,), the others (N, 3) or (N,))."""
    mean0 = float(np.mean(s))
    p_med = float(np.median(dot(board1_mm, rays)))
    grid = np.linspace(0.02, 0.999, 120) * p_med
    # All the targets at once: one (targets, pixels) evaluation instead of a loop of small ones.
    sv = s[None, :] * (grid / mean0)[:, None]
    t, feas = solve_exit_distance(sv, rays, board1_mm, exit_dir, path_mm, n_group)
    fr = np.mean(feas & (t > 0) & (sv > 0), axis=1)
    if fr.max() <= 0:
        return float(grid[0]), float(grid[-1])
    good = grid[fr >= min(0.9, fr.max() - 0.1)]
    return float(good.min()), float(good.max())


def _profile_energy(
    geo: FrontGeometry, s: F64, targets: F64, n: float, n_group: float, step_mm: float = 0.0,
) -> tuple[list[float], list[F64], list[float]]:
    """Pair energy with the mean range held at each target (warm-started; ``step_mm``: :func:`.gauss_newton`)."""
    energies, fronts, dofs = [], [], []
    cur = s
    for target in targets:
        mean0 = float(np.nanmean(cur[geo.mask & np.isfinite(cur)]))
        start = cur * (target / mean0)
        cons = FrontConstraints(mode_mask=geo.mask, mode_target_mm=float(target), mode_std_mm=1e-3)
        fit = gauss_newton(geo, start, n, n_group, iterations=20, tol=1e-10, constraints=cons, step_mm=step_mm)
        energies.append(fit.energy_mm2)
        fronts.append(fit.s)
        dofs.append(float(max(fit.residual_var_mm2, 0.0)))
        cur = np.where(np.isfinite(fit.s), fit.s, start)
    return energies, fronts, dofs


def _vertex(grid: F64, energy: F64) -> float:
    """Vertex of the parabola through the lowest point of a sampled profile and its neighbours."""
    k = int(np.clip(np.argmin(energy), 1, len(grid) - 2))
    coef = np.polyfit(grid[k - 1 : k + 2], energy[k - 1 : k + 2], 2)
    if coef[0] <= 0:
        return float(grid[int(np.argmin(energy))])
    return float(np.clip(-coef[1] / (2 * coef[0]), grid[k - 1], grid[k + 1]))


def profile_position(
    geo: FrontGeometry, s: F64, n: float, n_group: float, params: SolverParams, stride: int,
) -> tuple[F64, float, float, bool, list[tuple[float, F64]]]:
    """Mean front range and its standard deviation from the energy's profile along the position mode.

    On the coarse grid the pair energy ``E(m)`` is minimised with the mean
    front range held at ``m`` over the physically possible interval
    ``[m_lo, m_hi]`` (front ahead of the camera, back before the board).
    The pair residuals are chords in mm, which scale with the range: the
    noise's share of ``E`` grows with ``m`` by a power between 0 and 2 that
    depends on the object. So ``m*`` minimises ``E(m) / m`` (refined on a
    finer grid and by a bounded scalar search), and the minima of ``E`` and
    ``E / m^2`` differ from it by a systematic that enters the standard
    deviation::

        sigma_m^2 = sigma_r^2 k / a + ((m_0 - m_2) / 2)^2

    with ``a`` the profile's curvature, ``sigma_r^2`` the residual variance
    and ``k = (window / stride)^2`` for the window's correlation. A minimum
    at the interval's end, a flat profile, or ``sigma_m`` beyond the
    interval's own ``(m_hi - m_lo) / sqrt(12)`` leave the position bounded
    only (``bounded`` True, ``sigma_m`` the interval's).

    Returns
    -------
    s : ndarray
        Coarse front at ``m*``.
    mean_range_mm, std_mm : float
    bounded : bool
    profile : list of (float, ndarray)
        The mean ranges of the profile's grid and the fronts solved there.
    """
    lo, hi = feasible_range(geo, s, n_group)
    bound_std = (hi - lo) / np.sqrt(12.0)
    if hi - lo < 1e-6:
        # A single feasible position: the grid's spacing is all that is known of it.
        return s, float(np.nanmean(s[geo.mask])), float(max(hi, 1.0) * 0.01), True, []
    grid = np.linspace(lo, hi, params.profile_steps)
    step_mm = 0.1 * settle_tol_mm(params)  # the energy left is of order its square: far below the profile's noise
    energies, fronts, _ = _profile_energy(geo, s, grid, n, n_group, step_mm)
    profile = list(zip(grid.tolist(), fronts, strict=True))
    e_grid = np.asarray(energies)
    k = int(np.argmin(e_grid / grid))
    systematic = 0.5 * abs(_vertex(grid, e_grid) - _vertex(grid, e_grid / grid**2))
    step = grid[1] - grid[0]
    fine = np.linspace(max(lo, grid[k] - step), min(hi, grid[k] + step), max(5, params.profile_steps // 2 + 1))
    e_f, fr_f, var_f = _profile_energy(geo, fronts[k], fine, n, n_group, step_mm)
    kf = int(np.argmin(np.asarray(e_f) / fine))
    at_edge = (k == 0 or k == len(grid) - 1) and (kf == 0 or kf == len(fine) - 1)
    sel = slice(max(kf - 2, 0), min(kf + 3, len(fine)))
    scaled = np.asarray(e_f)[sel] / fine[sel] * fine[kf]
    coef = np.polyfit(fine[sel], scaled, 2) if len(scaled) >= 3 else np.zeros(3)
    inflation = max(1.0, params.window / max(stride, 1)) ** 2 / params.noise_correlation_px**2
    var = var_f[kf] * inflation
    if at_edge or coef[0] <= 0 or var <= 0:
        return fr_f[kf], float(fine[kf]), float(bound_std), True, profile
    std = float(np.hypot(np.sqrt(var / coef[0]), systematic))
    best, solved = fr_f[kf], {}

    def energy(m: float) -> float:
        e_m, fr_m, _ = _profile_energy(geo, best, np.array([m]), n, n_group, step_mm)
        solved[float(m)] = fr_m[0]
        return e_m[0] / m

    lo_b, hi_b = fine[max(kf - 1, 0)], fine[min(kf + 1, len(fine) - 1)]
    # m* to a hundredth of its own sigma (the interval's where only bounded): finer moves no thickness beyond it.
    xatol = max(1e-3, 0.01 * min(std, bound_std))
    m_star = float(minimize_scalar(energy, bounds=(lo_b, hi_b), method="bounded", options={"xatol": xatol}).x)
    s_star = solved[m_star] if m_star in solved else _profile_energy(geo, best, np.array([m_star]), n, n_group)[1][0]
    if std >= bound_std:
        return s_star, m_star, float(bound_std), True, profile
    return s_star, m_star, std, False, profile


def _geo_thickness(geo: FrontGeometry, s: F64, n: float, n_group: float) -> F64:
    """Pointwise measured-model thickness on a (strided) grid."""
    a1, a2, u, ok = geo.back(s, True, n_group)
    n1, n2 = unit(geo.rays - n * u), unit(n * u - geo.exit_dir)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, np.abs(dot(a2 - a1, n2) / dot(n1, n2)), np.nan)


def _spread(t_lo: F64, t_0: F64, t_hi: F64, bounded: bool, t_inside: list[F64] | None = None) -> F64:
    """Thickness sigma from the thickness at the two ends of the position's interval.

    Determined position (ends ``m* +- sigma``): the secant ``|T+ - T-| / 2``.
    Bounded only (ends the physical interval): the largest deviation from
    ``T(m*)`` over the interval divided by 1.96, so that the 95 % interval
    holds every possible position; ``t_inside`` are the thicknesses at
    positions inside the interval, since ``T(m)`` need not be monotonic and
    an end can have no path. One end alone where the other has no path.
    """
    dev = np.fmax(np.abs(t_hi - t_0), np.abs(t_lo - t_0))
    if bounded:
        for t_k in t_inside or []:
            dev = np.fmax(dev, np.abs(t_k - t_0))
        return dev / 1.96
    half = 0.5 * np.abs(t_hi - t_lo)
    return np.where(np.isfinite(half), half, dev)


def _profile_thickness_shift(
    geo: FrontGeometry, s: F64, target: float, ends: tuple[float, float], bounded: bool, n: float,
    n_group: float, shape: tuple[int, int], stride: int, inside: list[F64] | None = None,
) -> F64:
    """Thickness sigma of the position from the fronts re-solved at the interval's ends, upsampled to ``shape``.

    The fronts at the two ends are solved with the mean range held there, so
    the shape follows the position as the data want it, not a plain scaling;
    ``inside`` are fronts the profile solved at positions inside the interval.
    """
    fronts = [_profile_energy(geo, s * (m / target), np.array([m]), n, n_group)[1][0] for m in ends]
    t_lo, t_hi = (_geo_thickness(geo, e, n, n_group) for e in fronts)
    t_inside = [_geo_thickness(geo, e, n, n_group) for e in inside or []]
    shift = _spread(t_lo, _geo_thickness(geo, s, n, n_group), t_hi, bounded, t_inside)
    ok = np.isfinite(shift)
    if not ok.any():
        return np.full(shape, np.nan)
    _, (iy, ix) = ndimage.distance_transform_edt(~ok, return_indices=True)
    filled = shift[iy, ix]
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64) / stride
    return np.asarray(ndimage.map_coordinates(filled, [vv, uu], order=1, mode="nearest"), dtype=np.float64)


def _measured_thickness(s: F64, data: SmoothedData, mask: Mask, n: float, n_group: float) -> F64:
    """Pointwise measured-model thickness ``(A2 - A1) . N2 / (N1 . N2)`` at front ranges ``s``."""
    v1 = data.rays
    t, ok = solve_exit_distance(s, v1, data.board1_mm, data.exit_dir, data.path_mm, n_group)
    a1 = s[..., None] * v1
    a2 = data.board1_mm - t[..., None] * data.exit_dir
    u = unit(a2 - a1)
    n1, n2 = unit(v1 - n * u), unit(n * u - data.exit_dir)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = dot(a2 - a1, n2) / dot(n1, n2)
    return np.where(ok & mask & (t > 0), np.abs(out), np.nan)


def position_thickness_sigma(
    s: F64, data: SmoothedData, mask: Mask, n: float, n_group: float, std_mm: float,
    *, ends_mm: tuple[float, float] | None = None, bounded: bool = False, reference_mm: F64 | None = None,
    part_offset_mm: F64 | None = None,
) -> F64:
    """Thickness uncertainty from the position mode's own uncertainty (measured exit).

    The mode scales every range, ``s -> s m / mean(s)``; the measured model's
    thickness at the interval's ends (``mean(s) +- std_mm``, or ``ends_mm``)
    gives the sigma as in :func:`_spread`, about ``reference_mm`` (the
    thickness reported; default the measured model's at ``s``). A part that
    only the joint start places (``part_offset_mm``, :func:`.front_parts.solve_parts`)
    moves by ``sqrt(std_mm^2 + offset^2)`` instead: its offset from the cue
    is the start's extrapolation, not a measurement. Bounded only, every part
    that no neighbour pair links has a position mode of its own, each
    anywhere in ``ends_mm`` (:func:`_bounded_part_spread`).
    """
    sel = mask & np.isfinite(s)
    if not sel.any():
        return np.full(s.shape, np.nan)
    if bounded and ends_mm is not None:
        return _bounded_part_spread(s, data, sel, n, n_group, ends_mm, reference_mm)
    mean = float(np.mean(s[sel]))
    if ends_mm is None:
        if not np.isfinite(std_mm) or std_mm <= 0:
            return np.zeros(s.shape)
        std_px = std_mm if part_offset_mm is None else np.hypot(std_mm, np.nan_to_num(part_offset_mm))
        lo, hi = np.maximum(mean - std_px, 1e-3) / mean, (mean + std_px) / mean
    else:
        lo, hi = ends_mm[0] / mean, ends_mm[1] / mean
    t_lo = _measured_thickness(s * lo, data, mask, n, n_group)
    t_hi = _measured_thickness(s * hi, data, mask, n, n_group)
    t_0 = _measured_thickness(s, data, mask, n, n_group) if reference_mm is None else reference_mm
    return _spread(t_lo, t_0, t_hi, bounded)


def _bounded_part_spread(
    s: F64, data: SmoothedData, mask: Mask, n: float, n_group: float, ends_mm: tuple[float, float],
    reference_mm: F64 | None, steps: int = 9,
) -> F64:
    """Bounded position, per part: ``max_m |T(s m / mean_p(s)) - T_0| / 1.96`` over ``steps`` means in ``ends_mm``.

    The pair energy links 4-neighbours only: without a cue each connected part
    (``mean_p`` its mean range) settles on its own position (docs/solver.md).
    ``T`` is pointwise; the grid holds a ``T(m)`` that is not monotonic and runs
    over the part's own feasible interval (:func:`feasible_range`) joined to
    ``ends_mm``; NaN where no position of the grid gives a physical path.
    """
    labels, n_parts = ndimage.label(mask)
    t_0 = _measured_thickness(s, data, mask, n, n_group) if reference_mm is None else reference_mm
    dev = np.full(s.shape, np.nan)
    b1, v2, path = data.board1_mm, data.exit_dir, data.path_mm
    for part in range(1, n_parts + 1):
        sel = labels == part
        # The part's own physically possible interval, joined to the whole front's.
        lo, hi = _feasible_means(s[sel], data.rays[sel], b1[sel], v2[sel], path[sel], n_group)
        mean = float(np.mean(s[sel]))
        for m in np.linspace(min(lo, ends_mm[0]), max(hi, ends_mm[1]), steps):
            t_m = _measured_thickness(s * (m / mean), data, sel, n, n_group)
            dev = np.where(sel, np.fmax(dev, np.abs(t_m - t_0)), dev)
    return dev / 1.96


def _surfaces(
    s: F64, geo: FrontGeometry, exit_name: ExitName, data: SmoothedData, cf: PlateSolution, n: float, n_group: float,
) -> tuple[F64, F64, F64, F64, F64, Mask, Mask]:
    """Stage 5: A1, A2, normals towards the camera, thickness, measured and refined masks."""
    measured = exit_name == "measured"
    v1 = data.rays
    a1, a2, u, ok = geo.back(s, measured, n_group)
    # A front at zero or negative range is behind the camera: no surface the pixel sees.
    valid = geo.mask & ok & np.isfinite(s) & (s > 0)
    front_normal = unit(v1 - n * u)
    back_normal = unit(n * u - (data.exit_dir if measured else v1))
    front_normal *= np.where(dot(front_normal, v1) > 0, -1.0, 1.0)[..., None]
    back_normal *= np.where(dot(back_normal, v1) > 0, -1.0, 1.0)[..., None]
    refined = valid.copy()
    thickness = thickness_along_normal(a1, front_normal, a2, back_normal, valid) if measured else cf.thickness_mm
    return a1, a2, front_normal, back_normal, thickness, valid & np.isfinite(thickness), refined


def _data_sigma(
    s: F64, data: SmoothedData, lp: LightPaths, sigma_cf: F64, refined: Mask, exit_name: ExitName,
    n: float, n_group: float, params: SolverParams,
) -> F64:
    """The data's part of the thickness uncertainty (closed form, or the measured model at ``s``)."""
    if exit_name != "measured":
        return sigma_cf
    # The thickness is not the plate closed form here: linearise the measured model itself.
    sigma_m = measured_sigma(
        s, data.rays, data.board1_mm, data.exit_dir, data.path_mm, n, n_group, data.separation_mm,
        data.board_normal, var_path_mm2=data.var_mean_path_mm2,
        var_b1_mm2=data.var_b1_mm2 / np.maximum(data.n_indep, 1.0),
        var_b2_mm2=data.var_b2_mm2 / np.maximum(data.n_indep, 1.0), floor_mm=lp.sigma_board_floor_mm,
        refined=refined, window_mask=data.mask, labels=data.labels, window=params.window,
    )
    sigma_m = np.hypot(sigma_m, _window_model_sigma(s, data, lp, n, n_group, params))
    return np.where(np.isfinite(sigma_m), sigma_m, sigma_cf)


def _window_model_sigma(
    s: F64, data: SmoothedData, lp: LightPaths, n: float, n_group: float, params: SolverParams
) -> F64:
    """What the debiased window means' quadratic model leaves in the thickness, ``|T_3 - T_2|`` at ``s``.

    ``T_k`` is the pointwise measured-model thickness from the data debiased
    to degree ``k`` (:func:`.smoothing.debiased_data`). Where both windows are
    whole the two agree (the cubic means vanish); where the mask cuts them the
    quadratic fit extrapolates a strongly curved lens's cubic part into the mean.
    """
    if not (params.debias_window and params.window > 1):
        return np.zeros(s.shape)
    cubic = debiased_data(data, lp, params, degree=3)
    t_2 = _measured_thickness(s, data, data.mask, n, n_group)
    t_3 = _measured_thickness(s, cubic, data.mask, n, n_group)
    return np.nan_to_num(np.abs(t_3 - t_2), nan=0.0)


def not_determined_reason(std_mm: float, moved_mm: float, solver_note: str = "") -> str:
    """Why a thickness is not determined (the position moves it) and what would fix it, for the user."""
    return (
        f"the exit direction is measured (wedge or lens) and nothing fixes the object's distance along the "
        f"rays (+-{std_mm:.0f} mm), which moves the thickness by {moved_mm:.2f} mm (1 sigma){solver_note}; put a "
        "mount in view, give a measured front distance (--front-distance-mm) or stick front-surface markers on "
        "the glass"
    )


def _determination(
    front: _Front, cue: PositionCue, exit_name: ExitName, pos_sigma: F64, valid: Mask, params: SolverParams,
) -> tuple[str, bool, float, bool, str]:
    """Position source, position determined, its std; thickness determined and why not."""
    std = front.position_std_mm
    if cue.external:
        source, determined = cue.source, True
    elif exit_name == "measured" and cue.source == "data" and not front.bounded and std < params.position_tol_mm:
        source, determined = "data", True
    else:
        source, determined = "undetermined", False
    if not determined and not (exit_name == "measured" and np.isfinite(std)):
        std = float("nan")
    shift = pos_sigma[valid & np.isfinite(pos_sigma)]
    moved = float(np.median(shift)) if shift.size else 0.0
    lost = int((valid & ~np.isfinite(pos_sigma)).sum())
    if exit_name == "measured" and (moved > params.thickness_tol_mm or lost > 0.5 * max(int(valid.sum()), 1)):
        return source, determined, std, False, not_determined_reason(std, moved)
    if exit_name == "measured" and cue.needs_settled_front and not front.converged:
        return source, determined, std, False, (
            "the front surface did not settle under the markers' ranges (a curved front held at a few points); "
            "give a measured front distance (--front-distance-mm) or spread more markers over the glass"
        )
    return source, determined, std, True, ""


def solve_default(
    lp: LightPaths, n: float, n_group: float, params: SolverParams, smoothed: SmoothedData | None = None
) -> Reconstruction:
    """Reconstruct with the default solver (module docstring, docs/solver.md).

    Parameters
    ----------
    lp : LightPaths
        Per-pixel data.
    n, n_group : float
        Phase and group index.
    params : SolverParams
        Weights and modes.
    smoothed : SmoothedData, optional
        Stage 1 already computed on ``lp`` with the same indices and params
        (``reconstruct.exit_model``); None computes it.

    Returns
    -------
    Reconstruction
    """
    t_start = time.perf_counter()
    data = smooth_data(lp, n, n_group, params) if smoothed is None else smoothed
    if data.mask.shape != lp.shape:
        raise GlassgaugeError(f"smoothed: expected stage 1 of shape {lp.shape}, got {data.mask.shape}")
    exit_name, data = choose_exit_model(data, lp, params)
    cf, sigma_cf = _plate_start(data, lp, n, n_group)
    mask = data.mask & cf.feasible if exit_name == "parallel" else data.mask.copy()
    if not mask.any():
        raise GlassgaugeError(empty_mask_reason(int(lp.valid.sum()), bool(data.mask.any()), params))
    timings = {"smooth_s": time.perf_counter() - t_start}
    cue = choose_cue(lp, mask, params)
    geo = FrontGeometry(data.rays, data.board1_mm, data.exit_dir, data.path_mm, cf, mask)
    if exit_name == "parallel":
        front = _parallel_front(data, cf, mask, cue)
    else:
        front = _measured_front(data, cf, geo, cue, n, n_group, params)
    timings["surfaces_s"] = time.perf_counter() - t_start
    a1, a2, n1, n2, thickness, valid, refined = _surfaces(front.s, geo, exit_name, data, cf, n, n_group)
    sigma = _data_sigma(front.s, data, lp, sigma_cf, refined, exit_name, n, n_group, params)
    pos_sigma = np.zeros(sigma.shape)
    if exit_name == "measured":
        pos_sigma = position_thickness_sigma(
            front.s, data, valid, n, n_group, front.position_std_mm, ends_mm=front.range_mm, bounded=front.bounded,
            part_offset_mm=front.part_offset_mm,
        )
        if front.thickness_shift_mm is not None:
            # The larger of the re-solved (coarse) and the scaled (full grid) shift.
            pos_sigma = np.fmax(pos_sigma, np.where(valid, front.thickness_shift_mm, np.nan))
        sigma = np.sqrt(sigma**2 + np.nan_to_num(pos_sigma, nan=0.0) ** 2)
    source, determined, std, t_det, why = _determination(front, cue, exit_name, pos_sigma, valid, params)
    msg = [f"default solver: {exit_name} exit direction, {front.iterations} iteration(s), position {source}"]
    if not front.converged:
        msg.append(f"front did not settle (last step > {settle_tol_mm(params):g} mm) in {params.iterations} iterations")
    if not t_det:
        msg.append(f"thickness not determined: {why}")
    timings["total_s"] = time.perf_counter() - t_start
    return Reconstruction(
        front_mm=a1, back_mm=a2, front_normal=n1, back_normal=n2, thickness_mm=thickness, uncertainty_mm=sigma,
        valid=valid, n=float(n), n_group=float(n_group), n_std=0.0, position_determined=determined,
        position_source=source, position_std_mm=float(std), converged=front.converged, message="; ".join(msg),
        solver="default", iterations=front.iterations,
        extra={
            "exit_mode": exit_name, "exit_deviation_stat": data.exit_stat,
            "exit_deviation_median_rad": data.exit_median_rad, "position_mode_curvature": front.mode_curvature,
            "position_start_spread_mm": front.start_spread_mm, "position_bounded_only": front.bounded,
            "position_thickness_sigma_median_mm": float(np.nanmedian(pos_sigma[valid])) if valid.any() else 0.0,
            "timings": timings,
        },
        thickness_determined=t_det, not_determined_reason=why,
    )
