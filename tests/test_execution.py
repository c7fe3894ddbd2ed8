"""The loky executor's own safety nets, on plain functions (no solvers)."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import load_config
from satmpc_bench.execution.backends import LokyExecutor, Task
from satmpc_bench.execution.bench import run_figures
from tests.helpers import CONFIGS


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


def _tank(samples: int, compiled: str) -> Experiment:
    """The quadruple tank's study with this many samples and this ``sqp.compiled``."""
    data = load_config(CONFIGS / "systems" / "quadruple_tank.yaml").model_dump()
    data["sampling"]["n_samples"] = samples
    data["solver"]["sqp"]["compiled"] = compiled
    return Experiment.model_validate(data)


@pytest.mark.parametrize(
    ("samples", "compiled", "expected"),
    [(499, "auto", False), (500, "auto", True), (6, "always", True), (5000, "off", False)],
)
def test_large_solvers_compile_only_in_runs_long_enough_to_pay(
    samples: int, compiled: str, expected: bool
) -> None:
    from satmpc_bench.execution.worker import LARGE_COMPILE_MIN_SAMPLES, compiles_large

    assert LARGE_COMPILE_MIN_SAMPLES == 500  # the measured break-even (see worker.py)
    assert compiles_large(_tank(samples, compiled)) is expected


@pytest.mark.parametrize(
    ("samples", "compiled", "expected"),
    [(99, "auto", True), (100, "auto", False), (3, "always", False), (3, "off", False)],
)
def test_only_short_runs_compile_without_optimisation(
    samples: int, compiled: str, expected: bool
) -> None:
    from satmpc_bench.execution.worker import QUICK_COMPILE_MAX_SAMPLES, compiles_quick

    assert QUICK_COMPILE_MAX_SAMPLES == 100  # the measured trade-off (see worker.py)
    assert compiles_quick(_tank(samples, compiled)) is expected


def test_a_run_starts_no_more_local_workers_than_it_has_chunks() -> None:
    from satmpc_bench.execution.runner import jobs_for

    data = load_config(CONFIGS / "paper.yaml").model_dump()
    data["parallel"] |= {"jobs": 2, "backend": "loky"}
    data["solver"]["feasibility"]["grid"] = 0
    exp = Experiment.model_validate(data)
    assert [jobs_for(exp, n) for n in (0, 1, 2, 50)] == [1, 1, 2, 2]  # one chunk: here
    data["solver"]["feasibility"]["grid"] = 21  # a lattice is many tasks of its own
    assert jobs_for(Experiment.model_validate(data), 1) == 2


def test_the_bench_compiles_every_solver_before_it_times_anything() -> None:
    from satmpc_bench.execution.bench import warm_up_config
    from satmpc_bench.execution.worker import compiles_large

    exp = load_config(CONFIGS / "systems" / "quadruple_tank.yaml")
    warm = warm_up_config(exp)
    assert warm.sampling.n_samples == 2 and compiles_large(warm)
    assert warm.model_dump(exclude={"sampling", "solver"}) == exp.model_dump(
        exclude={"sampling", "solver"}
    )
    off = exp.model_copy(
        update={"solver": exp.solver.model_copy(
            update={"sqp": exp.solver.sqp.model_copy(update={"compiled": "off"})})}
    )  # fmt: skip
    assert warm_up_config(off).solver.sqp.compiled == "off"  # never compiles what is off


def test_bench_figures_separate_the_first_nlp_from_the_warm_ones() -> None:
    """``median_warm_solve_ms`` leaves each trajectory's first NLP out of its mean solve
    time; checked against the same figure computed row by row from the fixture run's
    tables."""
    run = Path(__file__).resolve().parent / "data" / "fixture-run"
    fig = run_figures(run, 1.0, 0)
    s = pd.read_parquet(run / "samples.parquet")
    t = pd.read_parquet(run / "trajectories.parquet")
    first = dict(zip(s["sample_id"], s["first_seconds"], strict=True))
    warm = [
        (row.solve_seconds - first[row.sample_id]) / (row.n_nlp - 1)
        for row in t.itertuples()
        if not row.copied and row.n_nlp > 1
    ]
    assert len(warm) > 10
    assert fig["median_warm_solve_ms"] == pytest.approx(1e3 * statistics.median(warm), rel=1e-12)
    # the older figure counts the first NLP: different from the warm one on this run
    assert fig["median_closed_loop_solve_ms"] != fig["median_warm_solve_ms"]
