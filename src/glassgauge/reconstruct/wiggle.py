"""Evidence of a range-periodic depth error ("wiggling") in the capture's own reference boards.

A CW-ToF camera's distance error ``w(d)`` oscillates with the distance
(harmonics of the modulation; docs/sensor-errors.md). Without a depth curve
(``glassgauge calibrate-depth``) it is not corrected, and it enters the excess
path through the glass as ``w(D_obj) - w(D_ref) ~ w'(d) E``. The reference
recording of every board position shows ``w`` directly: the board is flat, its
pixels span a range interval (about 90 mm for a board at 1 m), and the
departure of the measured ranges from the fitted board plane as a function of
the range is ``w(d)`` less its linear part (a scale and an offset along the
rays move a plane into another plane). Its slope over the board's pixels,

    s_obs = RMS_i  d/dd [ departure(d) ]  at d_i,

(a degree-4 polynomial in ``d`` per position, the largest over the
positions; less, in quadrature, the slope the same fit finds in the
departures shuffled over the pixels, i.e. in noise alone, and 0 unless it is
three times that) is a lower bound on ``|w'|`` there: a measured sign of
wiggling, not a prior. It serves as the budget's ``wiggle_uncalibrated`` slope where it
exceeds :data:`WIGGLE_DETECTION_SLOPE`, the detection limit: below it
(about 3 um per mm) the polynomial's own scatter on an error-free board
(0.5-2e-3 measured on the simulator's ideal sensor, which has lens blur and
mixed board pixels) cannot be told from a wiggle.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import polynomial as npoly

from glassgauge.reconstruct.board_calibration import CalibratedBoards

__all__ = ["WIGGLE_DETECTION_SLOPE", "reference_wiggle_slope"]

#: Smallest observed slope of the reference boards' range departure taken as a sign of wiggling.
WIGGLE_DETECTION_SLOPE = 3e-3

_DEGREE = 4
_MIN_PIXELS = 500


def _position_slope(range_mm: np.ndarray, departure_mm: np.ndarray, board: np.ndarray) -> float:
    """RMS slope of one reference board's range departure from its plane (module docstring); NaN if too few pixels.

    ``departure_mm`` is the measured range less the fitted plane's along each
    ray, ``board`` the pixels that decode on the board.
    """
    ok = np.isfinite(range_mm) & np.isfinite(departure_mm) & board
    if int(ok.sum()) < _MIN_PIXELS:
        return math.nan
    departure, rng = departure_mm[ok], range_mm[ok]
    med = float(np.median(departure))
    mad = 1.4826 * float(np.median(np.abs(departure - med)))
    # Mixed pixels at the board's edges and stray returns are not the sensor's curve.
    keep = np.abs(departure - med) <= 5.0 * mad + 1e-9
    if int(keep.sum()) < _MIN_PIXELS:
        return math.nan
    x = (rng[keep] - float(rng[keep].mean())) / 100.0
    y = departure[keep]
    observed = _slope_rms(x, y)
    # The same fit to the departures shuffled over the pixels: the slope that noise alone gives.
    shuffle = np.random.default_rng(0)
    noise = float(np.mean([_slope_rms(x, shuffle.permutation(y)) for _ in range(3)]))
    if observed <= 3.0 * noise:
        return 0.0
    return math.sqrt(observed**2 - noise**2)


def _slope_rms(x: np.ndarray, y: np.ndarray) -> float:
    """RMS of the derivative of a degree-4 polynomial fit ``y(x)`` (``x`` in 100 mm) over the inner 90 % of ``x``.

    The few pixels at the ends of the range (the board's corners) would let the
    polynomial's ends swing; the slope is read where the pixels hold it.
    """
    coef = npoly.polyfit(x, y, _DEGREE)
    lo, hi = np.percentile(x, [5.0, 95.0])
    inner = x[(x >= lo) & (x <= hi)]
    return float(np.sqrt(np.mean(npoly.polyval(inner, npoly.polyder(coef)) ** 2))) / 100.0


def reference_wiggle_slope(boards: CalibratedBoards) -> float:
    """Largest RMS slope of a reference board's range departure from its plane, dimensionless.

    Parameters
    ----------
    boards : CalibratedBoards
        The calibrated board positions (:func:`~glassgauge.reconstruct.board_calibration.calibrate_board_positions`):
        each reference's averaged path, its plane fit's residual at every pixel
        and the pixels that decode (where the in-plane map has a residual).

    Returns
    -------
    float
        ``s_obs`` of the module docstring, the largest over the positions;
        NaN when no position has enough board pixels.
    """
    slopes = []
    for calib, ref_mm in zip(boards.calibrations, boards.reference_path_mm, strict=True):
        if calib.plane_residual_mm is None or calib.map_residual_mm is None:
            continue
        normal = np.asarray(calib.normal, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            # The plane's normal distance carried along each ray.
            departure = np.asarray(calib.plane_residual_mm, dtype=np.float64) / np.abs(boards.rays @ normal)
        board = np.isfinite(np.asarray(calib.map_residual_mm, dtype=np.float64))
        slopes.append(_position_slope(np.asarray(ref_mm, dtype=np.float64), departure, board))
    finite = [s for s in slopes if math.isfinite(s)]
    return max(finite) if finite else math.nan
