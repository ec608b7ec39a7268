"""Small array kernels shared by the ToF decoder and its flying-pixel filter."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.validation import ParameterError

__all__ = ["ZERO_OR_INF", "blank", "flag", "ray_norm_or_none"]


def flag(mask: NDArray[np.bool_], bit: int) -> NDArray[np.uint8]:
    """``bit`` where ``mask``, else 0 (arithmetic: boolean indexing is ~20x slower)."""
    return mask.view(np.uint8) * np.uint8(bit)


#: Factor per keep flag (False, True) that blanks discarded values to NaN.
_NAN_OR_ONE = np.array([np.nan, 1.0], dtype=np.float32)
#: Offset per exclusion flag (False, True) that moves excluded values out of a min / max.
ZERO_OR_INF = np.array([0.0, np.inf], dtype=np.float32)


def blank(values: NDArray[np.float32], keep: NDArray[np.bool_]) -> NDArray[np.float32]:
    """``values`` where ``keep``, NaN elsewhere."""
    return values * np.take(_NAN_OR_ONE, keep.view(np.uint8))


def ray_norm_or_none(ray_norm: ArrayLike | None, shape: tuple[int, int]) -> NDArray[np.float32] | None:
    """The per-pixel ray norm ``|(x_u, y_u, 1)|`` as float32 ``(H, W)``, checked positive; None stays None."""
    if ray_norm is None:
        return None
    norm = np.asarray(ray_norm, dtype=np.float64)
    if norm.shape != shape or not np.all(norm > 0):
        raise ParameterError(
            "ray_norm", f"expected positive values of shape (H, W) = {shape}, got {norm.shape}"
        )
    return norm.astype(np.float32)
