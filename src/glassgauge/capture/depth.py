"""Depth of a capture set: conversion to path length and checks of common mistakes.

Depth is kept as the sensor wrote it: float32 millimetres, z-depth by default
(``SensorInfo.depth_convention``), with 0 (or any non-positive or non-finite
value) meaning invalid. :func:`depth_to_path_mm` turns it into the one-way
path length ``D`` the reconstruction needs, with NaN where invalid.
"""

from __future__ import annotations

import os
import warnings
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.camera import emitter_corrected_range, pixel_rays, ray_norm_factor
from glassgauge.errors import GlassgaugeError

if TYPE_CHECKING:
    # model.py calls depth_to_path_mm, so the model types are imported for annotations only.
    from glassgauge.capture.model import CaptureSet, SensorInfo

__all__ = ["check_capture_depth", "depth_to_path_mm", "swapped_conditions_hint"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


def depth_to_path_mm(depth_mm: ArrayLike, sensor: SensorInfo) -> F64:
    """One-way path length along each pixel's ray from sensor depth.

    For ``depth_convention == "z"`` the range is ``D = z |(x_u, y_u, 1)|``
    (docs/physics.md section 2); for ``"path"`` the depth is the range. When
    ``baseline_corrected`` is False and the emitter is offset by ``b`` along x,
    the measured distance ``d`` is the mean of both legs and the geometric
    range is ``rho = (4 d^2 - b^2) / (4 d - 2 b V1_x)``
    (:func:`glassgauge.camera.emitter_corrected_range`).

    Parameters
    ----------
    depth_mm : array_like, shape (..., H, W)
        Depth as the sensor wrote it, mm; non-positive or non-finite is invalid.
    sensor : SensorInfo
        Convention, intrinsics and emitter baseline.

    Returns
    -------
    ndarray, shape (..., H, W), float64
        Range from the optical centre, mm; NaN where the depth is invalid.
    """
    d = np.asarray(depth_mm, dtype=np.float64)
    if d.ndim < 2 or d.shape[-2:] != sensor.shape:
        raise GlassgaugeError(f"depth_mm: expected trailing shape (H, W) = {sensor.shape}, got {d.shape}")
    with np.errstate(invalid="ignore"):
        d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
    if sensor.depth_convention == "z":
        d = d * ray_norm_factor(sensor.intrinsics)
    if not sensor.baseline_corrected and sensor.emitter_baseline_mm != 0.0:
        rays = np.broadcast_to(pixel_rays(sensor.intrinsics), (*d.shape, 3))
        d = emitter_corrected_range(d, rays, sensor.emitter_baseline_mm)
    return d


def _frame_median(depth_mm: F32, stride: int) -> F64:
    """Per-pixel median of up to 5 frames on a ``stride`` grid, NaN where never valid."""
    d = np.asarray(depth_mm[:5, ::stride, ::stride], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels stay NaN
        return np.asarray(np.nanmedian(d, axis=0), dtype=np.float64)


def check_capture_depth(capture: CaptureSet, source: str | os.PathLike[str] = "capture") -> None:
    """Refuse the common mistakes in a capture's depth, naming the likely cause.

    Checked, per board position and condition: some depth is valid at all;
    the median valid depth is plausible in mm (below 20 it is almost surely
    metres). Swapped conditions are diagnosed only when a measurement fails
    (:func:`swapped_conditions_hint`).

    Parameters
    ----------
    capture : CaptureSet
        The capture to check.
    source : str or PathLike
        Where it came from, for the message.

    Raises
    ------
    GlassgaugeError
        Naming the capture, the position, the condition and the likely fix.
    """
    lo, _hi = capture.sensor.valid_range_mm
    stride = max(1, min(capture.shape) // 128)
    for i, pos in enumerate(capture.positions):
        for cname, cond in pos.conditions.items():
            where = f"{source}: positions[{i}] ({pos.name}).{cname}.depth"
            d = cond.depth_mm
            if not (np.isfinite(d) & (d > 0)).any():
                raise GlassgaugeError(
                    f"{where}: every depth pixel of all {cond.n_frames} frames is invalid (0, negative or "
                    "NaN): the depth files are blank, or nothing was in the sensor's range "
                    f"({lo:g} mm and beyond); check the files and the board distance"
                )
            med = _frame_median(d, stride)
            sample = med[np.isfinite(med)]
            if sample.size == 0:  # valid only in later frames or off the sampling grid
                sample = np.asarray(d[np.isfinite(d) & (d > 0)], dtype=np.float64)
            typical = float(np.median(sample))
            if typical < 20.0:
                raise GlassgaugeError(
                    f"{where}: median depth {typical:.4g}, but depth must be in mm (a ToF camera "
                    f"measures from {lo:g} mm): the depth looks like metres; multiply it by 1000 "
                    "(or, for integer files, set sensor.depth_scale_mm)"
                )


def swapped_conditions_hint(capture: CaptureSet, source: str | os.PathLike[str] = "capture") -> str | None:
    """Why a failed measurement may come from swapped reference and object conditions, or None.

    Glass lengthens the optical path by ``(n_g - 1) t`` (at most about 150 mm:
    ``n_g`` 2.5, ``t`` 100 mm), so at every position most pixels whose depth
    changes by 3-160 mm read *farther* with the object. Where the object
    condition reads closer on 1.5 times as many such pixels as it reads farther,
    the conditions are likely swapped. An opaque mount reads closer too, but
    usually by more than 160 mm; this is a hint for an error message, not a
    check that refuses a capture.
    """
    band = (3.0, 160.0)
    stride = max(1, min(capture.shape) // 128)
    for i, pos in enumerate(capture.positions):
        with np.errstate(invalid="ignore"):
            excess = _frame_median(pos.object.depth_mm, stride) - _frame_median(pos.reference.depth_mm, stride)
            farther = int(np.count_nonzero((excess > band[0]) & (excess < band[1])))
            closer_px = (excess < -band[0]) & (excess > -band[1])
        closer = int(np.count_nonzero(closer_px))
        if closer >= 20 and closer > 1.5 * farther:
            return (
                f"{source}: positions[{i}] ({pos.name}): the object condition reads "
                f"{-float(np.median(excess[closer_px])):.1f} mm closer than the reference on {closer} sampled "
                f"pixels and farther on {farther}, but glass lengthens the optical path: the reference and "
                f"object conditions look swapped (manifest positions[{i}].reference / .object)"
            )
    return None
