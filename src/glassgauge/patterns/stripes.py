"""Gray-code decoding of one board axis: stripe index, sub-stripe position, confidence.

With inverses ``d_b = I_b - I_bi``, otherwise ``d_b = I_b - (I_white +
I_black) / 2``; bit ``b`` is ``d_b > 0`` and Gray code to binary gives the
stripe index ``k`` (stripe ``[k w, (k + 1) w)``). The two boundaries of stripe
``k`` are edges of two known bits (:func:`~glassgauge.patterns.gray.boundary_bit`);
their normalised signals ``a = |d_b| / m`` (``m`` the local white-black
modulation) grow from 0 at their edge, so

    x_gray = (k + a_L / (a_L + a_R)) w

is 0 at the left edge, 1 at the right and ``k + 1/2`` midway, whatever the
blur. Its standard deviation is the propagated noise of ``a_L / (a_L + a_R)``
and the model error :data:`~glassgauge.patterns.params.GRAY_MODEL_RMS_STRIPES`
``w`` in quadrature (``w / sqrt(12)`` without refinement). The log-confidence
is ``log Phi(z_min)``, ``z_min`` the smallest ``|d_b| / sigma_d`` over the bits
that do not bound the pixel's stripe (a flip of a bounding bit moves the pixel
by one stripe at most, next to the boundary it straddles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

from glassgauge.patterns.gray import boundary_bit, gray_to_binary
from glassgauge.patterns.params import GRAY_MODEL_RMS_STRIPES, DecodeParams
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = ["GrayAxis", "decode_gray_axis"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class GrayAxis:
    """The Gray-code position of every pixel along one board axis.

    Parameters
    ----------
    position_mm : ndarray of float64, shape (H, W)
        ``x_gray``, board mm (module docstring).
    sigma_mm : ndarray of float64, shape (H, W)
        Its standard deviation, mm.
    log_confidence : ndarray of float64, shape (H, W)
        ``log Phi(z_min)`` of the bits that do not bound the stripe.
    """

    position_mm: F64
    sigma_mm: F64
    log_confidence: F64


def decode_gray_axis(
    frames: dict[str, F32],
    spec: BoardPatternSpec,
    axis: str,
    levels: tuple[F32, F32, F32, F32],
    params: DecodeParams,
) -> GrayAxis:
    """Decode the Gray frames of one axis (module docstring).

    Parameters
    ----------
    frames : dict of str to ndarray of float32, shape (H, W)
        The stack by pattern name.
    spec : BoardPatternSpec
        What the board showed.
    axis : {"x", "y"}
        Which frames (``gx..`` or ``gy..``).
    levels : (white, black, modulation, noise)
        Per-pixel white and black levels, their difference and the IR noise
        ``sigma_I``, each float32 ``(H, W)``.
    params : DecodeParams
        ``refine_gray`` chooses the sub-stripe position.

    Returns
    -------
    GrayAxis
    """
    white, black, modulation, noise = levels
    bits = spec.bits_x if axis == "x" else spec.bits_y
    w = spec.stripe_width_x_mm if axis == "x" else spec.stripe_width_y_mm
    h, wid = white.shape
    if spec.inverse:
        d = np.stack([frames[f"g{axis}{b:02d}"] - frames[f"g{axis}{b:02d}i"] for b in range(bits)])
        m_eff = modulation
        sigma_d = np.float32(np.sqrt(2.0)) * noise
    else:
        thr = 0.5 * (white + black)
        d = np.stack([frames[f"g{axis}{b:02d}"] - thr for b in range(bits)])
        m_eff = 0.5 * modulation
        sigma_d = np.float32(np.sqrt(1.5)) * noise
    code = np.zeros((h, wid), np.int64)
    for b in range(bits):
        code |= (d[b] > 0).astype(np.int64) << (bits - 1 - b)
    k = gray_to_binary(code)
    absd = np.abs(d, out=d)
    b_left = boundary_bit(k, bits)
    b_right = boundary_bit(k + 1, bits)
    inv_m = 1.0 / np.maximum(m_eff, np.float32(1e-12))
    idx_left = np.where(b_left >= 0, b_left, b_right)[None]
    idx_right = np.where(b_right >= 0, b_right, b_left)[None]
    a_left = np.where(b_left >= 0, np.take_along_axis(absd, idx_left, 0)[0] * inv_m, 1.0)
    a_right = np.where(b_right >= 0, np.take_along_axis(absd, idx_right, 0)[0] * inv_m, 1.0)
    a_left, a_right = np.minimum(a_left, 1.0), np.minimum(a_right, 1.0)
    # The bounding bits may be uncertain: a flip moves the pixel next to the boundary it straddles.
    np.put_along_axis(absd, idx_left, np.inf, 0)
    np.put_along_axis(absd, idx_right, np.inf, 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_min = absd.min(axis=0) / sigma_d
    log_conf = special.log_ndtr(np.nan_to_num(z_min, nan=0.0, posinf=40.0).astype(np.float64))

    sigma_a = sigma_d / np.maximum(m_eff, 1e-12)
    if params.refine_gray:
        total = a_left + a_right
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(total > 0, a_left / total, 0.5)
            sigma_frac = sigma_a * np.sqrt(a_left**2 + a_right**2) / np.maximum(total, 1e-6) ** 2
        gray_pos = (k + frac) * w
        sigma_gray = w * np.sqrt(sigma_frac.astype(np.float64) ** 2 + GRAY_MODEL_RMS_STRIPES**2)
    else:
        gray_pos = (k + 0.5) * w
        sigma_gray = np.full((h, wid), w / np.sqrt(12.0))
    return GrayAxis(np.asarray(gray_pos, np.float64), np.asarray(sigma_gray, np.float64), log_conf)
