"""Where the object's unmeasured pixels go: the ``unmeasured`` entry of summary.json.

The region is the glass of the ground truth eroded by 2 px when the capture
has one (``basis = "truth"``), else the measured footprint with its inner gaps
filled (``basis = "footprint"``: pixels on the object's rim that were never
found are not counted). Its unmeasured pixels are split, in this order, into

``depth_hole``
    the depth sensor gave no value (glare, flying pixels) and the fill was not
    kept;
``board_not_decoded``
    the board at position 1 does not decode there through the object (the
    light does not reach the patterned board: a thick block's side face, the
    board's edge);
``other``
    the solver's masks: the margin beside other surfaces, the outlier clip,
    a missing decode at another position, an infeasible closed form.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from glassgauge.measurement import Measurement

__all__ = ["unmeasured_breakdown"]

_REASONS = {
    "depth_hole": "depth holes whose fill was not kept",
    "board_not_decoded": "the board does not decode through the object (light does not reach the pattern)",
    "other": "the solver's masks (margins beside other surfaces, outlier clip, other positions' decode)",
}


def unmeasured_breakdown(m: Measurement) -> dict[str, object]:
    """Fraction of the object left unmeasured and its parts (module docstring), JSON-safe.

    Returns
    -------
    dict
        ``basis``, ``region_px``, ``fraction`` (unmeasured over the region),
        ``parts`` (fraction of the region per reason) and ``reason`` (one line
        naming the largest part); ``fraction`` is None for an empty region.
    """
    measured = np.asarray(m.measured, dtype=bool)
    truth = m.truth_region
    if truth is not None and truth.any():
        basis, region = "truth", ndimage.binary_erosion(truth, iterations=2)
    else:
        basis, region = "footprint", ndimage.binary_fill_holes(measured)
    region = np.asarray(region, dtype=bool)
    n = int(region.sum())
    if n == 0:
        return {"basis": basis, "region_px": 0, "fraction": None, "parts": {}, "reason": "no object region"}
    miss = region & ~measured
    holes = miss & np.asarray(m.holes, dtype=bool)
    undecoded = miss & ~holes & ~np.asarray(m.board_valid, dtype=bool)
    parts = {
        "depth_hole": float(holes.sum() / n),
        "board_not_decoded": float(undecoded.sum() / n),
        "other": float((miss & ~holes & ~undecoded).sum() / n),
    }
    fraction = float(miss.sum() / n)
    top = max(parts, key=lambda k: parts[k])
    reason = (
        "measured everywhere"
        if fraction == 0
        else f"{100 * fraction:.1f} % unmeasured, mostly ({100 * parts[top]:.1f} %) {_REASONS[top]}"
    )
    return {"basis": basis, "region_px": n, "fraction": fraction, "parts": parts, "reason": reason}
