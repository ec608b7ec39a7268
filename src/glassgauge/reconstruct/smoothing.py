"""Stages 1-2 of the default solver: clean mask, window means, exit model.

Regularise the linear quantities (docs/physics.md section 4: the closed form's
inputs are averaged, not its outputs): offset vector ``o = B1 - (B1.V1) V1``,
excess path ``E = D - B1.V1``, board range ``p = B1.V1`` and exit deviation
``V2 - V1`` are averaged over a window inside edge-separated regions. The
exit model is ``parallel`` (``V2 = V1``) unless ``V2 - V1`` is significant
against its noise; the measured model debiases the window means.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import F64, Mask, dot, fit_plane, unit
from glassgauge.reconstruct.closed_form import plate_closed_form_from_offsets
from glassgauge.reconstruct.filters import debiased_box_mean, edge_regions, masked_box_mean, window_chi2
from glassgauge.reconstruct.masking import clean_mask, clip_excess, wall_rings
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import ExitName, SolverParams

__all__ = ["SmoothedData", "choose_exit_model", "debiased_data", "smooth_data"]


@dataclass(frozen=True, eq=False)
class SmoothedData:
    """Window-averaged per-pixel data and their variances (stage 1)."""

    rays: F64
    mask: Mask
    labels: NDArray[np.int64]
    board_normal: F64
    offset_mm: F64
    excess_mm: F64
    board_range_mm: F64
    exit_dir: F64
    var_path_mm2: F64
    var_b1_mm2: F64
    var_b2_mm2: F64
    count: F64
    n_indep: F64
    chi2_path: F64
    separation_mm: F64
    exit_stat: float
    exit_median_rad: float

    @property
    def board1_mm(self) -> F64:
        """Smoothed ``B1 = p V1 + o``."""
        return self.board_range_mm[..., None] * self.rays + self.offset_mm

    @property
    def path_mm(self) -> F64:
        """Smoothed ``D = E + p``."""
        return self.excess_mm + self.board_range_mm

    @property
    def var_mean_path_mm2(self) -> F64:
        """Variance of the window-mean ``D`` (scaled by the scatter's Birge ratio)."""
        return self.chi2_path * self.var_path_mm2 / np.maximum(self.count, 1.0)


def _clean(lp: LightPaths, n: float, n_group: float, params: SolverParams) -> tuple[Mask, NDArray[np.int64], F64]:
    """Cleaned mask, edge-separated region labels and the board plane's normal."""
    if int(lp.valid.sum()) < 3:
        raise GlassgaugeError(
            f"light_paths.valid: {int(lp.valid.sum())} pixel(s) seen through the object; the reconstruction "
            "needs at least 3 (is the object in view, and does the board decode through it?)"
        )
    v1, b1 = lp.rays, lp.board1_mm
    p = dot(b1, v1)
    e = lp.path_mm - p
    offset = b1 - p[..., None] * v1
    raw = plate_closed_form_from_offsets(v1, offset, e, n, n_group)
    mask = clean_mask(lp.valid.copy(), raw.thickness_mm, e, lp.path_mm, params, measured=lp.valid)
    if params.window > 1:
        labels = edge_regions(raw.thickness_mm, mask, jump=params.edge_jump_mm)
        # A step's wall mixes the returns of both sides into the pixels beside it.
        wall = wall_rings(np.stack([e, raw.thickness_mm], axis=-1), mask, labels, params)
        if wall.any():
            mask &= ~wall
            labels = np.where(mask, labels, 0)
    else:
        labels = mask.astype(np.int64)
    board_normal, _, _ = fit_plane(b1[lp.valid])
    # Expected variance of one pixel's excess path: depth noise plus the in-plane board noise along the ray.
    cos2_b = dot(v1, np.broadcast_to(board_normal, v1.shape)) ** 2
    var_e = lp.sigma_path_mm**2 + lp.sigma_board_mm[0] ** 2 * (1.0 - cos2_b)
    if params.window > 1 and params.clip_sigma > 0:
        mask = clip_excess(e, var_e, mask, params.window, labels, params.clip_sigma)
    return mask, labels, board_normal


def smooth_data(lp: LightPaths, n: float, n_group: float, params: SolverParams) -> SmoothedData:
    """Stage 1: clean mask and window means of the linear quantities (module docstring)."""
    v1, b1 = lp.rays, lp.board1_mm
    mask, labels, board_normal = _clean(lp, n, n_group, params)
    p = dot(b1, v1)
    e = lp.path_mm - p
    k_last = lp.board_mm.shape[0] - 1
    parts = [
        b1 - p[..., None] * v1, e[..., None], p[..., None], lp.exit_dir - v1, (lp.sigma_path_mm**2)[..., None],
        (lp.sigma_board_mm[0] ** 2)[..., None], (lp.sigma_board_mm[k_last] ** 2)[..., None],
    ]
    sm, count = masked_box_mean(np.concatenate(parts, axis=-1), mask, params.window, labels=labels)
    sep = np.linalg.norm(lp.board_mm[k_last] - b1, axis=-1)
    n_indep = count / params.noise_correlation_px**2
    v2_s = unit(v1 + sm[..., 5:8])
    # Is the exit direction measurably different from the ray (wedge, lens)?
    dev = np.linalg.norm(v2_s - v1, axis=-1)
    var_dir = (sm[..., 9] + sm[..., 10]) / np.maximum(sep, 1e-9) ** 2 / np.maximum(n_indep, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(mask, dev**2 / (2.0 * var_dir), np.nan)
    # Median / ln 2 is the mean of the null's Exp(1) statistic, robust to a filled hole's board points.
    stat = float(np.nanmedian(ratio)) / np.log(2.0) if (~np.isnan(ratio)).any() else float("nan")
    cos2_b = dot(v1, np.broadcast_to(board_normal, v1.shape)) ** 2
    var_e = lp.sigma_path_mm**2 + lp.sigma_board_mm[0] ** 2 * (1.0 - cos2_b)
    chi_d = np.ones(mask.shape)
    if params.scatter_inflation and params.window > 1:
        # Scatter of E about its local plane beyond the stated noise (Birge ratio, at least 1).
        chi_d = np.maximum(np.nan_to_num(window_chi2(e, var_e, mask, params.window, labels=labels), nan=1.0), 1.0)
    return SmoothedData(
        rays=v1, mask=mask, labels=labels, board_normal=board_normal, offset_mm=sm[..., 0:3],
        excess_mm=sm[..., 3], board_range_mm=sm[..., 4], exit_dir=v2_s, var_path_mm2=sm[..., 8],
        var_b1_mm2=sm[..., 9], var_b2_mm2=sm[..., 10], count=count, n_indep=n_indep, chi2_path=chi_d,
        separation_mm=sep, exit_stat=stat, exit_median_rad=float(np.median(dev[mask])) if mask.any() else 0.0,
    )


def exit_is_measured(data: SmoothedData, params: SolverParams) -> bool:
    """Stage 2's decision: does the exit direction differ measurably from the ray (wedge, lens)?"""
    if params.exit_direction == "auto":
        return bool(data.exit_median_rad > 1e-7 and data.exit_stat > 4.0)
    return params.exit_direction == "measured"


def choose_exit_model(data: SmoothedData, lp: LightPaths, params: SolverParams) -> tuple[ExitName, SmoothedData]:
    """Stage 2: ``parallel`` or ``measured`` exit; the measured model gets debiased window means."""
    if not exit_is_measured(data, params):
        return "parallel", data
    if not (params.debias_window and params.window > 1):
        return "measured", data
    # The measured model needs D, B1 and V2 consistent with the pixel's ray:
    # remove the window mean's bias from the data's gradient and curvature.
    return "measured", debiased_data(data, lp, params)


def debiased_data(data: SmoothedData, lp: LightPaths, params: SolverParams, degree: int = 2) -> SmoothedData:
    """The measured model's window means of ``o``, ``E``, ``p``, ``V2 - V1``, debiased to ``degree``.

    :func:`~glassgauge.reconstruct.filters.debiased_box_mean` over ``data``'s
    mask and regions; ``degree`` 2 is the solver's data, 3 the same with the
    cubic part of the wide fit removed as well (what a cut window's mean
    extrapolates wrongly on a strongly curved lens).
    """
    v1, b1 = lp.rays, lp.board1_mm
    p = dot(b1, v1)
    stack = np.concatenate([b1 - p[..., None] * v1, (lp.path_mm - p)[..., None], p[..., None], lp.exit_dir - v1], -1)
    sm, count = debiased_box_mean(stack, data.mask, params.window, labels=data.labels, degree=degree)
    return _replace_smoothed(data, sm, count, params)


def _replace_smoothed(data: SmoothedData, sm: F64, count: F64, params: SolverParams) -> SmoothedData:
    return replace(
        data, offset_mm=sm[..., 0:3], excess_mm=sm[..., 3], board_range_mm=sm[..., 4],
        exit_dir=unit(data.rays + sm[..., 5:8]), count=count, n_indep=count / params.noise_correlation_px**2,
    )
