"""Pattern files for building a real board: display images, a printable sheet, metadata.

``write_pattern_files`` writes into ``out_dir``:

- ``display/NN_<name>.png``: 8-bit greyscale images at the pixel pitch of a
  display (``25.4 / dpi`` mm), one per pattern in capture order, for an LCD
  board shown full screen without scaling;
- ``board.pdf`` (one page per pattern) or ``svg/NN_<name>.svg``: the patterns
  at physical size, with a 100 mm scale bar and the pattern metadata printed
  under each, for printing at 100 %;
- ``patterns.json``: the :class:`BoardPatternSpec`, the pattern names in
  capture order, stripe widths, fringe periods and the display pitch.

The printed raster uses a pitch that divides the finest stripe width on each
axis (at most 0.5 mm), so every Gray edge is exact on paper.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from glassgauge.errors import GlassgaugeError
from glassgauge.outdir import OutputDir, os_error_message
from glassgauge.patterns.render import render_pattern
from glassgauge.patterns.spec import BoardPatternSpec

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

__all__ = ["print_pitch_mm", "write_pattern_files"]

_MM_PER_INCH = 25.4
_MARGIN_MM = 15.0
_FOOTER_MM = 30.0
_SCALE_BAR_MM = 100.0
#: Display resolutions accepted, pixels per inch (projectors to phone screens, with a margin).
DPI_RANGE = (10.0, 2400.0)
#: Largest display image or print raster, pixels (320 MB while rendered as float64).
MAX_IMAGE_PIXELS = 40_000_000


def print_pitch_mm(spec: BoardPatternSpec, max_pitch_mm: float = 0.5) -> tuple[float, float]:
    """Print raster pitch ``(w_x / n_x, w_y / n_y)`` with ``n = ceil(w / max_pitch_mm)``."""
    wx, wy = spec.stripe_width_x_mm, spec.stripe_width_y_mm
    return wx / math.ceil(wx / max_pitch_mm), wy / math.ceil(wy / max_pitch_mm)


def _metadata(spec: BoardPatternSpec, dpi: float) -> dict[str, object]:
    pitch = _MM_PER_INCH / dpi
    return {
        "format": "glassgauge-board-patterns",
        "version": 1,
        "board": spec.to_dict(),
        "pattern_names": list(spec.pattern_names()),
        "stripe_width_mm": {"x": spec.stripe_width_x_mm, "y": spec.stripe_width_y_mm},
        "phase_period_mm": {"x": spec.phase_period_x_mm, "y": spec.phase_period_y_mm},
        "display": {
            "dpi": dpi,
            "pitch_mm": pitch,
            "cols": max(1, round(spec.width_mm / pitch)),
            "rows": max(1, round(spec.height_mm / pitch)),
        },
        "print_pitch_mm": list(print_pitch_mm(spec)),
        "board_frame": "origin at the top-left of the patterned area, x right, y down, mm",
    }


def _page(spec: BoardPatternSpec, name: str, index: int) -> Figure:
    """One pattern at physical size (1 figure mm = 1 paper mm)."""
    from matplotlib.figure import Figure

    page_w = spec.width_mm + 2 * _MARGIN_MM
    page_h = spec.height_mm + 2 * _MARGIN_MM + _FOOTER_MM
    fig = Figure(figsize=(page_w / _MM_PER_INCH, page_h / _MM_PER_INCH))
    # Axes in mm on the page; y grows downwards like the board frame.
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(-_MARGIN_MM, spec.width_mm + _MARGIN_MM)
    ax.set_ylim(spec.height_mm + _MARGIN_MM + _FOOTER_MM, -_MARGIN_MM)
    ax.set_axis_off()
    img = render_pattern(spec, name, print_pitch_mm(spec))
    ax.imshow(
        img,
        cmap="gray",
        vmin=0.0,
        vmax=1.0,
        interpolation="none",
        extent=(0.0, spec.width_mm, spec.height_mm, 0.0),
    )
    ax.add_patch(_rect(0.0, 0.0, spec.width_mm, spec.height_mm, fill=False, lw=0.3))
    y_bar = spec.height_mm + 8.0
    ax.add_patch(_rect(0.0, y_bar, _SCALE_BAR_MM, 3.0, fill=True, lw=0.0))
    ax.text(_SCALE_BAR_MM + 3.0, y_bar + 3.0, f"{_SCALE_BAR_MM:.0f} mm", fontsize=8, va="bottom")
    text = (
        f"glassgauge board pattern {index:02d} '{name}' of {spec.n_patterns}   "
        f"area {spec.width_mm:g} x {spec.height_mm:g} mm   bits x/y {spec.bits_x}/{spec.bits_y}   "
        f"w x/y {spec.stripe_width_x_mm:.4g}/{spec.stripe_width_y_mm:.4g} mm   "
        f"fringes {spec.phase_steps} x period {spec.phase_period_stripes} w   "
        "print at 100 % and check the scale bar"
    )
    ax.text(0.0, y_bar + 14.0, text, fontsize=6, va="top")
    return fig


def _rect(x: float, y: float, w: float, h: float, *, fill: bool, lw: float) -> Rectangle:
    """A rectangle in page mm: black where filled, a red outline."""
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), w, h, fill=fill, facecolor="black", edgecolor="red", linewidth=lw)


def write_pattern_files(
    spec: BoardPatternSpec,
    out_dir: str | Path,
    *,
    dpi: float = 96.0,
    print_format: str = "pdf",
    overwrite: bool = False,
) -> list[Path]:
    """Write display images, a printable sheet and metadata (module docstring).

    Parameters
    ----------
    spec : BoardPatternSpec
        The board.
    out_dir : str or Path
        Output directory; must not exist unless ``overwrite``.
    dpi : float
        Display resolution, pixels per inch (pitch ``25.4 / dpi`` mm).
    print_format : {"pdf", "svg"}
        Printable sheet format.
    overwrite : bool
        Replace an existing pattern directory that this function wrote (its
        marker lists every file); the old files are removed, so the directory
        holds exactly the new board's files. Anything else is refused.

    Returns
    -------
    list of Path
        The files written.

    Notes
    -----
    The files are written into a hidden temporary sibling and renamed into
    place when complete (:class:`glassgauge.outdir.OutputDir`): a failed run
    leaves nothing.
    """
    if print_format not in ("pdf", "svg"):
        raise GlassgaugeError(f"print_format: expected 'pdf' or 'svg', got {print_format!r}")
    lo, hi = DPI_RANGE
    if isinstance(dpi, bool) or not isinstance(dpi, int | float) or not math.isfinite(dpi) or not lo <= dpi <= hi:
        raise GlassgaugeError(f"dpi: expected a display resolution of {lo:g}-{hi:g} pixels per inch, got {dpi!r}")
    _check_raster_size(spec, float(dpi))
    reserved = OutputDir(out_dir, overwrite=overwrite, kind="patterns", option="out_dir")
    try:
        names = spec.pattern_names()
        planned = [f"display/{i:02d}_{name}.png" for i, name in enumerate(names)]
        if print_format == "pdf":
            planned.append("board.pdf")
        else:
            planned.extend(f"svg/{i:02d}_{name}.svg" for i, name in enumerate(names))
        planned.append("patterns.json")
        tmp = reserved.new_temporary(planned)
        try:
            _write_files(spec, tmp, float(dpi), print_format)
        except OSError as exc:
            reserved.discard(tmp)
            why = os_error_message(exc)
            raise GlassgaugeError(f"{reserved.path}: could not write the pattern files ({why})") from exc
        except BaseException:
            reserved.discard(tmp)
            raise
        out = reserved.commit(tmp, planned)
    finally:
        reserved.release()
    return [out.joinpath(*rel.split("/")) for rel in planned]


def _check_raster_size(spec: BoardPatternSpec, dpi: float) -> None:
    """Refuse images too large to render: each is built in memory as float64."""
    pitch = _MM_PER_INCH / dpi
    display = (spec.width_mm / pitch) * (spec.height_mm / pitch)
    px, py = print_pitch_mm(spec)
    printed = (spec.width_mm / px) * (spec.height_mm / py)
    for what, n in (("display image (width x height / pitch^2)", display), ("print raster", printed)):
        if n > MAX_IMAGE_PIXELS:
            raise GlassgaugeError(
                f"dpi/board size: the {what} would be {n / 1e6:.0f} megapixels, more than "
                f"{MAX_IMAGE_PIXELS / 1e6:.0f}; use a lower --dpi or a smaller board"
            )


def _write_files(spec: BoardPatternSpec, out: Path, dpi: float, print_format: str) -> None:
    display = out / "display"
    display.mkdir(parents=True, exist_ok=True)
    pitch = _MM_PER_INCH / dpi
    for i, name in enumerate(spec.pattern_names()):
        img = np.round(render_pattern(spec, name, pitch) * 255.0).astype(np.uint8)
        path = display / f"{i:02d}_{name}.png"
        if not cv2.imwrite(str(path), img):
            raise GlassgaugeError(f"{path}: could not write the image")
    if print_format == "pdf":
        from matplotlib.backends.backend_pdf import PdfPages

        with PdfPages(out / "board.pdf") as pdf:
            for i, name in enumerate(spec.pattern_names()):
                pdf.savefig(_page(spec, name, i))
    else:
        svg_dir = out / "svg"
        svg_dir.mkdir(exist_ok=True)
        for i, name in enumerate(spec.pattern_names()):
            _page(spec, name, i).savefig(svg_dir / f"{i:02d}_{name}.svg", format="svg")
    (out / "patterns.json").write_text(json.dumps(_metadata(spec, dpi), indent=2) + "\n")
