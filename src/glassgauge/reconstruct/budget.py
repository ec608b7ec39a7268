"""Uncertainty budget of a thickness measurement, in the manner of the GUM (JCGM 100:2008).

Each input quantity's standard uncertainty ``u(x_i)`` enters the thickness
through its sensitivity coefficient ``c_i = dT/dx_i``; the contribution is
``|c_i| u(x_i)`` and, for uncorrelated inputs, the combined standard
uncertainty is the root sum of squares. The sensitivities come from the plate
closed form (physics.md section 4) at the measured pixels, by central
differences: ``dT/dE`` for every error of the path relative to the board
(depth noise, drift, wiggling, a depth curve's residual) and ``dT/d delta`` for
the lateral offset of the exit ray (decoding, board calibration, an exit
direction tilted by a board-plane offset over the exit distance ``t``).

Terms (thickness mm, median over the measured pixels):

- ``depth_noise`` and ``decoding``: the solver's own uncertainty (it averages
  the pixels of its window) split in the ratio of ``(c_E u_D)^2`` to
  ``(c_delta u_B)^2``;
- ``position``: the board calibration's common in-plane error (does not
  average down);
- ``drift``, ``stage``, ``amplitude``, ``depth_curve``: what is left of each sensor
  systematic after :func:`glassgauge.reconstruct.corrections.correct_capture`
  (the error itself where its correction was off); an applied depth curve's
  as its error in the excess ``E``, whose two paths share it over the
  curve's correlation length (``sigma_c sqrt(2 (1 - rho(E)))``);
- ``multipath``: after the board-glass multipath fit
  (:mod:`glassgauge.reconstruct.multipath`), the strength's standard
  uncertainty times the RMS of ``G(t_1)`` and the fit's misfit beyond the
  noise (from its residuals) and the gap's own uncertainty; without a
  correction the fitted error itself; with the position not determined the
  range left by the profile over the gap
  (:mod:`glassgauge.reconstruct.multipath_profile`), or, where not even that
  was fitted, the disagreement of the excess path between the board positions;
- ``wiggle_uncalibrated``: when no depth curve was applied, ``c_E * slope * E``
  with the slope the pipeline passes (a stated prior, the reference boards'
  detected slope, or their detection limit over sqrt(3):
  :mod:`glassgauge.reconstruct.wiggle`); 0 with a curve.

:func:`systematic_map` is the per-pixel root sum of squares of the systematic
terms that the solver's uncertainty does not hold; the pipeline adds it in
quadrature so that coverage stays honest before correction too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from glassgauge.reconstruct.closed_form import plate_closed_form_from_offsets
from glassgauge.reconstruct.corrections import CorrectionReport
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import Reconstruction

__all__ = ["SYSTEMATIC_TERMS", "sensitivities", "systematic_map", "systematic_total", "uncertainty_budget"]

F64 = NDArray[np.float64]

#: Budget terms that the per-pixel solver uncertainty does not contain.
SYSTEMATIC_TERMS = ("drift", "stage", "amplitude", "depth_curve", "wiggle_uncalibrated", "multipath")


def sensitivities(
    paths: LightPaths, valid: NDArray[np.bool_], n: float, n_group: float, thickness_mm: F64 | None = None,
) -> tuple[float, float, float]:
    """Median ``|dT/dE|``, ``|dT/d delta|`` and excess path ``E`` over ``valid`` (plate closed form).

    Where the plate closed form has no root (a lens or wedge whose offset
    and excess no plate explains) and ``thickness_mm`` is given, the
    fixed-angle secants ``T / E`` and ``T / |delta|`` stand in: at fixed
    angles the path through the glass and the ray's offset are both linear
    in the thickness, so these are the sensitivities of a model whose angles
    come from measured directions (a term is never dropped as NaN).

    Parameters
    ----------
    paths : LightPaths
    valid : ndarray of bool, shape (H, W)
    n, n_group : float
        Phase and group index.
    thickness_mm : ndarray, shape (H, W), optional
        The reconstruction's thickness, for the secants.
    """
    v1 = np.asarray(paths.rays)[valid]
    b1 = np.asarray(paths.board1_mm)[valid]
    proj = np.einsum("...i,...i->...", b1, v1)
    o = b1 - proj[..., None] * v1
    e_mm = np.asarray(paths.path_mm)[valid] - proj
    if e_mm.size == 0:
        return math.nan, math.nan, math.nan
    h = 0.05

    rays = v1[:, None, :]

    def t_of(oo: F64, ee: F64) -> F64:
        sol = plate_closed_form_from_offsets(rays, oo[:, None, :], ee[:, None], n, n_group)
        return np.asarray(sol.thickness_mm[:, 0])

    c_e = (t_of(o, e_mm + h) - t_of(o, e_mm - h)) / (2 * h)
    norm = np.linalg.norm(o, axis=-1, keepdims=True)
    unit = np.where(norm > 1e-9, o / np.maximum(norm, 1e-9), 0.0)
    c_d = (t_of(o + h * unit, e_mm) - t_of(o - h * unit, e_mm)) / (2 * h)
    if thickness_mm is not None:
        t_rec = np.abs(np.asarray(thickness_mm, dtype=np.float64)[valid])
        with np.errstate(invalid="ignore", divide="ignore"):
            # An offset below 0.5 mm has no secant worth the name (normal incidence: no lateral sensitivity).
            sec_e = np.where(e_mm > 0, t_rec / e_mm, np.nan)
            sec_d = np.where(norm[:, 0] > 0.5, t_rec / norm[:, 0], 0.0)
        no_root = ~(np.isfinite(c_e) & np.isfinite(c_d))
        c_e, c_d = np.where(no_root, sec_e, c_e), np.where(no_root, sec_d, c_d)
    ok = np.isfinite(c_e) & np.isfinite(c_d)
    if not ok.any():
        return math.nan, math.nan, float(np.nanmedian(e_mm))
    return float(np.median(np.abs(c_e[ok]))), float(np.median(np.abs(c_d[ok]))), float(np.median(e_mm[ok]))


def uncertainty_budget(
    paths: LightPaths,
    rec: Reconstruction,
    report: CorrectionReport | None,
    *,
    wiggle_slope_prior: float = 0.0,
) -> dict[str, float]:
    """Thickness-uncertainty contributions, term -> mm (module docstring).

    Parameters
    ----------
    paths : LightPaths
        The light paths the solver used.
    rec : Reconstruction
        Its result (``thickness_mm``, ``uncertainty_mm``, ``valid``, ``n``,
        ``n_group``, ``back_mm``).
    report : CorrectionReport or None
        What the sensor corrections left (``residual_path_mm``, ``stage_sigma_mm``).
    wiggle_slope_prior : float
        Standard uncertainty of the wiggling slope ``dw/dd`` when no depth curve
        was applied (dimensionless; 0: none stated).

    Returns
    -------
    dict
        ``depth_noise``, ``decoding``, ``position``, ``drift``, ``stage``,
        ``amplitude``, ``depth_curve``, ``wiggle_uncalibrated``, ``multipath`` and ``combined`` (root sum of
        squares), mm; NaN where nothing was measured.
    """
    valid = np.asarray(rec.valid, dtype=bool) & np.isfinite(np.asarray(rec.thickness_mm))
    names = ("depth_noise", "decoding", "position", *SYSTEMATIC_TERMS, "combined")
    if not valid.any():
        return dict.fromkeys(names, math.nan)
    c_e, c_d, excess = sensitivities(paths, valid, float(rec.n), float(rec.n_group), np.asarray(rec.thickness_mm))
    u_solver = float(np.median(np.asarray(rec.uncertainty_mm)[valid]))
    sd = np.asarray(paths.sigma_path_mm)[valid]
    sb = np.asarray(paths.sigma_board_mm)[0][valid]
    var_d = (c_e * float(np.median(sd[np.isfinite(sd)]))) ** 2 if np.isfinite(sd).any() else 0.0
    var_b = (c_d * float(np.median(sb[np.isfinite(sb)]))) ** 2 if np.isfinite(sb).any() else 0.0
    share = var_d / (var_d + var_b) if var_d + var_b > 0 else 1.0
    out = {
        "depth_noise": u_solver * math.sqrt(share),
        "decoding": u_solver * math.sqrt(1.0 - share),
        "position": c_d * float(paths.sigma_board_floor_mm),
    }
    resid = {} if report is None else dict(report.residual_path_mm)
    # Position 1's own errors are read by an applied multipath fit too (CorrectionReport.first_position_gain).
    gain = 1.0 if report is None else float(report.first_position_gain)
    out["drift"] = c_e * gain * resid.get("drift", 0.0)
    curve_mm = _curve_excess_sigma_mm(paths, valid, excess, report, resid.get("depth_curve", 0.0))
    out["depth_curve"] = c_e * gain * curve_mm
    out["multipath"] = c_e * resid.get("multipath", 0.0)
    out["amplitude"] = c_e * resid.get("amplitude", 0.0)
    # A board-plane offset u tilts V2 by about u sin(alpha) / separation; over the exit distance t it
    # moves the exit ray sideways.
    stage = resid.get("stage", 0.0)
    if stage > 0:
        b1, b2 = np.asarray(paths.board1_mm)[valid], np.asarray(paths.board_mm)[-1][valid]
        sep = float(np.median(np.linalg.norm(b2 - b1, axis=-1)))
        back = np.asarray(rec.back_mm)[valid]
        t_exit = np.linalg.norm(b1 - back, axis=-1)
        t_med = float(np.nanmedian(t_exit)) if np.isfinite(t_exit).any() else sep
        v = np.asarray(paths.rays)[valid]
        sin_a = float(np.median(np.linalg.norm(v - np.array([0.0, 0.0, 1.0]), axis=-1)))
        out["stage"] = c_d * stage * max(sin_a, 0.05) * t_med / max(sep, 1e-6)
    else:
        out["stage"] = 0.0
    applied_curve = report is not None and bool(report.applied.get("depth_curve"))
    out["wiggle_uncalibrated"] = 0.0 if applied_curve else c_e * wiggle_slope_prior * abs(excess)
    out["combined"] = math.sqrt(sum(out[k] ** 2 for k in ("depth_noise", "decoding", "position", *SYSTEMATIC_TERMS)))
    return {k: float(out[k]) for k in names}


def _curve_excess_sigma_mm(
    paths: LightPaths, valid: NDArray[np.bool_], excess: float, report: CorrectionReport | None, stated: float
) -> float:
    """The applied depth curve's error in the excess ``E = D - D_ref``, at one pixel, mm.

    The object's and the reference's paths are ``E`` apart and share the
    curve's error as far as its correlation length reaches
    (:meth:`DepthCurve.combination_sigma_mm`: ``sigma_c sqrt(2 (1 - rho(E)))``;
    ``sqrt(2) sigma_c`` where the length is not known). ``stated`` (the
    report's residual) stands in where no curve object is at hand.
    """
    curve = None if report is None else report.depth_curve
    path = np.asarray(paths.path_mm)[valid]
    if curve is None or not (math.isfinite(excess) and np.isfinite(path).any()):
        return stated
    d = float(np.nanmedian(path))
    return curve.combination_sigma_mm([(1.0, np.array([d])), (-1.0, np.array([d - abs(excess)]))], np.ones(1))


def systematic_total(budget: Mapping[str, float], names: tuple[str, ...] = SYSTEMATIC_TERMS) -> float:
    """Root sum of squares of the budget's terms ``names`` (absent or NaN ones count 0), mm."""
    values = [float(budget.get(k, 0.0)) for k in names]
    return math.sqrt(sum(v * v for v in values if math.isfinite(v)))


def systematic_map(budget: dict[str, float], valid: NDArray[np.bool_]) -> F64:
    """Root sum of squares of the systematic terms, on ``valid`` (NaN elsewhere), mm."""
    return np.where(valid, systematic_total(budget), np.nan)
