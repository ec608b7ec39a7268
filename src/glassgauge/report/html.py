"""The self-contained ``report.html`` of a measurement.

The page needs nothing but the file: figures are PNG images embedded as
``data:`` URLs, the style sheet is inline, there is no script and no external
URL (not even a favicon request), so it opens offline and in a sandboxed
viewer. All text from the measurement is HTML-escaped.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.metrics import tolerance_check
from glassgauge.report import figures as figs
from glassgauge.report.summary import SAMPLE_POINTS_WINDOW, summarize

__all__ = ["ReportSection", "figure_png", "measurement_sections", "render_html", "render_report"]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1150px;
       color: #222; background: #fff; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.6em; }
.meta { color: #555; margin-top: 0; }
.verdict { display: inline-block; padding: 0.3em 0.9em; border-radius: 4px; font-weight: bold;
           color: #fff; }
.pass { background: #2ca02c; } .fail { background: #d62728; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; }
th { background: #f4f4f4; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 0.6em 0 1.2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; }
.grid { display: flex; flex-wrap: wrap; gap: 2em; align-items: flex-start; }
"""


@dataclass(frozen=True)
class ReportSection:
    """One figure of the report.

    Parameters
    ----------
    title : str
        Section heading.
    png : bytes
        The figure as PNG.
    caption : str
        One sentence saying what is shown.
    """

    title: str
    png: bytes
    caption: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.png, bytes | bytearray) or not bytes(self.png).startswith(
            b"\x89PNG"
        ):
            raise GlassgaugeError(f"ReportSection.png ({self.title!r}): expected PNG bytes")


def figure_png(fig: Figure, *, dpi: float = 80.0) -> bytes:
    """Render a figure to PNG bytes with the Agg renderer."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def _fmt(value: Any) -> str:
    if value is None:
        return "&ndash;"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) < 1e6 else f"{value:.4e}"
    if isinstance(value, list):
        return html.escape(" x ".join(str(v) for v in value))
    return html.escape(str(value))


def _percent(value: Any) -> str:
    return f"{100.0 * value:.3g} %" if isinstance(value, int | float) else "&ndash;"


def _table(rows: Sequence[tuple[str, Any]], header: tuple[str, str] = ("quantity", "value")) -> str:
    body = "".join(
        f"<tr><th>{html.escape(k)}</th>"
        f"<td{' class=num' if isinstance(v, int | float) and not isinstance(v, bool) else ''}>"
        f"{_fmt(v)}</td></tr>"
        for k, v in rows
    )
    return f"<table><tr><th>{header[0]}</th><th>{header[1]}</th></tr>{body}</table>"


def _sample_table(points: Sequence[Mapping[str, Any]]) -> str:
    has_truth = any("truth_mm" in p for p in points)
    head = "<tr><th>point</th><th>row</th><th>col</th><th>thickness (mm)</th>"
    head += "<th>truth (mm)</th><th>error (mm)</th></tr>" if has_truth else "</tr>"
    rows = []
    for j, p in enumerate(points):
        cells = [str(j + 1), _fmt(p["row"]), _fmt(p["col"]), _fmt(p["thickness_mm"])]
        if has_truth:
            truth, value = p.get("truth_mm"), p["thickness_mm"]
            err = value - truth if value is not None and truth is not None else None
            cells += [_fmt(truth), _fmt(err)]
        rows.append("<tr>" + "".join(f"<td class=num>{c}</td>" for c in cells) + "</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def render_html(
    summary: Mapping[str, Any],
    sections: Sequence[ReportSection],
    *,
    title: str = "glassgauge thickness report",
) -> str:
    """Assemble the report page from a summary and rendered figures.

    Parameters
    ----------
    summary : mapping
        The dict of :func:`glassgauge.report.summarize` (JSON types).
    sections : sequence of ReportSection
        Figures, in page order.
    title : str
        Page title and heading.

    Returns
    -------
    str
        A complete HTML5 document without external references.
    """
    scalars = [
        (key, value)
        for key, value in summary.items()
        if not isinstance(value, Mapping) and key != "sample_points"
    ]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        # An empty icon stops the browser from requesting /favicon.ico.
        '<link rel="icon" href="data:,">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="meta">source: {_fmt(summary.get("source", ""))} &middot; '
        f"solver: {_fmt(summary.get('solver', ''))} &middot; "
        f"patcher: {_fmt(summary.get('patcher', ''))}</p>",
    ]
    if summary.get("pass") is not None:
        verdict = "pass" if summary["pass"] else "fail"
        area = summary.get("failing_area_mm2")
        area_text = f"{_fmt(area)} mm&sup2;, " if area is not None else ""
        parts.append(
            f'<p><span class="verdict {verdict}">{verdict.upper()}</span> '
            f"{_fmt(summary.get('nominal_mm'))} &plusmn; {_fmt(summary.get('tolerance_mm'))} mm, "
            f"failing: {area_text}{_percent(summary.get('failing_fraction'))} of the measured "
            "pixels</p>"
        )
    parts.append("<h2>Summary</h2><div class=grid>")
    parts.append(_table(scalars))
    for key, value in summary.items():
        if isinstance(value, Mapping):
            parts.append(
                f"<div><h3>{html.escape(key)}</h3>"
                f"{_table(list(value.items()), (key, 'value'))}</div>"
            )
    parts.append("</div>")
    points = summary.get("sample_points") or []
    if points:
        parts.append(
            f"<h2>Sample points</h2><p class=meta>Thickness averaged over "
            f"{SAMPLE_POINTS_WINDOW} x {SAMPLE_POINTS_WINDOW} pixels at a fixed grid of points "
            f"(as the paper's Table 1), numbered on the thickness map.</p>{_sample_table(points)}"
        )
    for section in sections:
        data = base64.b64encode(bytes(section.png)).decode("ascii")
        parts.append(
            f"<h2>{html.escape(section.title)}</h2><figure>"
            f'<img alt="{html.escape(section.title)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(section.caption)}</figcaption></figure>"
        )
    parts.append("</body></html>\n")
    return "\n".join(parts)


def measurement_sections(
    m: Measurement, summary: Mapping[str, Any], *, dpi: float = 80.0, max_points_3d: int = 3000
) -> list[ReportSection]:
    """Render the report's figures for a measurement.

    Thickness map (with the sample points), histogram, uncertainty map, error
    map (with ground truth), pass/fail map (with a tolerance), depth before
    and after patching, decoded correspondences and the 3D view of both
    surfaces.
    """
    thickness = m.thickness_mm.copy()
    thickness[~m.measured] = float("nan")
    points = summary.get("sample_points") or []
    rc = ([p["row"] for p in points], [p["col"] for p in points]) if points else None
    reference = m.reference_mm
    sections = [
        ReportSection(
            "Thickness map",
            figure_png(figs.thickness_map_figure(thickness, points=rc), dpi=dpi),
            "Distance between the surfaces along the front surface normal; grey: not measured.",
        ),
        ReportSection(
            "Thickness histogram",
            figure_png(
                figs.histogram_figure(thickness, nominal_mm=reference, tolerance_mm=m.tolerance_mm),
                dpi=dpi,
            ),
            "Distribution of the measured thickness over all measured pixels.",
        ),
        ReportSection(
            "Uncertainty map",
            figure_png(figs.uncertainty_map_figure(m.uncertainty_mm), dpi=dpi),
            "One-sigma uncertainty of the thickness as the reconstruction estimates it.",
        ),
    ]
    if m.ground_truth_thickness_mm is not None:
        truth = m.ground_truth_thickness_mm.copy()
        region = m.truth_region
        if region is not None:
            truth[~region] = float("nan")
        sections.append(
            ReportSection(
                "Error against ground truth",
                figure_png(figs.error_map_figure(thickness, truth), dpi=dpi),
                "Measured minus true thickness inside the glass region.",
            )
        )
    if m.tolerance_mm is not None and reference is not None:
        check = tolerance_check(thickness, reference, m.tolerance_mm)
        sections.append(
            ReportSection(
                "Pass/fail map",
                figure_png(
                    figs.pass_fail_figure(
                        thickness, check.failing, nominal_mm=reference, tolerance_mm=m.tolerance_mm
                    ),
                    dpi=dpi,
                ),
                "Measured pixels within nominal +- tolerance (green) and outside it (red).",
            )
        )
    sections += [
        ReportSection(
            "Depth before and after patching",
            figure_png(
                figs.depth_patching_figure(m.depth_before_mm, m.depth_after_mm, m.holes), dpi=dpi
            ),
            f"Object depth at board position 1; holes filled by the '{m.patcher}' patcher.",
        ),
        ReportSection(
            "Decoded correspondences",
            figure_png(
                figs.correspondence_figure(m.board_x_mm, m.board_y_mm, m.board_valid), dpi=dpi
            ),
            "Board coordinates decoded through the object at position 1; grey: not decoded.",
        ),
        ReportSection(
            "Surfaces in 3D",
            figure_png(
                figs.surfaces_3d_figure(
                    np.where(m.measured[..., None], m.front_mm, np.nan),
                    np.where(m.measured[..., None], m.back_mm, np.nan),
                    max_points=max_points_3d,
                ),
                dpi=dpi,
            ),
            "Front (entry) and back (exit) surface points of the measured pixels in the camera "
            "frame, subsampled.",
        ),
    ]
    return sections


def render_report(
    m: Measurement, summary: Mapping[str, Any] | None = None, *, dpi: float = 80.0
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
    """
    if summary is None:
        summary = summarize(m)
    return render_html(summary, measurement_sections(m, summary, dpi=dpi))
