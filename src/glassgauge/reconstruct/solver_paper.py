"""The paper's solver: back-surface normal consistency with L-BFGS (eq. 4 and 9).

Unknown per pixel: ``t = |A2B1|``. With the corrected eq. 7 the front range
``s(t)`` follows, ``A1 = s V1``, ``A2 = B1 - t V2``, ``u = normalize(A2 - A1)``
and the back Snell normal ``SN = normalize(n u - V2)`` (eq. 2, sign aside).
The geometric normal ``N`` is the normalised cross product of the forward
differences of the ``A2`` map (eq. 3). Our reading of eq. 9 takes ``d_i`` as
the unknown back-surface depth ``t_i`` (the paper: "|A2B1| corresponds to the
depth data of the rear surface"), so the energy is::

    J(t) = sum_i |SN_i - N_i|^2 + lambda sum_i sum_{i' in N4(i)} (t_i - t_i')^2

with both normals oriented towards the camera. It is minimised with L-BFGS
(torch, analytic gradients by automatic differentiation) from a constant
start, on the raw data (the paper does not regularise ``B1``, ``B2``).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import dot, fit_plane, unit
from glassgauge.reconstruct.closed_form import plate_closed_form
from glassgauge.reconstruct.front import FrontGeometry
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import Reconstruction, SolverParams
from glassgauge.reconstruct.smoothing import choose_exit_model, smooth_data
from glassgauge.reconstruct.solver_default import feasible_range, not_determined_reason, position_thickness_sigma
from glassgauge.reconstruct.surfaces import thickness_along_normal
from glassgauge.reconstruct.uncertainty import closed_form_sigma, measured_sigma

# torch takes seconds to import: each function loads it on use, so the CLI and the default solver start fast.
if TYPE_CHECKING:
    import torch

__all__ = ["paper_energy", "solve_paper"]

#: Gradient tolerance on the mean energy, per unknown (mm^-1).
_GRAD_TOL = 1e-9


def _t(a: np.ndarray) -> torch.Tensor:
    import torch
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))


def _unit(a: torch.Tensor) -> torch.Tensor:
    import torch
    return a / torch.linalg.vector_norm(a, dim=-1, keepdim=True).clamp_min(1e-300)


def _front_range(
    t: torch.Tensor, v1: torch.Tensor, b1: torch.Tensor, v2: torch.Tensor, d: torch.Tensor, n_g: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Corrected eq. 7 (minus root, stable form); returns s, A2 and the feasible mask."""
    import torch
    a2 = b1 - t[..., None] * v2
    ell = d - t
    n2 = n_g * n_g
    b = n2 * (a2 * v1).sum(-1) - ell
    c = n2 * (a2 * a2).sum(-1) - ell * ell
    disc = b * b - (n2 - 1.0) * c
    ok = (disc > 0) & (b > 0)
    root = torch.sqrt(torch.where(ok, disc, torch.ones_like(disc)))
    s = c / torch.where(ok, b + root, torch.ones_like(b))
    ok = ok & (s > 0) & (s < ell)
    return s, a2, ok


def paper_energy(
    t: torch.Tensor,
    v1: torch.Tensor,
    b1: torch.Tensor,
    v2: torch.Tensor,
    d: torch.Tensor,
    mask: torch.Tensor,
    n: float,
    n_g: float,
    lam: float,
) -> torch.Tensor:
    """The paper's energy ``J(t)`` of the module docstring (torch, differentiable).

    Parameters
    ----------
    t : Tensor, shape (H, W)
        Exit distances ``|A2B1|``, mm.
    v1, b1, v2 : Tensor, shape (H, W, 3)
        Rays, board points at position 1 (mm), exit directions.
    d : Tensor, shape (H, W)
        ToF length at position 1, mm.
    mask : Tensor of bool, shape (H, W)
        Pixels in the sum.
    n, n_g : float
        Phase and group index.
    lam : float
        Neighbour weight, mm^-2.

    Returns
    -------
    Tensor, scalar
        ``J`` divided by the number of masked pixels.
    """
    import torch
    s, a2, ok = _front_range(t, v1, b1, v2, d, n_g)
    ok = ok & mask
    a1 = s[..., None] * v1
    u = _unit(a2 - a1)
    sn = _unit(n * u - v2)
    sn = torch.where(((sn * v1).sum(-1) > 0)[..., None], -sn, sn)
    du = a2[:-1, 1:] - a2[:-1, :-1]
    dv = a2[1:, :-1] - a2[:-1, :-1]
    gn = _unit(torch.linalg.cross(du, dv))
    gn = torch.where(((gn * v1[:-1, :-1]).sum(-1) > 0)[..., None], -gn, gn)
    both = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, :-1]
    diff = sn[:-1, :-1] - gn
    data = torch.where(both, (diff * diff).sum(-1), torch.zeros_like(t[:-1, :-1])).sum()
    mh = mask[:, 1:] & mask[:, :-1]
    mv = mask[1:, :] & mask[:-1, :]
    dt_h = torch.where(mh, t[:, 1:] - t[:, :-1], torch.zeros_like(t[:, 1:]))
    dt_v = torch.where(mv, t[1:, :] - t[:-1, :], torch.zeros_like(t[1:, :]))
    # Each unordered neighbour pair appears twice in sum_i sum_{i' in N4(i)}.
    smooth = 2.0 * lam * ((dt_h * dt_h).sum() + (dt_v * dt_v).sum())
    return (data + smooth) / mask.sum().clamp_min(1)


def _normals_and_thickness(
    a1: np.ndarray, a2: np.ndarray, v1: np.ndarray, v2: np.ndarray, n: float, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Snell normals of both surfaces (towards the camera) and the thickness along the front normal."""
    u = unit(a2 - a1)
    fn, bn = unit(v1 - n * u), unit(n * u - v2)
    fn *= np.where(dot(fn, v1) > 0, -1.0, 1.0)[..., None]
    bn *= np.where(dot(bn, v1) > 0, -1.0, 1.0)[..., None]
    return fn, bn, thickness_along_normal(a1, fn, a2, bn, valid)


def position_spread(
    lp: LightPaths, s: np.ndarray, thickness_mm: np.ndarray, valid: np.ndarray, n: float, n_group: float,
    params: SolverParams,
) -> tuple[np.ndarray, np.ndarray, str]:
    """Thickness sigmas of the paper solver's position and of its per-pixel noise, and why not determined.

    The paper's energy has the default solver's weak position mode: on a
    plane-parallel object the thickness does not depend on it, on a wedge or
    lens it does, and nothing but the normal consistency fixes it (the paper
    solver uses no cue). Where the default solver's test finds the exit
    direction significant (``smoothing.choose_exit_model``), the measured
    model's thickness at the ends of the physically possible interval of
    mean front ranges (``solver_default.feasible_range``) bounds it
    (``solver_default.position_thickness_sigma``: the largest distance of
    those ends from the reported ``thickness_mm`` over 1.96, so that the 95 %
    interval holds the thickness of every possible position); above ``thickness_tol_mm`` (median, 1 sigma), or with half
    the pixels without a path at an end, the thickness is not determined
    ("" when it is). The noise term is the measured model's linearised
    sigma on each pixel's own data (``uncertainty.measured_sigma``), which
    the plate closed form's sigma underestimates on a wedge or lens.
    """
    data = smooth_data(lp, n, n_group, params)
    exit_name, data = choose_exit_model(data, lp, params)
    mask = valid & data.mask & np.isfinite(s)
    if exit_name != "measured" or int(mask.sum()) < 4:
        return np.zeros(s.shape), np.zeros(s.shape), ""
    # The paper's thickness comes from each pixel's own V2: its noise is the measured model's on raw data.
    k = lp.board_mm.shape[0] - 1
    noise = measured_sigma(
        s, lp.rays, lp.board1_mm, lp.exit_dir, lp.path_mm, n, n_group,
        np.linalg.norm(lp.board_mm[k] - lp.board1_mm, axis=-1), data.board_normal,
        var_path_mm2=lp.sigma_path_mm**2, var_b1_mm2=lp.sigma_board_mm[0] ** 2,
        var_b2_mm2=lp.sigma_board_mm[k] ** 2, floor_mm=lp.sigma_board_floor_mm, refined=valid,
    )
    cf = plate_closed_form(data.rays, data.board1_mm, data.path_mm, n, n_group)
    geo = FrontGeometry(data.rays, data.board1_mm, data.exit_dir, data.path_mm, cf, mask)
    lo, hi = feasible_range(geo, s, n_group)
    sigma = position_thickness_sigma(
        s, data, mask, n, n_group, float("nan"), ends_mm=(lo, hi), bounded=True, reference_mm=thickness_mm
    )
    sigma = np.where(valid & ~mask, np.nan, sigma)
    shift = sigma[valid & np.isfinite(sigma)]
    moved = float(np.median(shift)) if shift.size else 0.0
    lost = int((valid & ~np.isfinite(sigma)).sum())
    if moved > params.thickness_tol_mm or lost > 0.5 * max(int(valid.sum()), 1):
        note = "; the paper solver uses no position cue: use --solver default with one"
        return sigma, noise, not_determined_reason((hi - lo) / np.sqrt(12.0), moved, note)
    return sigma, noise, ""


def _minimise(
    v1n: np.ndarray, b1n: np.ndarray, v2n: np.ndarray, dn: np.ndarray, mask_np: np.ndarray, t0: float,
    n: float, n_group: float, params: SolverParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, float, float, float]]:
    """L-BFGS on ``J(t)`` from the constant ``t0``: ``t``, ``s``, ``A2``, feasible, (iterations, J0, J, max |dJ/dt|)."""
    import torch
    v1 = _t(v1n)
    b1 = _t(np.where(mask_np[..., None], b1n, 0.0))
    v2 = _t(np.where(mask_np[..., None], v2n, v1n))
    d = _t(dn)
    mask = torch.from_numpy(mask_np.copy())
    t = torch.full(mask_np.shape, t0, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS(
        [t], lr=1.0, max_iter=params.paper_iterations, history_size=20,
        tolerance_grad=_GRAD_TOL, tolerance_change=1e-14, line_search_fn="strong_wolfe",
    )

    def closure() -> torch.Tensor:
        opt.zero_grad()
        energy = paper_energy(t, v1, b1, v2, d, mask, n, n_group, params.paper_lambda)
        energy.backward()
        return energy

    energy0 = float(closure().detach())
    opt.step(closure)
    state = opt.state[opt._params[0]]
    n_iter = int(state.get("n_iter", 0))
    final = closure()
    energy = float(final.detach())
    grad_max = float(t.grad.abs().max()) if t.grad is not None else float("inf")
    with torch.no_grad():
        s, a2, ok = _front_range(t, v1, b1, v2, d, n_group)
    return t.detach().numpy(), s.numpy(), a2.numpy(), ok.numpy(), (n_iter, energy0, energy, grad_max)


def solve_paper(lp: LightPaths, n: float, n_group: float, params: SolverParams) -> Reconstruction:
    """Reconstruct with the paper's method (module docstring).

    The constant start is half the median board distance left after the
    closed-form in-glass length, ``t0 = median(p - w) / 2``; the paper gives
    none. Converged means max |dJ/dt| <= 1e-9 mm^-1 at the end.

    Returns
    -------
    Reconstruction
        ``converged`` is False when L-BFGS stopped (iteration limit or failed
        line search) with the gradient above tolerance.
    """
    t_start = time.perf_counter()
    mask_np = lp.valid
    if not mask_np.any():
        raise GlassgaugeError("paper solver: no valid pixel in the light paths")
    v1n, b1n, v2n = lp.rays, lp.board1_mm, lp.exit_dir
    dn = np.where(mask_np, lp.path_mm, 0.0)
    p = np.einsum("...i,...i->...", b1n, v1n)
    cf = plate_closed_form(v1n, b1n, lp.path_mm, n, n_group)
    w_along = cf.inglass_mm * np.abs(np.einsum("...i,...i->...", cf.direction, v1n))
    start = p - w_along
    good = mask_np & np.isfinite(start)
    t0 = 0.5 * float(np.median(start[good])) if good.any() else 0.5 * float(np.median(p[mask_np]))
    t_np, s_np, a2_np, ok_np, stats = _minimise(v1n, b1n, v2n, dn, mask_np, t0, n, n_group, params)
    n_iter, energy0, energy, grad_max = stats
    # L-BFGS also stops on a failed line search: only a small gradient is convergence.
    converged = grad_max <= _GRAD_TOL
    valid = mask_np & ok_np & np.isfinite(s_np) & (t_np > 0)
    a1_np = s_np[..., None] * v1n
    fn, bn, thickness = _normals_and_thickness(a1_np, a2_np, v1n, v2n, n, valid)
    valid &= np.isfinite(thickness)
    normal, _, _ = fit_plane(b1n[mask_np])
    o = b1n - p[..., None] * v1n
    sigma = closed_form_sigma(
        v1n, o, lp.path_mm - p, n, n_group,
        var_path_mm2=lp.sigma_path_mm**2, var_board_mm2=lp.sigma_board_mm[0] ** 2,
        board_normal=normal, floor_mm=lp.sigma_board_floor_mm,
    )
    pos_sigma, noise, why = position_spread(lp, s_np, thickness, valid, n, n_group, params)
    sigma = np.sqrt(sigma**2 + np.nan_to_num(pos_sigma, nan=0.0) ** 2 + np.nan_to_num(noise, nan=0.0) ** 2)
    msg = f"paper solver: L-BFGS {n_iter} iteration(s), energy {energy0:.3g} -> {energy:.3g}"
    if not converged:
        msg += (
            f"; stopped (paper_iterations={params.paper_iterations}) before the gradient "
            f"tolerance: max |dJ/dt| = {grad_max:.2g} > {_GRAD_TOL:g}"
        )
    if why:
        msg += f"; thickness not determined: {why}"
    return Reconstruction(
        front_mm=a1_np,
        back_mm=a2_np,
        front_normal=fn,
        back_normal=bn,
        thickness_mm=thickness,
        uncertainty_mm=sigma,
        valid=valid,
        n=float(n),
        n_group=float(n_group),
        n_std=0.0,
        position_determined=False,
        position_source="undetermined",
        position_std_mm=float("nan"),
        converged=converged,
        message=msg,
        solver="paper",
        iterations=n_iter,
        extra={"energy_start": energy0, "energy": energy, "t0_mm": t0,
               "position_thickness_sigma_median_mm": float(np.nanmedian(pos_sigma[valid])) if valid.any() else 0.0,
               "timings": {"total_s": time.perf_counter() - t_start}},
        thickness_determined=not why,
        not_determined_reason=why,
    )
