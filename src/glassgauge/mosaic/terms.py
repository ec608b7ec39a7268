"""How a tile's uncertainty is correlated: per pixel, within the tile, across all tiles.

A tile's per-pixel standard uncertainty (``Measurement.uncertainty_mm``) is
one number per pixel, but its parts are correlated differently, and a mosaic
must combine them accordingly (GUM, JCGM 100:2008, 5.2):

.. math:: u_i^2 = p_i^2 + c_k^2 + s^2

- ``s``, the **station part**, is the same error in every tile: the index of
  the one material (a library value or a tolerance), the camera's depth
  curve and uncalibrated wiggling, its amplitude-related range offset (the
  same glass and board at the same ranges). It cancels in the difference of
  two tiles and does not average in the panel mean.
- ``c_k``, the **tile part**, is one error for all pixels of tile ``k`` and
  independent between tiles: the uncertainties of the corrections estimated
  from that capture's own data (the drift fit, the board-stage offset, the
  multipath strength fit, ``glassgauge.reconstruct.corrections``) and of the
  tile's own front-distance reading (the position mode scales the whole
  tile). An overlap's mean difference tests it; it averages over the tiles
  in the panel mean.
- ``p_i``, the **pixel part**, is the rest: the solver's depth and decoding
  noise, correlated over the solver's window only. An overlap's scatter
  about its mean difference tests it.

The budget's ``position`` term (the board calibration's in-plane floor) is
not in ``u_i``; it is common to the station and enters the mean only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.reconstruct.budget import SYSTEMATIC_TERMS, systematic_total

__all__ = ["STATION_TERMS", "TILE_TERMS", "TileParts", "tile_parts"]

#: Budget terms that are the uncertainty of a correction fitted to the tile's own capture.
TILE_TERMS = ("drift", "stage", "multipath")

#: Budget terms held in every pixel's uncertainty that are the same error in every tile.
STATION_TERMS = ("index", *(k for k in SYSTEMATIC_TERMS if k not in TILE_TERMS))


@dataclass(frozen=True)
class TileParts:
    """A tile's uncertainty parts common to its pixels (module docstring), mm.

    Parameters
    ----------
    tile_mm : float
        ``c_k``: common to the tile's pixels, independent of the other tiles.
    station_mm : float
        ``s``: held in every pixel's uncertainty, the same error in every tile.
    mean_only_mm : float
        Common to the station and absent from the pixels' uncertainty (the
        budget's ``position``): it enters the panel mean only.
    """

    tile_mm: float = 0.0
    station_mm: float = 0.0
    mean_only_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tile_mm", "station_mm", "mean_only_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise GlassgaugeError(f"TileParts.{name}: expected a finite standard uncertainty >= 0, got {value!r}")


def _budget_parts(budget: Mapping[str, float], position_mm: float) -> TileParts:
    tile = math.hypot(systematic_total(budget, TILE_TERMS), position_mm)
    return TileParts(tile, systematic_total(budget, STATION_TERMS), systematic_total(budget, ("position",)))


def tile_parts(m: Measurement) -> TileParts:
    """The parts of a tile's uncertainty common to its pixels, from its budget (module docstring).

    The position mode's thickness term (``position_thickness_sigma_median_mm``
    of the solver, the effect of the tile's front-distance uncertainty) is in
    the solver's per-pixel uncertainty but scales the whole tile, so it moves
    to the tile part. A measurement without a budget has none (all 0).
    """
    position = float(m.reconstruction.extra.get("position_thickness_sigma_median_mm", 0.0) or 0.0)
    budget = m.uncertainty_budget or {}
    return _budget_parts(budget, position if math.isfinite(position) else 0.0)
