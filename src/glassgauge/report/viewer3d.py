"""An interactive 3D view of both surfaces for the self-contained report.

:func:`surfaces_3d_html` returns an HTML fragment with plotly.js inlined (no
URL is ever requested, so it works offline) and the two surfaces as
decimated grids: the front (entry) and back (exit) points of the measured
pixels, the front one coloured by thickness, the back one orange. Decimation takes the median of each
``b x b`` block of measured points, so a 512 x 424 capture adds some tens
of kilobytes of data to the roughly 4.6 MB of the library itself.

The axes are the camera frame turned so the plate stands as the camera sees
it: ``x`` to the right, depth ``z`` into the view and ``-y`` up.
"""

from __future__ import annotations

import html

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError

__all__ = ["decimate_points", "surfaces_3d_html"]

F64 = NDArray[np.float64]


def decimate_points(points_mm: ArrayLike, values: ArrayLike, max_side: int) -> tuple[F64, F64]:
    """Block medians of a point map and a scalar map, at most ``max_side`` blocks a side.

    Parameters
    ----------
    points_mm : array_like, shape (H, W, 3)
        Point map, NaN where undefined.
    values : array_like, shape (H, W)
        Scalar per point (NaN where undefined).
    max_side : int
        Most blocks along either side.

    Returns
    -------
    points : ndarray, shape (h, w, 3)
        Median of the finite points of each block; NaN for a block without one.
    values : ndarray, shape (h, w)
        Median of the block's finite values at those points.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    vals = np.asarray(values, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[-1] != 3 or vals.shape != pts.shape[:2]:
        raise GlassgaugeError(
            f"points_mm, values: expected (H, W, 3) and (H, W), got {pts.shape} and {vals.shape}"
        )
    if max_side < 2:
        raise GlassgaugeError(f"max_side: expected at least 2, got {max_side!r}")
    h, w = vals.shape
    b = max(1, int(np.ceil(max(h, w) / max_side)))
    hb, wb = -(-h // b), -(-w // b)
    ok = np.all(np.isfinite(pts), axis=-1) & np.isfinite(vals)
    padded = np.full((hb * b, wb * b, 4), np.nan)
    padded[:h, :w, :3] = np.where(ok[..., None], pts, np.nan)
    padded[:h, :w, 3] = np.where(ok, vals, np.nan)
    blocks = padded.reshape(hb, b, wb, b, 4).transpose(0, 2, 1, 3, 4).reshape(hb, wb, b * b, 4)
    count = np.isfinite(blocks[..., 0]).sum(axis=-1)
    out = np.full((hb, wb, 4), np.nan)
    has = count > 0
    if has.any():
        out[has] = np.nanmedian(blocks[has], axis=1)
    return out[..., :3], out[..., 3]


def surfaces_3d_html(
    front_mm: ArrayLike,
    back_mm: ArrayLike,
    thickness_mm: ArrayLike,
    *,
    max_side: int = 70,
    div_id: str = "surfaces-3d",
    height_px: int = 520,
) -> str:
    """HTML fragment: plotly.js inlined and an interactive plot of both surfaces.

    Parameters
    ----------
    front_mm, back_mm : array_like, shape (H, W, 3)
        Surface points of the measured pixels (NaN elsewhere), camera frame, mm.
    thickness_mm : array_like, shape (H, W)
        Thickness used as the surfaces' colour, mm.
    max_side : int
        The surfaces are decimated to at most this many blocks a side.
    div_id : str
        ``id`` of the plot's element (letters, digits and dashes).
    height_px : int
        Height of the plot, CSS pixels.
    """
    if not div_id.replace("-", "").isalnum():
        raise GlassgaugeError(f"div_id: expected letters, digits and dashes, got {div_id!r}")
    thickness = np.asarray(thickness_mm, dtype=np.float64)
    traces = []
    finite = thickness[np.isfinite(thickness)]
    lo, hi = (float(np.percentile(finite, 1)), float(np.percentile(finite, 99))) if finite.size else (0.0, 1.0)
    for name, pts, front in (("front (entry)", front_mm, True), ("back (exit)", back_mm, False)):
        grid, colour = decimate_points(pts, thickness, max_side)
        if not np.isfinite(grid).any():
            continue
        traces.append(
            go.Surface(
                x=np.round(grid[..., 0], 3),
                y=np.round(grid[..., 2], 3),
                z=np.round(-grid[..., 1], 3),
                surfacecolor=np.round(colour, 4),
                cmin=lo,
                cmax=hi if hi > lo else lo + 1e-3,
                # The back surface in one colour, so the two read apart.
                colorscale="Viridis" if front else [[0.0, "#ff7f0e"], [1.0, "#ff7f0e"]],
                opacity=1.0 if front else 0.75,
                showscale=front,
                colorbar={"title": {"text": "thickness (mm)"}},
                name=name,
                showlegend=True,
                hovertemplate="x %{x:.1f} mm<br>z %{y:.1f} mm<br>-y %{z:.1f} mm<br>t %{surfacecolor:.3f} mm"
                f"<extra>{html.escape(name)}</extra>",
            )
        )
    fig = go.Figure(traces)
    fig.update_layout(
        height=height_px,
        margin={"l": 0, "r": 0, "t": 10, "b": 0},
        legend={"x": 0.0, "y": 1.0},
        scene={
            "xaxis": {"title": {"text": "x (mm)"}},
            "yaxis": {"title": {"text": "z, depth (mm)"}},
            "zaxis": {"title": {"text": "-y (mm)"}},
            "aspectmode": "data",
            "camera": {"eye": {"x": 1.9, "y": -0.7, "z": 0.5}},  # from the side: both surfaces show
        },
    )
    return str(
        pio.to_html(
            fig,
            include_plotlyjs=True,
            full_html=False,
            div_id=div_id,
            default_height=f"{height_px}px",
            config={"displaylogo": False, "responsive": True},
        )
    )
