"""Shared fixtures: the paper's problem, a solver built once, one smoke run per session."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.problem import problem_of
from satmpc_bench.config.reading import load_config
from satmpc_bench.core.problem import Problem
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.native.cache import compiler
from satmpc_bench.solvers.ipopt import IpoptSolver
from tests.helpers import CONFIGS

# Compiled solvers go to a cache of this test session, not the user's: every session
# compiles what it needs, as a fresh machine does (CLI subprocesses inherit it).
_CACHE = tempfile.mkdtemp(prefix="satmpc-bench-cache-")
os.environ.setdefault("SATMPC_BENCH_CACHE", _CACHE)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # The product runs without a C compiler (CasADi's library solvers); so must the suite.
    if compiler() is not None:
        return
    skip = pytest.mark.skip(reason="no C compiler ($CC, gcc or cc)")
    for item in items:
        if "native" in item.keywords:
            item.add_marker(skip)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def paper_exp() -> Experiment:
    return load_config(CONFIGS / "paper.yaml")


@pytest.fixture(scope="session")
def problem(paper_exp: Experiment) -> Problem:
    return problem_of(paper_exp)


@pytest.fixture(scope="session")
def ipopt(problem: Problem, paper_exp: Experiment) -> IpoptSolver:
    return IpoptSolver(
        problem, tol=paper_exp.solver.reference.tol, max_iter=paper_exp.solver.reference.max_iter
    )


@pytest.fixture(scope="session")
def smoke_exp() -> Experiment:
    return load_config(CONFIGS / "smoke.yaml")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: pytest.TempPathFactory, smoke_exp: Experiment) -> Path:
    out = tmp_path_factory.mktemp("runs") / "smoke"
    run_experiment(smoke_exp, out, progress=False)
    return out
