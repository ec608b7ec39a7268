"""The board's patterns as functions of board coordinates, and images of them.

:func:`board_reflectance` is the single definition of what the board shows;
the simulator samples it, :func:`render_pattern` rasterises it for a display
and :mod:`glassgauge.patterns.files` lays it out for printing.

Pattern intensity at board point ``(x, y)`` (mm, board frame: origin at the
top-left of the patterned area, x right, y down), for the x axis (the y axis
is the same with ``y``, ``height_mm`` and ``bits_y``)::

    white:        1
    black:        0
    gx{b:02d}:    bit b of gray(floor(x / w))        w = width_mm / 2**bits_x
    gx{b:02d}i:   1 - gx{b:02d}
    px{k}:        0.5 + 0.5 cos(2 pi x / P - 2 pi k / K)    P = phase_period_stripes * w

with Gray bit ``b = 0`` the most significant. Outside the patterned area,
``[0, width_mm) x [0, height_mm)``, every pattern is :data:`OUTSIDE_VALUE`
(a uniform mid grey, so the decoder sees no contrast there and masks it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.gray import binary_to_gray
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = [
    "OUTSIDE_VALUE",
    "PatternName",
    "board_reflectance",
    "parse_pattern_name",
    "render_pattern",
]

#: Pattern intensity outside the patterned area, for every pattern.
OUTSIDE_VALUE = 0.5

_NAME_RE = re.compile(r"^(?:(white|black)|g([xy])(\d{2})(i?)|p([xy])(\d+))$")


@dataclass(frozen=True)
class PatternName:
    """A parsed pattern name.

    Parameters
    ----------
    kind : {"white", "black", "gray", "fringe"}
        Pattern family.
    axis : {"x", "y", ""}
        Board axis the pattern encodes (empty for white and black).
    index : int
        Gray bit (0 = most significant) or fringe step ``k``; 0 otherwise.
    inverse : bool
        Whether it is the inverse of a Gray pattern.
    """

    kind: str
    axis: str = ""
    index: int = 0
    inverse: bool = False


def parse_pattern_name(spec: BoardPatternSpec, name: str) -> PatternName:
    """Parse ``name`` and check that ``spec`` has that pattern.

    Raises
    ------
    GlassgaugeError
        If ``name`` is not one of ``spec.pattern_names()``.
    """
    match = _NAME_RE.match(name) if isinstance(name, str) else None
    if match is None or name not in spec.pattern_names():
        raise GlassgaugeError(f"pattern name {name!r}: expected one of this board's patterns {spec.pattern_names()}")
    plain, g_axis, g_bit, g_inv, p_axis, p_step = match.groups()
    if plain:
        return PatternName(plain)
    if g_axis:
        return PatternName("gray", g_axis, int(g_bit), bool(g_inv))
    return PatternName("fringe", p_axis, int(p_step))


def _axis_params(spec: BoardPatternSpec, axis: str) -> tuple[float, int, float, float]:
    if axis == "x":
        return spec.width_mm, spec.bits_x, spec.stripe_width_x_mm, spec.phase_period_x_mm
    return spec.height_mm, spec.bits_y, spec.stripe_width_y_mm, spec.phase_period_y_mm


def board_reflectance(spec: BoardPatternSpec, name: str, x_mm: ArrayLike, y_mm: ArrayLike) -> NDArray[np.float64]:
    """Pattern intensity in [0, 1] at board coordinates (module docstring).

    Parameters
    ----------
    spec : BoardPatternSpec
        The board.
    name : str
        One of ``spec.pattern_names()``.
    x_mm, y_mm : array_like, broadcastable
        Board coordinates, mm. NaN gives NaN.

    Returns
    -------
    ndarray of float64, broadcast shape of ``x_mm`` and ``y_mm``
        Pattern intensity: exactly 0 or 1 for Gray, white and black patterns
        inside the patterned area (hard edges, stripe ``k`` is the half-open
        interval ``[k w, (k + 1) w)``), the fringe value for fringes and
        :data:`OUTSIDE_VALUE` outside the area.
    """
    pat = parse_pattern_name(spec, name)
    x, y = np.broadcast_arrays(np.asarray(x_mm, dtype=np.float64), np.asarray(y_mm, dtype=np.float64))
    with np.errstate(invalid="ignore"):
        inside = (x >= 0.0) & (x < spec.width_mm) & (y >= 0.0) & (y < spec.height_mm)
    if pat.kind in ("white", "black"):
        value = np.full(x.shape, 1.0 if pat.kind == "white" else 0.0)
    else:
        coord = x if pat.axis == "x" else y
        _size_mm, bits, stripe_mm, period_mm = _axis_params(spec, pat.axis)
        if pat.kind == "gray":
            # Points outside are overwritten below; clip only keeps the integer cast defined.
            k = np.clip(np.floor(np.nan_to_num(coord / stripe_mm)), 0, 2**bits - 1).astype(np.int64)
            value = ((binary_to_gray(k) >> (bits - 1 - pat.index)) & 1).astype(np.float64)
            if pat.inverse:
                value = 1.0 - value
        else:
            steps = spec.phase_steps
            value = 0.5 + 0.5 * np.cos(2.0 * np.pi * coord / period_mm - 2.0 * np.pi * pat.index / steps)
    out = np.where(inside, value, OUTSIDE_VALUE)
    return np.where(np.isnan(x) | np.isnan(y), np.nan, out)


def render_pattern(spec: BoardPatternSpec, name: str, pitch_mm: float | tuple[float, float]) -> NDArray[np.float32]:
    """Rasterise one pattern at a pixel pitch, sampling at pixel centres.

    Pixel ``(r, c)`` shows ``board_reflectance`` at
    ``((c + 0.5) pitch_x, (r + 0.5) pitch_y)``. When the pitch divides the
    finest stripe width ``w`` every Gray edge falls on a pixel border and the
    image is exact; otherwise edges are rounded to the nearest pixel border.

    Parameters
    ----------
    spec : BoardPatternSpec
        The board.
    name : str
        One of ``spec.pattern_names()``.
    pitch_mm : float or (float, float)
        Pixel pitch in mm, or ``(pitch_x_mm, pitch_y_mm)``.

    Returns
    -------
    ndarray of float32, shape (rows, cols)
        ``rows = round(height_mm / pitch_y)``, ``cols = round(width_mm / pitch_x)``,
        values in [0, 1].
    """
    px, py = _pitches(pitch_mm)
    cols = max(1, round(spec.width_mm / px))
    rows = max(1, round(spec.height_mm / py))
    x = (np.arange(cols) + 0.5) * px
    y = (np.arange(rows) + 0.5) * py
    return board_reflectance(spec, name, x[None, :], y[:, None]).astype(np.float32)


def _pitches(pitch_mm: float | tuple[float, float]) -> tuple[float, float]:
    values = (pitch_mm, pitch_mm) if np.isscalar(pitch_mm) else tuple(pitch_mm)  # type: ignore[arg-type]
    if len(values) != 2:
        raise GlassgaugeError(f"pitch_mm: expected a number or (pitch_x, pitch_y), got {pitch_mm!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating) or not v > 0:
            raise GlassgaugeError(f"pitch_mm: expected positive pitches in mm, got {pitch_mm!r}")
        out.append(float(v))
    return out[0], out[1]
