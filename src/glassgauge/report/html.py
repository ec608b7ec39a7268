"""The self-contained ``report.html`` of a measurement, verdict first.

The page answers an inspection engineer's questions in order: is the part
good (the verdict of :func:`glassgauge.verdict.decide_verdict`, the mean
thickness with its expanded uncertainty, the extremes and how much of the
object was measured, next to the deviation map), where is it not (maps
cropped to the object in plate-plane millimetres, the out-of-tolerance
regions outlined, a map of why pixels were not measured), how sure are we
(the uncertainty map and the statement of how the mean's uncertainty is
combined). An interactive 3D view of both surfaces follows, then the exports,
the diagnostics for the expert and the raw ``summary.json`` folded away.

The page needs nothing but the file: figures are PNG ``data:`` URLs, the
style sheet is inline, plotly.js is inlined for the 3D view (a static image
stands in without JavaScript); no URL is requested when it loads. All text
from the measurement is HTML-escaped.

This module assembles the page; its parts are rendered by
:mod:`~glassgauge.report.page_parts`, its figures by
:mod:`~glassgauge.report.sections` and its style sheet and image embedding
are in :mod:`~glassgauge.report.assets`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from glassgauge.measurement import Measurement
from glassgauge.report import figures as figs
from glassgauge.report.assets import figure_png
from glassgauge.report.inspection import InspectionView, inspect_measurement
from glassgauge.report.page_parts import (
    diagnostics_part,
    exports_part,
    headline_part,
    maps_part,
    page_head,
    raw_summary_part,
    sample_points_part,
    uncertainty_part,
    validation_part,
    viewer_part,
)
from glassgauge.report.sections import SECTION_GROUPS, ReportSection, headline_section, measurement_sections
from glassgauge.report.summary import summarize
from glassgauge.report.viewer3d import surfaces_3d_html

__all__ = ["ReportSection", "figure_png", "measurement_sections", "render_html", "render_report"]


def render_html(
    summary: Mapping[str, object],
    sections: Sequence[ReportSection],
    *,
    title: str = "glassgauge thickness report",
    view: InspectionView | None = None,
    headline: ReportSection | None = None,
    viewer_html: str = "",
    viewer_fallback: ReportSection | None = None,
) -> str:
    """Assemble the report page.

    Parameters
    ----------
    summary : mapping
        The dict of :func:`glassgauge.report.summarize` (JSON types); any
        key may be missing.
    sections : sequence of ReportSection
        Figures, placed under their group's heading in page order.
    title : str
        Page title and heading.
    view : InspectionView, optional
        Headline quantities beyond the summary (uncertainty of the mean,
        where the extremes lie, the coverage of the object).
    headline : ReportSection, optional
        The figure next to the verdict (the deviation map).
    viewer_html : str
        HTML fragment of the interactive 3D view (trusted markup).
    viewer_fallback : ReportSection, optional
        Static image of the 3D view, shown without JavaScript.

    Returns
    -------
    str
        A complete HTML5 document that requests no URL.
    """
    group = {name: [s for s in sections if s.group == name] for name in SECTION_GROUPS}
    lines = [
        *page_head(summary, title),
        *headline_part(summary, view, headline),
        *maps_part(group["maps"], view),
        *uncertainty_part(view),
        *sample_points_part(summary, view),
        *viewer_part(viewer_html, viewer_fallback),
        *validation_part(summary, view, group["validation"]),
        *exports_part(view),
        *diagnostics_part(summary, group["diagnostics"]),
        *raw_summary_part(summary),
        "</body></html>\n",
    ]
    return "\n".join(lines)


def render_report(
    m: Measurement,
    summary: Mapping[str, object] | None = None,
    *,
    dpi: float = 80.0,
    interactive_3d: bool = True,
) -> str:
    """The complete ``report.html`` text of a measurement.

    Parameters
    ----------
    m : Measurement
        The measurement.
    summary : mapping, optional
        Its summary; computed with :func:`glassgauge.report.summarize` when omitted.
    dpi : float
        Resolution of the embedded figures.
    interactive_3d : bool
        Inline plotly.js (about 4.6 MB) for the interactive 3D view; without
        it only the static image is shown.
    """
    if summary is None:
        summary = summarize(m)
    view = inspect_measurement(m, summary)
    front = np.where(m.measured[..., None], m.front_mm, np.nan)
    back = np.where(m.measured[..., None], m.back_mm, np.nan)
    fallback = ReportSection(
        "Surfaces in 3D (static)",
        figure_png(figs.surfaces_3d_figure(front, back, max_points=3000), dpi=dpi),
        "Front and back surface points, subsampled.",
    )
    viewer = surfaces_3d_html(front, back, view.thickness_mm) if interactive_3d and m.measured.any() else ""
    return render_html(
        summary,
        measurement_sections(m, summary, view, dpi=dpi),
        view=view,
        headline=headline_section(view, summary, dpi=dpi),
        viewer_html=viewer,
        viewer_fallback=fallback,
    )
