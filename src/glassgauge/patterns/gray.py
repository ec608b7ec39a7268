"""Binary-reflected Gray codes, vectorised over integer arrays.

The binary-reflected Gray code of a stripe index ``k`` is ``g = k XOR (k >> 1)``;
neighbouring indices differ in exactly one bit, so a pixel that straddles a
stripe boundary can only be wrong by one stripe. Bits are numbered as in the
pattern names of :class:`~glassgauge.patterns.BoardPatternSpec`: bit ``b = 0``
is the most significant of ``n_bits``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError

__all__ = [
    "binary_to_gray",
    "boundary_bit",
    "gray_bit",
    "gray_to_binary",
]

I64 = NDArray[np.int64]


def _as_int(values: ArrayLike, name: str) -> I64:
    arr = np.asarray(values)
    if not np.issubdtype(arr.dtype, np.integer):
        raise GlassgaugeError(f"{name}: expected integers, got dtype {arr.dtype}")
    if np.any(arr < 0):
        raise GlassgaugeError(f"{name}: expected non-negative integers")
    return arr.astype(np.int64, copy=False)


def binary_to_gray(k: ArrayLike) -> I64:
    """Gray code of stripe indices, ``g = k XOR (k >> 1)``.

    Parameters
    ----------
    k : array_like of int, shape (...)
        Non-negative stripe indices.

    Returns
    -------
    ndarray of int64, shape (...)
    """
    k = _as_int(k, "k")
    return k ^ (k >> 1)


def gray_to_binary(g: ArrayLike) -> I64:
    """Invert :func:`binary_to_gray` by a prefix XOR, ``k = g ^ (g >> 1) ^ (g >> 2) ^ ...``.

    Done in ``log2(63)`` doubling steps (shifts 1, 2, 4, ..., 32), so the cost
    does not grow with the number of bits.

    Parameters
    ----------
    g : array_like of int, shape (...)
        Non-negative Gray codes.

    Returns
    -------
    ndarray of int64, shape (...)
    """
    k = _as_int(g, "g").copy()
    shift = 1
    while shift < 64:
        k ^= k >> shift
        shift *= 2
    return k


def gray_bit(k: ArrayLike, bit: int, n_bits: int) -> NDArray[np.uint8]:
    """Bit ``bit`` (0 = most significant of ``n_bits``) of the Gray code of ``k``.

    Parameters
    ----------
    k : array_like of int, shape (...)
        Stripe indices in ``[0, 2**n_bits)``.
    bit : int
        Pattern bit, ``0 <= bit < n_bits``.
    n_bits : int
        Code length.

    Returns
    -------
    ndarray of uint8, shape (...)
        0 or 1.
    """
    if not 0 <= bit < n_bits:
        raise GlassgaugeError(f"bit: expected 0 <= bit < n_bits = {n_bits}, got {bit}")
    return ((binary_to_gray(k) >> (n_bits - 1 - bit)) & 1).astype(np.uint8)


def boundary_bit(m: ArrayLike, n_bits: int) -> I64:
    """Which pattern bit flips at the boundary between stripes ``m - 1`` and ``m``.

    Gray codes of ``m - 1`` and ``m`` differ in the bit of weight ``2**t`` with
    ``t`` the number of trailing zeros of ``m``; as a pattern bit that is
    ``n_bits - 1 - t``.

    Parameters
    ----------
    m : array_like of int, shape (...)
        Interior boundaries, ``1 <= m < 2**n_bits``; other values give ``-1``.
    n_bits : int
        Code length.

    Returns
    -------
    ndarray of int64, shape (...)
        Pattern bit in ``[0, n_bits)``, or ``-1`` for the outer edges.
    """
    m = np.asarray(m, dtype=np.int64)
    interior = (m >= 1) & (m < 2**n_bits)
    mm = np.where(interior, m, 1)
    # m & -m isolates the lowest set bit; its log2 is the trailing-zero count.
    lowest = mm & -mm
    t = np.log2(lowest.astype(np.float64)).round().astype(np.int64)
    return np.where(interior, n_bits - 1 - t, -1)
