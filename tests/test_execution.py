"""The loky executor's own safety nets, on plain functions (no solvers)."""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import Future
from typing import Any

import pytest

from satmpc_bench.execution.backends import LokyExecutor, Task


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


_LEFT_REGISTERED = """
import os
from joblib.externals.loky.backend import resource_tracker
from satmpc_bench.execution.backends import LokyExecutor, Task

ex = LokyExecutor(1)
print(list(ex.run([Task(0, os.getpid, ())]))[0][0])
# What a worker killed mid-task can leave behind: a lock still registered at exit.
resource_tracker.register("/loky-left-registered-by-a-test", "semlock")
"""


def test_the_resource_trackers_exit_notice_is_not_shown() -> None:
    """An interrupt that kills workers must still end in one line (seen once in CI)."""
    r = subprocess.run(
        [sys.executable, "-c", _LEFT_REGISTERED], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "0"
    # The tracker (its own process) holds our stderr pipe: run() read it to its exit.
    assert r.stderr == "", r.stderr


def test_workers_run_one_blas_thread_unless_told_otherwise(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A worker's BLAS threads would only spin (tiny vectors); the user's setting wins."""
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    ex = LokyExecutor(1)
    try:
        got = dict(ex.run([Task(k, os.getenv, (k,)) for k in
                           ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")]))  # fmt: skip
    finally:
        ex.close()
    assert got == {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "3"}
