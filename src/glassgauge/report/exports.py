"""Files a user opens in their own tools: CSV tables, float32 TIFF maps and their sidecar.

- ``sample_points.csv``: the paper's Table 1 points (pixel, plate-plane mm,
  thickness, truth and error when known);
- ``thickness_grid.csv``: the thickness decimated to blocks of ``b x b``
  pixels (block mean of the measured pixels, their count, the block's RMS
  one-sigma uncertainty), one row per block with a measured pixel;
- ``deviation.tiff``: thickness minus nominal (float32 mm, NaN where not
  measured or no nominal is known); ``not_measured.tiff``: the reason codes
  of :data:`glassgauge.report.coverage.REASONS` (uint8);
- ``maps.json``: what every TIFF holds, the reason codes, the object's crop
  and the pixel-to-mm mapping (:class:`glassgauge.report.mapping.PlateMapping`),
  which ``thickness.tiff`` and ``uncertainty.tiff`` share.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import tifffile
from numpy.typing import NDArray

from glassgauge.measurement import Measurement
from glassgauge.report.coverage import REASONS
from glassgauge.report.inspection import InspectionView
from glassgauge.report.summary import json_safe, sample_points_of

__all__ = ["EXPORT_FILES", "grid_rows", "write_exports"]

#: The export files, keyed as :func:`write_exports` names them.
EXPORT_FILES: dict[str, str] = {
    "sample_points_csv": "sample_points.csv",
    "thickness_grid_csv": "thickness_grid.csv",
    "deviation": "deviation.tiff",
    "not_measured": "not_measured.tiff",
    "maps": "maps.json",
}

#: Most blocks along either side of the decimated grid.
GRID_MAX_SIDE = 64


def _num(value: float | NDArray[np.float64] | None, digits: int = 4) -> str:
    if value is None:
        return ""
    number = float(value)
    return f"{number:.{digits}f}" if math.isfinite(number) else ""


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)


def grid_rows(m: Measurement, view: InspectionView, max_side: int = GRID_MAX_SIDE) -> tuple[int, list[list[str]]]:
    """Block size and rows ``row, col, s_mm, t_mm, thickness_mm, uncertainty_mm, n_px`` of the grid.

    Blocks tile the object's crop; ``row``/``col`` is the block centre
    (full-image pixels, may be fractional).
    """
    r0, c0, r1, c1 = view.box
    b = max(1, math.ceil(max(r1 - r0, c1 - c0) / max_side))
    t = view.crop(view.thickness_mm)
    u = view.crop(np.where(m.measured, m.uncertainty_mm, np.nan))
    rows = []
    for i in range(0, r1 - r0, b):
        for j in range(0, c1 - c0, b):
            tb = t[i : i + b, j : j + b]
            ok = np.isfinite(tb)
            if not ok.any():
                continue
            ub = u[i : i + b, j : j + b][ok]
            ub = ub[np.isfinite(ub)]
            rc = r0 + i + (tb.shape[0] - 1) / 2.0
            cc = c0 + j + (tb.shape[1] - 1) / 2.0
            s, tt = view.mapping.to_mm(rc, cc) if view.mapping is not None else (None, None)
            rows.append([
                f"{rc:g}", f"{cc:g}", _num(s, 3), _num(tt, 3), _num(float(tb[ok].mean())),
                _num(float(np.sqrt(np.mean(ub**2))) if ub.size else None), str(int(ok.sum())),
            ])
    return b, rows


def write_exports(m: Measurement, summary: Mapping[str, object], view: InspectionView, out_dir: Path) -> None:
    """Write the files of :data:`EXPORT_FILES` into ``out_dir`` (an existing directory)."""
    points = sample_points_of(summary)
    rows = []
    for j, p in enumerate(points):
        s, t = view.mapping.to_mm(p["row"], p["col"]) if view.mapping is not None else (None, None)
        value, truth = p.get("thickness_mm"), p.get("truth_mm")
        err = value - truth if value is not None and truth is not None else None
        rows.append(
            [str(j + 1), str(p["row"]), str(p["col"]), _num(s, 3), _num(t, 3), _num(value), _num(truth), _num(err)]
        )
    _write_csv(
        out_dir / EXPORT_FILES["sample_points_csv"],
        ["point", "row", "col", "s_mm", "t_mm", "thickness_mm", "truth_mm", "error_mm"],
        rows,
    )
    block, grid = grid_rows(m, view)
    _write_csv(
        out_dir / EXPORT_FILES["thickness_grid_csv"],
        ["row", "col", "s_mm", "t_mm", "thickness_mm", "uncertainty_mm", "n_px"],
        grid,
    )
    tifffile.imwrite(
        out_dir / EXPORT_FILES["deviation"],
        view.deviation_mm.astype(np.float32),
        photometric="minisblack",
        metadata={"quantity": "thickness minus nominal", "unit": "mm", "invalid": "NaN"},
    )
    tifffile.imwrite(
        out_dir / EXPORT_FILES["not_measured"], view.coverage.codes, photometric="minisblack",
        metadata={"quantity": "reason code", "codes": {str(k): v[0] for k, v in REASONS.items()}},
    )
    r0, c0, r1, c1 = view.box
    sidecar = {
        "schema": "glassgauge.maps/1",
        "image_shape": list(m.shape),
        "maps": {
            "thickness.tiff": {"quantity": "thickness", "unit": "mm", "dtype": "float32", "invalid": "NaN"},
            "uncertainty.tiff": {
                "quantity": "thickness standard uncertainty (1 sigma)", "unit": "mm", "dtype": "float32",
                "invalid": "NaN",
            },
            EXPORT_FILES["deviation"]: {
                "quantity": "thickness minus nominal", "unit": "mm", "dtype": "float32", "invalid": "NaN",
                "nominal_mm": view.reference_mm,
            },
            EXPORT_FILES["not_measured"]: {"quantity": "reason code", "dtype": "uint8"},
        },
        "reason_codes": {str(k): v[0] for k, v in REASONS.items()},
        "object_region": view.coverage.region_source,
        "object_crop_px": {"row0": r0, "col0": c0, "row1": r1, "col1": c1, "half_open": True},
        "pixel_to_mm": (
            view.mapping.to_json()
            if view.mapping is not None
            else {"unavailable": "the plate's position is not determined, so its lateral scale is arbitrary"}
        ),
        "thickness_grid_block_px": block,
    }
    (out_dir / EXPORT_FILES["maps"]).write_text(
        json.dumps(json_safe(sidecar), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
