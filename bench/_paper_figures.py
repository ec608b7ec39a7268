"""Figures of the paper benchmark (``bench/bench_paper.py``).

Every function takes plain arrays and dicts and returns a
:class:`matplotlib.figure.Figure` built without pyplot (nothing opens a
window or touches global state); the caller saves it with ``fig.savefig``.
Image axes are pixels, ``u`` right and ``v`` down; NaN is drawn light grey.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

__all__ = ["fig15_figure", "patching_figure", "sweep_figure"]

F64 = NDArray[np.float64]

_NAN_COLOUR = "#d9d9d9"


def fig15_figure(
    errors_mm: Mapping[str, F64],
    patch_rmse_mm: Mapping[str, F64],
    *,
    patch_px: int,
) -> Figure:
    """The analogue of the paper's Fig. 15: how the thickness error is distributed.

    Left: distribution of the per-pixel signed error ``e = measured - truth``
    of each plate (density histograms, same bins). Right: distribution of the
    RMSE over ``patch_px x patch_px`` pixel blocks, ``sqrt(mean(e^2))`` per
    block, as a cumulative curve, so the spread of the local RMSE over the
    plate can be read off (the paper's "RMSE distribution").

    Parameters
    ----------
    errors_mm : mapping of label to ndarray
        Per-pixel errors of each plate, mm (1-D, finite).
    patch_rmse_mm : mapping of label to ndarray
        Block RMSEs of each plate, mm (1-D, finite).
    patch_px : int
        Block side, pixels (for the axis label).
    """
    fig = Figure(figsize=(10.0, 3.8), layout="constrained")
    ax_e, ax_r = fig.subplots(1, 2)
    finite = [np.asarray(e, dtype=np.float64) for e in errors_mm.values() if np.size(e)]
    if finite:
        allv = np.concatenate(finite)
        lo, hi = np.percentile(allv, [0.5, 99.5])
        bins = np.linspace(min(lo, -hi), max(hi, -lo), 61) if hi > lo else 60
        for label, err in errors_mm.items():
            e = np.asarray(err, dtype=np.float64)
            if e.size:
                rmse = float(np.sqrt(np.mean(e * e)))
                ax_e.hist(e, bins=bins, density=True, histtype="step", lw=1.5, label=f"{label} (RMSE {rmse:.3f} mm)")
        ax_e.axvline(0.0, color="k", lw=0.8)
        ax_e.legend(fontsize=8)
    else:
        ax_e.text(0.5, 0.5, "no measured pixel", transform=ax_e.transAxes, ha="center")
    ax_e.set_xlabel("thickness error, measured - true (mm)")
    ax_e.set_ylabel("density (1/mm)")
    ax_e.set_title("per-pixel error")
    for label, rm in patch_rmse_mm.items():
        r = np.sort(np.asarray(rm, dtype=np.float64))
        if r.size:
            ax_r.plot(r, np.arange(1, r.size + 1) / r.size, lw=1.5, label=f"{label} ({r.size} blocks)")
    if any(np.size(r) for r in patch_rmse_mm.values()):
        ax_r.legend(fontsize=8)
    ax_r.set_xlabel(f"RMSE over {patch_px} x {patch_px} px blocks (mm)")
    ax_r.set_ylabel("fraction of blocks <= x")
    ax_r.set_title("local RMSE distribution")
    ax_r.set_ylim(0.0, 1.02)
    return fig


def patching_figure(
    depth_mm: F64,
    holes: NDArray[np.bool_],
    outputs_mm: Mapping[str, F64],
    truth_mm: F64,
    scored: NDArray[np.bool_],
    *,
    title: str,
) -> Figure:
    """The analogue of the paper's Fig. 10 and 11: patched maps and their error maps.

    Top row: the input path-length map (holes grey) and each method's
    output. Bottom row: the hole mask and ``|output - truth|`` on the scored
    hole pixels (grey elsewhere), one colour scale for all methods.

    Parameters
    ----------
    depth_mm : ndarray, shape (H, W)
        Input map, mm, NaN in holes.
    holes : ndarray of bool, shape (H, W)
        Hole mask.
    outputs_mm : mapping of method name to ndarray, shape (H, W)
        Patched maps, mm.
    truth_mm : ndarray, shape (H, W)
        Noise-free, hole-free truth, mm.
    scored : ndarray of bool, shape (H, W)
        Pixels the errors are shown (and scored) on.
    title : str
        Figure title.
    """
    methods = list(outputs_mm)
    panels = len(methods) + 1
    # Wrap into lines of at most 6 panels: each line is a row of maps over a row of error maps.
    cols = min(panels, 6)
    lines = -(-panels // cols)
    fig = Figure(figsize=(2.2 * cols, 4.4 * lines), layout="constrained")
    ax = fig.subplots(2 * lines, cols, squeeze=False)
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
        a.set_frame_on(False)

    def slot(k: int) -> tuple[Axes, Axes]:
        line, col = divmod(k, cols)
        top, bottom = ax[2 * line, col], ax[2 * line + 1, col]
        top.set_frame_on(True)
        bottom.set_frame_on(True)
        return top, bottom

    shown = np.where(holes, np.nan, depth_mm)
    finite = shown[np.isfinite(shown)]
    vmin, vmax = np.percentile(finite, [1, 99]) if finite.size else (0.0, 1.0)
    depth_cmap = colormaps["viridis"].with_extremes(bad=_NAN_COLOUR)
    err_cmap = colormaps["magma"].with_extremes(bad=_NAN_COLOUR)
    top, bottom = slot(0)
    top.imshow(np.ma.masked_invalid(shown), cmap=depth_cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    top.set_title("original (holes grey)", fontsize=8)
    bottom.imshow(holes, cmap="gray", interpolation="nearest")
    bottom.set_title(f"holes ({int(holes.sum())} px)", fontsize=8)
    errs = {m: np.where(scored, np.abs(outputs_mm[m] - truth_mm), np.nan) for m in methods}
    pooled = np.concatenate([e[np.isfinite(e)] for e in errs.values()] + [np.zeros(1)])
    emax = max(float(np.percentile(pooled, 99)), 1e-3)
    image = None
    for k, m in enumerate(methods, start=1):
        top, bottom = slot(k)
        top.imshow(np.ma.masked_invalid(outputs_mm[m]), cmap=depth_cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
        top.set_title(m, fontsize=8)
        image = bottom.imshow(
            np.ma.masked_invalid(errs[m]), cmap=err_cmap, vmin=0.0, vmax=emax, interpolation="nearest"
        )
        bottom.set_title(f"|error| {m}", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=ax.ravel().tolist(), shrink=0.6, label="|error| on scored holes (mm)")
    fig.suptitle(title, fontsize=9)
    return fig


def sweep_figure(
    label: str,
    values: Sequence[float],
    series: Mapping[str, tuple[Sequence[float | None], Sequence[float | None]]],
    skipped: Sequence[str | None],
    *,
    title: str,
    log_x: bool = False,
) -> Figure:
    """RMSE and bias of the thickness against one planning parameter.

    One RMSE curve (solid) and one bias curve (dashed) per series (solver).
    Points without any result (skipped or failed) are marked with a red ``x``
    on the axis and listed in the legend with their reason.

    Parameters
    ----------
    label : str
        Axis label of the parameter (with its unit).
    values : sequence of float
        Parameter values.
    series : mapping of name to (rmse_mm, bias_mm)
        Per series, RMSE and bias per value, mm (None where there is no result).
    skipped : sequence of str or None
        Reason per value where the point has no result at all, else None.
    title : str
        Figure title.
    log_x : bool
        Logarithmic parameter axis (for values spanning decades, e.g. thickness).
    """
    x = np.asarray(values, dtype=np.float64)
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.add_subplot()
    colours = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")
    for k, (name, (rmse_mm, bias_mm)) in enumerate(series.items()):
        rmse = np.array([np.nan if v is None else v for v in rmse_mm], dtype=np.float64)
        bias = np.array([np.nan if v is None else v for v in bias_mm], dtype=np.float64)
        c = colours[k % len(colours)]
        ax.plot(x, rmse, "o-", color=c, label=f"{name}: RMSE")
        ax.plot(x, bias, "s--", color=c, alpha=0.7, label=f"{name}: bias (measured - true)")
    ax.axhline(0.0, color="k", lw=0.6)
    for i, reason in enumerate(skipped):
        if reason is not None:
            short = reason if len(reason) <= 60 else reason[:57] + "..."
            ax.plot([x[i]], [0.0], "x", color="red", ms=9, mew=2, label=f"{x[i]:g}: no result ({short})")
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("thickness error (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    return fig
