"""The figures of ``report.html``: one :class:`ReportSection` per map or diagnostic.

:func:`measurement_sections` renders the maps (cropped to the object, in
plate-plane millimetres when the position is known), the error against the
ground truth when there is one and the diagnostics; :func:`headline_section`
renders the figure next to the verdict (the deviation from nominal, or the
thickness when no nominal is given).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.report import figures as figs
from glassgauge.report.assets import figure_png
from glassgauge.report.coverage import REASONS
from glassgauge.report.inspection import InspectionView, inspect_measurement
from glassgauge.report.summary import sample_points_of

__all__ = ["SECTION_GROUPS", "ReportSection", "headline_section", "measurement_sections"]

#: The page parts a figure can belong to, in page order.
SECTION_GROUPS = ("maps", "validation", "diagnostics")


@dataclass(frozen=True)
class ReportSection:
    """One figure of the report.

    Parameters
    ----------
    title : str
        Figure heading.
    png : bytes
        The figure as PNG.
    caption : str
        One sentence saying what is shown.
    group : str
        The page part it belongs to: ``"maps"``, ``"validation"`` or ``"diagnostics"``.
    """

    title: str
    png: bytes
    caption: str = ""
    group: str = "maps"

    def __post_init__(self) -> None:
        if not isinstance(self.png, bytes | bytearray) or not bytes(self.png).startswith(b"\x89PNG"):
            raise GlassgaugeError(f"ReportSection.png ({self.title!r}): expected PNG bytes")
        if self.group not in SECTION_GROUPS:
            raise GlassgaugeError(
                f"ReportSection.group ({self.title!r}): expected maps, validation or diagnostics, got {self.group!r}"
            )


def _crop_points(summary: Mapping[str, object]) -> tuple[list[float], list[float]] | None:
    points = sample_points_of(summary)
    if not points:
        return None
    return [float(p["row"]) for p in points], [float(p["col"]) for p in points]


def _sym_limit(values: ArrayLike) -> float:
    """Symmetric colour limit: the 99th percentile of ``|values|`` (1 when there is none)."""
    values = np.asarray(values)
    finite = np.abs(values[np.isfinite(values)])
    limit = float(np.percentile(finite, 99.0)) if finite.size else 1.0
    return limit if limit > 0 else 1.0


def _map_sections(
    m: Measurement, view: InspectionView, summary: Mapping[str, object], dpi: float
) -> list[ReportSection]:
    """Thickness, uncertainty, why not measured and the histogram."""
    extremes = (
        ((view.minimum.row, view.minimum.col), (view.maximum.row, view.maximum.col))
        if view.minimum is not None and view.maximum is not None
        else None
    )
    unit = "in the plate plane, mm" if view.mapping is not None else "in pixels (no mm scale: position not determined)"
    thickness = figs.object_map_figure(
        view.crop(view.thickness_mm), view.axes, label="thickness (mm)", points=_crop_points(summary),
        extremes=extremes, title="Thickness",
    )
    uncertainty = figs.object_map_figure(
        view.crop(np.where(m.measured, m.uncertainty_mm, np.nan)), view.axes,
        label="standard uncertainty, 1 sigma (mm)", cmap="magma", vmin=0.0,
        title="Uncertainty of one pixel (1 sigma)",
    )
    reasons = figs.reasons_map_figure(view.crop(view.coverage.codes), view.axes, REASONS)
    histogram = figs.histogram_figure(view.thickness_mm, nominal_mm=view.reference_mm, tolerance_mm=view.tolerance_mm)
    return [
        ReportSection(
            "Thickness",
            figure_png(thickness, dpi=dpi),
            f"Thickness along the front surface normal, {unit}; numbered circles: sample points; "
            "triangles: thinnest and thickest pixel; grey: not measured.",
        ),
        ReportSection(
            "Uncertainty",
            figure_png(uncertainty, dpi=dpi),
            "The reconstruction's standard uncertainty of each pixel's thickness; double it for k = 2.",
        ),
        ReportSection(
            "Where and why not measured",
            figure_png(reasons, dpi=dpi),
            f"Outcome of every pixel of the object ({view.coverage.region_source}).",
        ),
        ReportSection(
            "Thickness histogram",
            figure_png(histogram, dpi=dpi),
            "Distribution of the measured thickness over all measured pixels.",
        ),
    ]


def _error_section(m: Measurement, view: InspectionView, dpi: float) -> ReportSection | None:
    """Measured minus true thickness inside the truth region (None without ground truth)."""
    if m.ground_truth_thickness_mm is None:
        return None
    truth = m.ground_truth_thickness_mm.copy()
    region = m.truth_region
    if region is not None:
        truth[~region] = float("nan")
    err = view.crop(view.thickness_mm - truth)
    limit = _sym_limit(err)
    fig = figs.object_map_figure(
        err, view.axes, label="measured - true (mm)", cmap="RdBu_r", vmin=-limit, vmax=limit,
        title="Error against ground truth",
    )
    return ReportSection(
        "Error against ground truth",
        figure_png(fig, dpi=dpi),
        "Measured minus true thickness inside the glass region.",
        group="validation",
    )


def _diagnostic_sections(m: Measurement, dpi: float) -> list[ReportSection]:
    """Depth before and after patching, and the decoded board correspondences."""
    return [
        ReportSection(
            "Depth before and after patching",
            figure_png(figs.depth_patching_figure(m.depth_before_mm, m.depth_after_mm, m.holes), dpi=dpi),
            f"Object depth at board position 1 over the whole image; holes filled by the '{m.patcher}' patcher.",
            group="diagnostics",
        ),
        ReportSection(
            "Decoded correspondences",
            figure_png(figs.correspondence_figure(m.board_x_mm, m.board_y_mm, m.board_valid), dpi=dpi),
            "Board coordinates decoded through the object at position 1; grey: not decoded.",
            group="diagnostics",
        ),
    ]


def measurement_sections(
    m: Measurement, summary: Mapping[str, object], view: InspectionView | None = None, *, dpi: float = 80.0
) -> list[ReportSection]:
    """Render the report's figures for a measurement.

    Maps (cropped, plate-plane mm): thickness with the sample points and the
    extremes, uncertainty, why pixels were not measured, the histogram;
    validation: the error against ground truth (when known); diagnostics:
    depth before and after patching, the decoded correspondences.
    """
    view = inspect_measurement(m, summary) if view is None else view
    sections = _map_sections(m, view, summary, dpi)
    error = _error_section(m, view, dpi)
    if error is not None:
        sections.append(error)
    return sections + _diagnostic_sections(m, dpi)


def headline_section(view: InspectionView, summary: Mapping[str, object], *, dpi: float = 80.0) -> ReportSection:
    """The figure beside the verdict: deviation from nominal, or the thickness without a nominal."""
    points = _crop_points(summary)
    if view.reference_mm is not None:
        tol = view.tolerance_mm
        fig = figs.deviation_map_figure(
            view.crop(view.deviation_mm), view.axes, tolerance_mm=tol, failing=view.crop(view.failing),
            points=points, title=f"Deviation from nominal {view.reference_mm:.3f} mm",
        )
        caption = (
            f"Thickness minus nominal; colour limits = the tolerance +-{tol:.3f} mm, regions outside it outlined."
            if tol is not None
            else "Thickness minus nominal (no tolerance given)."
        )
        return ReportSection("Deviation from nominal", figure_png(fig, dpi=dpi), caption)
    fig = figs.object_map_figure(
        view.crop(view.thickness_mm), view.axes, label="thickness (mm)", points=points, title="Thickness"
    )
    return ReportSection("Thickness", figure_png(fig, dpi=dpi), "Thickness (no nominal given).")
