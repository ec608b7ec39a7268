"""Reconstruction: light paths, front and back surfaces, thickness with uncertainty.

Entry point :func:`reconstruct` takes :class:`LightPaths` (from
:func:`compute_light_paths` or :func:`light_paths_from_capture`), the
material's refractive indices and :class:`SolverParams`, and returns a
:class:`Reconstruction`. The physics is in ``docs/physics.md``
sections 3, 4 and 6; the solvers' energies and weights are in
``docs/solver.md``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike

from glassgauge.capture import Material
from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct.closed_form import (
    PlateSolution,
    plate_closed_form,
    plate_closed_form_from_offsets,
)
from glassgauge.reconstruct.depth import depth_stack_to_path, prepare_depth
from glassgauge.reconstruct.fill import (
    FillDecision,
    FilledPaths,
    FillParams,
    choose_fill,
    fill_light_paths,
    fill_sigma,
    fill_targets,
    holes_across_regions,
)
from glassgauge.reconstruct.holes import find_holes, glare_mask, white_ir
from glassgauge.reconstruct.index import IndexChoice, IndexEstimate, choose_indices, estimate_index, index_term
from glassgauge.reconstruct.paths import (
    LightPaths,
    compute_light_paths,
    detect_markers,
    detect_mount,
    fit_exit_lines,
    light_paths_from_capture,
    solve_exit_distance,
    solve_front_distance,
    solve_segment,
)
from glassgauge.reconstruct.result import ExitName, Reconstruction, SolverParams
from glassgauge.reconstruct.smoothing import SmoothedData, exit_is_measured, smooth_data
from glassgauge.reconstruct.solver_default import solve_default
from glassgauge.reconstruct.solver_paper import solve_paper

__all__ = [
    "FillDecision",
    "FillParams",
    "FilledPaths",
    "IndexChoice",
    "IndexEstimate",
    "LightPaths",
    "Material",
    "PlateSolution",
    "Reconstruction",
    "SolverParams",
    "choose_fill",
    "choose_indices",
    "compute_light_paths",
    "depth_stack_to_path",
    "detect_markers",
    "detect_mount",
    "estimate_index",
    "exit_model",
    "fill_light_paths",
    "fill_sigma",
    "fill_targets",
    "find_holes",
    "fit_exit_lines",
    "glare_mask",
    "holes_across_regions",
    "index_term",
    "light_paths_from_capture",
    "plate_closed_form",
    "plate_closed_form_from_offsets",
    "prepare_depth",
    "reconstruct",
    "solve_default",
    "solve_exit_distance",
    "solve_front_distance",
    "solve_paper",
    "solve_segment",
    "white_ir",
]


def _resolve_indices(material: Material | None) -> tuple[float | None, float | None]:
    if material is None:
        return None, None
    n = getattr(material, "n", None)
    n_g = getattr(material, "n_group", None)
    for name, value in (("material.n", n), ("material.n_group", n_g)):
        if value is not None and not (np.isfinite(value) and value > 1.0):
            raise GlassgaugeError(f"{name}: expected a refractive index > 1, got {value!r}")
    # docs/physics.md section 2: one index given stands for both.
    if n is None:
        n = n_g
    if n_g is None:
        n_g = n
    return n, n_g


def _crop(lp: LightPaths, margin: int) -> tuple[LightPaths, tuple[slice, slice]]:
    """The light paths inside the bounding box of the object and mount pixels, plus a margin."""
    used = lp.valid if lp.mount is None else (lp.valid | lp.mount)
    if lp.markers is not None:
        used = used | lp.markers
    rows = np.flatnonzero(used.any(axis=1))
    cols = np.flatnonzero(used.any(axis=0))
    h, w = lp.shape
    if len(rows) == 0:
        return lp, (slice(0, h), slice(0, w))
    win = (
        slice(max(int(rows[0]) - margin, 0), min(int(rows[-1]) + margin + 1, h)),
        slice(max(int(cols[0]) - margin, 0), min(int(cols[-1]) + margin + 1, w)),
    )
    if win == (slice(0, h), slice(0, w)):
        return lp, win
    cropped = replace(
        lp,
        rays=lp.rays[win],
        board_mm=lp.board_mm[:, win[0], win[1]],
        board1_mm=lp.board1_mm[win],
        exit_dir=lp.exit_dir[win],
        path_mm=lp.path_mm[win],
        sigma_path_mm=lp.sigma_path_mm[win],
        sigma_board_mm=lp.sigma_board_mm[:, win[0], win[1]],
        valid=lp.valid[win],
        mount=None if lp.mount is None else lp.mount[win],
        markers=None if lp.markers is None else lp.markers[win],
    )
    return cropped, win


def _uncrop(rec: Reconstruction, win: tuple[slice, slice], shape: tuple[int, int]) -> Reconstruction:
    """Place a reconstruction of a crop back into the full image (NaN / False outside)."""
    if rec.valid.shape == shape:
        return rec

    def full(a: np.ndarray, fill: float | bool) -> np.ndarray:
        out = np.full(shape + a.shape[2:], fill, dtype=a.dtype)
        out[win] = a
        return out

    return replace(
        rec,
        front_mm=full(rec.front_mm, np.nan),
        back_mm=full(rec.back_mm, np.nan),
        front_normal=full(rec.front_normal, np.nan),
        back_normal=full(rec.back_normal, np.nan),
        thickness_mm=full(rec.thickness_mm, np.nan),
        uncertainty_mm=full(rec.uncertainty_mm, np.nan),
        valid=full(rec.valid, False),
    )


def exit_model(
    light_paths: LightPaths, material: Material | None, params: SolverParams | None = None
) -> tuple[ExitName, SmoothedData] | None:
    """The default solver's exit model for these light paths (its stage 2) without solving.

    What :func:`reconstruct` would put in ``extra["exit_mode"]``, at the cost
    of the window means only; they come back too, for ``reconstruct(...,
    smoothed=...)`` of the same light paths, so that a solve that follows
    does not repeat them. None where the model cannot be told beforehand: no
    index given (estimated in the solve) or the paper solver.
    """
    params = SolverParams() if params is None else params
    n, n_g = _resolve_indices(material)
    if n is None or n_g is None or params.solver == "paper":
        return None
    cropped, _ = _crop(light_paths, margin=_crop_margin(params))
    data = smooth_data(cropped, n, n_g, params)
    return ("measured" if exit_is_measured(data, params) else "parallel"), data


def _crop_margin(params: SolverParams) -> int:
    return params.window + params.hole_margin_px + 2


def reconstruct(
    light_paths: LightPaths,
    material: Material | None,
    params: SolverParams | None = None,
    *,
    known_thickness_mm: float | None = None,
    known_region: ArrayLike | None = None,
    smoothed: SmoothedData | None = None,
) -> Reconstruction:
    """Front and back surfaces and the thickness map of a transparent object.

    Parameters
    ----------
    light_paths : LightPaths
        Per-pixel data (``V1``, ``B1``, ``V2``, ``D`` and uncertainties).
    material : Material or None
        Refractive indices; when neither is given the group index is
        estimated from ``known_region`` of thickness ``known_thickness_mm``
        (:func:`estimate_index`) and ``n = n_g - params.index_dispersion``.
    params : SolverParams, optional
        Solver and weights; default ``SolverParams()``.
    known_thickness_mm : float, optional
        Thickness of ``known_region``, mm (only for index estimation).
    known_region : array_like of bool, shape (H, W), optional
        Pixels of known thickness.
    smoothed : SmoothedData, optional
        The default solver's stage 1 on these light paths, from
        :func:`exit_model` with the same material and params (not recomputed).

    Returns
    -------
    Reconstruction
        ``n_std > 0`` when the index was estimated.

    Raises
    ------
    GlassgaugeError
        On an index <= 1, on a missing index without a known-thickness region,
        or when no pixel has a physical light path.
    """
    if not isinstance(light_paths, LightPaths):
        raise GlassgaugeError(
            f"light_paths: expected a LightPaths (compute_light_paths), got {type(light_paths).__name__}"
        )
    params = SolverParams() if params is None else params
    n, n_g = _resolve_indices(material)
    n_std = 0.0
    estimate: IndexEstimate | None = None
    cropped, window = _crop(light_paths, margin=_crop_margin(params))
    if n is None or n_g is None:
        if known_thickness_mm is None or known_region is None:
            raise GlassgaugeError(
                "material: no refractive index given; pass material.n / material.n_group, or "
                "known_thickness_mm and known_region to estimate it (the data of a plane-parallel "
                "plate fix only the product of thickness and index)"
            )
        region = np.asarray(known_region, dtype=bool)
        if region.shape != light_paths.shape:
            raise GlassgaugeError(f"known_region: expected shape {light_paths.shape}, got {region.shape}")
        estimate = estimate_index(
            cropped, known_thickness_mm, region[window], window=params.window,
            dispersion=params.index_dispersion, noise_correlation_px=params.noise_correlation_px,
            params=params,
        )
        n, n_g, n_std = estimate.n, estimate.n_group, estimate.n_group_std
    if params.solver == "paper":
        result = solve_paper(cropped, n, n_g, params)
    else:
        result = solve_default(cropped, n, n_g, params, smoothed if estimate is None else None)
    result = _uncrop(result, window, light_paths.shape)
    if estimate is not None:
        result = replace(result, n_std=float(n_std), extra={**result.extra, "index_estimate": estimate})
    return result
