"""Independent per-item work on the cores this process may use (threads: numpy and OpenCV release the GIL)."""

from __future__ import annotations

import contextvars
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["available_cores", "thread_map"]

T = TypeVar("T")
R = TypeVar("R")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the platform reports it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - platforms without sched_getaffinity
        return max(1, os.cpu_count() or 1)


def thread_map(fn: Callable[[T], R], items: Iterable[T], max_workers: int | None = None) -> list[R]:
    """``[fn(x) for x in items]``, run on up to ``max_workers`` threads (default: the available cores).

    Results keep the items' order; the first exception raised by ``fn`` is re-raised.
    One worker (or one item) runs in the calling thread. Each item runs in a
    copy of the caller's context (its context variables, e.g. the shared depth
    averages of :func:`glassgauge.reconstruct.depth.shared_paths`).
    """
    work = list(items)
    workers = min(len(work), available_cores() if max_workers is None else max(1, int(max_workers)))
    if workers <= 1:
        return [fn(x) for x in work]
    # One copy per item: a context cannot be entered by two threads at once.
    contexts = [contextvars.copy_context() for _ in work]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(lambda pair: pair[0].run(fn, pair[1]), zip(contexts, work, strict=True)))
