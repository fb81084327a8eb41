"""Executors: results in input order, and local workers started ahead of the work."""

from __future__ import annotations

import pytest

from medvla_safety.analysis.executor import LocalExecutor, SerialExecutor, make_executor


def test_serial_and_local_map_in_input_order() -> None:
    items = [-3, 1, -2, 5]
    assert SerialExecutor().map(abs, items) == [3, 1, 2, 5]
    assert LocalExecutor(2).map(abs, items) == [3, 1, 2, 5]


def test_started_workers_run_the_next_map_then_stop() -> None:
    ex = LocalExecutor(2)
    ex.start(("json",))
    done: list[tuple[int, int]] = []
    assert ex.map(abs, [-1, -2, -3], lambda d, n: done.append((d, n))) == [1, 2, 3]
    assert sorted(done) == [(1, 3), (2, 3), (3, 3)]
    # the started pool was used up: a second map starts its own
    assert ex.map(abs, [-4, 5]) == [4, 5]
    ex.close()  # nothing left to stop


def test_started_workers_that_no_map_uses_are_stopped() -> None:
    ex = LocalExecutor(2)
    ex.start(("json",))
    ex.close()
    assert ex.map(abs, [-7]) == [7]  # one item runs here; nothing was left running


def test_a_preload_that_fails_to_import_leaves_the_workers_usable() -> None:
    ex = LocalExecutor(2)
    ex.start(("medvla_safety.no_such_module",))
    # the import failed in its own warm-up task (whose result nobody reads), not the pool
    assert ex.map(abs, [-1, -2]) == [1, 2]


def test_make_executor_rejects_unknown_kinds() -> None:
    assert isinstance(make_executor("serial"), SerialExecutor)
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("grid")
