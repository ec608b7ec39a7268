"""The task one Dask worker runs: measure one capture into its own folder.

The worker reads the capture from its path and writes the outputs itself,
so only paths and the small result record travel between the client and the
workers. Every failure becomes a record (``status = "failed"``, the error
and its kind) instead of an exception, so one bad capture never stops the
batch.
"""

from __future__ import annotations

import json
import os
import socket
import time
import traceback

import cv2

from glassgauge.errors import GlassgaugeError
from glassgauge.pipeline import MeasureParams, measure_directory
from glassgauge.report import write_outputs
from glassgauge.report.uncertainty import mean_uncertainty

__all__ = ["measure_capture"]


def _one_thread() -> None:
    """One compute thread per worker process: the cluster runs one process per core."""
    cv2.setNumThreads(1)
    try:
        import torch  # loaded by the patchers anyway
    except ImportError:  # pragma: no cover - torch is a dependency
        return
    torch.set_num_threads(1)


def measure_capture(capture_dir: str, out_dir: str, params: MeasureParams | None = None) -> dict[str, object]:
    """Measure ``capture_dir`` and write its outputs to ``out_dir``.

    Parameters
    ----------
    capture_dir : str
        Capture directory (``docs/capture-format.md``), readable by the worker.
    out_dir : str
        Output folder of this capture; must not exist.
    params : MeasureParams, optional
        Measurement parameters, the same for every capture.

    Returns
    -------
    dict
        ``status`` (``"done"`` or ``"failed"``), ``seconds``, ``worker``, and
        for a done capture ``summary`` (the content of ``summary.json``) and
        ``thickness_mean_U_mm`` (the mean's expanded uncertainty, k = 2); for
        a failed one ``error`` and ``error_kind`` (``"bad input"`` or
        ``"internal"``).
    """
    _one_thread()
    t0 = time.perf_counter()
    record: dict[str, object] = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        m = measure_directory(capture_dir, params)
        paths = write_outputs(m, out_dir)
        summary = json.loads(paths["summary"].read_text(encoding="utf-8"))
        mu = mean_uncertainty(m)
        record.update(status="done", summary=summary, thickness_mean_U_mm=mu.expanded_mm)
    except GlassgaugeError as exc:
        record.update(status="failed", error=str(exc), error_kind="bad input")
    except Exception as exc:  # a bug or the machine: record it and let the batch go on
        tail = "".join(traceback.format_exception(exc)[-3:])
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}", error_kind="internal", traceback=tail)
    record["seconds"] = time.perf_counter() - t0
    return record
