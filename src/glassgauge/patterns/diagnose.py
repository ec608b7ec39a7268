"""Consistency checks that refuse IR stacks in the wrong order or of another board.

Each check raises :class:`~glassgauge.errors.GlassgaugeError` with what is
wrong and what to do: no finite pixel; a frame saturated on most pixels; a
blank frame; white darker than black; no pixel with contrast; pattern +
inverse unlike white + black; fringe positions farther than ``0.6 w`` from the
Gray positions on more than 20 % of the pixels; decoded positions that jump
between more than ``max_jump_fraction`` of neighbouring pixels; or few
decodable pixels among those with contrast. Not detectable from the images
alone: swapped x and y stacks of equal bit counts, and an inverted most
significant bit (a mirrored board, which
:func:`~glassgauge.patterns.calibrate_board` refuses).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.fringes import AxisDecode
from glassgauge.patterns.params import DecodeParams
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = [
    "check_blank_frames",
    "check_fringe_agreement",
    "check_inverse_sums",
    "check_lit",
    "check_valid_fraction",
    "check_white_black",
    "consistent_neighbours",
    "usable_pixels",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def usable_pixels(stack: F32, names: tuple[str, ...], params: DecodeParams) -> tuple[F32, B, B]:
    """The stack with non-finite pixels zeroed, the pixels finite in every frame and those also unsaturated.

    Raises when no pixel is finite, or when more than half the pixels are
    saturated (naming the worst frame).
    """
    lo, hi = stack.min(axis=0), stack.max(axis=0)
    finite = np.isfinite(lo) & np.isfinite(hi)
    if not finite.any():
        raise GlassgaugeError("ir: no pixel is finite in every frame")
    if not finite.all():
        stack = np.where(finite, stack, np.float32(0.0))
    ok = finite.copy()
    if params.saturation_level is not None:
        saturated = finite & (hi >= params.saturation_level)
        if saturated.mean() > 0.5:
            per_frame = (stack >= params.saturation_level).mean(axis=(1, 2))
            worst = int(np.argmax(per_frame))
            raise GlassgaugeError(
                f"ir: frame {worst} ({names[worst]!r}) is saturated on "
                f"{100 * per_frame[worst]:.0f} % of the pixels (level {params.saturation_level}); "
                "lower the exposure or the display brightness"
            )
        ok &= ~saturated
    return stack, finite, ok


def check_blank_frames(stack: F32, finite: B, names: tuple[str, ...], white_black: bool) -> None:
    """Refuse a frame without any variation where the brightest frame varies: a dropped or blank frame.

    Ideal noise-free images may legitimately be constant, so nothing is
    refused when the reference frame (``white``, or the brightest) is flat too.
    """
    fmin = np.where(finite, stack, np.inf).min(axis=(1, 2)) if not finite.all() else stack.min((1, 2))
    fmax = np.where(finite, stack, -np.inf).max(axis=(1, 2)) if not finite.all() else stack.max((1, 2))
    flat = fmax - fmin <= 1e-6 * np.maximum(1.0, np.maximum(np.abs(fmin), np.abs(fmax)))
    reference = names.index("white") if white_black else int(np.argmax(fmax))
    if not flat[reference]:
        for i in np.flatnonzero(flat):
            if names[i] != "black":
                raise GlassgaugeError(f"ir: frame {i} ({names[i]!r}) is blank (the same value everywhere)")


def check_white_black(modulation: F32, finite: B, names: tuple[str, ...]) -> None:
    """Refuse a stack whose ``white`` frame is darker than its ``black`` one on most pixels."""
    if np.median(modulation[finite]) < 0:
        raise GlassgaugeError(
            "ir: the 'white' frame is darker than the 'black' one on most pixels; "
            f"expected the order {names[:2]} first"
        )


def check_lit(lit: B, names: tuple[str, ...]) -> None:
    """Refuse a stack in which no pixel shows the board with contrast."""
    if not lit.any():
        raise GlassgaugeError(
            "ir: no pixel shows the board with enough white-black contrast; is the stack blank or "
            f"in the wrong order (expected {names[:4]} ...)?"
        )


def check_inverse_sums(
    frames: dict[str, F32], spec: BoardPatternSpec, white_plus_black: F32, modulation: F32, lit: B
) -> None:
    """Refuse Gray pairs whose sum ``I_b + I_bi`` is not ``W + K`` (median misfit over 0.25 of the contrast)."""
    names = spec.pattern_names()
    # Every other row and column: the medians need no more.
    lit_sub = np.zeros_like(lit)
    lit_sub[::2, ::2] = lit[::2, ::2]
    if lit_sub.sum() < 100:
        lit_sub = lit
    for a, n in (("x", spec.bits_x), ("y", spec.bits_y)):
        for b in range(n):
            p, q = f"g{a}{b:02d}", f"g{a}{b:02d}i"
            sub = lit_sub
            err = np.median(np.abs(frames[p][sub] + frames[q][sub] - white_plus_black[sub]) / modulation[sub])
            if err > 0.25:
                raise GlassgaugeError(
                    f"ir: frames {p!r} + {q!r} do not add up to white + black (median misfit "
                    f"{err:.2f} of the contrast); the stack is not in the order {names}"
                )


def check_fringe_agreement(lit: B, x: AxisDecode, y: AxisDecode) -> None:
    """Refuse fringes that agree with the Gray code on fewer than 80 % of the pixels with readable fringes.

    Judged only where at least 50 pixels and 5 % of the lit ones show readable fringes.
    """
    fringed = lit & x.from_fringes & y.from_fringes
    consistent = (fringed & x.agrees & y.agrees).sum() / max(1, int(fringed.sum()))
    if fringed.sum() >= max(50, 0.05 * lit.sum()) and consistent < 0.8:
        raise GlassgaugeError(
            f"ir: the fringes agree with the Gray code on only {100 * consistent:.0f} % of "
            "the pixels; the fringe frames are out of order or phase_period_stripes does not "
            "match the board"
        )


def _neighbour_agreement(x: F64, tol: float) -> B:
    """Pixels whose value agrees (within ``tol``) with at least half their valid 8-neighbours."""
    h, w = x.shape
    pad = np.pad(x, 1, constant_values=np.nan)
    agree = np.zeros((h, w), np.int8)
    count = np.zeros((h, w), np.int8)
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            if dv == 1 and du == 1:
                continue
            nb = pad[dv : dv + h, du : du + w]
            finite = np.isfinite(nb)
            count += finite
            with np.errstate(invalid="ignore"):
                agree += np.abs(nb - x) <= tol
    return (count > 0) & (2 * agree >= count)


def _jump_fraction(x: F64, tol: float) -> float:
    """Fraction of adjacent (4-neighbour) finite pairs that differ by more than ``tol``."""
    jumps, pairs = 0, 0
    for a, b in ((x[:, 1:], x[:, :-1]), (x[1:, :], x[:-1, :])):
        both = np.isfinite(a) & np.isfinite(b)
        pairs += int(both.sum())
        jumps += int((np.abs(a - b)[both] > tol).sum())
    return jumps / max(pairs, 1)


def consistent_neighbours(
    valid: B, position_mm: F64, axis: str, stripe_mm: float, names: tuple[str, ...], params: DecodeParams
) -> B:
    """``valid`` without the pixels that disagree with most of their 8 neighbours along one axis.

    Isolated decoding errors are masked; more than ``params.max_jump_fraction``
    of neighbouring pairs still jumping by over ``max_jump_stripes`` stripes
    afterwards means Gray frames out of order, which is refused.
    """
    tol = params.max_jump_stripes * stripe_mm
    valid = valid & _neighbour_agreement(np.where(valid, position_mm, np.nan), tol)
    jumps = _jump_fraction(np.where(valid, position_mm, np.nan), tol)
    if jumps > params.max_jump_fraction:
        raise GlassgaugeError(
            f"ir: decoded board {axis} jumps by more than {params.max_jump_stripes} stripes "
            f"between {100 * jumps:.0f} % of neighbouring pixels; the g{axis}.. frames are "
            "probably not in "
            f"the order {[n for n in names if n.startswith('g' + axis)]}"
        )
    return valid


def check_valid_fraction(valid: B, lit: B, spec: BoardPatternSpec, params: DecodeParams) -> None:
    """Refuse a decode in which fewer than ``min_valid_fraction`` of the pixels with contrast are valid."""
    if valid.sum() < params.min_valid_fraction * lit.sum():
        raise GlassgaugeError(
            f"ir: only {100 * valid.sum() / lit.sum():.0f} % of the pixels with contrast decode "
            f"consistently; the stack is probably not in the order {spec.pattern_names()}, the spec does "
            f"not match, or the finest stripes ({spec.stripe_width_x_mm:g} x {spec.stripe_width_y_mm:g} mm) "
            "are not resolved by the camera's pixels at this board distance (use a board with fewer bits)"
        )
