"""Run a batch of captures on Dask, resumably.

Each capture ``CAPTURE`` is measured into ``OUT/<name>/`` (the name is the
capture folder's name, made unique with ``-2``, ``-3``, ... in the given
order). ``OUT/batch_state.json`` records every finished capture, done or
failed with its error; it is rewritten atomically after each one, so an
interrupted batch loses at most the captures in flight. A rerun skips a
capture whose folder holds a ``summary.json`` (done) and one recorded as
failed (unless ``retry_failed``), and measures the rest.

Dask: a :class:`distributed.LocalCluster` of ``workers`` processes with one
thread each and ``memory_limit`` per worker (the nanny restarts a worker
that exceeds it; its capture is recorded as failed), or the cluster whose
scheduler is at ``scheduler`` (the workers must see the capture and output
paths, e.g. on a shared file system). Only paths are sent: each worker reads
its capture and writes its outputs itself.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from distributed import Client, LocalCluster, as_completed

from glassgauge.batch.report import render_batch_report
from glassgauge.batch.table import results_rows, write_results
from glassgauge.batch.worker import measure_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.pipeline import MeasureParams

__all__ = ["STATE_FILE", "BatchParams", "BatchResult", "capture_names", "run_batch"]

#: The batch's record of finished captures, in the output folder.
STATE_FILE = "batch_state.json"
STATE_SCHEMA = "glassgauge.batch/1"

#: Files the batch writes into its output folder (besides one folder per capture).
BATCH_FILES = (STATE_FILE, "results.csv", "results.parquet", "batch_report.html")


@dataclass(frozen=True)
class BatchParams:
    """How a batch runs.

    Parameters
    ----------
    workers : int
        Worker processes of the local cluster (one thread each), >= 1.
    memory_limit : str
        Memory limit per local worker, in Dask's notation (``"4GiB"``).
    scheduler : str or None
        Address of an existing Dask scheduler (``tcp://host:8786``); the
        local cluster is not started then.
    retry_failed : bool
        Measure again the captures a previous run recorded as failed.
    """

    workers: int = 2
    memory_limit: str = "4GiB"
    scheduler: str | None = None
    retry_failed: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise GlassgaugeError(f"BatchParams.workers: expected a worker count >= 1, got {self.workers!r}")
        if not isinstance(self.memory_limit, str) or not self.memory_limit.strip():
            raise GlassgaugeError(
                f"BatchParams.memory_limit: expected a size such as '4GiB', got {self.memory_limit!r}"
            )
        if self.scheduler is not None and (not isinstance(self.scheduler, str) or not self.scheduler.strip()):
            raise GlassgaugeError(f"BatchParams.scheduler: expected a scheduler address, got {self.scheduler!r}")


@dataclass(frozen=True)
class BatchResult:
    """What a batch run did: names measured now, skipped as done, failed (now or before)."""

    out_dir: Path
    measured: tuple[str, ...]
    skipped: tuple[str, ...]
    failed: tuple[str, ...]
    records: tuple[dict[str, object], ...]
    wall_s: float
    paths: dict[str, Path] = field(default_factory=dict)
    #: Seconds of ``wall_s`` spent starting or connecting to the cluster.
    startup_s: float = 0.0


def capture_names(captures: Sequence[str | os.PathLike[str]]) -> list[str]:
    """Unique folder names of the captures: their own names, ``-2``, ``-3``, ... on a clash."""
    names: list[str] = []
    seen: set[str] = set()
    for cap in captures:
        base = Path(cap).resolve().name or "capture"
        name, k = base, 1
        while name in seen:
            k += 1
            name = f"{base}-{k}"
        seen.add(name)
        names.append(name)
    return names


#: A capture's record in the batch state: name, capture, status and what the worker returned.
Record = dict[str, object]


def _load_state(path: Path) -> dict[str, Record]:
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise GlassgaugeError(f"{path}: unreadable batch state ({exc}); move it away to start afresh") from exc
    if not isinstance(data, dict) or data.get("schema") != STATE_SCHEMA or not isinstance(data.get("captures"), dict):
        raise GlassgaugeError(f"{path}: not a glassgauge batch state (schema {STATE_SCHEMA})")
    return dict(data["captures"])


def _save_state(path: Path, state: dict[str, Record]) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    slim = {name: {k: v for k, v in rec.items() if k != "summary"} for name, rec in state.items()}
    tmp.write_text(json.dumps({"schema": STATE_SCHEMA, "captures": slim}, indent=1, allow_nan=False) + "\n",
                   encoding="utf-8")
    os.replace(tmp, path)


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise GlassgaugeError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / STATE_FILE).exists():
        raise GlassgaugeError(
            f"--out {out}: holds files but no {STATE_FILE}; give a new folder or one of an earlier batch"
        )


def _safe(value: object) -> object:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _client(params: BatchParams) -> tuple[Client, LocalCluster | None]:
    if params.scheduler is not None:
        try:
            return Client(params.scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise GlassgaugeError(f"--scheduler {params.scheduler}: cannot connect ({exc})") from exc
    one = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cluster = LocalCluster(
        n_workers=params.workers,
        threads_per_worker=1,
        processes=True,
        memory_limit=params.memory_limit,
        dashboard_address=None,
        silence_logs=logging.ERROR,
        env=one,
    )
    return Client(cluster), cluster


@dataclass
class _Plan:
    """Which captures a run measures, and which it skips as done or failed before."""

    todo: list[tuple[str, Path]]
    skipped: list[str]
    failed_before: list[str]


def _plan(names: Sequence[str], paths: Sequence[Path], out: Path, state: dict[str, Record], retry: bool) -> _Plan:
    """Sort the captures: done (a summary.json), failed before (skipped unless retried), to measure."""
    plan = _Plan([], [], [])
    for name, path in zip(names, paths, strict=True):
        if (out / name / "summary.json").is_file():
            plan.skipped.append(name)
            state.setdefault(name, {"name": name, "capture": str(path), "status": "done"})
        elif state.get(name, {}).get("status") == "failed" and not retry:
            plan.failed_before.append(name)
        else:
            if (out / name).exists():
                raise GlassgaugeError(f"{out / name}: exists without summary.json; not a finished output, remove it")
            plan.todo.append((name, path))
    return plan


def _finished(rec: Record, name: str, path: Path) -> Record:
    """The record of a finished task, with its name, capture, time and a JSON-safe uncertainty."""
    rec.update(name=name, capture=str(path), finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    rec["thickness_mean_U_mm"] = _safe(rec.get("thickness_mean_U_mm"))
    return rec


def _measure_all(
    todo: Sequence[tuple[str, Path]],
    out: Path,
    measure_params: MeasureParams | None,
    params: BatchParams,
    state: dict[str, Record],
    emit: Callable[[str], None],
) -> tuple[list[str], list[str], float]:
    """Measure the captures on the cluster, saving the state after each; names done, failed, startup s."""
    t0 = time.perf_counter()
    measured: list[str] = []
    failed: list[str] = []
    client, cluster = _client(params)
    startup = time.perf_counter() - t0
    try:
        futures = {
            client.submit(measure_capture, str(path), str(out / name), measure_params,
                          key=f"glassgauge-measure-{name}-{uuid.uuid4().hex[:8]}", pure=False): (name, path)
            for name, path in todo
        }
        for k, fut in enumerate(as_completed(futures), start=1):
            name, path = futures[fut]
            try:
                rec = dict(fut.result())
            except Exception as exc:  # the worker died (memory limit) or the cluster failed
                rec = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "error_kind": "internal"}
            state[name] = _finished(rec, name, path)
            _save_state(out / STATE_FILE, state)
            (measured if rec["status"] == "done" else failed).append(name)
            elapsed = time.perf_counter() - t0
            eta = elapsed / k * (len(todo) - k)
            what = "done" if rec["status"] == "done" else f"FAILED ({rec.get('error_kind')}): {rec.get('error')}"
            emit(f"[batch] {k}/{len(todo)} {name}: {what} in {rec.get('seconds', float('nan')):.1f} s; "
                 f"elapsed {elapsed:.0f} s, ETA {eta:.0f} s")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return measured, failed, startup


def _write_products(
    names: Sequence[str], paths: Sequence[Path], out: Path, state: dict[str, Record]
) -> tuple[list[Record], dict[str, Path]]:
    """The records of all captures in order (with their summaries) and the table and report written."""
    records = []
    for name, path in zip(names, paths, strict=True):
        rec = dict(state.get(name, {"name": name, "capture": str(path), "status": "pending"}))
        summary_path = out / name / "summary.json"
        if rec.get("status") == "done" and summary_path.is_file():
            rec["summary"] = json.loads(summary_path.read_text(encoding="utf-8"))
        records.append(rec)
    rows = results_rows(records)
    written = write_results(rows, out)
    report = out / "batch_report.html"
    tmp = report.with_name(f".{report.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(render_batch_report(rows), encoding="utf-8")
    os.replace(tmp, report)
    written["report"] = report
    return records, written


def run_batch(
    captures: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    measure_params: MeasureParams | None = None,
    params: BatchParams | None = None,
    *,
    log: Callable[[str], None] | None = None,
) -> BatchResult:
    """Measure every capture into ``out_dir/<name>/`` on Dask (module docstring).

    Parameters
    ----------
    captures : sequence of path
        Capture directories.
    out_dir : path
        The batch's output folder: new, empty, or one of an earlier batch.
    measure_params : MeasureParams, optional
        Parameters of every measurement.
    params : BatchParams, optional
        Cluster and resume options.
    log : callable, optional
        Receives one progress line per finished capture (default: stderr).

    Returns
    -------
    BatchResult
        The names measured, skipped and failed, the records of all captures
        in the given order and the paths of the table and the batch report.
    """
    params = BatchParams() if params is None else params
    if not captures:
        raise GlassgaugeError("captures: expected at least one capture folder")
    emit = log if log is not None else (lambda line: print(line, file=sys.stderr, flush=True))
    out = Path(out_dir).absolute()
    _check_out(out)
    paths = [Path(c).absolute() for c in captures]
    names = capture_names(paths)
    if len(set(map(str, paths))) != len(paths):
        raise GlassgaugeError("captures: a capture folder is given twice")
    out.mkdir(parents=True, exist_ok=True)
    state = _load_state(out / STATE_FILE)
    plan = _plan(names, paths, out, state, params.retry_failed)
    emit(f"[batch] {len(paths)} captures: {len(plan.skipped)} done before, {len(plan.failed_before)} failed before "
         f"(skipped), {len(plan.todo)} to measure")
    t0 = time.perf_counter()
    measured, failed_now, startup = (
        _measure_all(plan.todo, out, measure_params, params, state, emit) if plan.todo else ([], [], 0.0)
    )
    wall = time.perf_counter() - t0
    records, written = _write_products(names, paths, out, state)
    return BatchResult(
        out_dir=out,
        measured=tuple(measured),
        skipped=tuple(plan.skipped),
        failed=tuple(failed_now + plan.failed_before),
        records=tuple(records),
        wall_s=wall,
        paths=written,
        startup_s=startup,
    )
