"""Phase decoding of one board axis and its combination with the Gray position.

With ``K`` fringe frames ``I_k = A + M cos(2 pi x / P - 2 pi k / K)``,
``C = sum_k I_k cos(2 pi k / K)``, ``S = sum_k I_k sin(2 pi k / K)``,
``phi = atan2(S, C)`` and ``M = 2 sqrt(C^2 + S^2) / K``. The fringe gives
``x mod P``; the period is taken from the Gray position,

    x = P (phi / 2 pi + round((x_gray - P phi / 2 pi) / P)),

which never jumps by a period while ``|x_gray - x| < P / 2``. The fringe
position's standard deviation is ``P / (2 pi) sqrt(2 / K) sigma_I / M`` and
the model error :data:`~glassgauge.patterns.params.PHASE_MODEL_RMS_STRIPES`
``w`` in quadrature; its log-confidence adds ``log Phi`` of the unwrapping
margin ``(P/2 - |x - x_gray|) / sigma``. Where the fringe amplitude is not
above ``min_snr sigma_I`` (and :data:`~glassgauge.patterns.params.MIN_CONTRAST_REL`
of the white level) the pixel keeps its Gray position and uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

from glassgauge.patterns.params import MIN_CONTRAST_REL, PHASE_MODEL_RMS_STRIPES, DecodeParams
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.patterns.stripes import GrayAxis

__all__ = ["AxisDecode", "combine_with_fringes", "fringe_phase"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class AxisDecode:
    """The decoded position of every pixel along one board axis.

    Parameters
    ----------
    position_mm, sigma_mm : ndarray of float64, shape (H, W)
        Board coordinate and its standard deviation, mm.
    log_confidence : ndarray of float64, shape (H, W)
        Log of the axis' share of the confidence (Gray bits and unwrapping).
    from_fringes : ndarray of bool, shape (H, W)
        Pixels whose position comes from the fringes.
    agrees : ndarray of bool, shape (H, W)
        Pixels whose fringe position lies within ``0.6 w`` of the Gray one (all
        ``True`` without fringes): the stack-order check counts them.
    """

    position_mm: F64
    sigma_mm: F64
    log_confidence: F64
    from_fringes: B
    agrees: B

    @classmethod
    def from_gray(cls, gray: GrayAxis) -> AxisDecode:
        """The Gray position alone (no fringes decoded)."""
        shape = gray.position_mm.shape
        return cls(gray.position_mm, gray.sigma_mm, gray.log_confidence, np.zeros(shape, bool), np.ones(shape, bool))


def fringe_phase(frames: dict[str, F32], spec: BoardPatternSpec, axis: str) -> tuple[F64, F64]:
    """Phase and amplitude of the fringe frames of one axis (module docstring).

    Parameters
    ----------
    frames : dict of str to ndarray of float32, shape (H, W)
        The stack by pattern name; needs ``p{axis}0 .. p{axis}{K-1}``.
    spec : BoardPatternSpec
        ``phase_steps`` is ``K``.
    axis : {"x", "y"}

    Returns
    -------
    phase_rad : ndarray of float64, shape (H, W)
        ``phi`` in ``[0, 2 pi)``.
    amplitude : ndarray of float64, shape (H, W)
        ``M``, IR units.
    """
    steps = spec.phase_steps
    delta = 2.0 * np.pi * np.arange(steps) / steps
    fr = [frames[f"p{axis}{i}"].astype(np.float64) for i in range(steps)]
    c = sum(f * np.cos(dl) for f, dl in zip(fr, delta, strict=True))
    s = sum(f * np.sin(dl) for f, dl in zip(fr, delta, strict=True))
    phase = np.mod(np.arctan2(s, c), 2.0 * np.pi)
    amp = (2.0 / steps) * np.hypot(c, s)
    return np.asarray(phase, np.float64), np.asarray(amp, np.float64)


def combine_with_fringes(
    gray: GrayAxis,
    phase_rad: F64,
    amplitude: F64,
    stripe_mm: float,
    period_mm: float,
    steps: int,
    white_noise: tuple[F32, F32],
    params: DecodeParams,
) -> AxisDecode:
    """Unwrap the fringe phase with the Gray position and keep the better of both (module docstring).

    Parameters
    ----------
    gray : GrayAxis
        The Gray position of the same axis.
    phase_rad, amplitude : ndarray of float64, shape (H, W)
        From :func:`fringe_phase`.
    stripe_mm, period_mm : float
        Finest stripe ``w`` and fringe period ``P``, mm.
    steps : int
        Fringe steps ``K``.
    white_noise : (white, noise)
        White level and IR noise ``sigma_I``, float32 ``(H, W)``.
    params : DecodeParams
        ``min_snr`` decides where the fringes are readable.

    Returns
    -------
    AxisDecode
    """
    white, noise = white_noise
    gray_pos, sigma_gray = gray.position_mm, gray.sigma_mm
    period, amp, w = period_mm, amplitude, stripe_mm
    frac_pos = phase_rad / (2.0 * np.pi) * period
    phase_pos = frac_pos + period * np.round((gray_pos - frac_pos) / period)
    residual = np.abs(phase_pos - gray_pos)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_noise = period / (2.0 * np.pi) * np.sqrt(2.0 / steps) * noise / amp
        sigma_phase = np.hypot(sigma_noise, PHASE_MODEL_RMS_STRIPES * w)
        # Unwrapping picks the wrong period once the Gray position is off by more than P/2.
        margin = (0.5 * period - residual) / np.hypot(sigma_gray, sigma_phase)
        # Fringes blurred or too dark to read: the pixel keeps its Gray position.
        fringe = (amp > params.min_snr * noise) & (amp > MIN_CONTRAST_REL * np.abs(white))
    position = np.where(fringe, phase_pos, gray_pos)
    sigma = np.where(fringe, sigma_phase, sigma_gray)
    unwrap = special.log_ndtr(np.nan_to_num(margin, nan=-40.0, posinf=40.0))
    log_conf = gray.log_confidence + np.where(fringe, unwrap, 0.0)
    # Even unrefined, a right Gray position is within w/2 of the fringe position.
    agree = residual <= 0.6 * w
    return AxisDecode(position, sigma, log_conf, fringe, agree)
