"""Per-distance depth correction ("wiggling") from a stage sweep of the bare board.

A CW-ToF camera's distance error varies periodically with distance (harmonics
of the modulation the demodulation does not reject: Lindner & Kolb 2006;
Fursattel et al. 2016 for the Kinect v2). A flat board moved by a
translation stage along its normal gives the true geometry up to one constant:
at stage reading ``s_k`` the board plane is ``n . X = b + sigma s_k``
(``sigma = +-1``, the stage's direction). For every pixel ``j`` of recording
``k`` with measured path ``d_jk`` on the ray ``V_j`` the true path is
``d*_jk = (b + sigma s_k) / (n . V_j)`` and the error ``w(d) = d - d*``.

:func:`fit_depth_curve` alternates (a) robust plane fits of the corrected
points ``(d - w(d)) V`` of each recording, which give the common normal ``n``
and ``b`` (the mean of ``c_k - sigma s_k``), and (b) the binned median of
``d - d*`` over the measured distance, smoothed, as the new ``w``. The
constant part of ``w`` is degenerate with ``b`` and harmless (every path
moves alike); the stage fixes the scale, so a linear trend is measured.
:meth:`DepthCurve.correction_mm` interpolates ``w`` linearly, NaN outside the
calibrated range; correcting is ``d <- d - w(d)``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.board import fit_plane_robust

__all__ = [
    "DEPTH_CURVE_FORMAT",
    "DepthCurve",
    "fit_depth_curve",
    "mixed_outline_pixels",
    "read_depth_curve",
    "write_depth_curve",
]

F64 = NDArray[np.float64]

#: ``format`` of a depth-correction curve file; version 1.
DEPTH_CURVE_FORMAT = "glassgauge-depth-curve"


@dataclass(frozen=True, eq=False)
class DepthCurve:
    """Error ``w(d)`` of the measured one-way path ``d``, tabulated.

    Attributes
    ----------
    distance_mm : ndarray, shape (M,)
        Measured path lengths, increasing, mm.
    error_mm : ndarray, shape (M,)
        ``w`` there, mm (the amount to subtract).
    sigma_mm : float
        Standard uncertainty of ``w`` (RMS of the sweep's residual after the
        fit, per bin, and the bins' scatter), mm.
    source : str
        Where it came from.
    correlation_mm : float
        Correlation length ``l`` of the error of ``w``: errors at distances
        ``Delta`` apart correlate as ``exp(-Delta^2 / (4 l^2))`` (independent
        bins smoothed by a Gaussian of width ``l``), mm. 0: not known; each
        distance's error is then taken as shared by all distances of a
        group (:meth:`combination_sigma_mm`).
    """

    distance_mm: F64
    error_mm: F64
    sigma_mm: float = 0.0
    source: str = ""
    correlation_mm: float = 0.0

    def __post_init__(self) -> None:
        d = np.asarray(self.distance_mm, dtype=np.float64)
        e = np.asarray(self.error_mm, dtype=np.float64)
        if d.ndim != 1 or d.shape != e.shape or d.size < 2:
            raise GlassgaugeError(
                f"depth curve: expected distance_mm and error_mm of the same length >= 2, got {d.shape}, {e.shape}"
            )
        if not (np.isfinite(d).all() and np.isfinite(e).all()) or np.any(np.diff(d) <= 0):
            raise GlassgaugeError("depth curve: expected finite values and strictly increasing distance_mm")
        if not (math.isfinite(self.sigma_mm) and self.sigma_mm >= 0):
            raise GlassgaugeError(f"depth curve: sigma_mm expected >= 0, got {self.sigma_mm!r}")
        if not (math.isfinite(self.correlation_mm) and self.correlation_mm >= 0):
            raise GlassgaugeError(f"depth curve: correlation_mm expected >= 0, got {self.correlation_mm!r}")
        object.__setattr__(self, "distance_mm", d)
        object.__setattr__(self, "error_mm", e)

    @property
    def range_mm(self) -> tuple[float, float]:
        """Calibrated range of measured path lengths, mm."""
        return float(self.distance_mm[0]), float(self.distance_mm[-1])

    def correction_mm(self, path_mm: ArrayLike) -> F64:
        """``w(d)`` by linear interpolation, NaN outside the calibrated range or where ``d`` is NaN."""
        d = np.asarray(path_mm, dtype=np.float64)
        lo, hi = self.range_mm
        with np.errstate(invalid="ignore"):
            inside = np.isfinite(d) & (d >= lo) & (d <= hi)
        return np.where(inside, np.interp(np.nan_to_num(d, nan=lo), self.distance_mm, self.error_mm), np.nan)

    def slope(self, path_mm: ArrayLike) -> F64:
        """``dw/dd`` (dimensionless) by central differences of the table, NaN outside the range."""
        grad = np.gradient(self.error_mm, self.distance_mm)
        d = np.asarray(path_mm, dtype=np.float64)
        lo, hi = self.range_mm
        with np.errstate(invalid="ignore"):
            inside = np.isfinite(d) & (d >= lo) & (d <= hi)
        return np.where(inside, np.interp(np.nan_to_num(d, nan=lo), self.distance_mm, grad), np.nan)

    def combination_sigma_mm(self, terms: Sequence[tuple[float, ArrayLike]], weights: ArrayLike) -> float:
        """Standard uncertainty, from the curve's own error, of a weighted mean of signed curve values, mm.

        The quantity is ``q = sum_i a_i sum_g s_g w(d_gi) / sum_i a_i`` over
        pixels ``i`` and groups ``g`` of distances (e.g. ``m``'s four paths:
        object and reference at two positions). With the error of ``w``
        stationary, of standard deviation ``sigma_mm`` and correlation
        ``rho(Delta) = exp(-Delta^2 / (4 l^2))``::

            u(q)^2 = sigma^2 h^T R h,   h = sum_gi (a_i s_g / sum a) delta(d - d_gi)

        evaluated on a grid of ``l / 4`` (``R h`` a Gaussian filter). Pixels
        spread over distances much wider than ``l`` average the error down;
        two groups closer than ``l`` cancel. Without ``l`` (0) every group's
        error is shared by its pixels: ``u = sigma sqrt(sum_g s_g^2)``.

        Parameters
        ----------
        terms : sequence of (float, array_like)
            Sign ``s_g`` and distances ``d_g`` (shape (N,) each, mm) of each group.
        weights : array_like, shape (N,)
            Pixel weights ``a_i``; pixels with a non-finite distance are left out.
        """
        if not terms:
            return 0.0
        a = np.asarray(weights, dtype=np.float64).ravel()
        dists = [np.asarray(d, dtype=np.float64).ravel() for _, d in terms]
        ok = np.isfinite(a) & np.all([np.isfinite(d) for d in dists], axis=0)
        total = float(np.sum(a[ok]))
        if self.sigma_mm == 0 or not ok.any() or total == 0:
            return 0.0
        if self.correlation_mm == 0:
            return float(self.sigma_mm * math.sqrt(sum(sign**2 for sign, _ in terms)))
        step = self.correlation_mm / 4.0
        lo = min(float(d[ok].min()) for d in dists) - 6.0 * self.correlation_mm
        hi = max(float(d[ok].max()) for d in dists) + 6.0 * self.correlation_mm
        h = np.zeros(math.ceil((hi - lo) / step) + 2)
        for (sign, _), d in zip(terms, dists, strict=True):
            pos = (d[ok] - lo) / step
            k = np.floor(pos).astype(np.int64)
            frac = pos - k
            h += np.bincount(k, sign * a[ok] * (1.0 - frac), minlength=h.size)[: h.size]
            h += np.bincount(k + 1, sign * a[ok] * frac, minlength=h.size)[: h.size]
        width = math.sqrt(2.0) * self.correlation_mm / step
        rh = ndimage.gaussian_filter1d(h, width, mode="constant", truncate=5.0) * math.sqrt(2.0 * math.pi) * width
        return float(self.sigma_mm * math.sqrt(max(float(h @ rh), 0.0)) / abs(total))

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form (the file's content)."""
        return {
            "format": DEPTH_CURVE_FORMAT,
            "version": 1,
            "quantity": "one-way path error w(d) = measured - true, mm; correct with d - w(d)",
            "distance_mm": [float(v) for v in self.distance_mm],
            "error_mm": [float(v) for v in self.error_mm],
            "sigma_mm": float(self.sigma_mm),
            "correlation_mm": float(self.correlation_mm),
            "source": self.source,
        }


def write_depth_curve(curve: DepthCurve, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write ``curve`` as JSON, atomically; an existing file is kept unless ``overwrite``."""
    out = Path(path)
    if out.exists() and not overwrite:
        raise GlassgaugeError(f"{out}: exists; choose a new file or pass overwrite")
    text = json.dumps(curve.to_dict(), indent=1) + "\n"
    fd, tmp = tempfile.mkstemp(dir=out.parent if str(out.parent) else ".", prefix=".curve-", suffix=".json")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def read_depth_curve(path: str | os.PathLike[str]) -> DepthCurve:
    """Read a curve file written by :func:`write_depth_curve`."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise GlassgaugeError(f"{p}: cannot read the depth-correction curve ({exc.strerror})") from exc
    except json.JSONDecodeError as exc:
        raise GlassgaugeError(f"{p}: not a JSON depth-correction curve ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != DEPTH_CURVE_FORMAT:
        raise GlassgaugeError(f"{p}: format: expected {DEPTH_CURVE_FORMAT!r}")
    if data.get("version") != 1:
        raise GlassgaugeError(f"{p}: version: expected 1, got {data.get('version')!r}")
    try:
        return DepthCurve(
            np.asarray(data["distance_mm"], dtype=np.float64),
            np.asarray(data["error_mm"], dtype=np.float64),
            float(data.get("sigma_mm", 0.0)),
            str(data.get("source", str(p))) or str(p),
            float(data.get("correlation_mm", 0.0)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise GlassgaugeError(f"{p}: distance_mm / error_mm: expected two lists of numbers ({exc})") from exc


def mixed_outline_pixels(path_mm: ArrayLike, rays: ArrayLike, k_sigma: float = 4.0) -> NDArray[np.bool_]:
    """Pixels on the outline of a board recording whose path mixes the board with what lies beside it.

    A pixel on the outline of the valid region (a 3 x 3 neighbour missing)
    whose footprint straddles the board's edge returns a mix of the board and
    the background, off the board's plane. Its residual ``r = d - d_plane``
    from the recording's robust plane is compared with the median residual of
    its interior neighbours (wiggling varies slowly across pixels, mixing does
    not): flagged where ``|r - median_nb(r)| > k_sigma`` robust standard
    deviations of that difference over the interior pixels. Measured: on the
    bench's blurred 256 x 212 sweep 10 357 of 13 391 outline pixels, on the
    tests' unblurred 128 x 106 sweep 208 of 3 731 (the curve moved by 0.002 mm).

    Parameters
    ----------
    path_mm : array_like, shape (H, W)
        Averaged one-way path of one recording, mm (NaN invalid).
    rays : array_like, shape (H, W, 3)
        Unit pixel rays.
    k_sigma : float
        Threshold in robust standard deviations.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    d = np.asarray(path_mm, dtype=np.float64)
    v = np.asarray(rays, dtype=np.float64)
    ok = np.isfinite(d)
    inner = ndimage.binary_erosion(ok)
    if inner.sum() < 100:
        return np.zeros(d.shape, dtype=bool)
    normal, offset, _ = fit_plane_robust(d[ok, None] * v[ok])
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(inner, d - offset / (v @ normal), np.nan)
    padded = np.pad(r, 1, constant_values=np.nan)
    h, w = d.shape
    shifts = [padded[1 + i : 1 + i + h, 1 + j : 1 + j + w] for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        neighbours = np.nanmedian(np.stack(shifts), axis=0)
        resid = d - offset / (v @ normal)
    diff = resid - neighbours
    core = inner & np.isfinite(diff)
    scale = 1.4826 * float(np.median(np.abs(diff[core] - np.median(diff[core])))) + 1e-9
    return np.asarray(ok & ~inner & np.isfinite(diff) & (np.abs(diff) > k_sigma * scale), dtype=bool)


def fit_depth_curve(
    paths_mm: Sequence[ArrayLike],
    stage_mm: Sequence[float],
    rays: ArrayLike,
    *,
    bin_mm: float = 5.0,
    smooth_bins: float = 1.5,
    n_iter: int = 6,
    min_count: int = 50,
    min_fraction: float = 0.25,
    min_recordings: int = 3,
    mixed_sigma: float = 4.0,
    source: str = "",
) -> DepthCurve:
    """Fit ``w(d)`` from averaged path maps of the bare board at stage readings ``stage_mm``.

    Parameters
    ----------
    paths_mm : sequence of array_like, shape (H, W) each
        Averaged one-way path of every sweep recording, mm (NaN invalid).
    stage_mm : sequence of float
        Stage reading of each recording, mm (at least 3 distinct readings).
    rays : array_like, shape (H, W, 3)
        Unit pixel rays.
    bin_mm : float
        Width of the distance bins, mm.
    smooth_bins : float
        Gaussian smoothing of the binned curve, in bins (0: none).
    n_iter : int
        Alternations of plane fit and curve fit.
    min_count : int
        Pixels a bin needs.
    min_fraction : float
        ... and at least this fraction of the median bin's pixels.
    min_recordings : int
        ... from at least this many recordings (the calibrated range ends
        where fewer boards reach).
    mixed_sigma : float
        Outline pixels that mix the board with its surroundings are left out
        (:func:`mixed_outline_pixels` at this threshold; 0: none). On the
        bench's blurred 256 x 212 sweep they pulled the curve up to 0.141 mm
        off the simulated wiggling; left out, 0.049 mm.
    source : str
        Provenance text stored in the curve.

    Returns
    -------
    DepthCurve
    """
    v = np.asarray(rays, dtype=np.float64)
    maps = [np.asarray(p, dtype=np.float64) for p in paths_mm]
    stages = np.asarray(stage_mm, dtype=np.float64)
    if len(maps) != stages.size or len(maps) < 3:
        raise GlassgaugeError(
            f"sweep: expected >= 3 recordings with one stage reading each, got {len(maps)}, {stages.size}"
        )
    if np.unique(stages).size < 3 or not np.isfinite(stages).all():
        raise GlassgaugeError("stage_mm: expected at least 3 distinct finite readings")
    if not (bin_mm > 0 and math.isfinite(bin_mm)):
        raise GlassgaugeError(f"bin_mm: expected a positive width, got {bin_mm!r}")
    for m in maps:
        if m.shape != v.shape[:2]:
            raise GlassgaugeError(f"sweep: expected path maps of shape {v.shape[:2]}, got {m.shape}")
    if mixed_sigma > 0:
        maps = [np.where(mixed_outline_pixels(m, v, mixed_sigma), np.nan, m) for m in maps]
    d_all = np.concatenate([m[np.isfinite(m)] for m in maps])
    if d_all.size < 10 * min_count:
        raise GlassgaugeError("sweep: too few valid pixels")
    edges = np.arange(np.floor(d_all.min() / bin_mm) * bin_mm, d_all.max() + bin_mm, bin_mm)
    centres = 0.5 * (edges[:-1] + edges[1:])
    table_d, table_w = centres, np.zeros_like(centres)
    resid_rms = 0.0
    for _ in range(n_iter):
        planes = []
        for m in maps:
            ok = np.isfinite(m)
            corr = m[ok] - np.interp(m[ok], table_d, table_w)
            normal, d_mm, _ = fit_plane_robust(corr[:, None] * v[ok])
            planes.append((normal, d_mm))
        normal = np.mean([p[0] for p in planes], axis=0)
        normal /= np.linalg.norm(normal)
        offsets = np.array([p[1] for p in planes])
        sign = 1.0 if np.polyfit(stages, offsets, 1)[0] >= 0 else -1.0
        b = float(np.mean(offsets - sign * stages))
        meas, err = [], []
        seen = np.zeros(centres.size, dtype=np.int64)
        for m, s in zip(maps, stages, strict=True):
            ok = np.isfinite(m)
            true = (b + sign * s) / (v[ok] @ normal)
            meas.append(m[ok])
            err.append(m[ok] - true)
            k_idx = np.digitize(m[ok], edges) - 1
            k_idx = k_idx[(k_idx >= 0) & (k_idx < centres.size)]
            seen += np.bincount(k_idx, minlength=centres.size) >= min_count // 4 + 1
        dm, er = np.concatenate(meas), np.concatenate(err)
        idx = np.digitize(dm, edges) - 1
        keep = (idx >= 0) & (idx < centres.size)
        counts = np.bincount(idx[keep], minlength=centres.size)
        # A distance seen by one or two recordings only is confounded with their planes' tilt.
        counts = np.where(seen >= min_recordings, counts, 0)
        # Sparse bins at the ends (only the corner pixels of the nearest or farthest board) are left out.
        need = max(min_count, int(min_fraction * np.median(counts[counts > 0])))
        med = np.full(centres.size, np.nan)
        for i in np.flatnonzero(counts >= need):
            med[i] = float(np.median(er[keep][idx[keep] == i]))
        good = np.isfinite(med)
        if good.sum() < 2:
            raise GlassgaugeError("sweep: fewer than 2 distance bins with enough pixels")
        first, last = np.flatnonzero(good)[[0, -1]]
        sl = slice(first, last + 1)
        filled = np.interp(centres[sl], centres[good], med[good])
        if smooth_bins > 0:
            filled = ndimage.gaussian_filter1d(filled, smooth_bins, mode="nearest")
        table_d, table_w = centres[sl], filled
        pred = np.interp(dm, table_d, table_w)
        inside = (dm >= table_d[0]) & (dm <= table_d[-1])
        res = er[inside] - pred[inside]
        resid_rms = float(1.4826 * np.median(np.abs(res - np.median(res))))
    # Per-bin uncertainty: the scatter over the pixels of a bin, averaged down, or the bins' own scatter.
    n_per_bin = max(float(np.median(counts[counts >= need])), 1.0)
    sigma = max(math.sqrt(resid_rms**2 / n_per_bin), _bin_scatter_sigma(med, smooth_bins))
    # Independent bins smoothed by s bins correlate over s bins; unsmoothed, over about half a bin.
    correlation = bin_mm * (smooth_bins if smooth_bins > 0.5 else 0.5)
    return DepthCurve(table_d, table_w, sigma, source, correlation)


def _bin_scatter_sigma(medians: F64, smooth_bins: float) -> float:
    """Standard uncertainty of the smoothed curve from the scatter of its bins' medians, mm.

    The wiggle varies over hundreds of mm, so the second difference of
    neighbouring 5 mm bins, ``m_{i-1} - 2 m_i + m_{i+1}``, is their noise
    (variance ``6 sigma_bin^2``) whatever the pixels share (the per-pixel
    estimate ``rms / sqrt(n)`` assumes they share nothing: on the bench's
    256 x 212 sweep it was 0.010 mm, the bins scatter by 0.028 mm). The
    Gaussian smoothing of ``s`` bins then leaves ``sigma_bin sqrt(sum k^2)``,
    ``sum k^2 = 1 / (2 sqrt(pi) s)``. Noise that the pixels of several
    neighbouring bins share (over more than ~5 mm of range) is not seen.
    """
    second = medians[:-2] - 2.0 * medians[1:-1] + medians[2:]
    second = second[np.isfinite(second)]
    if second.size < 3:
        return 0.0
    sigma_bin = math.sqrt(float(np.mean(second**2)) / 6.0)
    return sigma_bin * (math.sqrt(1.0 / (2.0 * math.sqrt(math.pi) * smooth_bins)) if smooth_bins > 0.5 else 1.0)
