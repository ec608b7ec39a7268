"""White and black levels, modulation and noise of a board's IR stack.

The levels come from the ``white``/``black`` frames or, without them, from the
Gray frames and their inverses: each pair ``(G, G_inv)`` shows white where the
other shows black, so ``|G - G_inv| = W - K`` (the modulation ``M``) and
``G + G_inv = W + K``. The same sums give the IR noise: pattern plus inverse is
one image for every bit (blur is linear), so their spread over the bits of both
axes estimates ``sigma_I`` (``var = 2 sigma_I^2``); without inverses the
residual of the ``K >= 4`` fringe fit does (:mod:`glassgauge.patterns.decode`,
step 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.params import MIN_CONTRAST_REL, DecodeParams
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = [
    "IRLevels",
    "check_stack",
    "estimate_noise",
    "ir_levels",
    "levels_from_inverse_pairs",
    "modulation_floor",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def _box_mean(img: NDArray[np.floating], size: int) -> NDArray[np.floating]:
    """Mean over a ``size`` x ``size`` box (edges repeated); ``size = 1`` returns ``img``."""
    return img if size == 1 else ndimage.uniform_filter(img, size, mode="nearest")


def estimate_noise(frames: dict[str, F32], spec: BoardPatternSpec, level: F32, params: DecodeParams) -> F32:
    """Per-frame IR noise ``sigma_I`` of every pixel, estimated from the stack itself.

    With inverses, ``var = var_b(I_b + I_bi) / 2`` over the Gray bits of both
    axes; else, with ``K >= 4`` fringe steps, the residual of the least-squares
    sinusoid over ``2 (K - 3)`` degrees of freedom; else
    ``params.noise_rel_fallback |level|``. Smoothed over
    ``params.noise_window_px``.

    Parameters
    ----------
    frames : dict of str to ndarray of float32, shape (H, W)
        The stack by pattern name.
    spec : BoardPatternSpec
        What the board showed.
    level : ndarray of float32, shape (H, W)
        Mean level ``(W + K) / 2``, for the fallback.
    params : DecodeParams
        Noise window and fallback.

    Returns
    -------
    ndarray of float32, shape (H, W)
        ``sigma_I``, IR units.
    """
    if spec.inverse:
        sums = [
            frames[f"g{ax}{b:02d}"] + frames[f"g{ax}{b:02d}i"]
            for ax, bits in (("x", spec.bits_x), ("y", spec.bits_y))
            for b in range(bits)
        ]
        var = np.var(np.stack(sums), axis=0, ddof=1) / 2.0
    elif spec.phase_steps >= 4:
        steps = spec.phase_steps
        delta = 2.0 * np.pi * np.arange(steps) / steps
        rss = np.zeros(level.shape, np.float64)
        for ax in ("x", "y"):
            fr = np.stack([frames[f"p{ax}{i}"].astype(np.float64) for i in range(steps)])
            mean = fr.mean(0)
            c = np.tensordot(np.cos(delta), fr, 1)
            s = np.tensordot(np.sin(delta), fr, 1)
            # Residual of the least-squares sinusoid: sum I^2 - K A^2 - (2/K)(C^2 + S^2).
            rss += np.maximum((fr**2).sum(0) - steps * mean**2 - (2.0 / steps) * (c**2 + s**2), 0.0)
        var = rss / (2 * (steps - 3))
    else:
        return (params.noise_rel_fallback * np.abs(level)).astype(np.float32)
    # A box filter in float32 can round a zero variance slightly below zero.
    return np.sqrt(np.maximum(_box_mean(var.astype(np.float32), params.noise_window_px), 0.0)).astype(np.float32)


def modulation_floor(white: F32, ok: B) -> float:
    """Absolute least modulation: :data:`MIN_CONTRAST_REL` of the median white level of the lit pixels."""
    lit = white[ok & (white > 0)]
    return float(MIN_CONTRAST_REL * np.median(lit)) if lit.size else 0.0


@dataclass(frozen=True, eq=False)
class IRLevels:
    """White and black level and IR noise of every pixel of one IR stack.

    Parameters
    ----------
    white, black : ndarray of float32, shape (H, W)
        The board's all-white and all-black levels: the ``white`` and
        ``black`` frames, or without them ``(L + M) / 2`` and ``(L - M) / 2``
        from the Gray pairs (``L`` the mean of pattern + inverse, ``M`` the
        median of ``|pattern - inverse|``).
    noise : ndarray of float32, shape (H, W)
        Per-frame IR noise ``sigma_I`` estimated from the stack itself (module
        docstring, step 4), IR units.
    """

    white: F32
    black: F32
    noise: F32


def levels_from_inverse_pairs(
    frames: dict[str, NDArray[np.float32]], spec: BoardPatternSpec
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating]]:
    """White and black levels and the modulation from the Gray frames and their inverses.

    Each pair ``(G, G_inv)`` shows white where the other shows black, so
    ``|G - G_inv|`` is the modulation ``M = W - K`` and ``G + G_inv = W + K``;
    the median and mean over the pairs give ``W = (L + M) / 2``, ``K = (L - M) / 2``.
    """
    pairs = [
        (frames[f"g{a}{b:02d}"], frames[f"g{a}{b:02d}i"])
        for a, n in (("x", spec.bits_x), ("y", spec.bits_y))
        for b in range(n)
    ]
    modulation = np.median(np.stack([np.abs(p - q) for p, q in pairs]), axis=0)
    level = np.mean(np.stack([p + q for p, q in pairs]), axis=0)
    return 0.5 * (level + modulation), 0.5 * (level - modulation), modulation


def ir_levels(ir: ArrayLike, spec: BoardPatternSpec, params: DecodeParams | None = None) -> IRLevels:
    """White level, black level and noise of an IR stack, as :func:`decode_board` estimates them.

    Parameters
    ----------
    ir : array_like, shape (P, H, W)
        IR images in ``spec.pattern_names()`` order.
    spec : BoardPatternSpec
        What the board showed; it needs white/black frames or inverses.
    params : DecodeParams, optional
        For the noise window and fallback.

    Returns
    -------
    IRLevels
    """
    params = DecodeParams() if params is None else params
    stack = check_stack(ir, spec)
    if not (spec.white_black or spec.inverse):
        raise GlassgaugeError("spec: white and black levels need white/black frames or inverse Gray frames")
    stack = np.where(np.isfinite(stack), stack, np.float32(0.0))
    frames = {name: stack[i] for i, name in enumerate(spec.pattern_names())}
    if spec.white_black:
        white, black = frames["white"], frames["black"]
    else:
        white, black, _ = levels_from_inverse_pairs(frames, spec)
    noise = estimate_noise(frames, spec, 0.5 * (white + black), params)
    return IRLevels(white=white.astype(np.float32), black=black.astype(np.float32), noise=noise)


def check_stack(ir: ArrayLike, spec: BoardPatternSpec) -> F32:
    """Check an IR stack against ``spec`` and return it as float32 ``(P, H, W)``.

    Raises ``GlassgaugeError`` for a spec that is not a ``BoardPatternSpec``, a
    stack that is not 3-d, has not ``spec.n_patterns`` images, is not real, or
    has images smaller than 3 x 3 pixels.
    """
    if not isinstance(spec, BoardPatternSpec):
        raise GlassgaugeError(f"spec: expected a BoardPatternSpec, got {type(spec).__name__}")
    stack = np.asarray(ir)
    if stack.ndim != 3:
        raise GlassgaugeError(f"ir: expected a stack of shape (P, H, W), got shape {stack.shape}")
    if stack.shape[0] != spec.n_patterns:
        raise GlassgaugeError(
            f"ir: expected {spec.n_patterns} images in the order {spec.pattern_names()}, got {stack.shape[0]}"
        )
    if not np.issubdtype(stack.dtype, np.number) or np.issubdtype(stack.dtype, np.complexfloating):
        raise GlassgaugeError(f"ir: expected real numbers, got dtype {stack.dtype}")
    if min(stack.shape[1:]) < 3:
        raise GlassgaugeError(f"ir: expected images of at least 3 x 3 pixels, got {stack.shape[1:]}")
    return stack.astype(np.float32, copy=False)
