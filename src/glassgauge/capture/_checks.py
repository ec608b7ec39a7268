"""Checks shared by the in-memory model and the reader of capture sets."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping

from glassgauge import validation as check
from glassgauge._types import JSONDict
from glassgauge.validation import ParameterError

__all__ = ["NAME_RE", "NOMINAL_RANGE_MM", "check_json", "check_nominal"]

#: Plausible nominal thickness of a plate, mm.
NOMINAL_RANGE_MM = (0.01, 1000.0)

#: Names that become directory or file names on disk: no separators, no dot first.
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_nominal(metadata: Mapping[str, object]) -> None:
    """``metadata.nominal_thickness_mm`` sets the verdict: a plausible number of mm or null."""
    value = metadata.get("nominal_thickness_mm")
    if value is None:
        return
    lo, hi = NOMINAL_RANGE_MM
    check.number_in_range(
        value,
        "metadata.nominal_thickness_mm",
        lo,
        hi,
        expected=f"the plate's nominal thickness as a number of mm in {lo}..{hi} (or null)",
    )


def check_json(value: object, name: str) -> JSONDict:
    """A copy of ``value`` proven to be a JSON object without NaN (it round-trips through JSON)."""
    if not isinstance(value, Mapping):
        raise ParameterError(name, f"expected a dict, got {type(value).__name__}")
    try:
        text = json.dumps(value, allow_nan=False)
    except (TypeError, ValueError, RecursionError) as exc:
        raise ParameterError(name, f"expected a JSON-serialisable dict without NaN ({exc})") from exc
    out: JSONDict = json.loads(text)
    return out
