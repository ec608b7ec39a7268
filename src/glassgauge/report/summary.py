"""The ``summary.json`` of a measurement.

:func:`summarize` turns a :class:`~glassgauge.measurement.Measurement` into a
JSON-safe dict (NaN and infinities become ``null``, numpy scalars become
Python numbers). Keys always present:

``thickness_mean_mm``, ``thickness_std_mm``, ``thickness_min_mm``,
``thickness_max_mm``, ``thickness_median_mm``, ``thickness_p05_mm``,
``thickness_p95_mm``, ``uncertainty_median_mm``, ``valid_fraction``,
``valid_fraction_basis``, ``n_measured_px``, ``measured_area_mm2``,
``refractive_index``, ``group_index``, ``n_std``, ``group_index_std``,
``material_name``, ``wavelength_nm``, ``index_source``, ``uncertainty_budget``
(term -> RMS mm over the measured pixels), ``solver``, ``patcher``,
``converged``, ``message``, ``position_determined``, ``position_source``,
``position_std_mm``, ``thickness_determined``, ``not_determined_reason``,
``holes_fraction``, ``holes_filled_fraction``, ``board_valid_fraction``,
``unmeasured`` (the object's unmeasured fraction and why, :mod:`.unmeasured`),
``sample_points``, ``timings_s`` (per stage plus ``total``), ``versions``,
``source``, ``image_shape``, ``schema``.

With ground truth also ``thickness_rmse_mm``, ``thickness_bias_mm``,
``thickness_mae_mm``, ``thickness_p95_abs_error_mm``,
``thickness_max_abs_error_mm``, ``n_compared_px``, ``relative_error_percent``
(RMSE / reference, the paper's Table 2), ``uncertainty_coverage_95``,
``ground_truth_mean_mm``. With a reference thickness ``nominal_mm`` and
``nominal_source``. With a tolerance ``tolerance_mm``, ``pass``,
``failing_fraction``, ``failing_px`` and ``failing_area_mm2``.
"""

from __future__ import annotations

import json
import math
import platform
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
from scipy import ndimage

from glassgauge import __version__
from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.metrics import (
    coverage,
    pixel_area_mm2,
    relative_error_percent,
    sample_point_grid,
    sample_points,
    thickness_error_stats,
    tolerance_check,
)
from glassgauge.report.unmeasured import unmeasured_breakdown

__all__ = ["SCHEMA", "json_safe", "software_versions", "summarize", "summary_to_json"]

#: Identifier written as ``summary["schema"]``; bump on incompatible changes.
SCHEMA = "glassgauge.summary/1"

#: Distributions whose versions the summary records when installed.
_DISTRIBUTIONS = (
    "numpy",
    "scipy",
    "opencv-contrib-python-headless",
    "scikit-image",
    "tifffile",
    "matplotlib",
    "plyfile",
    "torch",
)

#: Number of Table 1 sample points and their averaging window (pixels).
SAMPLE_POINTS_K = 10
SAMPLE_POINTS_WINDOW = 5


def software_versions() -> dict[str, str]:
    """Versions of Python, glassgauge and the installed dependencies.

    Read from package metadata, so nothing heavy (torch) is imported.
    """
    versions = {"python": platform.python_version(), "glassgauge": __version__}
    for dist in _DISTRIBUTIONS:
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:
            continue
    return versions


def json_safe(value: Any) -> Any:
    """Recursively convert to plain JSON types; non-finite floats become None.

    Mappings become dicts with string keys, sequences and arrays lists, numpy
    scalars Python numbers, bools stay bools.
    """
    if value is None or isinstance(value, str | bool):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    raise GlassgaugeError(f"summary: cannot store a {type(value).__name__} in JSON: {value!r}")


def summary_to_json(summary: Mapping[str, Any]) -> str:
    """Strict JSON text of a summary (``NaN`` is never written)."""
    return json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n"


def _area_mm2(m: Measurement, where: np.ndarray) -> float:
    if not where.any():
        return 0.0
    if not m.position_determined:
        return float("nan")  # surfaces at an arbitrary distance: their area scales with it
    area = pixel_area_mm2(m.front_mm)
    use = where & np.isfinite(area)
    if not use.any():
        return float("nan")
    # Pixels whose area is unknown (border of the surface) count with the mean area.
    return float(area[use].mean() * where.sum())


def summarize(m: Measurement) -> dict[str, Any]:
    """JSON-safe summary of a measurement (module docstring lists the keys).

    Thickness statistics are over the measured pixels
    (:attr:`Measurement.measured`); ground-truth errors over the measured pixels
    inside :attr:`Measurement.truth_region`. ``valid_fraction`` is measured
    pixels over the object mask when known (``valid_fraction_basis =
    "object_mask"``), else over the whole image (``"image"``). Areas are from
    the front surface's point map (:func:`glassgauge.metrics.pixel_area_mm2`)
    and ``null`` when the plate's position is not determined (the surfaces
    then sit at an arbitrary distance, docs/physics.md section 4); the pixel
    counts and fractions are given either way.

    Parameters
    ----------
    m : Measurement
        The measurement.

    Returns
    -------
    dict
        Plain JSON types only; NaN is ``None``.
    """
    measured = m.measured
    values = m.thickness_mm[measured]
    nan = float("nan")

    def stat(fn: Any) -> float:
        return float(fn(values)) if values.size else nan

    if m.object_mask is not None:
        basis, n_region = "object_mask", int(m.object_mask.sum())
        n_in = int((measured & m.object_mask).sum())
    else:
        basis, n_region, n_in = "image", measured.size, int(measured.sum())
    unc = m.uncertainty_mm[measured]
    unc = unc[np.isfinite(unc)]
    n_holes = int(m.holes.sum())
    timings = dict(m.timings_s)
    timings["total"] = float(sum(m.timings_s.values()))

    out: dict[str, Any] = {
        "schema": SCHEMA,
        "source": m.source,
        "image_shape": list(m.shape),
        "thickness_mean_mm": stat(np.mean),
        "thickness_std_mm": stat(np.std),
        "thickness_min_mm": stat(np.min),
        "thickness_max_mm": stat(np.max),
        "thickness_median_mm": stat(np.median),
        "thickness_p05_mm": float(np.percentile(values, 5.0)) if values.size else nan,
        "thickness_p95_mm": float(np.percentile(values, 95.0)) if values.size else nan,
        "uncertainty_median_mm": float(np.median(unc)) if unc.size else nan,
        "valid_fraction": n_in / n_region if n_region else nan,
        "valid_fraction_basis": basis,
        "n_measured_px": int(measured.sum()),
        "measured_area_mm2": _area_mm2(m, measured),
        "refractive_index": m.refractive_index,
        "group_index": m.group_index,
        "n_std": m.n_std,
        "group_index_std": m.n_group_std,
        "material_name": m.material_name,
        "wavelength_nm": m.wavelength_nm,
        "index_source": m.index_source,
        "uncertainty_budget": dict(m.uncertainty_budget),
        "solver": m.solver,
        "patcher": m.patcher,
        "converged": m.converged,
        "message": m.message,
        "position_determined": m.position_determined,
        "position_source": m.position_source,
        "position_std_mm": m.position_std_mm,
        "thickness_determined": m.thickness_determined,
        "not_determined_reason": m.not_determined_reason,
        "sensor_corrections": dict(m.sensor_corrections),
        "holes_fraction": n_holes / measured.size,
        "holes_filled_fraction": (
            int((m.holes & np.isfinite(m.depth_after_mm)).sum()) / n_holes if n_holes else nan
        ),
        "board_valid_fraction": float(m.board_valid.mean()),
        "unmeasured": unmeasured_breakdown(m),
        "timings_s": timings,
        "versions": {**software_versions(), **m.versions},
    }

    reference = m.reference_mm
    if reference is not None:
        out["nominal_mm"] = reference
        out["nominal_source"] = "given" if m.nominal_mm is not None else "ground_truth_median"

    region = m.truth_region
    out["sample_points"] = _sample_points(m, region)
    if region is not None and m.ground_truth_thickness_mm is not None:
        truth = m.ground_truth_thickness_mm
        stats = thickness_error_stats(m.thickness_mm, truth, region & measured)
        out["thickness_rmse_mm"] = stats["rmse_mm"]
        out["thickness_bias_mm"] = stats["bias_mm"]
        out["thickness_mae_mm"] = stats["mae_mm"]
        out["thickness_p95_abs_error_mm"] = stats["p95_abs_mm"]
        out["thickness_max_abs_error_mm"] = stats["max_abs_mm"]
        out["n_compared_px"] = stats["n_pixels"]
        out["relative_error_percent"] = (
            relative_error_percent(stats["rmse_mm"], reference) if reference is not None else nan
        )
        out["uncertainty_coverage_95"] = coverage(
            m.thickness_mm, truth, m.uncertainty_mm, 0.95, mask=region & measured
        )
        out["ground_truth_mean_mm"] = float(truth[region].mean()) if region.any() else nan

    if m.tolerance_mm is not None and reference is not None:
        check = tolerance_check(m.thickness_mm, reference, m.tolerance_mm, mask=measured)
        out["tolerance_mm"] = m.tolerance_mm
        out["pass"] = check.passed
        out["failing_fraction"] = check.failing_fraction
        out["failing_px"] = int(check.failing.sum())
        out["failing_area_mm2"] = _area_mm2(m, check.failing)
    return json_safe(out)


def _sample_points(m: Measurement, region: np.ndarray | None) -> list[dict[str, Any]]:
    """Table 1 style sample points: thickness (and truth) at a fixed grid.

    The grid covers the ground-truth region when known, else the measured
    pixels with their enclosed holes filled; window means skip unmeasured
    pixels, and a window with none gives ``null``.
    """
    where = ndimage.binary_fill_holes(m.measured) if region is None else region
    try:
        rows, cols = sample_point_grid(where, SAMPLE_POINTS_K, window=SAMPLE_POINTS_WINDOW)
    except GlassgaugeError:
        return []  # too few measured pixels for a grid of windows
    thickness = np.where(m.measured, m.thickness_mm, np.nan)
    _, _, measured = sample_points(thickness, where, SAMPLE_POINTS_K, window=SAMPLE_POINTS_WINDOW)
    truth = None
    if m.ground_truth_thickness_mm is not None:
        _, _, truth = sample_points(
            m.ground_truth_thickness_mm, where, SAMPLE_POINTS_K, window=SAMPLE_POINTS_WINDOW
        )
    points = []
    for j, (r, c) in enumerate(zip(rows, cols, strict=True)):
        point: dict[str, Any] = {"row": int(r), "col": int(c), "thickness_mm": float(measured[j])}
        if truth is not None:
            point["truth_mm"] = float(truth[j])
        points.append(point)
    return points
