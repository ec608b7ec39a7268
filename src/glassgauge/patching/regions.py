"""The regions the CNN patcher fits: boxes around the holes and their coarse grid.

The network is fitted on boxes around the holes grown by a margin (merged
where they overlap, one full frame when the padded boxes would cost as much)
and, with ``fit_scale = f > 1``, on an ``f``-times coarser grid of masked
block means ``sum(m x) / sum(m)``. Sizes are padded to a multiple of the
network's stride ``s = 2^levels`` and to at least ``(kernel_down // 2 + 1) s``
so that the deepest level exceeds its reflection padding.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.patching.params import DipParams

__all__ = ["coarsen", "crop_boxes", "min_fit_side", "padded_side"]

F64 = NDArray[np.float64]


def min_fit_side(params: DipParams) -> int:
    """Smallest fitted side: the deepest level must exceed its reflection padding."""
    return (params.kernel_down // 2 + 1) * params.stride


def padded_side(n: int, stride: int, min_size: int) -> int:
    """Side length after padding to a multiple of ``stride`` and at least ``min_size``."""
    return max(-(-n // stride) * stride, min_size)


def _padded_area(h: int, w: int, stride: int, min_size: int) -> int:
    return padded_side(h, stride, min_size) * padded_side(w, stride, min_size)


def crop_boxes(
    holes: NDArray[np.bool_], margin: int | None, stride: int = 64, min_size: int = 192
) -> list[tuple[slice, slice]]:
    """Boxes around the holes grown by ``margin``, merged where they overlap.

    Falls back to the full frame when the crops, padded to the network's
    stride and minimum size, cover at least as many pixels as the padded frame.
    """
    h, w = holes.shape
    if margin is None:
        return [(slice(0, h), slice(0, w))]
    boxes = [
        [
            max(r.start - margin, 0),
            min(r.stop + margin, h),
            max(c.start - margin, 0),
            min(c.stop + margin, w),
        ]
        for r, c in ndimage.find_objects(ndimage.label(holes)[0])
    ]
    merged = True
    while merged:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3]:
                    boxes[i] = [min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])]
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    # One full-frame fit when it costs no more than the padded crops together.
    if sum(_padded_area(b[1] - b[0], b[3] - b[2], stride, min_size) for b in boxes) >= _padded_area(
        h, w, stride, min_size
    ):
        return [(slice(0, h), slice(0, w))]
    return [(slice(b[0], b[1]), slice(b[2], b[3])) for b in boxes]


def coarsen(values: NDArray[np.floating], known: NDArray[np.bool_], f: int) -> tuple[F64, NDArray[np.bool_]]:
    """Masked ``f x f`` block mean ``sum(m x) / sum(m)`` and the blocks with any known pixel.

    The image is edge-padded to a multiple of ``f``; ``f = 1`` returns the input.
    """
    x = np.asarray(values, dtype=np.float64)
    if f == 1:
        return x, known
    h, w = x.shape
    pad = ((0, (-h) % f), (0, (-w) % f))
    xp = np.pad(np.where(known, x, 0.0), pad, mode="edge")
    mp = np.pad(known, pad, mode="edge").astype(np.float64)
    hb, wb = xp.shape[0] // f, xp.shape[1] // f
    num = (xp * mp).reshape(hb, f, wb, f).sum(axis=(1, 3))
    den = mp.reshape(hb, f, wb, f).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
    return mean, den > 0
