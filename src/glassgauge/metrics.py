"""Accuracy metrics: thickness maps against ground truth, nominals and tolerances.

Every function is pure and works on ``(H, W)`` maps in mm with NaN where a
quantity is not defined. A pixel takes part in a comparison only where every
input is finite and the optional ``mask`` is set, so "not measured" never
counts as an error of zero.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, special

from glassgauge.errors import GlassgaugeError

__all__ = [
    "ToleranceResult",
    "coverage",
    "pixel_area_mm2",
    "relative_error_percent",
    "sample_point_grid",
    "sample_points",
    "thickness_error_stats",
    "tolerance_check",
]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]


def _map(value: ArrayLike, name: str) -> F64:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2:
        raise GlassgaugeError(f"{name}: expected an (H, W) map, got shape {arr.shape}")
    return arr


def _mask(mask: ArrayLike | None, shape: tuple[int, ...], name: str = "mask") -> Mask:
    if mask is None:
        return np.ones(shape, dtype=bool)
    arr = np.asarray(mask)
    if arr.dtype != np.bool_:
        raise GlassgaugeError(f"{name}: expected a bool mask, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise GlassgaugeError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def _same_shape(a: F64, b: F64, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise GlassgaugeError(f"{name_b}: expected the shape of {name_a} {a.shape}, got {b.shape}")


def thickness_error_stats(
    measured_mm: ArrayLike, truth_mm: ArrayLike, mask: ArrayLike | None = None
) -> dict[str, float | int]:
    """Error statistics of a thickness map against ground truth.

    With ``e_i = measured_i - truth_i`` over the ``N`` pixels where both are
    finite and ``mask`` is set::

        bias = (1/N) sum e_i
        rmse = sqrt((1/N) sum e_i^2)          (the paper's eq. 13)
        std  = sqrt(rmse^2 - bias^2)
        mae  = (1/N) sum |e_i|
        p95_abs = 95th percentile of |e_i|   (linear interpolation)
        max_abs = max |e_i|

    Parameters
    ----------
    measured_mm, truth_mm : array_like, shape (H, W)
        Measured and true thickness, mm; NaN where not defined.
    mask : array_like of bool, shape (H, W), optional
        Pixels to compare (e.g. the glass region); all when omitted.

    Returns
    -------
    dict
        ``rmse_mm``, ``bias_mm``, ``std_mm``, ``mae_mm``, ``p95_abs_mm``,
        ``max_abs_mm`` (floats, NaN when ``N = 0``) and ``n_pixels`` (int).
    """
    measured = _map(measured_mm, "measured_mm")
    truth = _map(truth_mm, "truth_mm")
    _same_shape(measured, truth, "measured_mm", "truth_mm")
    use = _mask(mask, measured.shape) & np.isfinite(measured) & np.isfinite(truth)
    err = measured[use] - truth[use]
    n = int(err.size)
    if n == 0:
        nan = float("nan")
        return {
            "rmse_mm": nan,
            "bias_mm": nan,
            "std_mm": nan,
            "mae_mm": nan,
            "p95_abs_mm": nan,
            "max_abs_mm": nan,
            "n_pixels": 0,
        }
    abs_err = np.abs(err)
    return {
        "rmse_mm": float(np.sqrt(np.mean(err * err))),
        "bias_mm": float(np.mean(err)),
        "std_mm": float(np.std(err)),
        "mae_mm": float(np.mean(abs_err)),
        "p95_abs_mm": float(np.percentile(abs_err, 95.0)),
        "max_abs_mm": float(np.max(abs_err)),
        "n_pixels": n,
    }


def relative_error_percent(rmse_mm: float, nominal_mm: float) -> float:
    """Relative error as the paper's Table 2: ``100 * rmse / nominal``.

    Parameters
    ----------
    rmse_mm : float
        RMSE of the thickness, mm (NaN propagates).
    nominal_mm : float
        Nominal thickness, mm, finite and positive.

    Returns
    -------
    float
        Percent; e.g. ``0.2586 mm / 30 mm -> 0.862 %``.
    """
    nominal = float(nominal_mm)
    if not math.isfinite(nominal) or nominal <= 0:
        raise GlassgaugeError(
            f"nominal_mm: expected a finite positive thickness, got {nominal_mm!r}"
        )
    return 100.0 * float(rmse_mm) / nominal


class ToleranceResult(NamedTuple):
    """Outcome of :func:`tolerance_check`."""

    #: True when the failing fraction is at most the allowed one.
    passed: bool
    #: ``(H, W)`` bool: checked pixels with ``|thickness - nominal| > tolerance``.
    failing: Mask
    #: Failing pixels over checked pixels (NaN when nothing was checked).
    failing_fraction: float


def tolerance_check(
    thickness_mm: ArrayLike,
    nominal_mm: float,
    tolerance_mm: float,
    *,
    mask: ArrayLike | None = None,
    max_failing_fraction: float = 0.0,
) -> ToleranceResult:
    """Check a thickness map against ``nominal +- tolerance``.

    A checked pixel (finite thickness, inside ``mask``) fails when
    ``|thickness - nominal| > tolerance``. The part passes when
    ``n_failing / n_checked <= max_failing_fraction``; a map with no checked
    pixel does not pass (nothing was shown to be in tolerance).

    Parameters
    ----------
    thickness_mm : array_like, shape (H, W)
        Measured thickness, mm; NaN where not measured.
    nominal_mm : float
        Nominal thickness, mm, > 0.
    tolerance_mm : float
        Allowed absolute deviation, mm, > 0.
    mask : array_like of bool, shape (H, W), optional
        Pixels to check; all measured pixels when omitted.
    max_failing_fraction : float
        Fraction of checked pixels allowed to fail, in [0, 1); 0 means every
        measured pixel must be in tolerance.

    Returns
    -------
    ToleranceResult
        ``(passed, failing, failing_fraction)``.
    """
    thickness = _map(thickness_mm, "thickness_mm")
    for name, value in (("nominal_mm", nominal_mm), ("tolerance_mm", tolerance_mm)):
        if not math.isfinite(float(value)) or float(value) <= 0:
            raise GlassgaugeError(f"{name}: expected a finite positive length in mm, got {value!r}")
    frac = float(max_failing_fraction)
    if not 0.0 <= frac < 1.0:
        raise GlassgaugeError(
            f"max_failing_fraction: expected a value in [0, 1), got {max_failing_fraction!r}"
        )
    checked = _mask(mask, thickness.shape) & np.isfinite(thickness)
    failing = np.zeros(thickness.shape, dtype=bool)
    failing[checked] = np.abs(thickness[checked] - float(nominal_mm)) > float(tolerance_mm)
    n_checked = int(checked.sum())
    if n_checked == 0:
        return ToleranceResult(False, failing, float("nan"))
    fraction = float(failing.sum()) / n_checked
    return ToleranceResult(bool(fraction <= frac), failing, fraction)


def coverage(
    measured_mm: ArrayLike,
    truth_mm: ArrayLike,
    sigma_mm: ArrayLike,
    level: float = 0.95,
    *,
    mask: ArrayLike | None = None,
) -> float:
    """Empirical coverage of the stated uncertainty.

    The fraction of compared pixels with ``|measured - truth| <= k sigma``,
    where ``k = sqrt(2) erfinv(level)`` is the two-sided Gaussian quantile
    (1.960 for 95 %). A well calibrated ``sigma`` gives a coverage close to
    ``level``; much lower means the uncertainty is understated.

    Parameters
    ----------
    measured_mm, truth_mm : array_like, shape (H, W)
        Measured and true thickness, mm.
    sigma_mm : array_like, shape (H, W)
        One-sigma uncertainty of ``measured_mm``, mm, >= 0.
    level : float
        Nominal confidence level in (0, 1).
    mask : array_like of bool, shape (H, W), optional
        Pixels to compare.

    Returns
    -------
    float
        Coverage in [0, 1]; NaN when no pixel has all three finite.
    """
    measured = _map(measured_mm, "measured_mm")
    truth = _map(truth_mm, "truth_mm")
    sigma = _map(sigma_mm, "sigma_mm")
    _same_shape(measured, truth, "measured_mm", "truth_mm")
    _same_shape(measured, sigma, "measured_mm", "sigma_mm")
    if not 0.0 < float(level) < 1.0:
        raise GlassgaugeError(f"level: expected a confidence level in (0, 1), got {level!r}")
    use = (
        _mask(mask, measured.shape)
        & np.isfinite(measured)
        & np.isfinite(truth)
        & np.isfinite(sigma)
    )
    if np.any(sigma[use] < 0):
        raise GlassgaugeError("sigma_mm: expected uncertainties >= 0, found negative values")
    if not use.any():
        return float("nan")
    k = math.sqrt(2.0) * float(special.erfinv(float(level)))
    return float(np.mean(np.abs(measured[use] - truth[use]) <= k * sigma[use]))


def sample_point_grid(
    mask: ArrayLike, k: int = 10, *, window: int = 5
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """A deterministic, evenly spread set of ``k`` sample pixels inside a region.

    The region is eroded by ``window // 2`` so every window lies inside it.
    A regular ``r x c`` grid of cell centres spans the eroded region's bounding
    box, with ``c / r`` following its aspect ratio; the grid is refined until
    at least ``k`` of its points fall inside the region, and ``k`` of those
    are taken at evenly spaced positions in raster order. The paper's Table 1
    reports the thickness at such points.

    Parameters
    ----------
    mask : array_like of bool, shape (H, W)
        Region to sample (e.g. the plate).
    k : int
        Number of points, >= 1.
    window : int
        Odd side of the averaging window, >= 1.

    Returns
    -------
    rows, cols : ndarray of intp, shape (k,)
        Pixel coordinates ``(v, u)`` of the points, in raster order.
    """
    region = np.asarray(mask)
    if region.dtype != np.bool_ or region.ndim != 2:
        raise GlassgaugeError(
            f"mask: expected an (H, W) bool mask, got {region.dtype} {region.shape}"
        )
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise GlassgaugeError(f"k: expected a positive integer number of points, got {k!r}")
    if (
        isinstance(window, bool)
        or not isinstance(window, int | np.integer)
        or window < 1
        or window % 2 == 0
    ):
        raise GlassgaugeError(f"window: expected a positive odd integer, got {window!r}")
    half = int(window) // 2
    inner = region
    if half:
        padded = np.pad(region, half, constant_values=False)
        inner = ndimage.binary_erosion(padded, structure=np.ones((window, window), bool))[
            half:-half, half:-half
        ]
    n_inner = int(inner.sum())
    if n_inner < k:
        raise GlassgaugeError(
            f"mask: needs at least k={k} pixels whose {window} x {window} window lies inside it, "
            f"found {n_inner}"
        )
    rr, cc = np.nonzero(inner)
    r0, r1, c0, c1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
    aspect = (c1 - c0) / (r1 - r0)
    n = max(1, math.ceil(math.sqrt(k / aspect)))
    while True:
        n_cols = max(1, round(n * aspect))
        rows = np.unique(np.floor(r0 + (np.arange(n) + 0.5) * (r1 - r0) / n).astype(np.intp))
        cols = np.unique(
            np.floor(c0 + (np.arange(n_cols) + 0.5) * (c1 - c0) / n_cols).astype(np.intp)
        )
        gr, gc = np.meshgrid(rows, cols, indexing="ij")
        inside = inner[gr, gc]
        # Terminates: once every bbox row and column is a grid point, inside.sum() = n_inner >= k.
        if int(inside.sum()) >= k:
            break
        n += 1
    cand_r, cand_c = gr[inside], gc[inside]
    pick = np.round(np.linspace(0, cand_r.size - 1, k)).astype(np.intp)
    return cand_r[pick], cand_c[pick]


def sample_points(
    thickness_mm: ArrayLike,
    mask: ArrayLike | None = None,
    k: int = 10,
    *,
    window: int = 5,
) -> tuple[NDArray[np.intp], NDArray[np.intp], F64]:
    """Thickness at ``k`` sample points, each the mean over a small window.

    The points come from :func:`sample_point_grid` (deterministic, so the same
    ``mask`` gives the same points for a measured and a true map). The value
    at ``(v, u)`` is the mean of the finite thickness values in the
    ``window x window`` block centred there::

        t_j = mean{ thickness[v + a, u + b] : |a|, |b| <= window // 2, finite }

    Parameters
    ----------
    thickness_mm : array_like, shape (H, W)
        Thickness map, mm; NaN where not measured.
    mask : array_like of bool, shape (H, W), optional
        Region to sample; the finite pixels of ``thickness_mm`` when omitted.
    k : int
        Number of points.
    window : int
        Odd side of the averaging window in pixels.

    Returns
    -------
    rows, cols : ndarray of intp, shape (k,)
        Pixel coordinates of the points.
    values_mm : ndarray, shape (k,)
        Window means, mm (NaN where a window has no finite value).
    """
    thickness = _map(thickness_mm, "thickness_mm")
    region = np.isfinite(thickness) if mask is None else _mask(mask, thickness.shape)
    rows, cols = sample_point_grid(region, k, window=window)
    half = int(window) // 2
    values = np.full(rows.shape, np.nan)
    for j, (r, c) in enumerate(zip(rows, cols, strict=True)):
        block = thickness[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1]
        finite = block[np.isfinite(block)]
        if finite.size:
            values[j] = float(finite.mean())
    return rows, cols, values


def pixel_area_mm2(points_mm: ArrayLike) -> F64:
    """Area of the surface patch each pixel sees, from a point map.

    With differences of the point map along the image axes (central inside,
    one-sided at the image border), ``A(v, u) = |dP/du x dP/dv|``.

    Parameters
    ----------
    points_mm : array_like, shape (H, W, 3)
        Surface points in the camera frame, mm; NaN where not defined.

    Returns
    -------
    ndarray, shape (H, W)
        Area per pixel, mm^2; NaN where the point or a neighbour used by the
        difference is not finite.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[-1] != 3 or min(pts.shape[:2]) < 2:
        raise GlassgaugeError(
            f"points_mm: expected an (H, W, 3) point map with H, W >= 2, got {pts.shape}"
        )
    dv, du = np.gradient(pts, axis=(0, 1))
    area = np.linalg.norm(np.cross(du, dv), axis=-1)
    # Central differences skip the centre pixel, so an undefined point must be masked itself.
    area[~np.all(np.isfinite(pts), axis=-1)] = np.nan
    return area
