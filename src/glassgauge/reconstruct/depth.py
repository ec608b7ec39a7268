"""Depth preparation: frame averaging with invalid pixels excluded, z-depth to path.

A sensor writes 0 (or NaN, negative, infinite) for invalid depth. Averaging
``N`` frames per condition keeps, per pixel, the mean over the valid frames,
their sample standard deviation and their count; the standard uncertainty of
the mean is ``std / sqrt(count)``.

Within :func:`shared_paths` (one measurement) the average of a stack object
is computed once: the stages that read the same recording (board
calibration, light paths, the multipath fit) share it. Stacks are never
changed in place (corrections make new ones), so the stack's identity is its
content for that long.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.camera import ray_norm_factor
from glassgauge.capture import SensorInfo, depth_to_path_mm
from glassgauge.errors import GlassgaugeError
from glassgauge.tof import axial_noise_mm

__all__ = ["depth_stack_to_path", "prepare_depth", "shared_paths"]

F64 = NDArray[np.float64]
_Averaged = tuple[F64, F64, NDArray[np.int64]]

#: (stack id, sensor id) -> (stack, sensor, result) while a :func:`shared_paths` block runs.
_SHARED: ContextVar[dict[tuple[int, int], tuple[object, object, _Averaged]] | None] = ContextVar(
    "shared_paths", default=None
)


@contextmanager
def shared_paths() -> Iterator[None]:
    """Within the block, :func:`depth_stack_to_path` averages each stack object once (module docstring)."""
    token = _SHARED.set({})
    try:
        yield
    finally:
        _SHARED.reset(token)


def prepare_depth(stack: ArrayLike, *, min_count: int = 1) -> tuple[F64, F64, NDArray[np.int64]]:
    """Per-pixel mean, standard deviation and count of the valid frames.

    For the ``c`` valid samples ``z_k`` of a pixel::

        mean = sum z_k / c,   std = sqrt( sum (z_k - mean)^2 / (c - 1) )

    Parameters
    ----------
    stack : array_like, shape (N, H, W)
        Depth frames; values ``<= 0``, NaN or infinite are invalid.
    min_count : int
        Pixels with fewer valid frames are NaN in ``mean`` and ``std``.

    Returns
    -------
    mean : ndarray, shape (H, W), float64
        Mean of the valid frames, NaN where ``count < min_count``.
    std : ndarray, shape (H, W), float64
        Sample standard deviation (``ddof=1``); NaN where ``count < 2``.
    count : ndarray, shape (H, W), int64
        Number of valid frames.
    """
    z = np.asarray(stack)
    if z.dtype not in (np.float32, np.float64):
        z = z.astype(np.float64)
    if z.ndim != 3:
        raise GlassgaugeError(f"depth stack: expected shape (N, H, W), got {z.shape}")
    if z.shape[0] < 1:
        raise GlassgaugeError("depth stack: expected at least one frame, got 0")
    if isinstance(min_count, bool) or not isinstance(min_count, int) or min_count < 1:
        raise GlassgaugeError(f"min_count: expected a positive integer, got {min_count!r}")
    with np.errstate(invalid="ignore"):
        ok = z > 0
    ok &= np.isfinite(z)
    count = np.count_nonzero(ok, axis=0).astype(np.int64)
    # Masked reductions: no full-size temporaries for the invalid samples.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # Sums in float64 whatever the stack's dtype; deviations in the stack's dtype (no float64 copy of it).
        mean = np.sum(z, axis=0, where=ok, dtype=np.float64) / count
        dev = z - mean.astype(z.dtype)
        dev *= dev
        std = np.sqrt(np.sum(dev, axis=0, where=ok, dtype=np.float64) / (count - 1))
    mean = np.where(count >= min_count, mean, np.nan)
    std = np.where((count >= 2) & (count >= min_count), std, np.nan)
    return mean, std, count


def depth_stack_to_path(stack: ArrayLike, sensor: SensorInfo) -> tuple[F64, F64, NDArray[np.int64]]:
    """Average a depth stack as path length, with the uncertainty of the mean.

    Every frame goes through :func:`glassgauge.capture.depth_to_path_mm`
    (z-depth to range, emitter offset where uncorrected), then
    :func:`prepare_depth` averages the valid ones.

    Parameters
    ----------
    stack : array_like, shape (N, H, W)
        Depth frames as the sensor wrote them (0 = invalid).
    sensor : SensorInfo
        Depth convention, intrinsics and emitter baseline.

    Returns
    -------
    path_mm : ndarray, shape (H, W)
        Mean one-way path length, NaN where no frame is valid.
    sigma_mm : ndarray, shape (H, W)
        Standard uncertainty of the mean, ``std / sqrt(count)``, mm; where a
        pixel has a single valid frame, the sensor's measured axial noise
        (:func:`glassgauge.tof.axial_noise_mm`) stands in for ``std``.
    count : ndarray, shape (H, W)
        Valid frames per pixel.
    """
    shared = _SHARED.get()
    key = (id(stack), id(sensor))
    hit = None if shared is None else shared.get(key)
    if hit is not None and hit[0] is stack and hit[1] is sensor:
        # Copies: a caller may change what it gets.
        return hit[2][0].copy(), hit[2][1].copy(), hit[2][2].copy()
    result = _average_path(stack, sensor)
    if shared is not None:
        # The stack is kept with its result, so that its id is not reused while the block runs.
        shared[key] = (stack, sensor, result)
        return result[0].copy(), result[1].copy(), result[2].copy()
    return result


def _average_path(stack: ArrayLike, sensor: SensorInfo) -> tuple[F64, F64, NDArray[np.int64]]:
    """:func:`depth_stack_to_path` without the sharing."""
    norm = ray_norm_factor(sensor.intrinsics)
    if sensor.baseline_corrected or sensor.emitter_baseline_mm == 0.0:
        # The path is the depth times a per-pixel factor: average the frames as written, scale once.
        frames = np.asarray(stack)
        if frames.ndim < 2 or frames.shape[-2:] != sensor.shape:
            raise GlassgaugeError(f"depth_mm: expected trailing shape (H, W) = {sensor.shape}, got {frames.shape}")
        mean, std, count = prepare_depth(frames)
        scale = norm if sensor.depth_convention == "z" else 1.0
        mean, std = mean * scale, std * scale
    else:
        mean, std, count = prepare_depth(depth_to_path_mm(stack, sensor))
    # One frame has no sample spread: the sensor's noise model, scaled from z to path, stands in.
    std = np.where(count == 1, axial_noise_mm(mean / norm) * norm, std)
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = std / np.sqrt(count)
    return mean, sigma, count
