"""Evidence of a range-periodic depth error ("wiggling") in the capture's own reference boards.

A CW-ToF camera's distance error ``w(d)`` oscillates with the distance
(harmonics of the modulation; docs/sensor-errors.md). Without a depth curve
(``glassgauge calibrate-depth``) it is not corrected, and it enters the excess
path through the glass as ``w(D_obj) - w(D_ref) ~ w'(d) E``. The reference
recording of every board position shows ``w`` directly: the board is flat, its
pixels span a range interval (about 90 mm for a board at 1 m), and the
departure of the measured ranges from the fitted board plane as a function of
the range is ``w(d)`` less what a plane absorbs (a range scale; for a nearly
fronto-parallel board an offset ``a`` shows as a slope ``-a / d``). Its slope
over the board's pixels,

    s = RMS_i  d/dd [ departure(d) ]  at d_i,

is read from a quadratic in ``d`` fitted to the board pixels (with a plane
tilt beside it) (over ~90 mm a
wiggle of period >= 300 mm turns by at most 1.9 rad: its slope is close to
linear in ``d``, and higher degrees follow the few corner pixels' noise). Its
standard error ``u_s`` is a block jackknife over eight angular sectors of the
image (neighbouring pixels share texture and blur, which independent noise
would not show). Per position:

- ``s > 3 u_s``: wiggling detected, ``s`` is the measured slope (largest over
  the positions);
- otherwise not detected, and a wiggle of RMS slope up to the detection limit
  ``3 u_s`` could be there unseen: :class:`WiggleEvidence` carries it as a
  bound (the budget takes ``limit / sqrt(3)``, a rectangular distribution).

Measured on the simulator's ideal sensor (plate30, seed 1): ``u_s`` 1.0-1.5e-4
at 512 x 424 and 30 frames, 2-5.4e-4 at 256 x 212 and 10 frames (seeds 1-3); no
position was above ``3 u_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct.board_calibration import CalibratedBoards

__all__ = ["WiggleEvidence", "position_slope", "reference_wiggle"]

_DEGREE = 2
_SECTORS = 8
_MIN_PIXELS = 500
#: Slopes above this many standard errors count as detected.
_DETECT_SIGMAS = 3.0


@dataclass(frozen=True)
class WiggleEvidence:
    """The reference boards' range-departure slope (module docstring), dimensionless.

    Attributes
    ----------
    slope : float
        Largest detected RMS slope over the positions; 0 where none is
        detected, NaN where no position had enough board pixels.
    limit : float
        Largest detection limit ``3 u_s`` over the positions (NaN as above).
    """

    slope: float
    limit: float

    def __post_init__(self) -> None:
        for name in ("slope", "limit"):
            value = getattr(self, name)
            if not (math.isnan(value) or value >= 0):
                raise GlassgaugeError(f"WiggleEvidence.{name}: expected >= 0 or NaN, got {value!r}")

    @property
    def detected(self) -> bool:
        """A slope above the detection limit was measured."""
        return math.isfinite(self.slope) and self.slope > 0


def _slope_rms(x: np.ndarray, design: np.ndarray, y: np.ndarray, lo: float, hi: float) -> float:
    """RMS over ``[lo, hi]`` of ``d/dx`` of the quadratic part of a fit ``y ~ design`` (``x`` in 100 mm)."""
    coef = np.linalg.lstsq(design, y, rcond=None)[0]
    grid = np.linspace(lo, hi, 64)
    return float(np.sqrt(np.mean((coef[1] + 2.0 * coef[2] * grid) ** 2))) / 100.0


def position_slope(
    range_mm: np.ndarray, departure_mm: np.ndarray, board: np.ndarray, rays: np.ndarray
) -> tuple[float, float]:
    """RMS slope of one reference board's range departure and its jackknife standard error; NaNs if too few pixels.

    Parameters
    ----------
    range_mm : ndarray, shape (H, W)
        Measured range (path) of the reference, mm.
    departure_mm : ndarray, shape (H, W)
        The range less the fitted plane's along each ray, mm.
    board : ndarray of bool, shape (H, W)
        Pixels that decode on the board.
    rays : ndarray, shape (H, W, 3)
        Unit pixel rays.

    Returns
    -------
    (float, float)
        ``s`` and ``u_s`` of the module docstring. The departure is fitted
        as ``c0 + c1 x + c2 x^2 + a x_u + b y_u`` (``x`` the range, ``x_u``,
        ``y_u`` the normalised image coordinates): the tilt terms take what a
        robust plane fit left of the board's tilt, which on a tilted board
        would read as a range slope. The slope ``c1 + 2 c2 x`` is read over
        the inner 90 % of the pixels' ranges (the board's corners would let
        the fit's ends swing).
    """
    ok = np.isfinite(range_mm) & np.isfinite(departure_mm) & board
    if int(ok.sum()) < _MIN_PIXELS:
        return math.nan, math.nan
    dep = departure_mm[ok]
    med = float(np.median(dep))
    mad = 1.4826 * float(np.median(np.abs(dep - med)))
    # Mixed pixels at the board's edges and stray returns are not the sensor's curve.
    keep = np.zeros(ok.shape, dtype=bool)
    keep[ok] = np.abs(dep - med) <= 5.0 * mad + 1e-9
    if int(keep.sum()) < _MIN_PIXELS:
        return math.nan, math.nan
    rows, cols = np.nonzero(keep)
    # The regressor is the plane's range along the ray: the measured one holds the departure's own noise.
    plane_mm = range_mm[keep] - departure_mm[keep]
    x = (plane_mm - float(plane_mm.mean())) / 100.0
    v = rays[keep]
    design = np.stack([np.ones_like(x), x, x * x, v[:, 0] / v[:, 2], v[:, 1] / v[:, 2]], axis=1)
    y = departure_mm[keep]
    lo, hi = (float(q) for q in np.percentile(x, [5.0, 95.0]))
    slope = _slope_rms(x, design, y, lo, hi)
    h, w = range_mm.shape
    angle = np.arctan2(rows - 0.5 * (h - 1), cols - 0.5 * (w - 1))
    sector = np.minimum(((angle + math.pi) / (2 * math.pi) * _SECTORS).astype(int), _SECTORS - 1)
    vals = np.asarray(
        [_slope_rms(x[sector != s], design[sector != s], y[sector != s], lo, hi) for s in range(_SECTORS)]
    )
    return slope, math.sqrt((vals.size - 1) / vals.size * float(np.sum((vals - vals.mean()) ** 2)))


def reference_wiggle(boards: CalibratedBoards) -> WiggleEvidence:
    """The reference boards' wiggling evidence: the largest detected slope and detection limit over the positions.

    Parameters
    ----------
    boards : CalibratedBoards
        The calibrated board positions (:func:`~glassgauge.reconstruct.board_calibration.calibrate_board_positions`):
        each reference's averaged path, its plane fit's residual at every pixel
        and the pixels that decode (where the in-plane map has a residual).

    Returns
    -------
    WiggleEvidence
    """
    slopes, limits = [], []
    for calib, ref_mm in zip(boards.calibrations, boards.reference_path_mm, strict=True):
        if calib.plane_residual_mm is None or calib.map_residual_mm is None:
            continue
        normal = np.asarray(calib.normal, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            # The plane's normal distance carried along each ray.
            departure = np.asarray(calib.plane_residual_mm, dtype=np.float64) / np.abs(boards.rays @ normal)
        board = np.isfinite(np.asarray(calib.map_residual_mm, dtype=np.float64))
        slope, sigma = position_slope(np.asarray(ref_mm, dtype=np.float64), departure, board, boards.rays)
        if math.isfinite(slope) and math.isfinite(sigma):
            limits.append(_DETECT_SIGMAS * sigma)
            slopes.append(slope if slope > _DETECT_SIGMAS * sigma else 0.0)
    if not slopes:
        return WiggleEvidence(math.nan, math.nan)
    return WiggleEvidence(max(slopes), max(limits))
