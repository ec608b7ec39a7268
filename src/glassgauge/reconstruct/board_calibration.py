"""Board calibration of every position of a capture, and the board points seen through the object.

Each board position is calibrated from its reference condition: the board
plane from the reference's own depth and the decoded board coordinates mapped
to camera-frame points (``patterns.calibrate_board``). The object condition's
decoded coordinates then map through the same calibration to the board points
``B_k`` seen through the object (docs/physics.md section 3). The in-plane map
is fitted once per position, so its error is common to all pixels: its part
``map_rms^2 / (2 n_points)`` per coordinate is a floor that does not average
down over a window.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from glassgauge._parallel import thread_map
from glassgauge.camera import pixel_rays
from glassgauge.capture import CaptureSet
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import BoardCalibration, BoardDecode, board_points, calibrate_board, decode_board
from glassgauge.reconstruct.depth import depth_stack_to_path

__all__ = ["CalibratedBoards", "calibrate_board_positions"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class CalibratedBoards:
    """The calibrated board positions of a capture and the object's board points.

    Attributes
    ----------
    rays : ndarray, shape (H, W, 3)
        Unit camera rays ``V1``.
    calibrations : tuple of BoardCalibration
        One per position, from its reference condition.
    board_mm : ndarray, shape (K, H, W, 3)
        Board points ``B_k`` seen through the object, NaN where the object
        condition does not decode.
    sigma_board_mm : ndarray, shape (K, H, W)
        Per-coordinate in-plane uncertainty of each ``B_k`` (decoder sigma in
        camera mm), mm.
    decoded : ndarray of bool, shape (K, H, W)
        Where the object condition decodes at each position.
    reference_path_mm : ndarray, shape (K, H, W)
        Averaged reference-condition path length of each position, mm.
    reference_sigma_mm : ndarray, shape (K, H, W)
        Standard uncertainty of ``reference_path_mm``, mm.
    sigma_floor_mm : float
        Systematic board-point uncertainty from the in-plane map fits, mm.
    """

    rays: F64
    calibrations: tuple[BoardCalibration, ...]
    board_mm: F64
    sigma_board_mm: F64
    decoded: Mask
    reference_path_mm: F64
    reference_sigma_mm: F64
    sigma_floor_mm: float


def calibrate_board_positions(
    capture: CaptureSet, object_decoded: Sequence[BoardDecode] | None = None
) -> CalibratedBoards:
    """Calibrate every board position from its reference and map the object's decode to ``B_k``.

    Parameters
    ----------
    capture : CaptureSet
        At least two board positions, each with a reference and an object condition.
    object_decoded : sequence of BoardDecode, optional
        The object condition's decode, one per position, when the caller has
        it already; decoded here otherwise.

    Returns
    -------
    CalibratedBoards

    Raises
    ------
    GlassgaugeError
        On fewer than two positions or a decode list of the wrong length.
    """
    positions = list(capture.positions)
    if len(positions) < 2:
        raise GlassgaugeError(
            f"capture.positions: expected at least 2 board positions, got {len(positions)}"
        )
    if object_decoded is not None and len(object_decoded) != len(positions):
        raise GlassgaugeError(
            f"object_decoded: expected one decode per position ({len(positions)}), got {len(object_decoded)}"
        )
    sensor = capture.sensor
    rays = pixel_rays(sensor.intrinsics)

    def one(k: int) -> tuple[BoardCalibration, F64, F64, F64, F64]:
        """Position ``k``'s calibration, object board points, their in-plane sigma, reference path and its sigma."""
        pos = positions[k]
        ref_path, ref_sigma, _ = depth_stack_to_path(pos.reference.depth_mm, sensor)
        calib = calibrate_board(ref_path, rays, decode_board(pos.reference.ir, capture.board))
        obj_dec = decode_board(pos.object.ir, capture.board) if object_decoded is None else object_decoded[k]
        pts = np.asarray(board_points(calib, obj_dec), dtype=np.float64)
        sx = np.asarray(obj_dec.sigma_x_mm, dtype=np.float64)
        sy = np.asarray(obj_dec.sigma_y_mm, dtype=np.float64)
        # Per-coordinate in-plane sigma, in camera mm (calibration scale).
        sigma = calib.scale * np.sqrt(0.5 * (sx * sx + sy * sy))
        return calib, pts, sigma, np.asarray(ref_path, dtype=np.float64), np.asarray(ref_sigma, dtype=np.float64)

    # The positions are independent: one thread each, on the cores available.
    calibs, boards, sigmas, refs, ref_sigmas = zip(*thread_map(one, range(len(positions))), strict=True)
    decoded = [np.isfinite(p).all(axis=-1) for p in boards]
    # The fitted in-plane map is common to all pixels: its error does not average down.
    floor2 = [
        float(c.map_rms_mm) ** 2 / (2.0 * c.n_points) for c in calibs if np.isfinite(c.map_rms_mm) and c.n_points > 0
    ]
    return CalibratedBoards(
        rays=rays,
        calibrations=tuple(calibs),
        board_mm=np.stack(boards),
        sigma_board_mm=np.stack(sigmas),
        decoded=np.stack(decoded),
        reference_path_mm=np.stack(refs),
        reference_sigma_mm=np.stack(ref_sigmas),
        sigma_floor_mm=float(np.sqrt(np.mean(floor2))) if floor2 else 0.0,
    )
