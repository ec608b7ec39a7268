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
(term -> RMS mm over the measured pixels), ``uncertainty_limited_by`` (its
largest term, share of the variance and what reduces it, :mod:`.limiting`;
``null`` without a budget or a determined thickness), ``solver``, ``patcher``,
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
from typing import NotRequired, TypedDict

import numpy as np
from numpy.typing import NDArray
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
from glassgauge.report.limiting import limiting_term
from glassgauge.report.unmeasured import unmeasured_breakdown

__all__ = [
    "SCHEMA",
    "SamplePoint",
    "json_safe",
    "sample_points_of",
    "software_versions",
    "summarize",
    "summary_to_json",
]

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


class SamplePoint(TypedDict):
    """One entry of ``summary["sample_points"]``: the pixel, the window mean and the truth there."""

    row: int
    col: int
    thickness_mm: float | None
    truth_mm: NotRequired[float | None]


def sample_points_of(summary: Mapping[str, object]) -> list[SamplePoint]:
    """The ``sample_points`` of a summary, checked: each with an integer ``row`` and ``col``.

    A summary without them gives an empty list.
    """
    points = summary.get("sample_points") or []
    if not isinstance(points, list):
        raise GlassgaugeError(f"summary.sample_points: expected a list, got {type(points).__name__}")
    checked: list[SamplePoint] = []
    for j, p in enumerate(points):
        if not isinstance(p, Mapping) or not all(_is_int(p.get(k)) for k in ("row", "col")):
            raise GlassgaugeError(f"summary.sample_points[{j}]: expected a mapping with integer row and col, got {p!r}")
        point: SamplePoint = {
            "row": int(p["row"]), "col": int(p["col"]), "thickness_mm": _number_or_none(p.get("thickness_mm"))
        }
        if "truth_mm" in p:
            point["truth_mm"] = _number_or_none(p["truth_mm"])
        checked.append(point)
    return checked


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _number_or_none(value: object) -> float | None:
    return float(value) if isinstance(value, int | float | np.number) and not isinstance(value, bool) else None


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


def json_safe(value: object) -> object:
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
        return _json_dict(value)
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    raise GlassgaugeError(f"summary: cannot store a {type(value).__name__} in JSON: {value!r}")


def _json_dict(mapping: Mapping[str, object]) -> dict[str, object]:
    return {str(k): json_safe(v) for k, v in mapping.items()}


def summary_to_json(summary: Mapping[str, object]) -> str:
    """Strict JSON text of a summary (``NaN`` is never written)."""
    return json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n"


def _area_mm2(m: Measurement, where: NDArray[np.bool_]) -> float:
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


def summarize(m: Measurement) -> dict[str, object]:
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
    out: dict[str, object] = {
        "schema": SCHEMA,
        "source": m.source,
        "image_shape": list(m.shape),
        **_thickness_statistics(m),
        **_method(m),
        **_inputs_and_run(m),
    }
    reference = m.reference_mm
    if reference is not None:
        out["nominal_mm"] = reference
        out["nominal_source"] = "given" if m.nominal_mm is not None else "ground_truth_median"
    out["sample_points"] = _sample_points(m, m.truth_region)
    out.update(_truth_errors(m))
    out.update(_tolerance(m))
    return _json_dict(out)


def _thickness_statistics(m: Measurement) -> dict[str, object]:
    """Statistics of the measured thickness, its uncertainty and how much was measured."""
    measured = m.measured
    values = m.thickness_mm[measured]
    nan = float("nan")

    if m.object_mask is not None:
        basis, n_region = "object_mask", int(m.object_mask.sum())
        n_in = int((measured & m.object_mask).sum())
    else:
        basis, n_region, n_in = "image", measured.size, int(measured.sum())
    unc = m.uncertainty_mm[measured]
    unc = unc[np.isfinite(unc)]
    return {
        "thickness_mean_mm": float(np.mean(values)) if values.size else nan,
        "thickness_std_mm": float(np.std(values)) if values.size else nan,
        "thickness_min_mm": float(np.min(values)) if values.size else nan,
        "thickness_max_mm": float(np.max(values)) if values.size else nan,
        "thickness_median_mm": float(np.median(values)) if values.size else nan,
        "thickness_p05_mm": float(np.percentile(values, 5.0)) if values.size else nan,
        "thickness_p95_mm": float(np.percentile(values, 95.0)) if values.size else nan,
        "uncertainty_median_mm": float(np.median(unc)) if unc.size else nan,
        "valid_fraction": n_in / n_region if n_region else nan,
        "valid_fraction_basis": basis,
        "n_measured_px": int(measured.sum()),
        "measured_area_mm2": _area_mm2(m, measured),
    }


def _method(m: Measurement) -> dict[str, object]:
    """The indices used, the solver's outcome and what fixed the position."""
    return {
        "refractive_index": m.refractive_index,
        "group_index": m.group_index,
        "n_std": m.n_std,
        "group_index_std": m.n_group_std,
        "material_name": m.material_name,
        "wavelength_nm": m.wavelength_nm,
        "index_source": m.index_source,
        "uncertainty_budget": dict(m.uncertainty_budget),
        "uncertainty_limited_by": _limited_by(m),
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
    }


def _limited_by(m: Measurement) -> dict[str, object] | None:
    """The budget's largest term and what would reduce it (:func:`glassgauge.report.limiting.limiting_term`)."""
    if not m.thickness_determined:
        return None
    unfixed = not m.position_determined
    in_solver = unfixed and m.reconstruction.extra.get("exit_mode") == "measured"
    term = limiting_term(m.uncertainty_budget, position_determined=not unfixed, position_in_solver=in_solver)
    return None if term is None else term.as_dict()


def _inputs_and_run(m: Measurement) -> dict[str, object]:
    """How complete the inputs were (holes, decoded board) and the run's timings and versions."""
    n_holes = int(m.holes.sum())
    timings = dict(m.timings_s)
    timings["total"] = float(sum(m.timings_s.values()))
    return {
        "holes_fraction": n_holes / m.measured.size,
        "holes_filled_fraction": (
            int((m.holes & np.isfinite(m.depth_after_mm)).sum()) / n_holes if n_holes else float("nan")
        ),
        "board_valid_fraction": float(m.board_valid.mean()),
        "unmeasured": unmeasured_breakdown(m),
        "timings_s": timings,
        "versions": {**software_versions(), **m.versions},
    }


def _truth_errors(m: Measurement) -> dict[str, object]:
    """Errors against the ground truth over the measured pixels of its region (empty without truth)."""
    region, truth, reference = m.truth_region, m.ground_truth_thickness_mm, m.reference_mm
    if region is None or truth is None:
        return {}
    nan = float("nan")
    stats = thickness_error_stats(m.thickness_mm, truth, region & m.measured)
    return {
        "thickness_rmse_mm": stats["rmse_mm"],
        "thickness_bias_mm": stats["bias_mm"],
        "thickness_mae_mm": stats["mae_mm"],
        "thickness_p95_abs_error_mm": stats["p95_abs_mm"],
        "thickness_max_abs_error_mm": stats["max_abs_mm"],
        "n_compared_px": stats["n_pixels"],
        "relative_error_percent": (
            relative_error_percent(stats["rmse_mm"], reference) if reference is not None else nan
        ),
        "uncertainty_coverage_95": coverage(
            m.thickness_mm, truth, m.uncertainty_mm, 0.95, mask=region & m.measured
        ),
        "ground_truth_mean_mm": float(truth[region].mean()) if region.any() else nan,
    }


def _tolerance(m: Measurement) -> dict[str, object]:
    """The pixel-by-pixel tolerance check (empty without a reference and a tolerance)."""
    reference = m.reference_mm
    if m.tolerance_mm is None or reference is None:
        return {}
    check = tolerance_check(m.thickness_mm, reference, m.tolerance_mm, mask=m.measured)
    return {
        "tolerance_mm": m.tolerance_mm,
        "pass": check.passed,
        "failing_fraction": check.failing_fraction,
        "failing_px": int(check.failing.sum()),
        "failing_area_mm2": _area_mm2(m, check.failing),
    }


def _sample_points(m: Measurement, region: NDArray[np.bool_] | None) -> list[SamplePoint]:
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
        point: SamplePoint = {"row": int(r), "col": int(c), "thickness_mm": float(measured[j])}
        if truth is not None:
            point["truth_mm"] = float(truth[j])
        points.append(point)
    return points
