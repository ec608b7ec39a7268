"""The results table of a batch: one row per capture, every summary field.

Scalars of ``summary.json`` become columns of their own; nested mappings
(``timings_s``, ``versions``) are flattened to ``timings_s.<stage>``; lists
(``sample_points``, ``image_shape``) are stored as JSON text. The batch adds
``name``, ``capture``, ``status``, ``verdict``, ``exit_code``, ``error``,
``error_kind``, ``seconds`` and ``thickness_mean_U_mm`` (the mean's expanded
uncertainty, k = 2). Written as CSV and as Parquet (pyarrow) with one type
per column.
"""

from __future__ import annotations

import csv
import json
import os
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from glassgauge.errors import GlassgaugeError
from glassgauge.verdict import decide_verdict

__all__ = ["BATCH_COLUMNS", "results_rows", "write_results"]

#: Columns the batch puts first, before the summary's fields.
BATCH_COLUMNS = (
    "name", "capture", "status", "verdict", "exit_code", "thickness_mean_mm", "thickness_mean_U_mm",
    "error_kind", "error", "seconds",
)


def _flatten(summary: Mapping[str, object]) -> dict[str, object]:
    flat: dict[str, object] = {}
    for key, value in summary.items():
        if isinstance(value, Mapping):
            for sub, item in value.items():
                flat[f"{key}.{sub}"] = item if not isinstance(item, list | Mapping) else json.dumps(item)
        elif isinstance(value, list):
            flat[key] = json.dumps(value)
        else:
            flat[key] = value
    return flat


def results_rows(records: Sequence[Mapping[str, object]]) -> list[dict[str, object]]:
    """Rows of the results table from the batch records (one per capture, in order).

    Each record has ``name``, ``capture``, ``status`` and, when done, the
    ``summary``; a failed one has ``error`` and ``error_kind``.
    """
    rows = []
    for rec in records:
        row: dict[str, object] = {k: None for k in BATCH_COLUMNS}
        row.update(name=rec["name"], capture=rec["capture"], status=rec["status"], seconds=rec.get("seconds"))
        summary = rec.get("summary")
        if rec["status"] == "done" and isinstance(summary, Mapping):
            verdict = decide_verdict(summary)
            row.update(_flatten(summary))
            row.update(verdict=verdict.verdict.value, exit_code=int(verdict.exit_code))
            row["thickness_mean_U_mm"] = rec.get("thickness_mean_U_mm")
        else:
            row.update(error=rec.get("error"), error_kind=rec.get("error_kind"))
        rows.append(row)
    return rows


def _columns(rows: Sequence[Mapping[str, object]]) -> list[str]:
    names = list(BATCH_COLUMNS)
    for row in rows:
        names += [k for k in row if k not in names]
    return names


def _arrow_column(values: list[object]) -> pa.Array:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if present and all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([float(v) if isinstance(v, int | float) else None for v in values], type=pa.float64())
    text = [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values]
    return pa.array(text, type=pa.string())


def _replace_atomically(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_results(rows: Sequence[Mapping[str, object]], out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write ``results.csv`` and ``results.parquet`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    if not out.is_dir():
        raise GlassgaugeError(f"{out}: expected an existing batch output folder")
    names = _columns(rows)

    def csv_write(path: Path) -> None:
        with path.open("w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=names, restval="")
            writer.writeheader()
            for row in rows:
                writer.writerow({k: ("" if v is None else v) for k, v in row.items()})

    table = pa.table({name: _arrow_column([row.get(name) for row in rows]) for name in names})
    paths = {"csv": out / "results.csv", "parquet": out / "results.parquet"}
    _replace_atomically(paths["csv"], csv_write)
    _replace_atomically(paths["parquet"], lambda p: pq.write_table(table, p))
    return paths
