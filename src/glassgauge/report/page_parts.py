"""The parts of ``report.html``, each a list of HTML lines in page order.

Each function renders one part of the page from the summary (JSON types,
any key may be missing) and the :class:`~glassgauge.report.inspection.InspectionView`;
a part that has nothing to show returns no lines. Numbers are formatted for
people: an uncertainty with two significant digits (GUM 7.2.6) and the value
to the same decimals. All text from the measurement is HTML-escaped.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Mapping, Sequence
from typing import TypeGuard

from glassgauge.report.assets import PAGE_CSS, VERDICT_CLASS, png_data_url
from glassgauge.report.exports import EXPORT_FILES
from glassgauge.report.inspection import Extreme, InspectionView
from glassgauge.report.sections import ReportSection
from glassgauge.report.summary import SAMPLE_POINTS_WINDOW, SamplePoint, json_safe, sample_points_of
from glassgauge.verdict import decide_verdict

__all__ = [
    "diagnostics_part",
    "exports_part",
    "headline_part",
    "maps_part",
    "page_head",
    "raw_summary_part",
    "sample_points_part",
    "uncertainty_part",
    "validation_part",
    "viewer_part",
]

# --- numbers for people ---------------------------------------------------------------------


def _finite(value: object) -> TypeGuard[float]:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _mm(value: object, decimals: int = 3) -> str:
    return f"{value:.{decimals}f} mm" if _finite(value) else "&ndash;"


def _decimals_for(uncertainty: float) -> int:
    """Decimals that show an uncertainty with two significant digits (GUM 7.2.6)."""
    return max(0, 1 - math.floor(math.log10(uncertainty))) if uncertainty > 0 else 3


def _with_uncertainty(value: float, expanded: float) -> str:
    if not _finite(value):
        return "&ndash;"
    if not _finite(expanded):
        return _mm(value)
    d = _decimals_for(expanded)
    return f"{value:.{d}f} &plusmn; {expanded:.{d}f} mm"


def _percent(value: object, digits: int = 1) -> str:
    return f"{100.0 * value:.{digits}f} %" if _finite(value) else "&ndash;"


def _area(value: object) -> str:
    if not _finite(value):
        return "&ndash;"
    return f"{value:.0f} mm&sup2;" if value >= 100 else f"{value:.3g} mm&sup2;"


def _fmt(value: object) -> str:
    if value is None:
        return "&ndash;"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) < 1e6 else f"{value:.4e}"
    if isinstance(value, list):
        return html.escape(" x ".join(str(v) for v in value))
    return html.escape(str(value))


def _rows(rows: Sequence[tuple[str, str]]) -> str:
    """Table rows of pre-formatted (HTML-safe) cells."""
    return "".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows)


def _where(extreme: Extreme | None, unit_mm: bool) -> str:
    if extreme is None:
        return "&ndash;"
    at = f"pixel (row {extreme.row}, col {extreme.col})"
    if unit_mm and extreme.s_mm is not None and extreme.t_mm is not None:
        at = f"s = {extreme.s_mm:.1f} mm, t = {extreme.t_mm:.1f} mm, {at}"
    return f"{extreme.value_mm:.3f} mm at {at}"


def _figure(section: ReportSection) -> str:
    return (
        f'<figure><h3>{html.escape(section.title)}</h3>'
        f'<img alt="{html.escape(section.title)}" src="{png_data_url(section.png)}">'
        f"<figcaption>{html.escape(section.caption)}</figcaption></figure>"
    )


# --- the head and the headline ----------------------------------------------------------------


def page_head(summary: Mapping[str, object], title: str) -> list[str]:
    """Document head with the inline style sheet, the page heading and the capture's name."""
    return [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        # An empty icon stops the browser from requesting /favicon.ico.
        '<link rel="icon" href="data:,">',
        f"<title>{html.escape(title)}</title><style>{PAGE_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="meta">{_fmt(summary.get("source", ""))}</p>',
    ]


def _verdict_block(summary: Mapping[str, object]) -> str:
    result = decide_verdict(summary)
    return (
        f'<div id="verdict"><span class="verdict {VERDICT_CLASS[result.verdict]}">{result.verdict.value}</span>'
        f'<p class="reason">{html.escape(result.reason)}</p></div>'
    )


def _specification_row(summary: Mapping[str, object]) -> tuple[str, str]:
    nominal, tol = summary.get("nominal_mm"), summary.get("tolerance_mm")
    if _finite(nominal) and _finite(tol):
        return ("Specification", f"{nominal:.3f} &plusmn; {tol:.3f} mm")
    if _finite(nominal):
        source = " (median of the ground truth)" if summary.get("nominal_source") == "ground_truth_median" else ""
        return ("Nominal", f"{nominal:.3f} mm{html.escape(source)}; no tolerance given")
    return ("Specification", "no nominal thickness or tolerance given")


def _measured_row(summary: Mapping[str, object], view: InspectionView | None) -> tuple[str, str]:
    area = summary.get("measured_area_mm2")
    if view is None:
        return ("Measured area", _area(area))
    covered = view.coverage.covered_fraction
    outline = "ground-truth outline" if view.coverage.region_source == "ground truth" else "estimated outline"
    return (
        "Measured",
        f"{_area(area)} = {_percent(covered)} of the object ({outline})"
        if _finite(area)
        else f"{_percent(covered)} of the object's pixels ({outline}; area unknown: position not determined)",
    )


def _headline_rows(summary: Mapping[str, object], view: InspectionView | None) -> list[tuple[str, str]]:
    rows = [_specification_row(summary)]
    if view is not None and _finite(view.mean.expanded_mm):
        mu = view.mean
        rows.append((
            "Uncertainty of one pixel",
            f"&plusmn; {mu.pixel_expanded_median_mm:.{_decimals_for(mu.pixel_expanded_median_mm)}f} mm median, "
            f"&plusmn; {mu.pixel_expanded_p95_mm:.{_decimals_for(mu.pixel_expanded_p95_mm)}f} mm at the 95th "
            "percentile (k = 2)",
        ))
    limit = summary.get("uncertainty_limited_by")
    if isinstance(limit, Mapping):
        rows.append((
            "Limited by",
            f"{html.escape(str(limit.get('term')))} ({_percent(limit.get('share'))} of the variance); to reduce it: "
            f"{html.escape(str(limit.get('advice')))}",
        ))
    unit_mm = view is not None and view.mapping is not None
    if view is not None:
        rows.append(("Thinnest", _where(view.minimum, unit_mm)))
        rows.append(("Thickest", _where(view.maximum, unit_mm)))
    else:
        rows.append(("Thinnest", _mm(summary.get("thickness_min_mm"))))
        rows.append(("Thickest", _mm(summary.get("thickness_max_mm"))))
    rows.append(_measured_row(summary, view))
    if summary.get("pass") is not None:
        rows.append((
            "Out of tolerance",
            f"{_area(summary.get('failing_area_mm2'))}, {_percent(summary.get('failing_fraction'), 2)} "
            "of the measured area",
        ))
    return rows


def _mean_line(summary: Mapping[str, object], view: InspectionView | None) -> str:
    mean = summary.get("thickness_mean_mm")
    if not _finite(mean):
        return '<p class="mean" id="mean">no thickness measured</p>'
    if view is not None and _finite(view.mean.expanded_mm):
        text = _with_uncertainty(mean, view.mean.expanded_mm)
        return f'<p class="mean" id="mean">mean thickness {text} <small>(k = 2)</small></p>'
    return f'<p class="mean" id="mean">mean thickness {_mm(mean)} <small>(uncertainty unknown)</small></p>'


def headline_part(
    summary: Mapping[str, object], view: InspectionView | None, figure: ReportSection | None
) -> list[str]:
    """The verdict, the mean with its uncertainty, the headline table and the figure beside them."""
    lines = [
        '<section class="headline"><div class="card">',
        _verdict_block(summary),
        _mean_line(summary, view),
        f"<table>{_rows(_headline_rows(summary, view))}</table></div>",
    ]
    if figure is not None:
        lines.append(
            f'<figure id="headline-map"><img alt="{html.escape(figure.title)}" '
            f'src="{png_data_url(figure.png)}" width="512">'
            f"<figcaption>{html.escape(figure.caption)}</figcaption></figure>"
        )
    lines.append("</section>")
    return lines


# --- maps, uncertainty, sample points, 3D -----------------------------------------------------


def maps_part(maps: Sequence[ReportSection], view: InspectionView | None) -> list[str]:
    """The maps of the object and the table of its pixels by outcome."""
    lines = ["<h2>Maps of the object</h2><div class=grid>", *(_figure(s) for s in maps), "</div>"] if maps else []
    if view is not None:
        counts = view.coverage.counts()
        total = max(1, int(view.coverage.region.sum()))
        lines.append(
            "<h3>Pixels of the object by outcome</h3><table><tr><th>outcome</th><th>pixels</th><th>share</th></tr>"
            + "".join(
                f"<tr><td>{html.escape(k)}</td><td class=num>{v}</td><td class=num>{_percent(v / total)}</td></tr>"
                for k, v in counts.items()
                if v
            )
            + "</table>"
        )
    return lines


def uncertainty_part(view: InspectionView | None) -> list[str]:
    """How the uncertainty of one pixel and of the mean are stated (nothing without a view)."""
    if view is None:
        return []
    mu = view.mean
    if not _finite(mu.expanded_mm):
        return ["<h2>How sure: the uncertainty</h2><p class=note>No uncertainty: nothing was measured.</p>"]
    d = _decimals_for(mu.expanded_mm)
    common = (
        "from the uncertainty of the estimated refractive index"
        if mu.u_common_mm > 0
        else "the refractive index was given, its uncertainty is not modelled"
    )
    return [
        "<h2>How sure: the uncertainty</h2>"
        "<p class=note>Expanded uncertainties use the coverage factor k = 2 (about 95 % for a normal "
        "distribution). <b>One pixel</b>: k times the reconstruction's standard uncertainty of that pixel "
        "(the uncertainty map). <b>The mean</b> over the "
        f"{mu.n_px} measured pixels is not that: its noise part averages over about "
        f"N<sub>eff</sub> = N / w&sup2; = {mu.n_effective:.0f} independent samples (each pixel's value is a "
        f"mean over a {mu.window_px} &times; {mu.window_px} pixel window, so neighbours are correlated), "
        f"u<sub>noise</sub> = &radic;(mean u&sup2; / N<sub>eff</sub>) = {mu.u_noise_mm:.{d + 1}f} mm; the part common "
        f"to all pixels does not average: u<sub>common</sub> = {mu.u_common_mm:.{d + 1}f} mm "
        f"({common}); U = 2 &radic;(u<sub>noise</sub>&sup2; + u<sub>common</sub>&sup2;) = "
        f"{mu.expanded_mm:.{d}f} mm. Caveat: if the pixel errors were fully correlated the mean would be no "
        f"better than one pixel, U &le; {mu.correlated_bound_mm:.{_decimals_for(mu.correlated_bound_mm)}f} mm; "
        "calibration errors of the camera and the board and a ToF range bias are common to all pixels and "
        "are not in either figure. The tolerance check is made pixel by pixel on the measured values.</p>"
    ]


def _sample_row(j: int, p: SamplePoint, view: InspectionView | None, has_truth: bool) -> str:
    cells = [str(j + 1), str(p["row"]), str(p["col"])]
    if view is not None and view.mapping is not None:
        s, t = view.mapping.to_mm(p["row"], p["col"])
        cells += [f"{float(s):.1f}", f"{float(t):.1f}"]
    value = p.get("thickness_mm")
    cells.append(f"{value:.3f}" if _finite(value) else "&ndash;")
    if has_truth:
        truth = p.get("truth_mm")
        err = float(value) - float(truth) if _finite(value) and _finite(truth) else None
        cells.append(f"{truth:.3f}" if _finite(truth) else "&ndash;")
        cells.append(f"{round(err, 3) + 0.0:+.3f}" if err is not None else "&ndash;")  # no "-0.000"
    return "<tr>" + "".join(f"<td class=num>{c}</td>" for c in cells) + "</tr>"


def sample_points_part(summary: Mapping[str, object], view: InspectionView | None) -> list[str]:
    """The table of the sample points (paper's Table 1), with the truth when known."""
    points = sample_points_of(summary)
    if not points:
        return []
    has_truth = any("truth_mm" in p for p in points)
    mm = view is not None and view.mapping is not None
    head = "<tr><th>point</th><th>row</th><th>col</th>"
    head += "<th>s (mm)</th><th>t (mm)</th>" if mm else ""
    head += "<th>thickness (mm)</th>"
    head += "<th>truth (mm)</th><th>error (mm)</th></tr>" if has_truth else "</tr>"
    rows = "".join(_sample_row(j, p, view, has_truth) for j, p in enumerate(points))
    return [
        f"<h2>Sample points</h2><p class=note>Thickness averaged over {SAMPLE_POINTS_WINDOW} x "
        f"{SAMPLE_POINTS_WINDOW} pixels at a fixed grid of points (as the paper's Table 1), numbered on "
        f"the thickness and deviation maps.</p><table>{head}{rows}</table>"
    ]


def viewer_part(viewer_html: str, fallback: ReportSection | None) -> list[str]:
    """The interactive 3D view of both surfaces, with its static image for a page without script."""
    if not viewer_html and fallback is None:
        return []
    lines = [
        "<h2>Surfaces in 3D</h2>",
        "<p class=note>Front (entry) and back (exit) surfaces of the measured pixels in the camera frame, "
        "the front one coloured by thickness, the back one orange, decimated to block medians. "
        "Drag to turn, scroll to zoom.</p>",
        f'<div id="viewer3d">{viewer_html}</div>',
    ]
    if fallback is not None:
        image = f'<img alt="{html.escape(fallback.title)}" src="{png_data_url(fallback.png)}">'
        lines.append(
            f"<noscript>{image}</noscript><details><summary>Static image of the surfaces</summary>{image}</details>"
        )
    return lines


# --- validation, exports, diagnostics ---------------------------------------------------------


def _ratio(percent: object) -> float | None:
    return percent / 100.0 if _finite(percent) else None


def _validation_rows(summary: Mapping[str, object], view: InspectionView | None) -> list[tuple[str, str]]:
    rows = [
        ("RMSE against ground truth", _mm(summary.get("thickness_rmse_mm"), 4)),
        ("Bias (mean error)", _mm(summary.get("thickness_bias_mm"), 4)),
        ("95th percentile of |error|", _mm(summary.get("thickness_p95_abs_error_mm"), 4)),
        ("Relative error (RMSE / nominal, Table 2)", _percent(_ratio(summary.get("relative_error_percent")), 3)),
        ("Pixels within their k = 2 uncertainty", _percent(summary.get("uncertainty_coverage_95"))),
        ("Compared pixels", _fmt(summary.get("n_compared_px"))),
    ]
    truth_mean = summary.get("ground_truth_mean_mm")
    if view is not None and _finite(truth_mean) and _finite(view.mean.expanded_mm):
        diff = view.mean.mean_mm - truth_mean
        inside = "inside" if abs(diff) <= view.mean.expanded_mm else "OUTSIDE"
        rows.append((
            "Mean against the true mean",
            f"{diff:+.4f} mm, {inside} U = {view.mean.expanded_mm:.4f} mm "
            "(true mean over the whole object, measured mean over the measured pixels)",
        ))
    return rows


def validation_part(
    summary: Mapping[str, object], view: InspectionView | None, figures: Sequence[ReportSection]
) -> list[str]:
    """Errors against the ground truth and their figures (nothing without ground truth)."""
    if summary.get("thickness_rmse_mm") is None and not figures:
        return []
    return [
        "<h2>Validation against ground truth</h2>",
        f"<table>{_rows(_validation_rows(summary, view))}</table>",
        *(_figure(s) for s in figures),
    ]


def exports_part(view: InspectionView | None) -> list[str]:
    """Links to the exported files beside the report (only with a view: the files are written with it)."""
    if view is None:
        return []
    files = ["thickness.tiff", "uncertainty.tiff", *EXPORT_FILES.values(), "front.ply", "back.ply", "summary.json"]
    return [
        "<h2>Exports</h2><p class=note>In this report's folder: "
        + ", ".join(f'<a href="{html.escape(f)}">{html.escape(f)}</a>' for f in files)
        + ". The TIFF maps are float32 mm (NaN: not measured); maps.json gives the pixel-to-mm "
        "mapping and the reason codes of not_measured.tiff.</p>"
    ]


_RUN_LABELS = (
    ("source", "Capture"),
    ("solver", "Solver"),
    ("patcher", "Hole patcher"),
    ("refractive_index", "Refractive index n (Snell)"),
    ("group_index", "Group index n_g (time of flight)"),
    ("n_std", "Standard uncertainty of the index"),
    ("converged", "Solver converged"),
    ("message", "Solver message"),
    ("position_determined", "Plate position determined"),
    ("position_source", "Position fixed by"),
    ("position_std_mm", "Position standard uncertainty (mm)"),
    ("holes_filled_fraction", "Depth holes filled by patching"),
    ("board_valid_fraction", "Image pixels with a decoded board code"),
    ("thickness_std_mm", "Standard deviation of the thickness (mm)"),
    ("thickness_median_mm", "Median thickness (mm)"),
    ("n_measured_px", "Measured pixels"),
    ("image_shape", "Image (rows x columns)"),
)


def _run_table(summary: Mapping[str, object]) -> str:
    rows = []
    for key, label in _RUN_LABELS:
        if key not in summary:
            continue
        value = summary[key]
        text = _percent(value) if key.endswith("_fraction") else _fmt(value)
        rows.append((label, text))
    timings = summary.get("timings_s")
    if isinstance(timings, Mapping):
        rows.append(("Time per stage", html.escape(", ".join(
            f"{k} {v:.1f} s" for k, v in timings.items() if _finite(v)
        ))))
    versions = summary.get("versions")
    if isinstance(versions, Mapping):
        rows.append(("Software", html.escape(", ".join(f"{k} {v}" for k, v in versions.items()))))
    return f"<table>{_rows(rows)}</table>"


def diagnostics_part(summary: Mapping[str, object], figures: Sequence[ReportSection]) -> list[str]:
    """The run's details for the expert and the diagnostic figures."""
    lines = ["<h2>Diagnostics (for the expert)</h2>", _run_table(summary)]
    if figures:
        lines.append("<div class=grid>" + "".join(_figure(s) for s in figures) + "</div>")
    return lines


def raw_summary_part(summary: Mapping[str, object]) -> list[str]:
    """The whole summary as JSON, folded away."""
    raw = html.escape(json.dumps(json_safe(dict(summary)), indent=2, allow_nan=False))
    return [f"<details><summary>Raw summary.json</summary><pre>{raw}</pre></details>"]
