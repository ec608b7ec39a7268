"""The thread map of independent work (_parallel.py)."""

from __future__ import annotations

import threading

import pytest

from glassgauge._parallel import available_cores, thread_map


def test_results_keep_the_order_of_the_items():
    assert thread_map(lambda x: x * x, range(7)) == [x * x for x in range(7)]
    assert thread_map(lambda x: x, []) == []
    assert available_cores() >= 1


def test_one_worker_runs_in_the_calling_thread():
    me = threading.get_ident()
    assert thread_map(lambda _: threading.get_ident(), range(3), max_workers=1) == [me] * 3


def test_an_exception_of_the_work_reaches_the_caller():
    def fail(x: int) -> int:
        if x == 2:
            raise ValueError("item 2")
        return x

    with pytest.raises(ValueError, match="item 2"):
        thread_map(fail, range(4), max_workers=2)
