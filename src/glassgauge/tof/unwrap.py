"""Multi-frequency phase unwrapping and fusion (libfreenect2's dealiasing, solved exactly).

The frequencies are integer multiples ``m_f`` of a base frequency ``f_0``
(80, 16, 120 MHz = 10, 2, 15 x 8 MHz), so the unwrapped phases
``Phi_f = 2 pi (p_f + n_f)`` of a distance ``d`` lie on the line
``Phi = 2 pi m d / U`` with ``U = c / (2 f_0)`` the joint unambiguous range
(18.737 m for the Kinect v2). :func:`unwrap_phases` picks the wrap counts
``n_f`` whose phase vector is closest to that line and fuses the unwrapped
distances with the weights ``w_f``.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.tof.profile import ToFProfile
from glassgauge.validation import ParameterError

__all__ = ["unwrap_phases"]

F64 = NDArray[np.float64]


def _combine(coef: NDArray[np.floating], arrays: NDArray[np.floating]) -> NDArray[np.floating]:
    """``coef @ arrays`` for a small ``(M, F)`` matrix and ``(F, ...)`` arrays.

    Explicit sums over the few coefficients: BLAS matmul with an inner dimension
    of 2-3 spawns threads that cost more than the arithmetic on a shared CPU.
    """
    out = np.zeros((coef.shape[0], *arrays.shape[1:]), dtype=arrays.dtype)
    for i in range(coef.shape[0]):
        for j in range(coef.shape[1]):
            if coef[i, j] != 0:
                out[i] += coef[i, j] * arrays[j]
    return out



@functools.lru_cache(maxsize=16)
def _unwrap_lattice(ratios: tuple[int, ...]) -> tuple[F64, F64, F64]:
    """Integer bases for unwrapping with the frequency ratios ``m``.

    Returns ``K`` (F-1, F), a Lagrange-reduced basis of the integer vectors
    orthogonal to ``m``; ``N`` (F, F-1) with ``K N = I``; and ``Q = (K K^T)^-1``.
    """
    n_f = len(ratios)
    vec = list(ratios)
    unimod = np.eye(n_f, dtype=np.int64)
    # Extended Euclid by row operations: unimod @ m ends as (gcd, 0, ..., 0) up to order.
    while np.count_nonzero(vec) > 1:
        piv = min((i for i in range(n_f) if vec[i] != 0), key=lambda i: abs(vec[i]))
        for j in range(n_f):
            if j != piv and vec[j] != 0:
                q = vec[j] // vec[piv]
                vec[j] -= q * vec[piv]
                unimod[j] -= q * unimod[piv]
    piv = int(np.flatnonzero(vec)[0])
    unimod[[0, piv]] = unimod[[piv, 0]]
    basis = unimod[1:].astype(np.float64)
    if n_f == 3:
        # Lagrange reduction, so the closest lattice point is within +-1 of Babai's.
        b1, b2 = basis
        while True:
            if b1 @ b1 > b2 @ b2:
                b1, b2 = b2, b1
            mu = np.rint((b1 @ b2) / (b1 @ b1))
            if mu == 0:
                break
            b2 = b2 - mu * b1
        basis = np.stack([b1, b2])
    lift: F64 = np.rint(np.linalg.inv(unimod.astype(np.float64)))[:, 1:]
    qform: F64 = np.zeros((0, 0))
    if n_f > 1:
        # basis = V @ unimod[1:] with V = basis @ lift unimodular: undo V on the lift.
        lift = np.rint(lift @ np.linalg.inv(basis @ lift))
        qform = np.asarray(np.linalg.inv(basis @ basis.T), dtype=np.float64)
    for arr in (basis, lift, qform):
        arr.setflags(write=False)
    return basis, lift, qform


def unwrap_phases(phase_rad: ArrayLike, profile: ToFProfile) -> tuple[F64, F64]:
    """Multi-frequency phase unwrapping and fusion.

    With ``p_f = phi_f / (2 pi)`` the wrapped cycles and ``m_f`` the frequency
    ratios, noise-free unwrapped cycles ``v = p + n`` (``n`` integer wrap
    counts) lie on the line ``m x``, ``x = d / U`` (``U`` the joint unambiguous
    range). The wrap counts chosen minimise the residual::

        r = 2 pi |v - m (v . m) / |m|^2|        (rad)

    over all integer ``n``, exactly: with ``K`` a reduced basis of the integer
    vectors orthogonal to ``m``, ``r^2 / (2 pi)^2 = y^T (K K^T)^-1 y`` with
    ``y = K p + j`` and ``j = K n`` ranging over all integer vectors, a closest
    vector problem in F - 1 dimensions solved by rounding and checking the
    neighbours. The fused distance is ``d = U * mod(sum_f w_f v_f / m_f, 1)``.

    Parameters
    ----------
    phase_rad : array_like, shape (F, ...)
        Wrapped phase per frequency, rad, in ``profile.freqs_hz`` order.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    distance_mm : ndarray, shape (...)
        Fused one-way distance in ``[0, U)``, mm, float64.
    consistency_rad : ndarray, shape (...)
        Residual ``r`` of the chosen wrap counts, rad, float64.
    """
    phase = np.asarray(phase_rad)
    if phase.ndim < 1 or phase.shape[0] != profile.n_freqs:
        raise ParameterError("phase_rad", f"expected shape (F, ...) with F = {profile.n_freqs}, got {phase.shape}")
    out_shape = phase.shape[1:]
    n_f = profile.n_freqs
    # float32 phases (decode_raw's) are searched in float32: the residual needs far less
    # precision than the distance, which is always accumulated in float64.
    work: type[np.floating[Any]] = np.float32 if phase.dtype == np.float32 else np.float64
    cycles: NDArray[np.floating[Any]] = phase.reshape(n_f, -1).astype(work)
    cycles *= work(1.0 / (2.0 * np.pi))
    # x - floor(x) is np.mod(x, 1) without its slow sign handling.
    cycles -= np.floor(cycles)
    basis, lift, qform = _unwrap_lattice(profile.wrap_ratios)
    n_dim = basis.shape[0]
    y = _combine(basis.astype(work), cycles)
    j_round = np.rint(y)
    frac = y - j_round
    # r^2 of the neighbour j = s - j_round is base + s . grad + s^T Q s.
    grad = _combine((2.0 * qform).astype(work), frac)
    base = work(0.5) * np.sum(frac * grad, axis=0)
    steps = np.array(list(itertools.product((0.0, -1.0, 1.0), repeat=n_dim)))
    steps = steps.reshape(3**n_dim, n_dim)
    best_r2 = base.copy()
    best_idx = np.zeros(base.shape, dtype=np.uint8)
    r2 = np.empty_like(base)
    better = np.empty(base.shape, dtype=bool)
    for idx in range(1, len(steps)):
        s = steps[idx]
        np.add(base, work(s @ qform @ s), out=r2)
        for i in range(n_dim):
            if s[i] > 0:
                r2 += grad[i]
            elif s[i] < 0:
                r2 -= grad[i]
        np.less(r2, best_r2, out=better)
        np.copyto(best_r2, r2, where=better)
        np.copyto(best_idx, idx, where=better)
    # d = U frac(sum_f c_f v_f) with c_f = w_f / m_f and v = p + N j: the wrap counts
    # enter through the F - 1 coefficients c N, and the sum is accumulated in float64.
    coef = profile.weights / np.asarray(profile.wrap_ratios, dtype=np.float64)
    joint = np.multiply(cycles[0], coef[0], dtype=np.float64)
    for f_idx in range(1, n_f):
        joint += np.multiply(cycles[f_idx], coef[f_idx], dtype=np.float64)
    for i, coef_j in enumerate(coef @ lift):
        j_i = np.take(steps[:, i], best_idx)
        j_i -= j_round[i]
        j_i *= coef_j
        joint += j_i
    joint -= np.floor(joint)
    joint *= profile.joint_unambiguous_mm
    consistency = np.maximum(best_r2, 0.0).astype(np.float64)
    np.sqrt(consistency, out=consistency)
    consistency *= 2.0 * np.pi
    return joint.reshape(out_shape), consistency.reshape(out_shape)
