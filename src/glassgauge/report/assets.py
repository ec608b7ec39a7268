"""What the report page is dressed in: its style sheet and its embedded images.

The page carries everything inline so that it opens from the file alone: the
style sheet below and every figure as a PNG ``data:`` URL (RFC 2397).
"""

from __future__ import annotations

import base64
import io

from matplotlib.figure import Figure

from glassgauge.verdict import Verdict

__all__ = ["PAGE_CSS", "VERDICT_CLASS", "figure_png", "png_data_url"]

#: The report's inline style sheet.
PAGE_CSS = """
body { font-family: system-ui, sans-serif; margin: 0.8em auto; max-width: 1240px; padding: 0 1em;
       color: #222; background: #fff; }
h1 { font-size: 1.25em; margin: 0 0 0.1em 0; }
h2 { font-size: 1.15em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.5em; }
h3 { font-size: 1.0em; margin: 0.8em 0 0.3em 0; }
.meta { color: #555; margin: 0 0 0.6em 0; font-size: 0.9em; }
.headline { display: flex; flex-wrap: wrap; gap: 1.5em; align-items: flex-start; }
.card { flex: 1 1 520px; max-width: 640px; }
.verdict { display: inline-block; padding: 0.25em 0.8em; border-radius: 5px; font-weight: bold;
           font-size: 2.0em; color: #fff; letter-spacing: 0.03em; }
.v-pass { background: #2ca02c; } .v-fail { background: #d62728; }
.v-nd { background: #7f7f7f; } .v-measured { background: #1f77b4; }
.reason { font-size: 1.05em; margin: 0.4em 0 0.6em 0; }
.mean { font-size: 1.5em; font-weight: 600; margin: 0.2em 0 0.5em 0; }
table { border-collapse: collapse; margin: 0.4em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.22em 0.55em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 0.3em 0 1.0em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.88em; max-width: 640px; }
.grid { display: flex; flex-wrap: wrap; gap: 1.5em; align-items: flex-start; }
.note { color: #444; font-size: 0.9em; max-width: 900px; }
details { margin: 0.6em 0; } pre { font-size: 0.8em; background: #f7f7f7; padding: 0.6em; overflow-x: auto; }
"""

#: CSS class of the verdict badge.
VERDICT_CLASS = {
    Verdict.PASS: "v-pass",
    Verdict.FAIL: "v-fail",
    Verdict.NOT_DETERMINED: "v-nd",
    Verdict.MEASURED: "v-measured",
}


def figure_png(fig: Figure, *, dpi: float = 80.0) -> bytes:
    """Render a figure to PNG bytes with the Agg renderer."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def png_data_url(png: bytes) -> str:
    """The ``data:`` URL of PNG bytes, for an ``<img src>`` that requests nothing."""
    return "data:image/png;base64," + base64.b64encode(bytes(png)).decode("ascii")
