"""The board-glass second return's distance error (the model of :mod:`glassgauge.reconstruct.multipath`).

A second return of relative amplitude ``r`` whose extra one-way path is the
board-glass gap ``t`` shifts the phase at modulation frequency ``f`` by
``atan2(r sin(t / s_f), 1 + r cos(t / s_f))``, ``s_f = c / 4 pi f``; the
fused distance (weights ``w_f``) is off by ``eps(t; r)``, to first order
``r G(t)`` with ``G(t) = sum_f w_f s_f sin(t / s_f)``. Where a depth curve
(wiggling) is applied, both returns are wiggled at their own distances and
the curve acts on the fused one (:func:`wiggled_multipath_error_mm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from glassgauge import tof
from glassgauge.reconstruct.depth_curve import DepthCurve

__all__ = [
    "ReturnPair",
    "curve_wiggle_mm",
    "multipath_error_mm",
    "multipath_harmonics_mm",
    "multipath_response_mm",
    "refitted_error_mm",
    "series_order",
    "truncated_normal_moments",
    "wiggled_multipath_error_mm",
    "wiggled_multipath_response_mm",
]

F64 = NDArray[np.float64]

def _phase_scales(profile: tof.ToFProfile | None) -> list[tuple[float, float]]:
    """``(w_f, s_f)`` per modulation frequency, ``s_f = c / 4 pi f`` (a path ``t`` has phase ``t / s_f``)."""
    prof = tof.KINECT_V2_TOF if profile is None else profile
    return [
        (float(w), tof.SPEED_OF_LIGHT_MM_S / (4.0 * math.pi * f))
        for f, w in zip(prof.freqs_hz, prof.weights, strict=True)
    ]


def multipath_response_mm(gap_mm: ArrayLike, profile: tof.ToFProfile | None = None) -> F64:
    """``G(t) = sum_f w_f s_f sin(t / s_f)``: fused distance error per unit strength, mm (first order)."""
    t = np.asarray(gap_mm, dtype=np.float64)
    out = np.zeros_like(t)
    for w, scale in _phase_scales(profile):
        out += w * scale * np.sin(t / scale)
    return out


def multipath_error_mm(gap_mm: ArrayLike, strength: ArrayLike, profile: tof.ToFProfile | None = None) -> F64:
    """Exact fused distance error ``eps(t; r)`` of a second return (module docstring), mm."""
    t = np.asarray(gap_mm, dtype=np.float64)
    r = np.asarray(strength, dtype=np.float64)
    out = np.zeros(np.broadcast_shapes(t.shape, r.shape))
    for w, scale in _phase_scales(profile):
        out += w * scale * np.arctan2(r * np.sin(t / scale), 1.0 + r * np.cos(t / scale))
    return out


def series_order(r_max: float, tol: float = 1e-7) -> int:
    """Terms of ``atan2(r sin p, 1 + r cos p) = sum_n (-1)^(n+1) r^n sin(n p) / n`` within ``tol`` rad for ``r_max``."""
    return int(min(max(math.ceil(math.log(tol) / math.log(r_max)), 4), 64)) if 0 < r_max < 1 else 64


def multipath_harmonics_mm(gap_mm: ArrayLike, order: int, profile: tof.ToFProfile | None = None) -> F64:
    """``H_n(t) = (-1)^(n+1) / n sum_f w_f s_f sin(n t / s_f)``, n = 1..order, shape (order, ...), mm.

    The power series of :func:`multipath_error_mm`: ``eps(t; r) = sum_n r^n H_n(t)``
    for ``r < 1`` (:func:`series_order` terms for a tolerance); ``H_1 = G``.
    """
    t = np.asarray(gap_mm, dtype=np.float64)
    out = np.zeros((order, *t.shape))
    for w, scale in _phase_scales(profile):
        phase = t / scale
        # sin((n + 1) p) = 2 cos p sin(n p) - sin((n - 1) p): one sine and one cosine per frequency.
        two_cos, prev, cur = 2.0 * np.cos(phase), np.zeros_like(phase), np.sin(phase)
        for n in range(order):
            out[n] += w * scale * (1.0 if n % 2 == 0 else -1.0) / (n + 1) * cur
            prev, cur = cur, two_cos * cur - prev
    return out


def curve_wiggle_mm(curve: DepthCurve, path_mm: ArrayLike, n_iter: int = 4) -> F64:
    """The curve's error at the true path ``D``: ``W(D) = w_c(D + W(D))``, NaN outside its calibrated range.

    The curve is indexed by the measured path ``d = D + W(D)``; the fixed
    point converges as ``|w_c'|^n`` (a few 1e-2 per step).
    """
    d = np.asarray(path_mm, dtype=np.float64)
    w = np.zeros_like(d)
    for _ in range(n_iter):
        w = curve.correction_mm(d + w)
    return w


def wiggled_multipath_error_mm(
    gap_mm: ArrayLike,
    strength: ArrayLike,
    path_mm: ArrayLike,
    curve: DepthCurve | None = None,
    profile: tof.ToFProfile | None = None,
    outside_mm: float | None = None,
) -> F64:
    """Fused error of a direct return at ``D`` and a second at ``D + t``, each wiggled, after the curve, mm.

    A range-periodic error ``W`` (wiggling) shifts each return's phase at its
    own distance before the phasors add (it is linear in the correlation
    samples), so the second return sits at the effective gap
    ``g = t + W(D + t) - W(D)`` from the wiggled direct one, and the fused
    distance is ``x + eps(g; r)`` with ``x = D + W(D)``. The curve applied to
    the fused distance then removes ``w_c(x + eps)`` instead of ``w_c(x)``::

        delta(t, D; r) = eps(g; r) - [w_c(x + eps(g; r)) - w_c(x)]  ~  eps(g; r) (1 - w_c'(x))

    ``W`` is the curve's own (:func:`curve_wiggle_mm`; each frequency is taken
    to wiggle alike). Without a curve it is :func:`multipath_error_mm`; NaN
    where ``D`` is outside the curve's range, and where ``D + t`` is, unless
    ``outside_mm`` stands for ``W(D + t)`` there.
    """
    if curve is None:
        return multipath_error_mm(gap_mm, strength, profile)
    t = np.asarray(gap_mm, dtype=np.float64)
    d = np.asarray(path_mm, dtype=np.float64)
    w_direct = curve_wiggle_mm(curve, d)
    w_far = curve_wiggle_mm(curve, d + t)
    if outside_mm is not None:
        w_far = np.where(np.isnan(w_far) & np.isfinite(d + t), outside_mm, w_far)
    eps = multipath_error_mm(t + w_far - w_direct, strength, profile)
    x = d + w_direct
    return np.asarray(eps - (curve.correction_mm(x + eps) - curve.correction_mm(x)), dtype=np.float64)


def wiggled_multipath_response_mm(
    gap_mm: ArrayLike,
    path_mm: ArrayLike,
    curve: DepthCurve | None = None,
    profile: tof.ToFProfile | None = None,
    outside_mm: float | None = None,
) -> F64:
    """First order in ``r`` of :func:`wiggled_multipath_error_mm`, per unit strength, mm (``G(g) (1 - w_c'(x))``)."""
    if curve is None:
        return multipath_response_mm(gap_mm, profile)
    h = 1e-6
    return wiggled_multipath_error_mm(gap_mm, h, path_mm, curve, profile, outside_mm) / h


@dataclass(frozen=True, eq=False)
class ReturnPair:
    """Pixels' gaps at positions 1 and K, their direct paths and the depth curve applied (None: none).

    ``outside_mm`` stands for the wiggle where a second return's path is
    beyond the curve's range (:func:`wiggled_multipath_error_mm`).
    """

    t1: F64
    tk: F64
    d1: F64
    dk: F64
    curve: DepthCurve | None = None
    outside_mm: float | None = None

    def error(self, r: F64 | float, last: bool = False) -> F64:
        """``delta`` at position 1 (or K) for strength ``r``, mm."""
        gap, path = (self.tk, self.dk) if last else (self.t1, self.d1)
        return wiggled_multipath_error_mm(gap, r, path, self.curve, None, self.outside_mm)

    def difference(self, r: F64 | float) -> F64:
        """The model of ``m``: ``delta_K - delta_1``, mm."""
        return self.error(r, last=True) - self.error(r)

    def response(self, last: bool | None = None) -> F64:
        """First order per unit strength of ``delta_1`` (``last`` False), ``delta_K`` (True) or ``m`` (None)."""
        first = wiggled_multipath_response_mm(self.t1, self.d1, self.curve, None, self.outside_mm)
        if last is False:
            return first
        far = wiggled_multipath_response_mm(self.tk, self.dk, self.curve, None, self.outside_mm)
        return far if last else far - first

    def shifted(self, dt_mm: float) -> ReturnPair:
        """The same with both gaps longer by ``dt_mm``."""
        return replace(self, t1=self.t1 + dt_mm, tk=self.tk + dt_mm)


def refitted_error_mm(pair: ReturnPair, m: F64, var: F64) -> float:
    """Mean position-1 error ``r mean(dG_1)`` with ``r = sum w dG m / sum w dG^2`` (first order in ``r``), mm."""
    w = 1.0 / var
    x = pair.response()
    r = float(np.sum(w * x * m) / max(float(np.sum(w * x * x)), 1e-300))
    return r * float(np.mean(pair.response(last=False)))


def truncated_normal_moments(mean: float, sigma: float) -> tuple[float, float]:
    """Mean and standard deviation of ``N(mean, sigma^2)`` truncated to ``[0, inf)``.

    With ``a = -mean / sigma`` and ``lam = phi(a) / (1 - Phi(a))``: mean
    ``mean + sigma lam``, variance ``sigma^2 (1 + a lam - lam^2)``.
    """
    if not sigma > 0:
        return max(mean, 0.0), 0.0
    a = -mean / sigma
    # erfcx keeps phi(a) / (1 - Phi(a)) finite for a far in the tail.
    lam = math.sqrt(2.0 / math.pi) / float(special.erfcx(a / math.sqrt(2.0)))
    var = 1.0 + a * lam - lam * lam
    return mean + sigma * lam, sigma * math.sqrt(max(var, 0.0))
