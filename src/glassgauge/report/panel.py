"""The self-contained ``report.html`` of a stitched panel (a mosaic of tiles), verdict first.

The page answers the same questions as a single capture's report, for the
whole panel in panel coordinates (mm): is the panel good (the verdict of
:func:`glassgauge.verdict.decide_verdict`, the mean with its expanded
uncertainty, next to the deviation map banded by the tolerance), where is it
not (the thickness map with every tile's outline, the deviation map, where
the tiles overlap), how sure are we (the uncertainty map, the overlap test:
chi-square per overlap, its p-value, the mean difference with its standard
error), where the tiles were placed (stage readings and their refinement),
and what was not measured and why (per tile and on the panel).

The module works on arrays and the summary only (:class:`PanelView`), so it
does not depend on how the panel was stitched. Figures come from
:mod:`glassgauge.report.figures` and are embedded as PNG ``data:`` URLs with
an inline style sheet: the page requests no URL. All text is HTML-escaped.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray
from skimage.morphology import convex_hull_image

from glassgauge.errors import GlassgaugeError
from glassgauge.report import figure_png, json_safe
from glassgauge.report.figures import deviation_map_figure, object_map_figure, thickness_map_figure
from glassgauge.report.mapping import MapAxes
from glassgauge.verdict import Verdict, decide_verdict

__all__ = ["PanelView", "panel_map_axes", "panel_sections", "render_panel_report", "unmeasured_inside"]

F64 = NDArray[np.float64]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 0.8em auto; max-width: 1240px; padding: 0 1em; color: #222; }
h1 { font-size: 1.25em; margin: 0 0 0.3em 0; }
h2 { font-size: 1.15em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.5em; }
.headline { display: flex; flex-wrap: wrap; gap: 1.5em; align-items: flex-start; }
.card { flex: 1 1 460px; max-width: 600px; }
.verdict { display: inline-block; padding: 0.25em 0.8em; border-radius: 5px; font-weight: bold; font-size: 2em;
           color: #fff; }
.v-pass { background: #2ca02c; } .v-fail { background: #d62728; } .v-nd { background: #7f7f7f; }
.v-measured { background: #1f77b4; }
.mean { font-size: 1.5em; font-weight: 600; margin: 0.3em 0; }
table { border-collapse: collapse; margin: 0.4em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.22em 0.55em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } td.bad { background: #fde0dd; }
figure { margin: 0.3em 0 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.88em; max-width: 640px; }
.grid { display: flex; flex-wrap: wrap; gap: 1.2em; align-items: flex-start; }
.note { color: #444; font-size: 0.9em; max-width: 900px; }
pre { font-size: 0.8em; background: #f7f7f7; padding: 0.6em; overflow-x: auto; }
"""

_VERDICT_CLASS = {Verdict.PASS: "v-pass", Verdict.FAIL: "v-fail", Verdict.NOT_DETERMINED: "v-nd",
                  Verdict.MEASURED: "v-measured"}
_OUTLINE_COLOURS = ("#e41a1c", "#377eb8", "#4daf4a", "#984ea3", "#ff7f00", "#a65628", "#f781bf", "#999999")


@dataclass(frozen=True, eq=False)
class PanelView:
    """What the panel report draws: maps on the panel grid ``(rows, cols)`` and the tiles.

    Parameters
    ----------
    thickness_mm, uncertainty_mm : ndarray, shape (rows, cols)
        Stitched thickness and its one-sigma uncertainty, NaN where not measured.
    tile_count : ndarray of int, shape (rows, cols)
        Tiles that measured each sample.
    tile_valid : ndarray of bool, shape (K, rows, cols)
        Where each tile measured (its outline on the panel).
    tile_names : sequence of str
        The K tile names.
    a0_mm, b0_mm, spacing_mm : float
        Sample ``(i, j)`` lies at ``(a0 + j h, b0 + i h)`` in panel mm.
    truth_mm : ndarray, shape (rows, cols), optional
        Ground truth (simulated panels).
    tile_maps : sequence of ndarray, optional
        Each tile's own thickness map ``(H, W)`` (pixel coordinates) for the per-tile figures.
    """

    thickness_mm: F64
    uncertainty_mm: F64
    tile_count: NDArray[np.int_]
    tile_valid: NDArray[np.bool_]
    tile_names: tuple[str, ...]
    a0_mm: float
    b0_mm: float
    spacing_mm: float
    truth_mm: F64 | None = None
    tile_maps: tuple[F64, ...] = ()

    def __post_init__(self) -> None:
        shape = np.shape(self.thickness_mm)
        if len(shape) != 2:
            raise GlassgaugeError(f"PanelView.thickness_mm: expected a (rows, cols) map, got shape {shape}")
        for name in ("uncertainty_mm", "tile_count"):
            if np.shape(getattr(self, name)) != shape:
                raise GlassgaugeError(f"PanelView.{name}: expected shape {shape}, got {np.shape(getattr(self, name))}")
        if self.truth_mm is not None and np.shape(self.truth_mm) != shape:
            raise GlassgaugeError(f"PanelView.truth_mm: expected shape {shape}, got {np.shape(self.truth_mm)}")
        k = len(self.tile_names)
        if np.shape(self.tile_valid) != (k, *shape):
            raise GlassgaugeError(
                f"PanelView.tile_valid: expected shape {(k, *shape)}, got {np.shape(self.tile_valid)}"
            )
        if not (math.isfinite(self.spacing_mm) and self.spacing_mm > 0):
            raise GlassgaugeError(f"PanelView.spacing_mm: expected a positive spacing, got {self.spacing_mm!r}")


def panel_map_axes(view: PanelView) -> MapAxes:
    """Sample corners and centres of the whole panel grid in panel mm (``a`` right, ``b`` down)."""
    rows, cols = view.thickness_mm.shape
    h = view.spacing_mm
    bc, ac = np.mgrid[0 : rows + 1, 0 : cols + 1].astype(np.float64)
    bm, am = np.mgrid[0:rows, 0:cols].astype(np.float64)
    return MapAxes(
        corners_x=view.a0_mm + (ac - 0.5) * h,
        corners_y=view.b0_mm + (bc - 0.5) * h,
        centres_x=view.a0_mm + am * h,
        centres_y=view.b0_mm + bm * h,
        unit="mm",
        box=(0, 0, rows, cols),
    )


def _outline_tiles(fig: Figure, view: PanelView, axes: MapAxes) -> None:
    """Draw each tile's outline and name on the figure's map."""
    ax = fig.axes[0]
    ax.set_xlabel("panel a (mm)")
    ax.set_ylabel("panel b (mm)")
    for k, name in enumerate(view.tile_names):
        mask = view.tile_valid[k]
        if not mask.any() or min(mask.shape) < 2:
            continue
        colour = _OUTLINE_COLOURS[k % len(_OUTLINE_COLOURS)]
        ax.contour(axes.centres_x, axes.centres_y, mask.astype(np.float64), levels=[0.5], colors=colour,
                   linewidths=1.0)
        rows, cols = np.nonzero(mask)
        ax.text(float(axes.centres_x[0, int(np.median(cols))]), float(axes.centres_y[int(np.median(rows)), 0]), name,
                color=colour, fontsize=7, ha="center", va="center",
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": colour, "alpha": 0.8})


def unmeasured_inside(view: PanelView) -> tuple[int, float]:
    """Samples inside the convex hull of the measured panel that no tile measured: count and area (mm^2)."""
    valid = view.tile_count > 0
    if not valid.any():
        return 0, 0.0
    hull = np.asarray(convex_hull_image(valid), dtype=bool)
    n = int((hull & ~valid).sum())
    return n, n * view.spacing_mm**2


def _section(title: str, fig: Figure, caption: str, dpi: float) -> tuple[str, bytes, str]:
    return title, figure_png(fig, dpi=dpi), caption


def panel_sections(
    view: PanelView, summary: Mapping[str, object], *, dpi: float = 80.0
) -> list[tuple[str, bytes, str]]:
    """The panel's figures as ``(title, png, caption)``: deviation, thickness, uncertainty, tiles, error."""
    axes = panel_map_axes(view)
    size = (7.6, 4.9)
    out = []
    nominal, tol = summary.get("nominal_mm"), summary.get("tolerance_mm")
    if isinstance(nominal, float | int) and isinstance(tol, float | int):
        dev = view.thickness_mm - float(nominal)
        fig = deviation_map_figure(dev, axes, tolerance_mm=float(tol), failing=np.abs(dev) > float(tol),
                                   title="Deviation from nominal", figsize=size)
        _outline_tiles(fig, view, axes)
        out.append(_section("Deviation from nominal", fig, f"Thickness minus {float(nominal):g} mm; the colour "
                            f"scale spans the tolerance +-{float(tol):g} mm, out-of-tolerance regions outlined in "
                            "black; coloured lines: the tiles' outlines.", dpi))
    fig = object_map_figure(view.thickness_mm, axes, label="thickness (mm)", title="Thickness", figsize=size)
    _outline_tiles(fig, view, axes)
    out.append(_section("Thickness", fig, "Stitched thickness in panel coordinates; coloured lines: where each "
                        "tile measured.", dpi))
    fig = object_map_figure(view.uncertainty_mm, axes, label="1-sigma uncertainty (mm)", cmap="magma",
                            title="Uncertainty", figsize=size)
    out.append(_section("Uncertainty", fig, "Standard uncertainty of each sample after the inverse-variance "
                        "combination: it drops by about sqrt(2) where two tiles overlap.", dpi))
    count = np.where(view.tile_count > 0, view.tile_count, np.nan).astype(np.float64)
    most = float(max(2, int(view.tile_count.max(initial=1))))
    fig = object_map_figure(count, axes, label="tiles", cmap="Greys", vmin=0.5, vmax=most + 0.5,
                            title="Tiles measuring each sample", figsize=size)
    _outline_tiles(fig, view, axes)
    out.append(_section("Tiles per sample", fig, "How many tiles measured each sample (grey: none).", dpi))
    if view.truth_mm is not None:
        err = view.thickness_mm - view.truth_mm
        finite = np.abs(err[np.isfinite(err)])
        lim = float(np.percentile(finite, 99)) if finite.size else 1.0
        fig = object_map_figure(err, axes, label="error (mm)", cmap="RdBu_r", vmin=-lim, vmax=lim,
                                title="Error against ground truth", figsize=size)
        _outline_tiles(fig, view, axes)
        out.append(_section("Error against ground truth", fig, "Measured minus true thickness: a seam between "
                            "tiles would show as a step along a tile outline.", dpi))
    return out


def _tile_figures(view: PanelView, dpi: float) -> list[tuple[str, bytes, str]]:
    out = []
    for name, tmap in zip(view.tile_names, view.tile_maps, strict=False):
        fig = thickness_map_figure(tmap)
        fig.set_size_inches(4.0, 3.0)
        out.append(_section(name, fig, f"Tile {name}: its own thickness map (pixels).", dpi * 0.8))
    return out


# --- the page ---------------------------------------------------------------------------------


def _fmt(value: object, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if math.isfinite(value) else "–"
    return html.escape(str(value))


def _pm(value: object, std: object, digits: int = 3) -> str:
    if not isinstance(value, int | float):
        return "–"
    if not isinstance(std, int | float) or not math.isfinite(std):
        return f"{value:.{digits}f} (not determined)"
    return f"{value:.{digits}f} ± {std:.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], bad: Sequence[bool] = ()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        f"<tr{' class=bad' if i < len(bad) and bad[i] else ''}>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>"
        for i, row in enumerate(rows)
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _list(value: object) -> list[object]:
    return list(value) if isinstance(value, list | tuple) else []


def _dict(value: object) -> Mapping[str, object]:
    return value if isinstance(value, Mapping) else {}


def _headline(summary: Mapping[str, object], unmeasured: tuple[int, float]) -> str:
    verdict = decide_verdict(summary)
    mean, big_u = summary.get("thickness_mean_mm"), summary.get("thickness_mean_expanded_uncertainty_mm")
    if isinstance(mean, int | float) and isinstance(big_u, int | float):
        mean_line = f"{mean:.4f} mm ± {big_u:.4f} mm (mean over the panel, k = 2)"
    else:
        mean_line = "no thickness measured" if not isinstance(mean, int | float) else f"{mean:.4f} mm"
    extent = _list(summary.get("panel_extent_mm"))
    rows = [
        ("tiles", _fmt(summary.get("n_tiles"))),
        ("panel extent (a x b)", " x ".join(f"{float(v):.0f}" for v in extent if isinstance(v, int | float)) + " mm"),
        ("measured area", f"{_fmt(_num_or(summary.get('measured_area_mm2')) / 1e6)} m²"),
        ("not measured inside the panel's outline", f"{_fmt(unmeasured[1] / 1e6)} m² ({unmeasured[0]} samples)"),
        ("min / max", f"{_fmt(summary.get('thickness_min_mm'))} / {_fmt(summary.get('thickness_max_mm'))} mm"),
        ("median uncertainty of a sample (1 sigma)", f"{_fmt(summary.get('uncertainty_median_mm'))} mm"),
        ("overlaps consistent", _fmt(summary.get("overlaps_consistent"))),
        ("stage offsets refined from the data", _refined_line(summary)),
    ]
    if "tolerance_mm" in summary:
        band = f"{_fmt(summary.get('nominal_mm'))} ± {_fmt(summary.get('tolerance_mm'))} mm"
        rows.insert(0, ("nominal ± tolerance", band))
        rows.insert(1, ("out of tolerance", f"{_fmt(_num_or(summary.get('failing_area_mm2')) / 1e6)} m² "
                        f"({_fmt(100 * _num_or(summary.get('failing_fraction')), 3)} %)"))
    table = "".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return (
        f'<span class="verdict {_VERDICT_CLASS[verdict.verdict]}">{html.escape(str(verdict.verdict))}</span>'
        f"<p>{html.escape(verdict.reason)}</p><p class=mean>{html.escape(mean_line)}</p><table>{table}</table>"
    )


def _refined_line(summary: Mapping[str, object]) -> str:
    if not summary.get("offsets_refined"):
        return "no (stage readings as given)"
    lateral = html.escape(str(summary.get("lateral_refinement", "")))
    if summary.get("lateral_determined_from_data") is False:
        std = [v for row in _list(summary.get("placement_std_mm")) for v in _list(row) if isinstance(v, int | float)]
        kept = f" ± {max(std):g} mm (the stage's stated accuracy)" if std else ""
        lateral = f"not determined from the data ({lateral}): stage readings kept{kept}"
    return f"normal offset and tilt: yes; lateral: {lateral}"


def _lateral_line(summary: Mapping[str, object]) -> str:
    effect = _dict(summary.get("lateral_thickness_effect_mm"))
    note = html.escape(str(summary.get("lateral_note", "")))
    if isinstance(effect.get("max"), int | float):
        note += f" (here at most {_fmt(effect.get('max'))} mm, median {_fmt(effect.get('median'))} mm)"
    return note


def _num_or(value: object, default: float = float("nan")) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else default


def _overlap_flag(o: Mapping[str, object]) -> str:
    flag = "consistent" if o.get("consistent") else "INCONSISTENT (p < 0.001)"
    se = o.get("mean_difference_se")
    if isinstance(se, int | float) and abs(se) > 4.0:
        flag += f"; the mean differs by {abs(se):.1f} standard errors of the noise (a tile-wise offset)"
    return flag


def _overlap_table(summary: Mapping[str, object]) -> str:
    rows, bad = [], []
    for o in map(_dict, _list(summary.get("overlaps"))):
        rows.append([
            html.escape(" / ".join(str(t) for t in _list(o.get("tiles")))), _fmt(o.get("n_points")),
            _fmt(o.get("chi2_reduced"), 3), _fmt(o.get("p_value"), 3),
            _pm(o.get("mean_difference_mm"), o.get("mean_difference_std_mm"), 4),
            _fmt(o.get("mean_difference_noise_std_mm")), _fmt(o.get("mean_p_value"), 3),
            _overlap_flag(o),
        ])
        bad.append(not o.get("consistent"))
    if not rows:
        return "<p class=note>No two tiles overlap.</p>"
    return _table(["tiles", "points", "chi²/N", "p", "mean difference ± u (mm)", "noise se (mm)", "p (mean)",
                   "flag"], rows, bad)


def _tile_offset_table(summary: Mapping[str, object]) -> str:
    net = _dict(summary.get("tile_offsets"))
    if not net:
        return ""
    rows = [[html.escape(str(t.get("capture"))), _pm(t.get("offset_mm"), t.get("std_mm"), 4),
             _fmt(t.get("stated_tile_part_mm"))] for t in map(_dict, _list(net.get("tiles")))]
    loop = (f"loops: chi² {_fmt(net.get('loop_chi2'), 3)} for {_fmt(net.get('loop_dof'))} degrees of freedom, "
            f"p {_fmt(net.get('loop_p_value'), 3)}")
    return (f"<p class=note>{html.escape(str(net.get('note', '')))}; {html.escape(loop)}.</p>"
            + _table(["tile", "offset in the overlaps (mm)", "stated tile part (mm)"], rows))


def _offset_table(summary: Mapping[str, object]) -> str:
    if not summary.get("offsets_refined"):
        return "<p class=note>The stage readings were used as given (no refinement).</p>"
    rows = []
    for o in map(_dict, _list(summary.get("offsets"))):
        lat, std = _list(o.get("lateral_mm")), _list(o.get("lateral_std_mm"))
        reading, refined = _list(o.get("stage_reading_mm")), _list(o.get("refined_reading_mm"))
        rows.append([
            html.escape(str(o.get("capture"))),
            ", ".join(f"{_num_or(v):.2f}" for v in reading), ", ".join(f"{_num_or(v):.2f}" for v in refined),
            _pm(lat[0] if lat else None, std[0] if std else None, 2),
            _pm(lat[1] if lat else None, std[1] if std else None, 2),
            _pm(o.get("normal_mm"), o.get("normal_std_mm"), 3),
            ", ".join(f"{_num_or(v):.3f}" for v in _list(o.get("tilt_mrad"))), html.escape(str(o.get("note", ""))),
        ])
    return _table(["tile", "stage reading (mm)", "refined reading (mm)", "lateral a (mm)", "lateral b (mm)",
                   "normal (mm)", "tilt a, b (mrad)", "note"], rows)


def _tile_table(summary: Mapping[str, object]) -> str:
    rows = []
    labels: list[str] = []
    for t in map(_dict, _list(summary.get("tiles"))):
        labels += [k for k in _dict(t.get("pixels_by_outcome")) if k not in labels]
    for t in map(_dict, _list(summary.get("tiles"))):
        counts = _dict(t.get("pixels_by_outcome"))
        rows.append([html.escape(str(t.get("capture"))), _fmt(t.get("thickness_mean_mm")),
                     _fmt(100 * _num_or(t.get("panel_coverage")), 3), _fmt(t.get("thickness_determined")),
                     *[_fmt(counts.get(k, 0)) for k in labels]])
    return _table(["tile", "mean (mm)", "share of the panel (%)", "determined", *[f"px: {k}" for k in labels]], rows)


def _figure(title: str, png: bytes, caption: str, width: int | None = None) -> str:
    data = base64.b64encode(png).decode("ascii")
    size = f' width="{width}"' if width else ""
    return (f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{data}"{size}>'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _validation(summary: Mapping[str, object]) -> str:
    keys = (("thickness_rmse_mm", "RMSE over the panel, mm"), ("thickness_bias_mm", "bias, mm"),
            ("thickness_max_abs_error_mm", "max |error|, mm"), ("rmse_single_mm", "RMSE where one tile measured, mm"),
            ("rmse_overlap_mm", "RMSE where tiles overlap, mm"),
            ("uncertainty_coverage_95", "coverage of the 95 % interval"),
            ("measured_fraction_of_glass", "measured fraction of the glass the tiles see"))
    rows = [(label, _fmt(summary.get(k))) for k, label in keys if k in summary]
    if not rows:
        return ""
    return "<h2>Validation against ground truth</h2><table>" + "".join(
        f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows) + "</table>"


def render_panel_report(summary: Mapping[str, object], view: PanelView, *, dpi: float = 80.0) -> str:
    """The complete panel report page (module docstring); a self-contained HTML5 document."""
    figures = panel_sections(view, summary, dpi=dpi)
    head, maps = figures[0], figures[1:]
    name = str(summary.get("name", "panel"))
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', '<link rel="icon" href="data:,">',
        f"<title>glassgauge panel report: {html.escape(name)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Panel {html.escape(name)}: thickness over {len(view.tile_names)} tiles</h1>",
        f'<section class="headline"><div class="card">{_headline(summary, unmeasured_inside(view))}</div>',
        _figure(*head, width=620), "</section>",
        "<h2>Maps of the panel (panel coordinates, mm)</h2><div class=grid>",
        *[_figure(*f) for f in maps], "</div>",
        "<h2>How sure: the tile overlaps</h2><p class=note>Where two tiles measured the same panel point their "
        "thicknesses must agree within their stated uncertainties. The scatter of the differences about their "
        "mean tests each tile's per-pixel part: chi² over samples one solver window apart (close to "
        "independent), about 1 per point when it holds, p the chance of a larger value. The mean difference "
        "tests the parts common to a tile's pixels (drift, board stage, multipath fits of that capture), which "
        "do not average over the overlap: ± u is its standard uncertainty with them, the noise se without. A "
        "drift of one tile, a wrong stage reading across a thickness gradient or an uncorrected systematic "
        "error shows here first.</p>", _overlap_table(summary), _tile_offset_table(summary),
        "<h2>Where the tiles were placed: stage offsets</h2><p class=note>Each tile's placement from the stage "
        "reading, refined from the overlaps where they determine it: the front surfaces fix the offset along the "
        "normal and the tilt, a panel edge seen by two tiles the lateral offset across it. Standard deviations "
        "are relative to the linked tiles; a component that is not determined stays at the stage reading.</p>",
        f"<p class=note>Lateral: {_lateral_line(summary)}.</p>" if summary.get("lateral_note") else "",
        _offset_table(summary),
        "<h2>The tiles, and what was not measured</h2><p class=note>Pixels of each tile's object by outcome "
        "(as in a single capture's report).</p>", _tile_table(summary),
        "<div class=grid>" + "".join(_figure(*f) for f in _tile_figures(view, dpi)) + "</div>",
        _validation(summary),
        "<h2>Files</h2><p class=note>In this folder: " + ", ".join(
            f'<a href="{f}">{f}</a>' for f in ("panel_thickness.tiff", "panel_uncertainty.tiff", "panel_tiles.tiff",
                                             "panel_grid.json", "summary.json", "panel.png")) + ".</p>",
        "<details><summary>Raw summary.json</summary><pre>"
        + html.escape(json.dumps(json_safe(dict(summary)), indent=2, allow_nan=False)) + "</pre></details>",
        "</body></html>\n",
    ]
    return "\n".join(parts)
