"""The measured-exit front surface: per-pixel light paths, start and Levenberg-Marquardt.

For a front range ``s`` per pixel the measured model gives ``A1 = s V1``, the
exit point ``A2`` on the measured exit line (dual of eq. 7) and the Snell
normals ``SN1``, ``SN2``. The energy is the normal consistency of both
surfaces over 4-neighbour pairs (chord residuals) plus the position cue's
terms (:class:`FrontConstraints`): pins of single pixels and one constraint
on the position mode only. docs/solver.md has the measured reasons.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from scipy import ndimage
from scipy.optimize import least_squares

from glassgauge.geometry import F64, Mask, dot, unit
from glassgauge.reconstruct.closed_form import PlateSolution
from glassgauge.reconstruct.paths import solve_exit_distance

__all__ = [
    "FrontConstraints", "FrontFit", "FrontGeometry", "PixelModel", "chord_terms", "gauss_newton",
    "initial_front", "pairs", "upsample",
]

I64 = NDArray[np.int64]
_MU_START = 1e-4  # LM's start damping, relative to the diagonal of J^T J
_T = TypeVar("_T", bound=np.generic)


class FrontGeometry:
    """Smoothed per-pixel data on one grid (a strided view of the image)."""

    def __init__(
        self, rays: F64, board1: F64, exit_dir: F64, path: F64, cf: PlateSolution, mask: Mask
    ) -> None:
        self.rays, self.board1, self.exit_dir, self.path = rays, board1, exit_dir, path
        self.cf, self.mask = cf, mask

    def stride(self, k: int) -> FrontGeometry:
        def sub(a: NDArray[_T]) -> NDArray[_T]:
            return a[::k, ::k]

        cf = self.cf
        cfk = PlateSolution(
            sub(cf.inglass_mm), sub(cf.direction), sub(cf.normal), sub(cf.thickness_mm),
            sub(cf.feasible), sub(cf.ambiguous),
        )
        return FrontGeometry(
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
        u = unit(a2 - a1)
        return a1, a2, u, ok




def _pair_slices() -> tuple[tuple[tuple[slice, slice], tuple[slice, slice]], ...]:
    return (
        ((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
        ((slice(None, -1), slice(None)), (slice(1, None), slice(None))),
    )


def pairs(index: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Unknown indices ``(i, j)`` of the horizontal and vertical 4-neighbour pairs of ``index >= 0``."""
    pi_list, pj_list = [], []
    for sl_i, sl_j in _pair_slices():
        ii, jj = index[sl_i], index[sl_j]
        keep = (ii >= 0) & (jj >= 0)
        pi_list.append(ii[keep])
        pj_list.append(jj[keep])
    return np.concatenate(pi_list), np.concatenate(pj_list)


class PixelModel:
    """Per-pixel light paths of the measured-exit model on the unknown pixels only."""

    def __init__(self, geo: FrontGeometry, mask: Mask, n: float, n_group: float) -> None:
        flat = np.flatnonzero(mask)
        self.rays = geo.rays.reshape(-1, 3)[flat]
        self.board1 = geo.board1.reshape(-1, 3)[flat]
        self.exit_dir = geo.exit_dir.reshape(-1, 3)[flat]
        self.path = geo.path.reshape(-1)[flat]
        self.n, self.n_group = n, n_group

    def evaluate(self, s: F64) -> tuple[F64, F64, F64, F64, Mask, F64, F64]:
        """``A1, A2, SN1, SN2``, feasibility, and the helpers ``u`` and ``L = |A2 - A1|``."""
        v1, v2 = self.rays, self.exit_dir
        t, ok = solve_exit_distance(s, v1, self.board1, v2, self.path, self.n_group)
        a1 = s[:, None] * v1
        a2 = self.board1 - t[:, None] * v2
        g = a2 - a1
        length = np.sqrt(dot(g, g))
        with np.errstate(invalid="ignore", divide="ignore"):
            u = g / length[:, None]
        sn1 = unit(v1 - self.n * u)
        sn2 = unit(self.n * u - v2)
        return a1, a2, sn1, sn2, ok & (t > 0), u, length

    def derivatives(self, u: F64, length: F64, sn1: F64, sn2: F64) -> tuple[F64, F64, F64, F64]:
        """Analytic ``d/ds`` of ``A1, A2, SN1, SN2`` (implicit derivative of the dual of eq. 7).

        With ``F(s, t) = n_g |A2 - A1| - (D - s - t) = 0``::

            dt/ds = -(1 - n_g u.V1) / (1 - n_g u.V2),   dA1/ds = V1,   dA2/ds = -dt/ds V2
            du/ds = P_u (dA2/ds - dA1/ds) / L,   dSN/ds = P_SN dw/ds / |w|

        for ``w = V1 - n u`` (``SN1``) and ``w = n u - V2`` (``SN2``), ``P_x = I - x x^T``.
        """
        v1, v2, n, n_g = self.rays, self.exit_dir, self.n, self.n_group
        with np.errstate(invalid="ignore", divide="ignore"):
            dt = -(1.0 - n_g * dot(u, v1)) / (1.0 - n_g * dot(u, v2))
            da1 = v1
            da2 = -dt[:, None] * v2
            dg = da2 - da1
            du = (dg - dot(u, dg)[:, None] * u) / length[:, None]
            w1 = np.linalg.norm(v1 - n * u, axis=-1)
            w2 = np.linalg.norm(n * u - v2, axis=-1)
            dw1 = -n * du
            dsn1 = (dw1 - dot(sn1, dw1)[:, None] * sn1) / w1[:, None]
            dw2 = n * du
            dsn2 = (dw2 - dot(sn2, dw2)[:, None] * sn2) / w2[:, None]
        return da1, da2, dsn1, dsn2


def chord_terms(
    pts: F64, nrm: F64, pi: NDArray[np.int64], pj: NDArray[np.int64], both: Mask,
    dpts: F64 | None = None, dnrm: F64 | None = None,
) -> tuple[F64, F64 | None, F64 | None]:
    """Residuals ``(P_j - P_i) . unit(N_i + N_j)`` of the pairs and their derivatives in ``s_i``, ``s_j``."""
    ni, nj = nrm[pi], nrm[pj]
    ssum = ni + nj
    norm = np.sqrt(dot(ssum, ssum))
    with np.errstate(invalid="ignore", divide="ignore"):
        nn = ssum / norm[:, None]
    chord = pts[pj] - pts[pi]
    r = np.where(both, dot(chord, nn), 0.0)
    if dpts is None or dnrm is None:
        return r, None, None
    dn_i, dn_j = dnrm[pi], dnrm[pj]
    with np.errstate(invalid="ignore", divide="ignore"):
        dnn_i = (dn_i - dot(dn_i, nn)[:, None] * nn) / norm[:, None]
        dnn_j = (dn_j - dot(dn_j, nn)[:, None] * nn) / norm[:, None]
    d_i = np.where(both, -dot(dpts[pi], nn) + dot(chord, dnn_i), 0.0)
    d_j = np.where(both, dot(dpts[pj], nn) + dot(chord, dnn_j), 0.0)
    return r, d_i, d_j




@dataclass(frozen=True)
class FrontConstraints:
    """A position cue's terms in the front-range energy.

    Pins add ``pin_weight (s_i - s_pin_i)`` for every pixel of ``pin_mask``
    (the mount plane touching a lens at its vertex). The mode term adds one
    residual::

        w (mean_{i in mode_mask} s_i - s_mode),   w = sigma_r / sigma_mode

    with ``sigma_r`` the RMS pair residual at the start: it moves the
    position mode (all ``s`` together) and leaves the shape to the data.

    Parameters
    ----------
    pin_mask : ndarray of bool, shape (H, W), optional
    pin_target_mm : ndarray, shape (H, W), optional
    pin_weight : float
    mode_mask : ndarray of bool, shape (H, W), optional
    mode_target_mm : float
        Target of the mean front range over ``mode_mask``, mm.
    mode_std_mm : float
        Its standard uncertainty, mm (floored at 1e-3 mm).
    mode_target_map_mm : ndarray, shape (H, W), optional
        Per-pixel targets on ``mode_mask`` (``mode_target_mm`` is their mean):
        :func:`.front_parts.solve_parts` holds each part of the mask at the
        mean of its own pixels' targets (markers).
    """

    pin_mask: Mask | None = None
    pin_target_mm: F64 | None = None
    pin_weight: float = 10.0
    mode_mask: Mask | None = None
    mode_target_mm: float = float("nan")
    mode_std_mm: float = 0.0
    mode_target_map_mm: F64 | None = None

    def stride(self, k: int) -> FrontConstraints:
        """The constraints on a ``k``-strided grid."""
        if k == 1:
            return self

        def sub(a: NDArray[_T] | None) -> NDArray[_T] | None:
            return None if a is None else a[::k, ::k]

        return FrontConstraints(
            sub(self.pin_mask), sub(self.pin_target_mm), self.pin_weight,
            sub(self.mode_mask), self.mode_target_mm, self.mode_std_mm, sub(self.mode_target_map_mm),
        )


@dataclass(frozen=True)
class FrontFit:
    """Result of :func:`gauss_newton`.

    Attributes
    ----------
    s : ndarray, shape (H, W)
        Front ranges, mm (NaN outside the mask).
    iterations : int
    converged : bool
    residual_var_mm2 : float
        Variance of one residual, ``|r|^2 / (rows - unknowns)``.
    mode_curvature : float
        ``|J_data d|^2`` per unknown along the mode ``d = s / median(s)``
        (the data's curvature; a median range change of 1 mm).
    mode_information : float
        ``|J_data d|^2`` in total.
    cue_information : float
        The cue rows' ``|J_cue d|^2``.
    energy_mm2 : float
        Sum of the squared pair residuals (the cue's rows left out).
    last_step_mm : float
        Largest change of a range in the last accepted step, mm (0 where no
        step lowered the cost any more: a minimum to the damping's precision).
    """

    s: F64
    iterations: int
    converged: bool
    residual_var_mm2: float
    mode_curvature: float
    mode_information: float
    cue_information: float
    energy_mm2: float = float("nan")
    last_step_mm: float = float("nan")

    def settled(self, tol_mm: float) -> bool:
        """Converged, or its last step moved no range by more than ``tol_mm``."""
        return bool(self.converged or self.last_step_mm <= tol_mm)

    @property
    def data_std_mm(self) -> float:
        """Standard uncertainty of the median range from the data alone, mm (inf when flat)."""
        if self.mode_information <= 0:
            return float("inf")
        return float(np.sqrt(self.residual_var_mm2 / self.mode_information))

    @property
    def position_std_mm(self) -> float:
        """Standard uncertainty of the median range from the data and the cue, mm."""
        info = self.mode_information + self.cue_information
        return float(np.sqrt(self.residual_var_mm2 / info)) if info > 0 else float("inf")


class _FrontSystem:
    """Residuals, Jacobian and normal equations of the front energy on the unknown pixels."""

    def __init__(self, geo: FrontGeometry, mask: Mask, n: float, n_group: float, cons: FrontConstraints) -> None:
        self.n_unknown = int(mask.sum())
        index = -np.ones(mask.shape, np.int64)
        index[mask] = np.arange(self.n_unknown)
        self.pi, self.pj = pairs(index)
        self.n_pairs = len(self.pi)
        self.model = PixelModel(geo, mask, n, n_group)
        self.pin_idx, self.pin_val = np.zeros(0, np.int64), np.zeros(0)
        self.pin_weight = float(cons.pin_weight)
        if cons.pin_target_mm is not None and cons.pin_mask is not None:
            sel = cons.pin_mask & mask & np.isfinite(cons.pin_target_mm)
            self.pin_idx, self.pin_val = index[sel], cons.pin_target_mm[sel]
        self.mode_idx = np.zeros(0, np.int64)
        if cons.mode_mask is not None and np.isfinite(cons.mode_target_mm):
            self.mode_idx = index[cons.mode_mask & mask]
        self.mode_target = float(cons.mode_target_mm)
        self.mode_std = max(float(cons.mode_std_mm), 1e-3)
        self.mode_weight = 0.0
        diag_idx = np.arange(self.n_unknown)
        self.pat_rows = np.concatenate([diag_idx, self.pi, self.pj])
        self.pat_cols = np.concatenate([diag_idx, self.pj, self.pi])
        self.n_rows = 2 * self.n_pairs + len(self.pin_idx) + (1 if len(self.mode_idx) else 0)
        self._evaluated: tuple[F64, tuple[F64, F64, F64, F64, Mask, F64, F64]] | None = None
        self.csc_order = np.lexsort((self.pat_rows, self.pat_cols))
        self.csc_indices = self.pat_rows[self.csc_order].astype(np.int32)
        self.csc_indptr = np.concatenate([[0], np.cumsum(np.bincount(self.pat_cols, minlength=self.n_unknown))])
        self.csc_indptr = self.csc_indptr.astype(np.int32)

    def calibrate_mode(self, r: F64) -> None:
        """Weight of the mode row from the pair residuals' RMS at the start."""
        if len(self.mode_idx):
            pr = r[: 2 * self.n_pairs]
            var = float(pr @ pr) / max(2 * self.n_pairs - self.n_unknown, 1)
            self.mode_weight = float(np.sqrt(max(var, 1e-12))) / self.mode_std

    def residuals(self, sv: F64, with_jac: bool) -> tuple[F64, Mask, tuple[F64, ...] | None]:
        """Pair residuals of both surfaces, pins and the mode row; feasibility; pair derivatives."""
        if self._evaluated is None or self._evaluated[0] is not sv:
            # An accepted trial step is evaluated again with the Jacobian: its light paths are kept.
            self._evaluated = (sv, self.model.evaluate(sv))
        a1, a2, sn1, sn2, ok, u, length = self._evaluated[1]
        pi, pj = self.pi, self.pj
        both = ok[pi] & ok[pj]
        derivs: tuple[F64, ...] | None = None
        if with_jac:
            da1, da2, dsn1, dsn2 = self.model.derivatives(u, length, sn1, sn2)
            r1, d1i, d1j = chord_terms(a1, sn1, pi, pj, both, da1, dsn1)
            r2, d2i, d2j = chord_terms(a2, sn2, pi, pj, both, da2, dsn2)
            if d1i is None or d1j is None or d2i is None or d2j is None:  # pragma: no cover - with_jac
                raise RuntimeError("chord_terms: derivatives missing")
            derivs = (d1i, d1j, d2i, d2j)
        else:
            r1, _, _ = chord_terms(a1, sn1, pi, pj, both)
            r2, _, _ = chord_terms(a2, sn2, pi, pj, both)
        rc = self.pin_weight * (sv[self.pin_idx] - self.pin_val)
        rm = np.zeros(0)
        if len(self.mode_idx):
            rm = np.array([self.mode_weight * (float(np.mean(sv[self.mode_idx])) - self.mode_target)])
        return np.concatenate([r1, r2, rc, rm]), ok, derivs

    def _mode_vector(self) -> F64:
        a = np.zeros(self.n_unknown)
        np.add.at(a, self.mode_idx, 1.0 / max(len(self.mode_idx), 1))
        return a

    def normal_equations(self, r: F64, derivs: tuple[F64, ...]) -> tuple[F64, F64, F64]:
        """``J^T J`` of the pairs and pins (its diagonal, then its pair entries) and ``J^T r``.

        The mode row is added in :meth:`solve`.
        """
        d1i, d1j, d2i, d2j = derivs
        n_u, pi, pj, np_ = self.n_unknown, self.pi, self.pj, self.n_pairs
        r1, r2 = r[:np_], r[np_ : 2 * np_]
        rc = r[2 * np_ : 2 * np_ + len(self.pin_idx)]
        w2 = np.full(len(self.pin_idx), self.pin_weight**2)
        diag: F64 = np.asarray(
            np.bincount(pi, d1i * d1i + d2i * d2i, n_u) + np.bincount(pj, d1j * d1j + d2j * d2j, n_u)
            + np.bincount(self.pin_idx, w2, n_u),
            dtype=np.float64,
        )
        off: F64 = np.asarray(d1i * d1j + d2i * d2j, dtype=np.float64)
        grad = np.asarray(
            np.bincount(pi, d1i * r1 + d2i * r2, n_u) + np.bincount(pj, d1j * r1 + d2j * r2, n_u)
            + np.bincount(self.pin_idx, self.pin_weight * rc, n_u),
            dtype=np.float64,
        )
        if len(self.mode_idx):
            grad = grad + self.mode_weight * float(r[-1]) * self._mode_vector()
        return diag, off, grad

    def _factor(self, diag: F64, off: F64) -> Callable[[F64], F64]:
        """Solver of ``(J^T J + D) x = b`` with the damped diagonal ``diag`` and the pair entries ``off``."""
        # The pattern is fixed: the matrix is built in CSC order directly (the sparse
        # constructors' conversions cost more than the LU itself on the profile's coarse grids).
        data = np.concatenate([diag, off, off])[self.csc_order]
        matrix = sp.csc_matrix((data, self.csc_indices, self.csc_indptr), shape=(self.n_unknown,) * 2)
        # Symmetric positive definite: a symmetric fill-reducing order (minimum
        # degree on A + A^T) with diagonal pivots is about twice as fast as the default.
        lu = spla.splu(matrix, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
        return lambda b: np.asarray(lu.solve(b))

    def solve(self, diag: F64, off: F64, grad: F64, mu: float) -> F64:
        """LM step ``(J^T J + w^2 a a^T + mu diag) x = -g`` (the rank-one mode row by Woodbury)."""
        a = self._mode_vector() if len(self.mode_idx) else None
        w2 = self.mode_weight**2
        full = diag + (0.0 if a is None else w2 * a * a)
        solve = self._factor(diag + mu * np.maximum(full, 1e-12), off)
        y1 = solve(-grad)
        if a is None:
            return np.asarray(y1, dtype=np.float64)
        y2 = solve(a)
        return np.asarray(y1 - y2 * (w2 * float(a @ y1)) / (1.0 + w2 * float(a @ y2)), dtype=np.float64)

    def mode_terms(self, sv: F64, r: F64, derivs: tuple[F64, ...]) -> tuple[float, float, float]:
        """Residual variance, data information and cue information along ``d = s / median(s)``."""
        d1i, d1j, d2i, d2j = derivs
        direction = sv / float(np.median(sv))
        pi, pj = self.pi, self.pj
        jd = np.concatenate([d1i * direction[pi] + d1j * direction[pj], d2i * direction[pi] + d2j * direction[pj]])
        info_data = float(jd @ jd)
        info_cue = float(np.sum((self.pin_weight * direction[self.pin_idx]) ** 2))
        if len(self.mode_idx):
            info_cue += (self.mode_weight * float(np.mean(direction[self.mode_idx]))) ** 2
        var_r = float(r @ r) / max(self.n_rows - self.n_unknown, 1)
        return var_r, info_data, info_cue


def gauss_newton(
    geo: FrontGeometry,
    s0: F64,
    n: float,
    n_group: float,
    *,
    iterations: int,
    tol: float,
    constraints: FrontConstraints | None = None,
    step_mm: float = 0.0,
) -> FrontFit:
    """Levenberg-Marquardt on the front ranges with both surfaces' normal consistency.

    Residuals (mm), for 4-neighbour pairs ``(i, j)``::

        r1_ij = (A1_j - A1_i) . unit(SN1_i + SN1_j)
        r2_ij = (A2_j - A2_i) . unit(SN2_i + SN2_j)

    plus the cue's terms (:class:`FrontConstraints`). The per-pixel
    derivatives of ``A1, A2, SN1, SN2`` in ``s`` are analytic
    (:meth:`PixelModel.derivatives`); every pair row of the Jacobian has two
    entries, so ``J^T J`` is assembled directly on the fixed pattern of
    neighbour pairs. A pair with an infeasible end contributes nothing; every
    infeasible pixel adds 1e6 to the cost. The iterations end when a step
    moves no range by more than ``tol`` times the median range, or (``step_mm``
    > 0) when a step at the start's damping moves none by more than
    ``step_mm``. The latter only where a constraint holds the position mode
    (the energy's profile): there the step is Gauss-Newton's, which converges
    quadratically; with the mode free, the damping scales the step along that
    nearly flat direction, and small steps add up (a noise-free wedge's front
    stops 0.06 mm short with ``step_mm`` = 1e-3).

    Returns
    -------
    FrontFit
    """
    cons = FrontConstraints() if constraints is None else constraints
    mask = geo.mask & np.isfinite(s0)
    system = _FrontSystem(geo, mask, n, n_group, cons)
    if system.n_unknown == 0:
        return FrontFit(np.where(mask, s0, np.nan), 0, False, float("nan"), 0.0, 0.0, 0.0)
    s_vec = s0[mask].astype(np.float64)
    r_all, ok, derivs = system.residuals(s_vec, True)
    system.calibrate_mode(r_all)
    r_all, ok, derivs = system.residuals(s_vec, True)

    def cost(r: F64, feasible: Mask) -> float:
        # Pixels that lost their physical path count as a large residual.
        return float(r @ r) + 1e6 * float((~feasible).sum())

    c_now, mu, converged, it, last = cost(r_all, ok), _MU_START, False, 0, float("nan")
    while it < iterations and derivs is not None:
        it += 1
        diag, off, grad = system.normal_equations(r_all, derivs)
        accepted = False
        for _ in range(12):
            step = system.solve(diag, off, grad, mu)
            trial = s_vec + step
            r_try, ok_try, _ = system.residuals(trial, False)
            if cost(r_try, ok_try) < c_now:
                accepted = True
                break
            mu *= 5.0
        if not accepted:
            converged, last = c_now <= 1e-20 * max(system.n_unknown, 1), 0.0
            break
        s_vec = trial
        last = float(np.max(np.abs(step)))
        # Under heavy damping a step is small because of mu, not because the minimum is near.
        small = last < tol * float(np.median(s_vec)) or (last < step_mm and mu <= _MU_START)
        mu = max(mu / 5.0, 1e-10)
        r_all, ok, derivs = system.residuals(s_vec, True)
        c_now = cost(r_all, ok)
        if small:
            converged = True
            break
    s = np.full(mask.shape, np.nan)
    s[mask] = s_vec
    if derivs is None:  # pragma: no cover - the Jacobian is always evaluated last
        return FrontFit(s, it, converged, float("nan"), 0.0, 0.0, 0.0)
    var_r, info_data, info_cue = system.mode_terms(s_vec, r_all, derivs)
    pair_r = r_all[: 2 * system.n_pairs]
    return FrontFit(
        s, it, converged, var_r, info_data / system.n_unknown, info_data, info_cue, float(pair_r @ pair_r), last
    )

def upsample(s: F64, factor: float, shape: tuple[int, int]) -> F64:
    """Bilinear upsampling of a strided front-range map to ``shape`` (NaN-aware, in log)."""
    if factor == 1 and s.shape == shape:
        return s
    ok = np.isfinite(s) & (s > 0)  # a range <= 0 is unphysical: filled from its neighbours like a NaN
    logs = np.where(ok, np.log(np.where(ok, s, 1.0)), 0.0)
    if (~ok).any() and ok.any():
        _, (iy, ix) = ndimage.distance_transform_edt(~ok, return_indices=True)
        logs = logs[iy, ix]
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64) / factor
    return np.exp(ndimage.map_coordinates(logs, [vv, uu], order=1, mode="nearest"))


def initial_front(
    geo: FrontGeometry,
    n: float,
    n_group: float,
    normals: F64,
    *,
    start_range_mm: float | None = None,
    start_normal: F64 | None = None,
) -> tuple[F64, float]:
    """Start for the measured-exit solver: a plane, then a quadric, fitted to the pair residuals.

    The front is ``s = |(x, y, 1)| / q(x, y)`` with ``q`` of degree 1 (a plane,
    exactly) then 2, ``(x, y)`` the undistorted ray coordinates. The plane's
    normal starts at the mean closed-form normal; its distance is scanned over
    the camera-board interval (the global position mode), unless
    ``start_range_mm`` (median range, with ``start_normal``) fixes it. Where
    the plate closed form has no root at all, the start plane faces the camera.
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
    m = geo.mask
    x = geo.rays[..., 0] / geo.rays[..., 2]
    y = geo.rays[..., 1] / geo.rays[..., 2]
    rn = 1.0 / geo.rays[..., 2]
    basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)
    index = -np.ones(m.shape, np.int64)
    index[m] = np.arange(int(m.sum()))
    pi, pj = pairs(index)
    every = np.ones(len(pi), bool)
    model = PixelModel(geo, m, n, n_group)

    def s_of(coef: F64) -> F64:
        with np.errstate(invalid="ignore", divide="ignore"):
            return rn / (basis[..., : len(coef)] @ coef)

    def residuals(coef: F64) -> F64:
        s = s_of(coef)
        a1, a2, sn1, sn2, _, _, _ = model.evaluate(s[m])
        r1, _, _ = chord_terms(a1, sn1, pi, pj, every)
        r2, _, _ = chord_terms(a2, sn2, pi, pj, every)
        # Infeasible pixels: a fixed large residual keeps the vector's length.
        return np.nan_to_num(np.concatenate([r1, r2]), nan=10.0, posinf=10.0, neginf=10.0)

    finite = m & np.isfinite(normals).all(axis=-1)
    if start_normal is not None:
        nbar = np.asarray(start_normal, dtype=np.float64).copy()
    elif finite.sum() >= 1:
        nbar = np.mean(normals[finite], axis=0)
    else:
        # No plate closed-form root anywhere (strong deflection): start facing the camera.
        nbar = -np.mean(geo.rays[m], axis=0)
    nbar /= np.linalg.norm(nbar)
    along = float(np.median(-dot(geo.rays[m], np.broadcast_to(nbar, geo.rays[m].shape))))
    p_med = float(np.median(dot(geo.board1, geo.rays)[m]))

    def plane(range_mm: float) -> F64:
        # Plane nbar . X = d through the point at range_mm on the median ray.
        d = -range_mm * along
        return np.array([nbar[2], nbar[0], nbar[1]]) / d

    if start_range_mm is not None:
        starts = [plane(start_range_mm)]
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


