"""Outputs of a measurement: summary, figures, point clouds and the HTML report.

- :func:`summarize` (``summary.json`` content), :func:`summary_to_json`;
- :mod:`~glassgauge.report.figures`: matplotlib figures of every map;
- :func:`write_ply` / :func:`read_ply`: point clouds with normals;
- :func:`render_report`: the self-contained ``report.html``;
- :func:`write_outputs`: the whole output directory, written atomically.
"""

from glassgauge.report.html import ReportSection, figure_png, render_html, render_report
from glassgauge.report.outputs import OUTPUT_FILES, write_outputs
from glassgauge.report.ply import read_ply, write_ply
from glassgauge.report.summary import (
    SCHEMA,
    json_safe,
    software_versions,
    summarize,
    summary_to_json,
)

__all__ = [
    "OUTPUT_FILES",
    "SCHEMA",
    "ReportSection",
    "figure_png",
    "json_safe",
    "read_ply",
    "render_html",
    "render_report",
    "software_versions",
    "summarize",
    "summary_to_json",
    "write_outputs",
    "write_ply",
]
