"""The batch report: pass rate, trend of the mean thickness, worst parts, failures.

A self-contained HTML page (one embedded PNG, inline style, no script)
built from the rows of :func:`glassgauge.batch.results_rows`. Worst parts are
ranked by their failing fraction, then by ``|mean - nominal|``.
"""

from __future__ import annotations

import html
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import TypeGuard
from urllib.parse import quote

from matplotlib.figure import Figure

from glassgauge.report.assets import figure_png, png_data_url

__all__ = ["render_batch_report", "trend_figure"]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1em auto; max-width: 1200px; padding: 0 1em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; border-bottom: 1px solid #ccc; margin-top: 1.4em; }
table { border-collapse: collapse; font-size: 0.9em; } th, td { border: 1px solid #ddd; padding: 0.2em 0.5em; }
th { background: #f4f4f4; text-align: left; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.big { font-size: 1.6em; font-weight: 600; } .fail { color: #d62728; } .pass { color: #2ca02c; }
img { max-width: 100%; }
"""


def _finite(value: object) -> TypeGuard[float]:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def trend_figure(rows: Sequence[Mapping[str, object]]) -> Figure:
    """Mean thickness with its expanded uncertainty (k = 2) per capture, in batch order."""
    fig = Figure(figsize=(10.0, 3.6), layout="constrained")
    ax = fig.add_subplot()
    done: list[tuple[int, Mapping[str, object], float]] = []
    for i, r in enumerate(rows):
        mean = r.get("thickness_mean_mm")
        if _finite(mean):
            done.append((i, r, float(mean)))
    colour = {"PASS": "#2ca02c", "FAIL": "#d62728", "NOT DETERMINED": "#7f7f7f", "MEASURED": "#1f77b4"}
    for i, r, mean in done:
        u = r.get("thickness_mean_U_mm")
        ax.errorbar([i + 1], [mean], yerr=[float(u)] if _finite(u) else None, fmt="o",
                    color=colour.get(str(r.get("verdict")), "#1f77b4"), capsize=3)
    nominals = [float(v) for v in (r.get("nominal_mm") for _, r, _ in done) if _finite(v)]
    tols = [float(v) for v in (r.get("tolerance_mm") for _, r, _ in done) if _finite(v)]
    if nominals and len(set(nominals)) == 1:
        ax.axhline(nominals[0], color="k", lw=1, label=f"nominal {nominals[0]:.3f} mm")
        if tols and len(set(tols)) == 1:
            ax.axhspan(nominals[0] - tols[0], nominals[0] + tols[0], color="#2ca02c", alpha=0.12,
                       label=f"tolerance +-{tols[0]:.3f} mm")
        ax.legend(loc="upper right", fontsize=8)
    failed = [i + 1 for i, r in enumerate(rows) if r.get("status") != "done"]
    for i in failed:
        ax.axvline(i, color="#d62728", lw=0.8, ls=":")
    ax.set_xlim(0.5, max(1, len(rows)) + 0.5)
    ax.set_xlabel("capture (batch order; dotted: failed)")
    ax.set_ylabel("mean thickness (mm)")
    ax.set_title("Mean thickness per capture, bars: expanded uncertainty (k = 2)")
    if not done:
        ax.text(0.5, 0.5, "no capture measured", transform=ax.transAxes, ha="center")
    return fig


def _worst_key(row: Mapping[str, object]) -> tuple[float, float]:
    """Failing fraction, then ``|mean - nominal|``; rows of measured captures only (a finite mean)."""
    frac, mean, nominal = row.get("failing_fraction"), row.get("thickness_mean_mm"), row.get("nominal_mm")
    dev = abs(float(mean) - float(nominal)) if _finite(mean) and _finite(nominal) else 0.0
    return (float(frac) if _finite(frac) else 0.0, dev)


def _link(name: str) -> str:
    return f'<a href="{quote(name)}/report.html">{html.escape(name)}</a>'


def _num(value: object, digits: int = 3) -> str:
    return f"{value:.{digits}f}" if _finite(value) else "&ndash;"


def render_batch_report(rows: Sequence[Mapping[str, object]], *, title: str = "glassgauge batch report") -> str:
    """The batch report page from the results rows (:func:`glassgauge.batch.results_rows`)."""
    verdicts = Counter(str(r.get("verdict")) for r in rows if r.get("status") == "done")
    failed = [r for r in rows if r.get("status") != "done"]
    judged = verdicts["PASS"] + verdicts["FAIL"]
    rate = f"{100.0 * verdicts['PASS'] / judged:.1f} %" if judged else "&ndash;"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="big">pass rate {rate} <small>({verdicts["PASS"]} pass, {verdicts["FAIL"]} fail of {judged} '
        f"judged against a tolerance)</small></p>",
        "<p>"
        + ", ".join(f"{html.escape(k)}: {v}" for k, v in sorted(verdicts.items()))
        + f"; could not be measured: {len(failed)}; captures: {len(rows)}</p>",
    ]
    data = figure_png(trend_figure(rows), dpi=80)
    parts.append(f'<img alt="trend" src="{png_data_url(data)}">')
    measured = [r for r in rows if r.get("status") == "done" and _finite(r.get("thickness_mean_mm"))]
    worst = sorted(measured, key=_worst_key, reverse=True)[:5]
    if worst:
        parts.append("<h2>Worst parts</h2><table><tr><th>capture</th><th>verdict</th><th>mean (mm)</th>"
                     "<th>U (mm, k = 2)</th><th>min (mm)</th><th>max (mm)</th><th>out of tolerance</th></tr>")
        for r in worst:
            frac = r.get("failing_fraction")
            share = f"{100 * float(frac):.2f} %" if _finite(frac) else "&ndash;"
            parts.append(
                f"<tr><td>{_link(str(r['name']))}</td><td>{html.escape(str(r.get('verdict')))}</td>"
                + "".join(
                    f"<td class=num>{_num(r.get(key))}</td>"
                    for key in ("thickness_mean_mm", "thickness_mean_U_mm", "thickness_min_mm", "thickness_max_mm")
                )
                + f"<td class=num>{share}</td></tr>"
            )
        parts.append("</table>")
    if failed:
        parts.append("<h2>Not measured</h2><table><tr><th>capture</th><th>kind</th><th>error</th></tr>")
        for r in failed:
            parts.append(f"<tr><td>{html.escape(str(r['name']))}</td><td>{html.escape(str(r.get('error_kind')))}</td>"
                         f"<td>{html.escape(str(r.get('error')))}</td></tr>")
        parts.append("</table>")
    parts.append("<h2>All captures</h2><table><tr><th>#</th><th>capture</th><th>status</th><th>verdict</th>"
                 "<th>mean (mm)</th><th>U (mm)</th><th>measured area (mm&sup2;)</th><th>time (s)</th></tr>")
    for i, r in enumerate(rows, start=1):
        name = str(r["name"])
        cell = _link(name) if r.get("status") == "done" else html.escape(name)
        parts.append(
            f"<tr><td class=num>{i}</td><td>{cell}</td><td>{html.escape(str(r.get('status')))}</td>"
            f"<td>{html.escape(str(r.get('verdict') or ''))}</td><td class=num>{_num(r.get('thickness_mean_mm'))}</td>"
            f"<td class=num>{_num(r.get('thickness_mean_U_mm'))}</td>"
            f"<td class=num>{_num(r.get('measured_area_mm2'), 0)}</td>"
            f"<td class=num>{_num(r.get('seconds'), 1)}</td></tr>"
        )
    parts.append("</table><p>Table: results.csv, results.parquet (every summary field per capture).</p>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
