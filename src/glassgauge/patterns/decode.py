"""Decode the board's IR stack into board coordinates per pixel.

Per axis (x from the ``gx``/``px`` frames, y from ``gy``/``py``), vectorised
over the image:

1. **Gray bits.** With inverses ``d_b = I_b - I_bi``, otherwise
   ``d_b = I_b - (I_white + I_black) / 2``; bit ``b`` is ``d_b > 0``. Gray code
   to binary gives the stripe index ``k`` (stripe ``[k w, (k + 1) w)``).
2. **Sub-stripe Gray position.** The two boundaries of stripe ``k`` are edges
   of two known bits (:func:`~glassgauge.patterns.gray.boundary_bit`); their
   normalised signals ``a = |d_b| / m`` (``m`` the local white-black
   modulation) grow from 0 at their edge, so

       x_gray = (k + a_L / (a_L + a_R)) w

   is 0 at the left edge, 1 at the right and ``k + 1/2`` midway, whatever the
   blur. A pixel that lands one stripe off at a boundary (its boundary bit
   flipped by noise) then still lands next to that boundary.
3. **Phase** (``K`` fringe frames ``I_k = A + M cos(2 pi x / P - 2 pi k / K)``):
   ``C = sum_k I_k cos(2 pi k / K)``, ``S = sum_k I_k sin(2 pi k / K)``,
   ``phi = atan2(S, C)`` and ``M = 2 sqrt(C^2 + S^2) / K``. The fringe gives
   ``x mod P``; the period is taken from the Gray position,

       x = P (phi / 2 pi + round((x_gray - P phi / 2 pi) / P)),

   which never jumps by a period while ``|x_gray - x| < P / 2``: with the
   default ``P = 4 w`` that is two whole stripes of slack, the role a
   complementary Gray code plays elsewhere. Where the fringe amplitude is
   below ``min_snr sigma_I`` (fringes blurred out or too dark) the pixel keeps
   its Gray position and uncertainty.
4. **Noise.** Pattern plus inverse is the same image for every bit
   (``I_b + I_bi = I_white + I_black``, blur being linear), so the spread of
   those sums over the bits of both axes estimates the per-pixel IR noise
   ``sigma_I`` (``var = 2 sigma_I^2``), smoothed over a small window. Without
   inverses, the residual of the ``K >= 4`` fringe fit is used.
5. **Uncertainty.** ``sigma_x`` of the phase position is
   ``P / (2 pi) sqrt(2 / K) sigma_I / M`` combined in quadrature with the
   model error :data:`PHASE_MODEL_RMS_STRIPES` ``w``; of the Gray position the
   propagated noise of ``a_L / (a_L + a_R)`` plus the model error of the
   ratio, :data:`GRAY_MODEL_RMS_STRIPES` ``w`` (``1/sqrt(12) w`` without
   refinement).
6. **Validity.** Pixels are masked where a frame is non-finite or saturated,
   the white-black contrast or its signal-to-noise ratio is not above its
   threshold (strict tests, and at least :data:`MIN_CONTRAST_REL` of the
   median white level: noise-free IR with unlit pixels at exactly 0), the
   modulation is well below that of the neighbourhood (a pixel that sees the
   edge of the patterned area in part), the confidence is low, or the
   position disagrees with most of its 8 neighbours
   (isolated decoding errors; a refracting object that minifies the board by
   more than ``max_jump_stripes`` stripes per pixel is masked too).
   ``confidence`` is ``Phi(z_min)`` (standard normal CDF) with ``z_min`` the
   smallest ``|d_b| / sigma_d`` over the bits that do not bound the pixel's
   stripe, times, with fringes, ``Phi`` of the unwrapping margin
   ``(P/2 - |x - x_gray|) / sigma``.

Stacks in the wrong order are refused by consistency checks
(:mod:`glassgauge.patterns.diagnose`): white darker
than black, pattern + inverse unlike white + black, fringe positions farther
than ``0.6 w`` from the Gray positions on more than 20 % of the pixels, decoded
positions that jump between more than ``max_jump_fraction`` of neighbouring
pixels, or few decodable pixels among those with contrast. Not detectable
from the images alone: swapped x and y stacks of equal bit counts, and an
inverted most significant bit (a mirrored board, which
:func:`~glassgauge.patterns.calibrate_board` refuses).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.diagnose import (
    check_blank_frames,
    check_fringe_agreement,
    check_inverse_sums,
    check_lit,
    check_valid_fraction,
    check_white_black,
    consistent_neighbours,
    usable_pixels,
)
from glassgauge.patterns.fringes import AxisDecode, combine_with_fringes, fringe_phase
from glassgauge.patterns.levels import (
    IRLevels,
    check_stack,
    estimate_noise,
    ir_levels,
    levels_from_inverse_pairs,
    modulation_floor,
)
from glassgauge.patterns.params import (
    GRAY_MODEL_RMS_STRIPES,
    MIN_CONTRAST_REL,
    PHASE_MODEL_RMS_STRIPES,
    DecodeParams,
)
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.patterns.stripes import decode_gray_axis

__all__ = [
    "GRAY_MODEL_RMS_STRIPES",
    "MIN_CONTRAST_REL",
    "PHASE_MODEL_RMS_STRIPES",
    "BoardDecode",
    "DecodeParams",
    "IRLevels",
    "decode_board",
    "ir_levels",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class BoardDecode:
    """Decoded board coordinates of every pixel.

    Parameters
    ----------
    x_mm, y_mm : ndarray of float64, shape (H, W)
        Board coordinates, mm, NaN where not ``valid``.
    valid : ndarray of bool, shape (H, W)
    confidence : ndarray of float32, shape (H, W)
        In [0, 1] (module docstring); 0 where not valid.
    sigma_x_mm, sigma_y_mm : ndarray of float32, shape (H, W)
        Estimated standard deviation of ``x_mm``, ``y_mm``; NaN where not valid.
    noise : ndarray of float32, shape (H, W)
        Estimated IR noise ``sigma_I`` per frame, IR units.
    modulation : ndarray of float32, shape (H, W)
        White minus black level, IR units.
    used_phase : bool
        Whether fringes were decoded (the spec has them and ``use_phase``).
    from_fringes : ndarray of bool, shape (H, W)
        Pixels whose both coordinates come from the fringes; elsewhere a valid
        pixel has its Gray position (fringes too blurred or dark to read).
    """

    x_mm: F64
    y_mm: F64
    valid: B
    confidence: F32
    sigma_x_mm: F32
    sigma_y_mm: F32
    noise: F32 = field(repr=False, default_factory=lambda: np.zeros((0, 0), np.float32))
    modulation: F32 = field(repr=False, default_factory=lambda: np.zeros((0, 0), np.float32))
    used_phase: bool = False
    from_fringes: B = field(repr=False, default_factory=lambda: np.zeros((0, 0), bool))

    def __post_init__(self) -> None:
        shape = np.shape(self.x_mm)
        if len(shape) != 2:
            raise GlassgaugeError(f"BoardDecode.x_mm: expected an (H, W) map, got shape {shape}")
        for name in ("y_mm", "valid", "confidence", "sigma_x_mm", "sigma_y_mm"):
            if np.shape(getattr(self, name)) != shape:
                raise GlassgaugeError(
                    f"BoardDecode.{name}: expected shape {shape}, got {np.shape(getattr(self, name))}"
                )

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        return (int(self.x_mm.shape[0]), int(self.x_mm.shape[1]))


def _decode_axis(
    frames: dict[str, F32],
    spec: BoardPatternSpec,
    axis: str,
    levels: tuple[F32, F32, F32, F32],
    params: DecodeParams,
) -> AxisDecode:
    """Gray position of one axis, refined by the fringes where the spec has them and ``use_phase``."""
    gray = decode_gray_axis(frames, spec, axis, levels, params)
    if not (spec.phase_steps and params.use_phase):
        return AxisDecode.from_gray(gray)
    w = spec.stripe_width_x_mm if axis == "x" else spec.stripe_width_y_mm
    phase, amplitude = fringe_phase(frames, spec, axis)
    white, _, _, noise = levels
    period = spec.phase_period_stripes * w
    return combine_with_fringes(gray, phase, amplitude, w, period, spec.phase_steps, (white, noise), params)


def _board_levels(frames: dict[str, F32], spec: BoardPatternSpec, finite: B) -> tuple[F32, F32, F32]:
    """White, black and their difference: from the white/black frames, or from the inverse pairs."""
    if not spec.white_black:
        return levels_from_inverse_pairs(frames, spec)
    white, black = frames["white"], frames["black"]
    modulation = white - black
    check_white_black(modulation, finite, spec.pattern_names())
    return white, black, modulation


def _lit_pixels(white: F32, modulation: F32, noise: F32, ok: B, params: DecodeParams) -> B:
    """Pixels with enough white-black contrast, signal-to-noise ratio and modulation for their neighbourhood."""
    floor = modulation_floor(white, ok)
    with np.errstate(divide="ignore", invalid="ignore"):
        # Strict tests and an absolute floor: noise-free IR (noise 0, unlit pixels exactly 0) has no margin.
        lit = (
            ok
            & (modulation > params.min_contrast * np.abs(white))
            & (modulation > params.min_snr * noise)
            & (modulation > floor)
        )
        # A pixel that sees the board's border (or a hole's) only in part has less modulation than
        # its neighbours; its mixed code is unreliable.
        peak = ndimage.maximum_filter(np.where(ok, modulation, 0.0), size=5, mode="nearest")
        lit &= modulation >= params.min_modulation_ratio * peak
    return np.asarray(lit, dtype=bool)


def decode_board(ir: ArrayLike, spec: BoardPatternSpec, params: DecodeParams | None = None) -> BoardDecode:
    """Decode board coordinates from an IR stack (module docstring).

    Parameters
    ----------
    ir : array_like, shape (P, H, W)
        IR images in ``spec.pattern_names()`` order, ``P = spec.n_patterns``.
    spec : BoardPatternSpec
        What the board showed.
    params : DecodeParams, optional
        Thresholds; defaults when None.

    Returns
    -------
    BoardDecode

    Raises
    ------
    GlassgaugeError
        Wrong number of images, a non-image stack, a blank or fully saturated
        frame, or a stack whose frames are inconsistent with ``spec`` (wrong
        order).
    """
    params = DecodeParams() if params is None else params
    stack = check_stack(ir, spec)
    names = spec.pattern_names()
    stack, finite, ok = usable_pixels(stack, names, params)
    frames = {name: stack[i] for i, name in enumerate(names)}
    check_blank_frames(stack, finite, names, spec.white_black)
    white, black, modulation = _board_levels(frames, spec, finite)
    noise = estimate_noise(frames, spec, 0.5 * (white + black), params)
    lit = _lit_pixels(white, modulation, noise, ok, params)
    check_lit(lit, names)
    if spec.inverse and spec.white_black:
        check_inverse_sums(frames, spec, white + black, modulation, lit)
    levels = (white, black, modulation, noise)
    ax = {a: _decode_axis(frames, spec, a, levels, params) for a in ("x", "y")}
    use_phase = bool(spec.phase_steps and params.use_phase)
    confidence = np.exp(ax["x"].log_confidence + ax["y"].log_confidence)
    valid = lit & (confidence >= params.min_confidence)
    if use_phase:
        check_fringe_agreement(lit, ax["x"], ax["y"])
    for a in ("x", "y"):
        w = spec.stripe_width_x_mm if a == "x" else spec.stripe_width_y_mm
        valid = consistent_neighbours(valid, ax[a].position_mm, a, w, names, params)
    check_valid_fraction(valid, lit, spec, params)
    nan = np.float64(np.nan)
    return BoardDecode(
        x_mm=np.where(valid, ax["x"].position_mm, nan),
        y_mm=np.where(valid, ax["y"].position_mm, nan),
        valid=valid,
        confidence=np.where(valid, confidence, 0.0).astype(np.float32),
        sigma_x_mm=np.where(valid, ax["x"].sigma_mm, nan).astype(np.float32),
        sigma_y_mm=np.where(valid, ax["y"].sigma_mm, nan).astype(np.float32),
        noise=noise,
        modulation=modulation.astype(np.float32),
        used_phase=use_phase,
        from_fringes=valid & ax["x"].from_fringes & ax["y"].from_fringes,
    )
