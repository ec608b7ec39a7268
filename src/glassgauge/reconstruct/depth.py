"""Depth preparation: frame averaging with invalid pixels excluded, z-depth to path.

A sensor writes 0 (or NaN, negative, infinite) for invalid depth. Averaging
``N`` frames per condition keeps, per pixel, the mean over the valid frames,
their sample standard deviation and their count; the standard uncertainty of
the mean is ``std / sqrt(count)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.camera import ray_norm_factor
from glassgauge.capture import SensorInfo, depth_to_path_mm
from glassgauge.errors import GlassgaugeError
from glassgauge.tof import axial_noise_mm

__all__ = ["depth_stack_to_path", "prepare_depth"]

F64 = NDArray[np.float64]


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
