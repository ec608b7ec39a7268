"""Outputs of a measured mosaic: panel maps, their pixel-to-mm mapping, summary, figure and report.

Files (:data:`MOSAIC_OUTPUT_FILES`): ``panel_thickness.tiff``,
``panel_uncertainty.tiff`` (float32 ``(rows, cols)`` on the panel grid, mm,
NaN where no tile measured), ``panel_tiles.tiff`` (uint8, how many tiles
measured each sample), ``panel_grid.json`` (the mapping from a sample
``(i, j)`` to panel coordinates ``(a, b) = (a0 + j h, b0 + i h)`` mm and to
the camera frame of the stage origin), ``summary.json``
(:func:`glassgauge.mosaic.measure.summarize_panel`), ``panel.png`` and a
self-contained ``report.html`` (:mod:`glassgauge.report.panel`: verdict
first, the panel's maps with the tiles' outlines, overlaps, offsets, tiles;
figures embedded, no script, nothing external).

The directory is written like a measurement's output (a marker file listing
the files, a lock, fsync, one rename); an existing ``out`` is refused and
nothing is ever deleted.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import tifffile
from matplotlib.figure import Figure

from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic.measure import MosaicResult
from glassgauge.mosaic.stitch import PanelMap
from glassgauge.mosaic.summary import summarize_panel
from glassgauge.outdir import OutputDir, os_error_message
from glassgauge.report.panel import PanelView, render_panel_report

__all__ = ["MOSAIC_KIND", "MOSAIC_OUTPUT_FILES", "panel_figure", "panel_view", "write_mosaic_outputs"]

#: Kind recorded in the marker of a mosaic's output directory.
MOSAIC_KIND = "mosaic"

MOSAIC_OUTPUT_FILES = (
    "panel_thickness.tiff",
    "panel_uncertainty.tiff",
    "panel_tiles.tiff",
    "panel_grid.json",
    "summary.json",
    "panel.png",
    "report.html",
)


def panel_figure(panel: PanelMap) -> Figure:
    """Thickness, uncertainty, tile count and (with ground truth) error of a stitched panel, in mm."""
    g = panel.grid
    extent = (g.a0_mm, g.a0_mm + g.cols * g.spacing_mm, g.b0_mm + g.rows * g.spacing_mm, g.b0_mm)
    maps: list[tuple[str, Any, str, tuple[float, float] | None]] = []
    valid = panel.valid
    t = panel.thickness_mm
    lo, hi = (np.nanpercentile(t[valid], [1, 99]).tolist() if valid.any() else (0.0, 1.0))
    maps.append(("thickness, mm", t, "viridis", (lo, hi)))
    if panel.truth_mm is not None:
        err = t - panel.truth_mm
        lim = float(np.nanpercentile(np.abs(err[valid]), 99)) if np.isfinite(err[valid]).any() else 1.0
        maps.append(("error against ground truth, mm", err, "RdBu_r", (-lim, lim)))
    maps.append(("uncertainty (1 sigma), mm", panel.uncertainty_mm, "magma", None))
    maps.append(("tiles measuring each point", np.where(valid, panel.tile_count, np.nan), "Greys", None))
    fig = Figure(figsize=(6.0 * len(maps) / 2 + 1.0, 8.0), layout="constrained")
    axes = fig.subplots(2, (len(maps) + 1) // 2, squeeze=False).ravel()
    for ax, (title, data, cmap, limits) in zip(axes, maps, strict=False):
        vmin, vmax = (None, None) if limits is None else limits
        im = ax.imshow(data, extent=extent, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
        ax.set_title(title)
        ax.set_xlabel("panel a, mm")
        ax.set_ylabel("panel b, mm")
        fig.colorbar(im, ax=ax, shrink=0.8)
    for ax in axes[len(maps):]:
        ax.set_axis_off()
    return fig


def _grid_json(panel: PanelMap) -> dict[str, Any]:
    f, g = panel.frame, panel.grid
    return {
        "schema": "glassgauge-panel-grid/1",
        "shape": [g.rows, g.cols],
        "spacing_mm": g.spacing_mm,
        "a0_mm": g.a0_mm,
        "b0_mm": g.b0_mm,
        "sample_to_panel": "a = a0_mm + j * spacing_mm, b = b0_mm + i * spacing_mm for sample (i, j)",
        "panel_to_camera": "p = origin_mm + a * e1 + b * e2 (camera frame at the stage origin)",
        "origin_mm": f.origin_mm.tolist(),
        "e1": f.e1.tolist(),
        "e2": f.e2.tolist(),
        "normal": f.normal.tolist(),
        "tiles": list(panel.tile_names),
    }


def panel_view(result: MosaicResult) -> PanelView:
    """The report's view of a measured mosaic (:class:`glassgauge.report.panel.PanelView`)."""
    panel = result.panel
    tile_valid = panel.tile_valid if panel.tile_valid is not None else np.zeros((0, *panel.valid.shape), dtype=bool)
    return PanelView(
        thickness_mm=panel.thickness_mm,
        uncertainty_mm=panel.uncertainty_mm,
        tile_count=panel.tile_count,
        tile_valid=tile_valid,
        tile_names=panel.tile_names if panel.tile_valid is not None else (),
        a0_mm=panel.grid.a0_mm,
        b0_mm=panel.grid.b0_mm,
        spacing_mm=panel.grid.spacing_mm,
        truth_mm=panel.truth_mm,
        tile_maps=tuple(m.thickness_mm for m in result.tiles),
    )


def write_mosaic_outputs(result: MosaicResult, out: str | os.PathLike[str], *, dpi: float = 80.0) -> dict[str, Path]:
    """Write the panel's outputs (module docstring) into the new directory ``out``.

    The directory is reserved, written and committed like a measurement's
    (:class:`glassgauge.outdir.OutputDir`: marker file, lock, fsync, rename);
    an existing ``out`` is refused.
    """
    with OutputDir(out, overwrite=False, kind=MOSAIC_KIND) as res:
        tmp = res.new_temporary(MOSAIC_OUTPUT_FILES)
        try:
            _write_all(result, tmp, dpi)
        except OSError as exc:
            res.discard(tmp)
            raise GlassgaugeError(f"{res.path}: could not write the outputs ({os_error_message(exc)})") from exc
        except BaseException:
            res.discard(tmp)
            raise
        root = res.commit(tmp, MOSAIC_OUTPUT_FILES)
    return {name: root / name for name in MOSAIC_OUTPUT_FILES}


def _write_all(result: MosaicResult, tmp: Path, dpi: float) -> None:
    panel = result.panel
    tifffile.imwrite(tmp / "panel_thickness.tiff", panel.thickness_mm.astype(np.float32))
    tifffile.imwrite(tmp / "panel_uncertainty.tiff", panel.uncertainty_mm.astype(np.float32))
    tifffile.imwrite(tmp / "panel_tiles.tiff", np.minimum(panel.tile_count, 255).astype(np.uint8))
    (tmp / "panel_grid.json").write_text(json.dumps(_grid_json(panel), indent=2) + "\n", encoding="utf-8")
    summary = summarize_panel(result)
    (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    buf = io.BytesIO()
    panel_figure(panel).savefig(buf, format="png", dpi=dpi)
    png = buf.getvalue()
    (tmp / "panel.png").write_bytes(png)
    (tmp / "report.html").write_text(render_panel_report(summary, panel_view(result), dpi=dpi), encoding="utf-8")
