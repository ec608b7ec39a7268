"""The project's default solver (docs/solver.md).

1. Regularise the linear quantities: offset vector ``o = B1 - (B1.V1) V1``,
   excess path ``E = D - B1.V1``, board range ``p = B1.V1`` and exit deviation
   ``V2 - V1`` are averaged over a window inside edge-separated regions.
2. Closed-form plate start (physics.md section 4): in-glass segment ``L_g u``
   and front Snell normal ``N1 = normalize(V1 - n u)`` per pixel.
3. Front surface by least-squares integration of ``N1`` (``surfaces``): the
   front range ``s = c s_hat`` up to the global position mode ``c``.
4. Position mode ``c``: from a cue (mount plane, given distance) or, where the
   object is not plane-parallel, by minimising the back-surface normal
   inconsistency ``mean |SN2 x N2|^2`` over ``c``; its curvature gives the
   position uncertainty and decides whether the data determine it.
5. Back surface: ``A2 = A1 + L_g u`` (parallel exit) or the exit point on the
   measured exit line for the given ``s`` (dual of eq. 7); the new ``u``
   updates ``N1`` and steps 3-5 repeat, coarse to fine, until ``s`` settles.
6. Thickness along the front normal; uncertainty by linearising the closed
   form in ``D`` and ``B1`` and dividing the variances by the window's count.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.reconstruct.closed_form import PlateSolution, plate_closed_form_from_offsets
from glassgauge.reconstruct.filters import edge_regions, masked_box_mean
from glassgauge.reconstruct.paths import LightPaths, solve_exit_distance
from glassgauge.reconstruct.result import Reconstruction, SolverParams
from glassgauge.reconstruct.surfaces import (
    integrate_log_range,
    thickness_along_normal,
)

__all__ = ["clean_mask", "closed_form_sigma", "fit_plane", "solve_default"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


def _dot(a: F64, b: F64) -> F64:
    return np.einsum("...i,...i->...", a, b)


def _unit(a: F64) -> F64:
    with np.errstate(invalid="ignore", divide="ignore"):
        return a / np.linalg.norm(a, axis=-1, keepdims=True)


def fit_plane(points_mm: F64, *, rejections: int = 2) -> tuple[F64, float, float]:
    """Robust plane ``N . X = d`` through points (total least squares).

    Refits ``rejections`` times without points farther than 3 x 1.4826 x MAD
    of the residuals.

    Parameters
    ----------
    points_mm : ndarray, shape (M, 3)
        Points, mm; rows with NaN are ignored.

    Returns
    -------
    normal : ndarray, shape (3,)
        Unit normal with ``normal[2] < 0`` (towards the camera).
    d_mm : float
        Signed offset, ``N . X = d``.
    rms_mm : float
        RMS residual of the kept points.
    """
    pts = points_mm[np.isfinite(points_mm).all(axis=-1)]
    if len(pts) < 3:
        raise GlassgaugeError(f"plane fit: expected at least 3 finite points, got {len(pts)}")
    keep = np.ones(len(pts), bool)
    for it in range(rejections + 1):
        centre = pts[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(pts[keep] - centre, full_matrices=False)
        normal = vt[2] * (-1.0 if vt[2][2] > 0 else 1.0)
        resid = (pts - centre) @ normal
        if it < rejections:
            mad = 1.4826 * np.median(np.abs(resid[keep] - np.median(resid[keep])))
            # Residuals at rounding level: nothing to reject.
            if mad <= 1e-9:
                break
            new_keep = np.abs(resid) <= 3.0 * mad
            if new_keep.sum() < 3:
                break
            keep = new_keep
    return normal, float(normal @ centre), float(np.sqrt(np.mean(resid[keep] ** 2)))


def closed_form_sigma(
    rays: F64,
    offset_mm: F64,
    excess_mm: F64,
    n: float,
    n_group: float,
    *,
    var_path_mm2: F64,
    var_board_mm2: F64,
    board_normal: F64,
    floor_mm: float = 0.0,
) -> F64:
    """Standard uncertainty of the closed-form thickness by linearisation.

    With ``J_E = dT/dE`` and ``J_B = P_perp grad_o T - J_E V1`` (``E = D - B1.V1``,
    ``o = (I - V1 V1^T) B1``), depth noise ``var_D`` and isotropic in-plane
    board noise ``var_B (I - n_b n_b^T)``::

        var_T = J_E^2 var_D + (var_B + floor^2) (|J_B|^2 - (J_B . n_b)^2)

    The derivatives are central differences of the closed form (1e-3 mm).

    Parameters
    ----------
    rays, offset_mm : ndarray, shape (H, W, 3)
    excess_mm : ndarray, shape (H, W)
    n, n_group : float
    var_path_mm2, var_board_mm2 : ndarray, shape (H, W)
        Variances of the (averaged) ``D`` and of one board-point coordinate.
    board_normal : ndarray, shape (3,)
        Unit normal of the board plane.
    floor_mm : float
        Systematic board uncertainty that does not average down.

    Returns
    -------
    ndarray, shape (H, W)
        Standard uncertainty of ``T``, mm.
    """
    h = 1e-3

    def thick(o: F64, e: F64) -> F64:
        return plate_closed_form_from_offsets(rays, o, e, n, n_group).thickness_mm

    j_e = (thick(offset_mm, excess_mm + h) - thick(offset_mm, excess_mm - h)) / (2 * h)
    # Two unit vectors perpendicular to each ray span the offset's plane.
    ref = np.where(np.abs(rays[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = _unit(np.cross(rays, ref))
    e2 = np.cross(rays, e1)
    grad_o = np.zeros_like(rays)
    for basis in (e1, e2):
        d = (thick(offset_mm + h * basis, excess_mm) - thick(offset_mm - h * basis, excess_mm)) / (2 * h)
        grad_o += d[..., None] * basis
    j_b = grad_o - j_e[..., None] * rays
    in_plane = _dot(j_b, j_b) - _dot(j_b, board_normal) ** 2
    var = j_e * j_e * var_path_mm2 + (var_board_mm2 + floor_mm**2) * in_plane
    return np.sqrt(var)


class _Geometry:
    """Smoothed per-pixel data on one grid (a strided view of the image)."""

    def __init__(
        self, rays: F64, board1: F64, exit_dir: F64, path: F64, cf: PlateSolution, mask: Mask
    ) -> None:
        self.rays, self.board1, self.exit_dir, self.path = rays, board1, exit_dir, path
        self.cf, self.mask = cf, mask

    def stride(self, k: int) -> _Geometry:
        def sub(a: NDArray[Any]) -> NDArray[Any]:
            return a[::k, ::k]

        cf = self.cf
        cfk = PlateSolution(
            sub(cf.inglass_mm), sub(cf.direction), sub(cf.normal), sub(cf.thickness_mm),
            sub(cf.feasible), sub(cf.ambiguous),
        )
        return _Geometry(
            sub(self.rays), sub(self.board1), sub(self.exit_dir), sub(self.path), cfk,
            sub(self.mask),
        )

    def back(self, s: F64, measured: bool, n_group: float) -> tuple[F64, F64, F64, Mask]:
        """Front points, back points, in-glass direction and feasibility for ``s``."""
        a1 = s[..., None] * self.rays
        if measured:
            t, ok = solve_exit_distance(s, self.rays, self.board1, self.exit_dir, self.path, n_group)
            a2 = self.board1 - t[..., None] * self.exit_dir
        else:
            a2 = a1 + self.cf.inglass_mm[..., None] * self.cf.direction
            ok = np.asarray(np.isfinite(a2).all(axis=-1))
            t = np.linalg.norm(self.board1 - a2, axis=-1)
        ok = ok & self.mask & (t > 0)
        u = _unit(a2 - a1)
        return a1, a2, u, ok


def _pair_slices() -> tuple[tuple[tuple[slice, slice], tuple[slice, slice]], ...]:
    return (
        ((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
        ((slice(None, -1), slice(None)), (slice(1, None), slice(None))),
    )


def _per_pixel(geo: _Geometry, s: F64, n: float, n_group: float) -> tuple[F64, F64, F64, F64, Mask]:
    """Front/back points and Snell normals (measured exit) for front ranges ``s``."""
    a1, a2, u, ok = geo.back(s, True, n_group)
    sn1 = _unit(geo.rays - n * u)
    sn2 = _unit(n * u - geo.exit_dir)
    return a1, a2, sn1, sn2, ok


def _pair_residuals(
    pts: F64, nrm: F64, dpts: F64, dnrm: F64, ok: Mask, index: NDArray[np.int64]
) -> tuple[F64, F64, F64, NDArray[np.int64], NDArray[np.int64]]:
    """Residuals ``(P_j - P_i) . unit(N_i + N_j)`` of neighbour pairs and their two derivatives."""
    res, d_i, d_j, ii, jj = [], [], [], [], []
    for sl_i, sl_j in _pair_slices():
        both = ok[sl_i] & ok[sl_j]
        pi, pj = pts[sl_i][both], pts[sl_j][both]
        ni, nj = nrm[sl_i][both], nrm[sl_j][both]
        ssum = ni + nj
        norm = np.linalg.norm(ssum, axis=-1, keepdims=True)
        nn = ssum / norm
        chord = pj - pi
        r = _dot(chord, nn)

        # Derivative of unit(N_i + N_j) when one of the two changes by dn.
        dn_i, dn_j = dnrm[sl_i][both], dnrm[sl_j][both]
        dnn_i = (dn_i - _dot(dn_i, nn)[..., None] * nn) / norm
        dnn_j = (dn_j - _dot(dn_j, nn)[..., None] * nn) / norm
        ri = -_dot(dpts[sl_i][both], nn) + _dot(chord, dnn_i)
        rj = _dot(dpts[sl_j][both], nn) + _dot(chord, dnn_j)
        res.append(r)
        d_i.append(ri)
        d_j.append(rj)
        ii.append(index[sl_i][both])
        jj.append(index[sl_j][both])
    return (
        np.concatenate(res), np.concatenate(d_i), np.concatenate(d_j),
        np.concatenate(ii), np.concatenate(jj),
    )


def _gauss_newton(
    geo: _Geometry,
    s0: F64,
    n: float,
    n_group: float,
    *,
    iterations: int,
    tol: float,
    cue_target: F64 | None,
    cue_mask: Mask | None,
    cue_weight: float = 10.0,
) -> tuple[F64, int, bool, float, float]:
    """Levenberg-Marquardt on the front ranges with both surfaces' normal consistency.

    Residuals (mm), for 4-neighbour pairs ``(i, j)``::

        r1_ij = (A1_j - A1_i) . unit(SN1_i + SN1_j)
        r2_ij = (A2_j - A2_i) . unit(SN2_i + SN2_j)

    plus ``cue_weight (s_i - s_cue_i)`` on the cue pixels. The per-pixel
    derivatives of ``A1, A2, SN1, SN2`` in ``s`` are central differences; the
    pair Jacobian is sparse with two entries per row.

    Returns
    -------
    s : ndarray, shape (H, W)
    iterations : int
    converged : bool
    position_std_mm : float
        Standard uncertainty of the scale mode (all ``s`` scaled together),
        in mm of median range, from the curvature along that mode.
    mode_curvature : float
        ``|J s_dir|^2`` per pixel, the energy's curvature along the mode.
    """
    mask = geo.mask & np.isfinite(s0)
    n_unknown = int(mask.sum())
    index = -np.ones(mask.shape, np.int64)
    index[mask] = np.arange(n_unknown)
    h = 1e-4

    def linearise(s: F64, with_jac: bool) -> tuple[sp.csr_matrix | None, F64, Mask]:
        a1, a2, sn1, sn2, ok = _per_pixel(geo, s, n, n_group)
        if with_jac:
            a1p, a2p, sn1p, sn2p, okp = _per_pixel(geo, s + h, n, n_group)
            a1m, a2m, sn1m, sn2m, okm = _per_pixel(geo, s - h, n, n_group)
            ok = ok & okp & okm
            derivs = [
                ((a1p - a1m) / (2 * h), (sn1p - sn1m) / (2 * h)),
                ((a2p - a2m) / (2 * h), (sn2p - sn2m) / (2 * h)),
            ]
        else:
            zero = np.zeros_like(a1)
            derivs = [(zero, zero), (zero, zero)]
        ok = ok & mask
        rows, vals, cols, rhs = [], [], [], []
        offset = 0
        for (pts, nrm), (d_pts, d_nrm) in zip(((a1, sn1), (a2, sn2)), derivs, strict=True):
            r, di, dj, ii, jj = _pair_residuals(pts, nrm, d_pts, d_nrm, ok, index)
            k = np.arange(len(r)) + offset
            rows += [k, k]
            cols += [ii, jj]
            vals += [di, dj]
            rhs.append(r)
            offset += len(r)
        if cue_target is not None and cue_mask is not None:
            sel = cue_mask & mask & np.isfinite(cue_target)
            k = np.arange(int(sel.sum())) + offset
            rows.append(k)
            cols.append(index[sel])
            vals.append(np.full(len(k), cue_weight))
            rhs.append(cue_weight * (s[sel] - cue_target[sel]))
            offset += len(k)
        r_all = np.concatenate(rhs)
        jac = None
        if with_jac:
            jac = sp.csr_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                shape=(offset, n_unknown),
            )
        return jac, r_all, ok

    def cost(r: F64, ok: Mask) -> float:
        # Pixels that lost their physical path count as a large residual.
        return float(r @ r) + 1e6 * float((mask & ~ok).sum())

    s = np.where(mask, s0, np.nan)
    jac, r_all, ok = linearise(s, True)
    c_now = cost(r_all, ok)
    mu = 1e-4
    converged = False
    it = 0
    while it < iterations and jac is not None:
        it += 1
        jtj = (jac.T @ jac).tocsc()
        grad = jac.T @ r_all
        diag = np.maximum(jtj.diagonal(), 1e-12)
        accepted = False
        for _ in range(12):
            step = spla.spsolve((jtj + sp.diags(mu * diag)).tocsc(), -grad)
            trial = s.copy()
            trial[mask] = s[mask] + step
            _, r_try, ok_try = linearise(trial, False)
            c_try = cost(r_try, ok_try)
            if c_try < c_now:
                accepted = True
                break
            mu *= 5.0
        if not accepted:
            converged = c_now <= 1e-20 * max(n_unknown, 1)
            break
        s = trial
        small = float(np.max(np.abs(step))) < tol * float(np.nanmedian(s))
        mu = max(mu / 5.0, 1e-10)
        jac, r_all, ok = linearise(s, True)
        c_now = cost(r_all, ok)
        if small:
            converged = True
            break
    last = (jac, r_all)
    # Curvature along the global mode: every s scaled so the median moves 1 mm.
    std = float("inf")
    curv = 0.0
    jac, r_all = last
    if jac is not None:
        direction = s[mask] / float(np.nanmedian(s[mask]))
        jd = jac @ direction
        curv = float(jd @ jd)
        dof = max(len(r_all) - n_unknown, 1)
        var_r = float(r_all @ r_all) / dof
        if curv > 0:
            std = float(np.sqrt(var_r / curv))
        curv /= max(n_unknown, 1)
    return s, it, converged, std, curv


def _upsample(s: F64, factor: float, shape: tuple[int, int]) -> F64:
    """Bilinear upsampling of a strided front-range map to ``shape`` (NaN-aware, in log)."""
    if factor == 1 and s.shape == shape:
        return s
    ok = np.isfinite(s)
    logs = np.where(ok, np.log(np.where(ok, s, 1.0)), 0.0)
    if (~ok).any() and ok.any():
        _, (iy, ix) = ndimage.distance_transform_edt(~ok, return_indices=True)
        logs = logs[iy, ix]
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64) / factor
    return np.exp(ndimage.map_coordinates(logs, [vv, uu], order=1, mode="nearest"))


def _initial_front(
    geo: _Geometry,
    n: float,
    n_group: float,
    normals: F64,
    cue_target: F64 | None,
    cue_mask: Mask | None,
    *,
    start_range_mm: float | None = None,
    start_normal: F64 | None = None,
) -> tuple[F64, float]:
    """Start for the measured-exit solver: a plane, then a quadric, fitted to the pair residuals.

    The front is ``s = |(x, y, 1)| / q(x, y)`` with ``q`` of degree 1 (a plane,
    exactly) then 2, ``(x, y)`` the undistorted ray coordinates. The plane's
    normal starts at the mean closed-form normal; its distance is scanned over
    the camera-board interval (the global position mode), unless a cue or
    ``start_range_mm`` (median range, with ``start_normal``) fixes it.
    Fitting a few coefficients first puts the per-pixel Gauss-Newton
    inside its basin, which from the closed form alone it is not (docs/solver.md).

    Returns
    -------
    s : ndarray, shape (H, W)
        Start front ranges.
    spread_mm : float
        Spread of the median range over the fits whose cost is within 2x of
        the best: competing minima at other distances mean that the data do
        not single out the position.
    """
    from scipy.optimize import least_squares

    m = geo.mask
    x = geo.rays[..., 0] / geo.rays[..., 2]
    y = geo.rays[..., 1] / geo.rays[..., 2]
    rn = 1.0 / geo.rays[..., 2]
    basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)
    index = -np.ones(m.shape, np.int64)
    index[m] = np.arange(int(m.sum()))
    zero = np.zeros(geo.rays.shape)
    use_cue = cue_target is not None and cue_mask is not None and bool((cue_mask & m).any())

    def s_of(coef: F64) -> F64:
        with np.errstate(invalid="ignore", divide="ignore"):
            return rn / (basis[..., : len(coef)] @ coef)

    def residuals(coef: F64) -> F64:
        s = s_of(coef)
        a1, a2, sn1, sn2, _ = _per_pixel(geo, s, n, n_group)
        r1 = _pair_residuals(a1, sn1, zero, zero, m, index)[0]
        r2 = _pair_residuals(a2, sn2, zero, zero, m, index)[0]
        parts = [r1, r2]
        if use_cue and cue_target is not None and cue_mask is not None:
            sel = cue_mask & m
            parts.append(10.0 * (s[sel] - cue_target[sel]))
        # Infeasible pixels: a fixed large residual keeps the vector's length.
        return np.nan_to_num(np.concatenate(parts), nan=10.0, posinf=10.0, neginf=10.0)

    if start_normal is None:
        nbar = np.nanmean(normals[m & np.isfinite(normals).all(axis=-1)], axis=0)
    else:
        nbar = np.asarray(start_normal, dtype=np.float64)
    nbar /= np.linalg.norm(nbar)
    along = float(np.median(-_dot(geo.rays[m], np.broadcast_to(nbar, geo.rays[m].shape))))
    p_med = float(np.median(_dot(geo.board1, geo.rays)[m]))

    def plane(range_mm: float) -> F64:
        # Plane nbar . X = d through the point at range_mm on the median ray.
        d = -range_mm * along
        return np.array([nbar[2], nbar[0], nbar[1]]) / d

    if start_range_mm is not None:
        starts = [plane(start_range_mm)]
    elif use_cue and cue_target is not None and cue_mask is not None:
        starts = [plane(float(np.median(cue_target[cue_mask & m])))]
    else:
        scan = np.linspace(0.2, 0.98, 25) * p_med
        costs = [float(np.sum(residuals(plane(r)) ** 2)) for r in scan]
        starts = [plane(scan[i]) for i in np.argsort(costs)[:3]]
    fits = [least_squares(residuals, c0, x_scale="jac", max_nfev=20) for c0 in starts]
    quads = [least_squares(residuals, np.r_[f.x, 0.0, 0.0, 0.0], x_scale="jac", max_nfev=40) for f in fits]
    best = min(quads, key=lambda f: f.cost)
    # Competing minima: fits within 2x of the best cost that sit at other distances.
    ranges = [float(np.nanmedian(s_of(f.x)[m])) for f in quads if f.cost <= 2.0 * best.cost + 1e-300]
    return s_of(best.x), float(max(ranges) - min(ranges))


def _outliers(thickness_mm: F64, mask: Mask, k: float, size: int = 5) -> Mask:
    """Pixels whose per-pixel closed-form thickness is far from its neighbours' median.

    Mixed returns at object edges and flying pixels give depth errors of
    centimetres; averaging them into the window would bias every neighbour.
    A pixel is an outlier when ``|T - median(T)| > k sigma`` with ``sigma``
    1.4826 x the median absolute deviation over the mask, for a ``size`` and a
    ``3 size`` median window. Pixels without a closed-form root are left to the
    solver.
    """
    finite = mask & np.isfinite(thickness_mm)
    if finite.sum() < 10:
        return np.zeros_like(mask)
    fill = np.where(finite, thickness_mm, np.nan)
    h, w = mask.shape
    out = np.zeros_like(finite)
    # Two passes: the second median no longer sees the first pass's outliers.
    for _ in range(2):
        keep = finite & ~out
        # Masked median: pad what is not kept with the global median so it does not pull.
        padded = np.where(keep, fill, np.nanmedian(fill[keep]))
        med = ndimage.median_filter(padded, size=size, mode="nearest")
        # A 3x wider median (on a 3x subsampled grid) catches bands wider than half the window.
        wide = ndimage.median_filter(padded[::3, ::3], size=size, mode="nearest")
        wide = np.repeat(np.repeat(wide, 3, axis=0), 3, axis=1)[:h, :w]
        for ref in (med, wide):
            resid = np.abs(fill - ref)
            sigma = 1.4826 * float(np.median(resid[keep]))
            out = out | (finite & (resid > k * max(sigma, 1e-12)))
    return out


def clean_mask(mask: Mask, thickness_mm: F64, excess_mm: F64, path_mm: F64, params: SolverParams) -> Mask:
    """Drop pixels whose depth is not a clean measurement of the glass.

    Removes pixels with ``E <= 0`` (glass only lengthens the path), pixels
    within ``params.hole_margin_px`` of a depth hole (their phase mixes with
    the hole's saturated return) and, when ``params.window > 1``, outliers of
    the per-pixel thickness and of the excess path (:func:`_outliers`).

    Parameters
    ----------
    mask : ndarray of bool, shape (H, W)
    thickness_mm, excess_mm, path_mm : ndarray, shape (H, W)
        Per-pixel closed-form thickness, excess path ``E`` and ``D``.
    params : SolverParams

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    out = mask & (excess_mm > 0)
    if params.hole_margin_px > 0:
        near = ndimage.binary_dilation(
            ~np.isfinite(path_mm), structure=np.ones((3, 3), bool), iterations=params.hole_margin_px
        )
        out &= ~near
    if params.window > 1:
        # The excess path is tested too: it is finite where the closed form has no root.
        for quantity in (thickness_mm, excess_mm):
            out &= ~_outliers(quantity, out, params.outlier_k, size=params.outlier_size_px)
    return out


def solve_default(lp: LightPaths, n: float, n_group: float, params: SolverParams) -> Reconstruction:
    """Reconstruct with the default solver (module docstring, docs/solver.md).

    Parameters
    ----------
    lp : LightPaths
        Per-pixel data.
    n, n_group : float
        Phase and group index.
    params : SolverParams
        Weights and modes.

    Returns
    -------
    Reconstruction
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    v1 = lp.rays
    mask = lp.valid.copy()
    b1 = lp.board1_mm
    p = _dot(b1, v1)
    o = b1 - p[..., None] * v1
    e = lp.path_mm - p
    k_last = lp.board_mm.shape[0] - 1
    sep = np.linalg.norm(lp.board_mm[k_last] - b1, axis=-1)

    raw = plate_closed_form_from_offsets(v1, o, e, n, n_group)
    mask = clean_mask(mask, raw.thickness_mm, e, lp.path_mm, params)
    if params.window > 1:
        labels = edge_regions(raw.thickness_mm, mask, jump=params.edge_jump_mm)
    else:
        labels = mask.astype(np.int64)
    stack = np.concatenate(
        [
            o,
            e[..., None],
            p[..., None],
            lp.exit_dir - v1,
            (lp.sigma_path_mm**2)[..., None],
            (lp.sigma_board_mm[0] ** 2)[..., None],
            (lp.sigma_board_mm[k_last] ** 2)[..., None],
        ],
        axis=-1,
    )
    sm, count = masked_box_mean(stack, mask, params.window, labels=labels)
    o_s, e_s, p_s = sm[..., 0:3], sm[..., 3], sm[..., 4]
    v2_s = _unit(v1 + sm[..., 5:8])
    var_d, var_b1, var_b2 = sm[..., 8], sm[..., 9], sm[..., 10]
    timings["smooth_s"] = time.perf_counter() - t_start

    cf = plate_closed_form_from_offsets(v1, o_s, e_s, n, n_group)
    n_indep = count / params.noise_correlation_px**2
    board_normal, _, _ = fit_plane(b1[lp.valid])
    sigma = closed_form_sigma(
        v1, o_s, e_s, n, n_group,
        var_path_mm2=var_d / np.maximum(count, 1.0),
        var_board_mm2=var_b1 / np.maximum(n_indep, 1.0),
        board_normal=board_normal,
        floor_mm=lp.sigma_board_floor_mm,
    )

    # Is the exit direction measurably different from the ray (wedge, lens)?
    dev = np.linalg.norm(v2_s - v1, axis=-1)
    var_dir = (var_b1 + var_b2) / np.maximum(sep, 1e-9) ** 2 / np.maximum(n_indep, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        stat = float(np.nanmean(np.where(mask, dev**2 / (2.0 * var_dir), np.nan)))
    med_dev = float(np.median(dev[mask])) if mask.any() else 0.0
    if params.exit_direction == "auto":
        measured = bool(med_dev > 1e-7 and stat > 4.0)
    else:
        measured = params.exit_direction == "measured"
    if not measured:
        # The parallel model needs the closed form's physical root.
        mask &= cf.feasible
    if not mask.any():
        raise GlassgaugeError(
            "reconstruction: no pixel has a physical light path (excess path too small for the "
            "lateral offset); check n, n_group and the board calibration"
        )
    # Where the closed form has no root (strong deflection) its linearisation is
    # unavailable; the ToF term alone, sigma_D / (n_g - 1), stands in.
    sigma = np.where(
        np.isfinite(sigma), sigma, np.sqrt(var_d / np.maximum(count, 1.0)) / (n_group - 1.0)
    )

    b1_s = p_s[..., None] * v1 + o_s
    geo = _Geometry(v1, b1_s, v2_s, e_s + p_s, cf, mask)

    # Position cue.
    cue = params.position_cue
    has_mount = lp.mount is not None and bool(np.isfinite(lp.path_mm[lp.mount]).sum() >= 3)
    if cue == "mount" and not has_mount:
        raise GlassgaugeError("position_cue='mount': the light paths have no mount pixels with depth")
    if cue == "auto":
        cue = "mount" if has_mount else ("distance" if params.distance_mm is not None else "none")
    s_target: F64 | None = None
    rim: Mask | None = None
    if cue == "mount" and lp.mount is not None:
        pts = (lp.path_mm[..., None] * v1)[lp.mount]
        # Least-median start and Tukey reweighting: mount edges see the board or the glass.
        mnormal, md, wts = fit_plane_robust(pts[np.isfinite(pts).all(axis=-1)])
        resid = pts[np.isfinite(pts).all(axis=-1)] @ mnormal - md
        mrms = float(np.sqrt(np.sum(wts * resid**2) / max(np.sum(wts), 1.0)))
        n_mount = float(np.sum(wts > 0))
        with np.errstate(invalid="ignore", divide="ignore"):
            s_target = md / _dot(v1, np.broadcast_to(mnormal, v1.shape))
        dist = ndimage.distance_transform_edt(~lp.mount)
        rim = mask & (dist <= params.rim_px)
        if not rim.any():
            rim = mask

    def fix_scale(s_hat: F64, m: Mask, stride: int) -> float:
        if cue == "mount" and s_target is not None and rim is not None:
            sel = rim[::stride, ::stride] & m & np.isfinite(s_hat)
            if not sel.any():
                sel = m & np.isfinite(s_hat)
            st = s_target[::stride, ::stride]
            return float(np.exp(np.median(np.log(st[sel]) - np.log(s_hat[sel]))))
        dist_mm = float(params.distance_mm) if params.distance_mm is not None else 0.0
        return dist_mm / float(np.median(s_hat[m & np.isfinite(s_hat)]))

    position_std = float("nan")
    position_rise = 0.0
    start_spread = float("inf")
    iterations = 1
    converged = True
    if not measured:
        # Plane-parallel: the front normals are final; integrate once, fix the scale.
        s_hat = np.exp(integrate_log_range(v1, cf.normal, mask))
        if cue in ("mount", "distance"):
            c = fix_scale(s_hat, mask, 1)
        else:
            # Undetermined: a nominal placement halfway between camera and board.
            pm = float(np.median(p_s[mask]))
            c = 0.5 * (pm - float(np.median(cf.inglass_mm[mask]))) / float(np.median(s_hat[mask]))
        s = c * s_hat
    else:
        # Mount cue: the mount plane touches the front surface (at every pixel for
        # a plate or wedge, at the vertex for a lens). Solve from the plane without
        # the cue first, then pin the pixels that lie closest to the plane.
        cue_target = None
        cue_mask = None
        start_range = start_normal = None
        if cue == "mount" and s_target is not None:
            start_range = float(np.median(s_target[mask]))
            start_normal = -mnormal if mnormal[2] > 0 else mnormal
        if cue == "distance":
            s_hat = np.exp(integrate_log_range(v1, cf.normal, mask))
            cue_target = fix_scale(s_hat, mask, 1) * s_hat
            cue_mask = mask
        coarse = max(1, mask.shape[1] // 24)
        s, start_spread = _initial_front(
            geo.stride(coarse), n, n_group, cf.normal[::coarse, ::coarse],
            None if cue_target is None else cue_target[::coarse, ::coarse],
            None if cue_mask is None else cue_mask[::coarse, ::coarse],
            start_range_mm=start_range, start_normal=start_normal,
        )
        iterations = 0
        s_prev_stride = coarse
        strides = sorted({coarse, *[max(1, coarse // 2**k) for k in range(1, params.levels)], 1}, reverse=True)
        passes = [(stride, False) for stride in strides]
        if cue == "mount":
            passes.append((1, True))
        for k, (stride, pin) in enumerate(passes):
            g = geo.stride(stride)
            if k > 0 and stride != s_prev_stride:
                s = _upsample(s, s_prev_stride / stride, g.mask.shape)
            if pin and s_target is not None:
                sgn = 1.0 if mnormal[2] > 0 else -1.0
                behind = sgn * (s[..., None] * v1 @ mnormal - md)
                closest = float(np.nanpercentile(behind[mask], 1.0))
                # Keep each pinned pixel's offset behind the closest one: only the mode moves.
                with np.errstate(invalid="ignore", divide="ignore"):
                    cue_target = (md + sgn * (behind - closest)) / (v1 @ mnormal)
                cue_mask = mask & (behind - closest < params.mount_touch_mm)
            s, it, conv, std, curv = _gauss_newton(
                g, s, n, n_group, iterations=params.iterations if stride == 1 else 8,
                tol=params.tol,
                cue_target=None if cue_target is None else cue_target[::stride, ::stride],
                cue_mask=None if cue_mask is None else cue_mask[::stride, ::stride],
            )
            iterations += it
            s_prev_stride = stride
        converged = conv
        position_std, position_rise = std, curv
    timings["surfaces_s"] = time.perf_counter() - t_start

    a1, a2, u, ok = geo.back(s, measured, n_group)
    valid = mask & ok & np.isfinite(s)
    v2_used = v2_s if measured else v1
    front_normal = _unit(v1 - n * u)
    back_normal = _unit(n * u - v2_used)
    # Normals towards the camera.
    front_normal *= np.where(_dot(front_normal, v1) > 0, -1.0, 1.0)[..., None]
    back_normal *= np.where(_dot(back_normal, v1) > 0, -1.0, 1.0)[..., None]
    if measured:
        thickness = thickness_along_normal(a1, front_normal, a2, back_normal, valid)
    else:
        thickness = cf.thickness_mm
    valid &= np.isfinite(thickness)

    if cue == "mount":
        source, determined, position_std = "mount", True, float(mrms / np.sqrt(max(n_mount, 1.0)))
    elif cue == "distance":
        source, determined, position_std = "distance", True, 0.0
    elif (
        cue == "data" and measured and np.isfinite(position_std)
        and position_std < params.position_tol_mm
        and position_rise > 1e-14 and start_spread < params.position_tol_mm
    ):
        source, determined = "data", True
    else:
        source, determined, position_std = "undetermined", False, float("nan")
    msg = [
        f"default solver: {'measured' if measured else 'parallel'} exit direction, "
        f"{iterations} iteration(s), position {source}"
    ]
    if not converged:
        msg.append(f"front range did not settle to tol={params.tol:g} within {params.iterations} iterations")
    timings["total_s"] = time.perf_counter() - t_start
    return Reconstruction(
        front_mm=a1,
        back_mm=a2,
        front_normal=front_normal,
        back_normal=back_normal,
        thickness_mm=thickness,
        uncertainty_mm=sigma,
        valid=valid,
        n=float(n),
        n_group=float(n_group),
        n_std=0.0,
        position_determined=determined,
        position_source=source,
        position_std_mm=float(position_std),
        converged=converged,
        message="; ".join(msg),
        solver="default",
        iterations=iterations,
        extra={
            "exit_mode": "measured" if measured else "parallel",
            "exit_deviation_stat": stat,
            "exit_deviation_median_rad": med_dev,
            "position_mode_curvature": position_rise,
            "position_start_spread_mm": start_spread,
            "timings": timings,
        },
    )
