"""What limits a measurement's uncertainty, and what would reduce it.

The budget's terms (:mod:`glassgauge.reconstruct.budget`) are standard
uncertainties of the thickness that add in quadrature, so a term's share of
the combined variance, ``u_i^2 / sum_j u_j^2``, is what removing it would
gain. :func:`limiting_term` names the largest and, from the measurement's own
state (is the position fixed, was a depth curve applied), the cheapest step
that reduces it: the line an operator reads next to the verdict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from glassgauge.reconstruct.budget import SYSTEMATIC_TERMS

__all__ = ["LimitingTerm", "limiting_term"]

#: Terms of the budget that are standard uncertainties of the thickness (not the totals).
_TERMS = ("depth_noise", "decoding", "position", *SYSTEMATIC_TERMS, "index")

_ADVICE = {
    "depth_noise": "more depth frames per condition, or a brighter board (less ambient light)",
    "decoding": "more phase steps or a finer fringe period on the board",
    "position": "a better board calibration (more of the bare board in view at both positions)",
    "drift": "let the camera warm up (40-50 min) before recording, and keep the bare board in view",
    "stage": "a more accurate stage reading (--stage-std-mm states it)",
    "amplitude": "record the dark-pattern depth (docs/capture-format.md) so the amplitude offset is corrected",
    "depth_curve": "a denser or longer calibrate-depth sweep covering the object's path lengths",
    "wiggle_uncalibrated": "a depth curve from `glassgauge calibrate-depth`, referenced by the capture",
    "multipath": "a retroreflective board, which suppresses the board-glass return",
    "index": "the material's group index at the sensor's wavelength (--material, or --n and --n-group)",
}

_CUES = "a mount or markers in view, or a rough front distance (--front-distance-mm with --front-distance-std-mm 20)"
_MULTIPATH_UNFIXED = f"fix the object's distance: {_CUES}; or a retroreflective board"
_POSITION_UNFIXED = f"it holds the spread of the object's unfixed distance; fix the distance: {_CUES}"


@dataclass(frozen=True)
class LimitingTerm:
    """The budget's largest term.

    Attributes
    ----------
    name : str
        Its key in the budget.
    u_mm : float
        Its standard uncertainty of the thickness, mm.
    share : float
        Its share of the combined variance, in [0, 1].
    advice : str
        What reduces it.
    """

    name: str
    u_mm: float
    share: float
    advice: str

    def as_dict(self) -> dict[str, object]:
        """Plain JSON types."""
        return {"term": self.name, "u_mm": self.u_mm, "share": self.share, "advice": self.advice}


def limiting_term(
    budget: Mapping[str, object], *, position_determined: bool = True, position_in_solver: bool = False
) -> LimitingTerm | None:
    """The term with the largest share of the combined variance, with what would reduce it.

    Parameters
    ----------
    budget : mapping
        ``uncertainty_budget`` of a measurement (term name -> thickness mm);
        unknown keys, ``combined`` and non-finite values are ignored.
    position_determined : bool
        Whether the object's position along the rays was fixed; where it was
        not, the multipath term comes from the unknown board-glass gap and a
        cue fixes it.
    position_in_solver : bool
        Whether the solver's own terms (``depth_noise``, ``decoding``) hold the
        spread of a position the data bound but do not fix (a wedge or lens
        without a cue): their advice is then the cue.

    Returns
    -------
    LimitingTerm or None
        None when no term is positive.
    """
    values = {}
    for name in _TERMS:
        value = budget.get(name)
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
            values[name] = float(value)
    if not values:
        return None
    total = sum(v * v for v in values.values())
    name = max(values, key=lambda key: values[key])
    advice = _ADVICE[name]
    if name == "multipath" and not position_determined:
        advice = _MULTIPATH_UNFIXED
    elif name in ("depth_noise", "decoding") and position_in_solver:
        advice = _POSITION_UNFIXED
    return LimitingTerm(name, values[name], values[name] ** 2 / total, advice)
