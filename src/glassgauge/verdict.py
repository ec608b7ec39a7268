"""The verdict of a measurement and the command line's exit codes.

One place decides what a finished measurement means for the part: PASS,
FAIL, NOT DETERMINED, or MEASURED (no tolerance was asked for). The CLI, the
report and a batch all read it from here, so that a crash, a rejected part and
an undetermined thickness can never be mistaken for one another.

The decision reads the keys of ``summary.json`` (see
:func:`glassgauge.report.summarize`):

- ``thickness_determined`` (bool, absent means True): False when the data
  and the cues do not fix the thickness to the stated uncertainty (for example
  a wedge whose distance along the rays is unknown); ``not_determined_reason``
  says why and what would fix it.
- ``thickness_mean_mm``: None or NaN when nothing was measured.
- ``pass``: the tolerance check, present only when a tolerance was given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any

__all__ = ["ExitCode", "Verdict", "VerdictResult", "decide_verdict"]


class ExitCode(IntEnum):
    """Exit codes of every ``glassgauge`` command (a documented contract)."""

    #: Measured; within tolerance, or measured with no tolerance asked for.
    OK = 0
    #: Measured and out of tolerance: the part fails.
    OUT_OF_TOLERANCE = 1
    #: Bad input or usage: the capture, a file, an option or the output
    #: location (exists, not ours, read-only, disk full, locked by another run).
    BAD_INPUT = 2
    #: Ran, but the thickness is not determined (nothing measured, or the
    #: data and cues do not fix it); a tolerance check cannot pass.
    NOT_DETERMINED = 3
    #: An internal error of glassgauge (a bug, or the machine ran out of memory).
    INTERNAL_ERROR = 4


class Verdict(StrEnum):
    """What a measurement says about the part."""

    PASS = "PASS"
    FAIL = "FAIL"
    NOT_DETERMINED = "NOT DETERMINED"
    #: Measured, no tolerance given.
    MEASURED = "MEASURED"


@dataclass(frozen=True)
class VerdictResult:
    """A verdict with its exit code and a one-line reason for a person."""

    verdict: Verdict
    exit_code: ExitCode
    reason: str


def _measured(summary: Mapping[str, Any]) -> bool:
    mean = summary.get("thickness_mean_mm")
    return isinstance(mean, int | float) and not isinstance(mean, bool) and math.isfinite(mean)


def decide_verdict(summary: Mapping[str, object]) -> VerdictResult:
    """Decide the verdict of one measurement from its summary.

    Parameters
    ----------
    summary : mapping
        The summary of a measurement (the content of ``summary.json``).

    Returns
    -------
    VerdictResult
        NOT DETERMINED (exit 3) when nothing was measured or the thickness is
        not determined, whatever the tolerance check says; else FAIL (exit 1)
        when the tolerance check failed, PASS (exit 0) when it passed, and
        MEASURED (exit 0) when no tolerance was given.
    """
    if not _measured(summary):
        return VerdictResult(Verdict.NOT_DETERMINED, ExitCode.NOT_DETERMINED, "no thickness measured")
    if summary.get("thickness_determined", True) is False:
        reason = str(summary.get("not_determined_reason") or "the data do not determine the thickness")
        return VerdictResult(Verdict.NOT_DETERMINED, ExitCode.NOT_DETERMINED, reason)
    passed = summary.get("pass")
    if passed is False:
        fraction = summary.get("failing_fraction")
        what = (
            f"{100 * fraction:.2f} % of the measured area is out of tolerance"
            if isinstance(fraction, int | float)
            else "out of tolerance"
        )
        return VerdictResult(Verdict.FAIL, ExitCode.OUT_OF_TOLERANCE, what)
    if passed is True:
        return VerdictResult(Verdict.PASS, ExitCode.OK, "the whole measured area is within tolerance")
    return VerdictResult(Verdict.MEASURED, ExitCode.OK, "measured; no tolerance given")
