"""What an inspection engineer reads first, computed once for the report and the exports.

:func:`inspect_measurement` gathers the verdict (:func:`glassgauge.verdict.decide_verdict`
on the summary), the mean with its expanded uncertainty
(:mod:`~glassgauge.report.uncertainty`), where the minimum and the maximum
lie, the object region and why its pixels were (not) measured
(:mod:`~glassgauge.report.coverage`), the deviation from nominal with the
failing pixels, and the crop of the object with its pixel-to-mm mapping
(:mod:`~glassgauge.report.mapping`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from glassgauge.measurement import Measurement
from glassgauge.metrics import tolerance_check
from glassgauge.report.coverage import Coverage, not_measured_reasons
from glassgauge.report.mapping import MapAxes, PlateMapping, crop_box, map_axes, plate_plane_mapping
from glassgauge.report.uncertainty import MeanUncertainty, mean_uncertainty
from glassgauge.verdict import VerdictResult, decide_verdict

__all__ = ["Extreme", "InspectionView", "inspect_measurement"]

F64 = NDArray[np.float64]
_Scalar = TypeVar("_Scalar", bound=np.generic)


@dataclass(frozen=True)
class Extreme:
    """A thickness extreme: value (mm), pixel and plate-plane position (mm, None without mapping)."""

    value_mm: float
    row: int
    col: int
    s_mm: float | None
    t_mm: float | None


@dataclass(frozen=True)
class InspectionView:
    """The report's headline quantities and the maps behind them.

    ``thickness_mm``, ``deviation_mm`` (NaN without a reference) and
    ``failing`` are full-frame; ``box`` is the object's crop and ``axes`` its
    page coordinates; ``object_area_mm2`` is None without a mapping.
    """

    verdict: VerdictResult
    mean: MeanUncertainty
    minimum: Extreme | None
    maximum: Extreme | None
    coverage: Coverage
    mapping: PlateMapping | None
    box: tuple[int, int, int, int]
    axes: MapAxes
    thickness_mm: F64
    deviation_mm: F64
    failing: NDArray[np.bool_]
    reference_mm: float | None
    tolerance_mm: float | None
    object_area_mm2: float | None

    def crop(self, data: NDArray[_Scalar]) -> NDArray[_Scalar]:
        """The object's crop of a full-frame map."""
        r0, c0, r1, c1 = self.box
        return np.asarray(data)[r0:r1, c0:c1]


def _extreme(
    thickness: F64, measured: NDArray[np.bool_], mapping: PlateMapping | None, pick: Callable[[F64], np.intp]
) -> Extreme | None:
    if not measured.any():
        return None
    flat = np.where(measured, thickness, np.nan)
    row, col = (int(i) for i in np.unravel_index(pick(flat), flat.shape))
    s, t = mapping.to_mm(row, col) if mapping is not None else (None, None)
    return Extreme(
        float(flat[row, col]), row, col, None if s is None else float(s), None if t is None else float(t)
    )


def inspect_measurement(m: Measurement, summary: Mapping[str, object]) -> InspectionView:
    """Compute the inspection view of a measurement and its summary."""
    measured = m.measured
    thickness = np.where(measured, m.thickness_mm, np.nan)
    mapping = plate_plane_mapping(m)
    cov = not_measured_reasons(m)
    box = crop_box(cov.region | measured)
    reference = m.reference_mm
    deviation = thickness - reference if reference is not None else np.full(m.shape, np.nan)
    tolerance = m.tolerance_mm if reference is not None else None
    failing = (
        tolerance_check(thickness, reference, tolerance).failing
        if tolerance is not None and reference is not None
        else np.zeros(m.shape, dtype=bool)
    )
    return InspectionView(
        verdict=decide_verdict(summary),
        mean=mean_uncertainty(m),
        minimum=_extreme(thickness, measured, mapping, np.nanargmin),
        maximum=_extreme(thickness, measured, mapping, np.nanargmax),
        coverage=cov,
        mapping=mapping,
        box=box,
        axes=map_axes(box, mapping),
        thickness_mm=thickness,
        deviation_mm=deviation,
        failing=failing,
        reference_mm=reference,
        tolerance_mm=tolerance,
        object_area_mm2=None if mapping is None else mapping.area_mm2(cov.region),
    )
