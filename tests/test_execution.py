"""The loky executor's own safety nets, on plain functions (no solvers)."""

from __future__ import annotations

from concurrent.futures import Future
from typing import Any

import pytest

from satmpc_bench.execution import LokyExecutor, Task


class _StalledPool:
    """A pool that takes tasks and never runs them, with no live worker (a dead pool)."""

    def __init__(self) -> None:
        self._processes: dict[int, Any] = {}
        self._executor_manager_thread = None

    def submit(self, fn: Any, *args: Any) -> Future[Any]:
        return Future()

    def shutdown(self, **kwargs: Any) -> None:
        pass


def test_a_pool_that_stopped_working_is_replaced(monkeypatch: pytest.MonkeyPatch) -> None:
    ex = LokyExecutor(2)
    monkeypatch.setattr(ex, "WATCHDOG_SECONDS", 0.2)
    real = ex._executor
    pools: list[Any] = []

    def first_stalled() -> Any:
        if not pools:
            pools.append(_StalledPool())
            ex._pool = pools[0]
            return pools[0]
        return real()

    monkeypatch.setattr(ex, "_executor", first_stalled)
    out = dict(ex.run([Task(k, pow, (k, 2)) for k in range(5)]))
    assert out == {k: k * k for k in range(5)}  # every task ran, on a fresh pool


def test_a_bug_in_a_task_keeps_its_traceback() -> None:
    with pytest.raises(ZeroDivisionError):
        dict(LokyExecutor(2).run([Task(0, divmod, (1, 0))]))
