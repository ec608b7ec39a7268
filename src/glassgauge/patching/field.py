"""The input checks every hole filler shares: a scalar field and its hole mask."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError

__all__ = ["as_field", "check_holes"]


def as_field(values: ArrayLike, name: str = "values") -> NDArray[np.floating]:
    """Check a scalar field and return it as a float array of its own float dtype.

    Parameters
    ----------
    values : array_like, shape (H, W)
        Real numbers; float32 and float64 keep their dtype, other reals become float64.
    name : str
        Parameter name used in error messages.

    Returns
    -------
    ndarray of float32 or float64, shape (H, W)
    """
    arr = np.asarray(values)
    if arr.ndim != 2 or min(arr.shape) < 1:
        raise GlassgaugeError(f"{name}: expected a non-empty 2-D map (H, W), got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise GlassgaugeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    if arr.dtype in (np.float32, np.float64):
        return arr
    return arr.astype(np.float64)


def check_holes(values: NDArray[np.floating], holes: ArrayLike) -> NDArray[np.bool_]:
    """The hole mask, checked against the field it belongs to.

    Parameters
    ----------
    values : ndarray, shape (H, W)
        The field; every value outside ``holes`` must be finite.
    holes : array_like of bool, shape (H, W)
        Hole mask (``True`` = hole).

    Returns
    -------
    ndarray of bool, shape (H, W)
        The mask; a wrong shape or dtype, a non-finite value outside it or no
        pixel left to fill from raise ``GlassgaugeError``.
    """
    mask = np.asarray(holes)
    if mask.shape != values.shape or mask.dtype != np.bool_:
        raise GlassgaugeError(f"holes: expected a bool mask of shape {values.shape}, got {mask.dtype} {mask.shape}")
    bad = ~mask & ~np.isfinite(values)
    if bad.any():
        raise GlassgaugeError(f"values: {int(bad.sum())} non-finite values outside the hole mask; add them to holes")
    if mask.all():
        raise GlassgaugeError("values: every pixel is a hole (0, NaN, inf or masked); nothing to fill from")
    return mask
