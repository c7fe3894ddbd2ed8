"""The Monte-Carlo study: work list, chunks, joblib workers, progress, streaming results.

Workers receive plain data (the experiment as a dict and a list of sample indices) and
build their CasADi solvers once per process, in a worker-local cache. Every outcome,
a failed NLP included, comes back as table rows; nothing a worker computes raises.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from joblib import Parallel, delayed, parallel_config
from joblib.externals.loky.process_executor import TerminatedWorkerError
from tqdm import tqdm

from .config import Experiment
from .errors import UserError
from .ocp import (
    FallbackSolver,
    IpoptSolver,
    OCPSolver,
    Problem,
    Solution,
    SqpFeasibility,
    SqpSolver,
)
from .policies import CONTROLLERS, saturation
from .results import RunWriter, new_meta
from .sampling import (
    Decision,
    FeasibilityGrid,
    disturbance_sequence,
    draw_feasible,
    sample_rngs,
)
from .simulate import Trajectory, closed_loop

Rows = dict[str, list[Any]]


@dataclass
class ChunkResult:
    """Rows of the three result tables for one chunk of sample indices."""

    samples: pd.DataFrame
    trajectories: pd.DataFrame
    steps: pd.DataFrame


class Worker:
    """Everything a worker process builds once: the problem and its solvers."""

    def __init__(self, exp: Experiment) -> None:
        self.exp = exp
        self.problem = Problem.from_experiment(exp)
        s = exp.solver
        self.reference: OCPSolver = IpoptSolver(
            self.problem, tol=s.reference.tol, max_iter=s.reference.max_iter
        )
        # One SQP solver serves the first and the closed-loop NLPs (same NLP, same options).
        sqp = (
            SqpSolver(self.problem, tol=s.sqp.tol, max_iter=s.sqp.max_iter)
            if "sqp" in (s.first, s.closed_loop)
            else None
        )
        self.closed_loop_solver: OCPSolver = self.reference
        if sqp is not None and s.closed_loop == "sqp":
            self.closed_loop_solver = FallbackSolver(sqp, self.reference)
        self.warm_start = s.warm_start or s.closed_loop == "sqp"
        f = s.feasibility
        self.quick = (
            SqpFeasibility(self.problem, max_iter=f.max_iter, tol=f.tol)
            if f.method == "sqp"
            else None
        )
        self.first_solver: OCPSolver = self.reference
        if sqp is not None and s.first == "sqp":
            # The first NLP classifies the sample: where SQP and IPOPT could classify a
            # weakly active bound differently, the reference decides.
            self.first_solver = FallbackSolver(
                sqp, self.reference, weak_bounds_of=(self.problem, exp.saturation.tol)
            )
        self.grid: FeasibilityGrid | None = None

    def use_grid(self, values: list[list[bool]] | None) -> None:
        pb = self.problem
        self.grid = (
            None if values is None else FeasibilityGrid(pb.x_min, pb.x_max, np.array(values))
        )

    def quick_test(self, points: Sequence[Sequence[float]]) -> list[bool]:
        """The quick feasibility test at lattice points (for the grid)."""
        assert self.quick is not None
        out = []
        for x in points:
            xa = np.array(x, dtype=float)
            verdict = self.quick.test(xa)[0]
            if verdict == "unsure":
                out.append(self.reference.solve(xa).success)
            else:
                out.append(verdict == "feasible")
        return out

    def decide(self, x0: np.ndarray) -> Decision:
        """Is x0 feasible? A feasible decision carries the first NLP's solution.

        With the IPOPT method, the reference solve is the decision. With the quick test,
        a state the grid trusts as infeasible costs a lookup; otherwise the test decides,
        and a state it accepts still needs a converged first solve (SQP from the
        certificate, else IPOPT), or it is rejected after all. Where the grid trusts a
        state as feasible but the test finds no certificate, the reference decides.
        """
        t0 = time.perf_counter()
        if self.quick is None:
            sol = self.reference.solve(x0)
            return Decision(sol.success, sol.seconds, sol if sol.success else None)
        trusted = self.grid.lookup(x0) if self.grid is not None else None
        if trusted is False:
            return Decision(False, time.perf_counter() - t0)
        verdict, guess, _ = self.quick.test(x0)
        if verdict == "infeasible" and trusted is None:
            return Decision(False, time.perf_counter() - t0)
        if verdict != "feasible":  # unsure, or the grid and the test disagree
            sol = self.reference.solve(x0)
            return Decision(sol.success, time.perf_counter() - t0, sol if sol.success else None)
        spent = time.perf_counter() - t0
        sol = self.first_solver.solve(x0, guess)
        return Decision(sol.success, spent, sol if sol.success else None)

    def run_sample(self, index: int) -> tuple[Rows, Rows, Rows]:
        _maybe_die(index)
        exp, pb = self.exp, self.problem
        rng_x, rng_w = sample_rngs(exp.sampling.seed, index)
        draw = draw_feasible(rng_x, pb.x_min, pb.x_max, self.decide, exp.sampling.max_draws)
        srow: Rows = {k: [] for k in SAMPLE_COLUMNS}
        trows: Rows = {k: [] for k in TRAJECTORY_COLUMNS}
        steps: Rows = {k: [] for k in STEP_COLUMNS}
        if draw.x0 is None or draw.solution is None:
            _append(srow, _sample_row(index, "no_feasible_draw", None, None, draw, pb.horizon))
            return srow, trows, steps
        first = draw.solution
        sat = saturation(first.u, pb.u_min, pb.u_max, exp.saturation.tol)
        _append(
            srow, _sample_row(index, "ok", draw.x0, first, draw, pb.horizon, sat.bound, sat.run)
        )
        scenarios: list[tuple[str, np.ndarray | None]] = [("nominal", None)]
        d = exp.disturbance
        if d.enabled and (d.samples == "all" or sat.bound != "none"):
            w = disturbance_sequence(rng_w, np.array(d.bound), exp.closed_loop.max_steps)
            scenarios.append(("disturbed", w))
        for scenario, dist in scenarios:
            classic = self._loop(draw.x0, "classic", dist, first)
            # Algorithm 1 only deviates from classic NMPC when u(0) and u(1) share a
            # bound; otherwise the reuse trajectory is the classic one, row for row.
            reuse = self._loop(draw.x0, "reuse", dist, first) if sat.run >= 2 else classic
            for ctrl, traj in zip(CONTROLLERS, (classic, reuse), strict=True):
                _append(
                    trows,
                    _trajectory_row(
                        index, ctrl, scenario, traj, traj is classic and ctrl == "reuse"
                    ),
                )
                _extend(steps, _step_rows(index, ctrl, scenario, traj))
        return srow, trows, steps

    def _loop(self, x0: np.ndarray, ctrl: str, w: np.ndarray | None, first: Solution) -> Trajectory:
        cl = self.exp.closed_loop
        return closed_loop(
            self.problem,
            self.closed_loop_solver,
            x0,
            "reuse" if ctrl == "reuse" else "classic",
            reuse_rule=cl.reuse_rule,
            sat_tol=self.exp.saturation.tol,
            max_steps=cl.max_steps,
            state_tol=cl.state_tol,
            disturbance=w,
            first=first,
            warm_start=self.warm_start,
        )


SAMPLE_COLUMNS = (
    "sample_id",
    "status",
    "detail",
    "x0",
    "bound",
    "sat_run",
    "n_draws",
    "decide_seconds",
    "u_pred",
    "first_status",
    "first_iterations",
    "first_seconds",
)
TRAJECTORY_COLUMNS = (
    "sample_id",
    "controller",
    "scenario",
    "status",
    "n_nlp",
    "cost",
    "n_steps",
    "detail",
    "solve_seconds",
    "iterations",
    "n_fallback",
    "copied",
)
STEP_COLUMNS = ("sample_id", "controller", "scenario", "k", "x", "u", "nlp")


def _append(rows: Rows, row: dict[str, Any]) -> None:
    for k, v in row.items():
        rows[k].append(v)


def _extend(rows: Rows, more: Rows) -> None:
    for k, v in more.items():
        rows[k].extend(v)


def _sample_row(
    index: int,
    status: str,
    x0: np.ndarray | None,
    first: Solution | None,
    draw: Any,
    horizon: int,
    bound: str = "none",
    run: int = 0,
) -> dict[str, Any]:
    return {
        "sample_id": index,
        "status": status,
        "detail": "",
        "x0": None if x0 is None else x0.tolist(),
        "bound": bound,
        "sat_run": run,
        "n_draws": draw.n_draws,
        "decide_seconds": draw.decide_seconds,
        "u_pred": None if first is None else first.u.ravel().tolist(),
        "first_status": None if first is None else first.status,
        "first_iterations": None if first is None else first.iterations,
        "first_seconds": None if first is None else first.seconds,
    }


def _trajectory_row(
    index: int, ctrl: str, scenario: str, t: Trajectory, copied: bool
) -> dict[str, Any]:
    return {
        "sample_id": index,
        "controller": ctrl,
        "scenario": scenario,
        "status": t.status,
        "n_nlp": t.n_nlp,
        "cost": t.cost,
        "n_steps": t.n_steps,
        "detail": t.detail,
        "solve_seconds": float(t.solve_seconds.sum()),
        "iterations": int(t.iterations.sum()),
        "n_fallback": sum(name.endswith("(fallback)") for name in t.solvers),
        "copied": copied,
    }


def _step_rows(index: int, ctrl: str, scenario: str, t: Trajectory) -> Rows:
    n = t.n_steps + 1  # the final state gets a row with no input
    return {
        "sample_id": [index] * n,
        "controller": [ctrl] * n,
        "scenario": [scenario] * n,
        "k": list(range(n)),
        "x": t.x.tolist(),
        "u": [*t.u.tolist(), None],
        "nlp": [*t.nlp.tolist(), False],
    }


FAULT_ENV = "SATMPC_BENCH_KILL_AT"


def _maybe_die(index: int) -> None:
    """Fault injection for the worker-crash tests: ``SATMPC_BENCH_KILL_AT=i[:marker]``.

    The worker processing sample i kills itself (as a segfault would), every time, or
    only while the marker file does not exist yet (it creates it first).
    """
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    at, _, marker = spec.partition(":")
    if int(at) != index:
        return
    if marker:
        if Path(marker).exists():
            return
        Path(marker).touch()
    os.kill(os.getpid(), signal.SIGKILL)


# A worker-local cache: built on first use inside each worker process, never at import.
_WORKERS: dict[str, Worker] = {}


def _worker_for(exp_data: dict[str, Any]) -> Worker:
    key = json.dumps(exp_data, sort_keys=True)
    worker = _WORKERS.get(key)
    if worker is None:
        _WORKERS.clear()
        worker = Worker(Experiment.model_validate(exp_data))
        _WORKERS[key] = worker
    return worker


def run_chunk(
    exp_data: dict[str, Any], indices: Sequence[int], grid: list[list[bool]] | None = None
) -> ChunkResult:
    """Simulate a chunk of samples in this process; plain data in, DataFrames out."""
    worker = _worker_for(exp_data)
    worker.use_grid(grid)
    s: Rows = {k: [] for k in SAMPLE_COLUMNS}
    t: Rows = {k: [] for k in TRAJECTORY_COLUMNS}
    st: Rows = {k: [] for k in STEP_COLUMNS}
    for i in indices:
        a, b, c = worker.run_sample(int(i))
        _extend(s, a)
        _extend(t, b)
        _extend(st, c)
    return ChunkResult(pd.DataFrame(s), pd.DataFrame(t), pd.DataFrame(st))


def chunk_indices(n_samples: int, chunk_size: int) -> list[list[int]]:
    """Consecutive chunks of sample indices 0..n_samples-1."""
    return [list(range(a, min(a + chunk_size, n_samples))) for a in range(0, n_samples, chunk_size)]


def _grid_part(exp_data: dict[str, Any], points: list[list[float]]) -> list[bool]:
    return _worker_for(exp_data).quick_test(points)


def _numbered(
    number: int, exp_data: dict[str, Any], indices: Sequence[int], grid: list[list[bool]] | None
) -> tuple[int, ChunkResult]:
    return number, run_chunk(exp_data, indices, grid)


@contextmanager
def _pool(exp: Experiment) -> Iterator[Parallel]:
    """A joblib ``Parallel`` on the configured backend, kept for the whole run."""
    par = exp.parallel
    if par.backend == "loky":
        with Parallel(n_jobs=par.jobs, return_as="generator_unordered") as parallel:
            yield parallel
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UserError(
            "parallel.backend: dask needs the dask extra: pip install 'satmpc-bench[dask]'"
        ) from None
    if par.scheduler is not None:
        try:
            client = Client(par.scheduler, timeout="10s")
        except OSError as err:
            raise UserError(f"parallel.scheduler: cannot reach {par.scheduler}: {err}") from None
        cluster = None
    else:
        workers = par.jobs if par.jobs > 0 else (os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)  # fmt: skip
        client = Client(cluster)
    try:
        with (
            parallel_config(backend="dask"),
            Parallel(n_jobs=-1, return_as="generator_unordered") as parallel,
        ):
            yield parallel
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _decide_grid(
    exp: Experiment, exp_data: dict[str, Any], parallel: Parallel | None
) -> list[list[bool]]:
    """The feasibility lattice, one row of points per task, split among the workers."""
    points = exp.solver.feasibility.grid
    pb = Problem.from_experiment(exp)
    lattice = FeasibilityGrid.lattice(pb.x_min, pb.x_max, points).tolist()
    parts = [lattice[i : i + points] for i in range(0, len(lattice), points)]
    if parallel is None:
        return [_grid_part(exp_data, part) for part in parts]
    numbered = parallel(delayed(_grid_row)(n, exp_data, r) for n, r in enumerate(parts))
    return [r for _, r in sorted(numbered)]


def failed_chunk(indices: Sequence[int], reason: str) -> ChunkResult:
    """Rows for a chunk whose worker died twice: its samples, marked, with the reason."""
    rows: Rows = {k: [] for k in SAMPLE_COLUMNS}
    for i in indices:
        _append(
            rows,
            {
                **{k: None for k in SAMPLE_COLUMNS},
                "sample_id": i,
                "status": "worker_failed",
                "bound": "none",
                "sat_run": 0,
                "n_draws": 0,
                "decide_seconds": 0.0,
                "detail": reason,
            },
        )
    empty_t: Rows = {k: [] for k in TRAJECTORY_COLUMNS}
    empty_s: Rows = {k: [] for k in STEP_COLUMNS}
    return ChunkResult(pd.DataFrame(rows), pd.DataFrame(empty_t), pd.DataFrame(empty_s))


def iter_chunks(
    exp: Experiment,
    chunks: Mapping[int, Sequence[int]],
    progress: bool = True,
    timings: dict[str, float] | None = None,
) -> Iterator[tuple[int, ChunkResult]]:
    """Run chunks on joblib workers and yield (chunk number, result) as they complete.

    With a feasibility grid configured, the workers first decide the lattice and every
    chunk receives it as plain data. A worker that dies (segfault, OOM kill) breaks the
    pool: the unfinished chunks are then run again one at a time, each in a fresh pool,
    so a chunk that kills its worker a second time is recorded as failed, with the
    reason, and the others complete.
    """
    exp_data = exp.model_dump(mode="json")
    jobs = exp.parallel.jobs
    clock = timings if timings is not None else {}
    pending = dict(chunks)
    bar = tqdm(
        total=sum(len(c) for c in pending.values()),
        unit="sample",
        file=sys.stderr,
        disable=None if progress else True,  # None: quiet when stderr is no terminal
        desc=exp.name,
        smoothing=0.05,
    )
    t0 = time.perf_counter()
    in_process = jobs == 1 and exp.parallel.backend == "loky"
    needs_grid = bool(exp.solver.feasibility.grid and pending)
    with bar:
        if in_process:
            grid = _decide_grid(exp, exp_data, None) if needs_grid else None
            clock["grid_seconds"] = time.perf_counter() - t0
            for number, indices in pending.items():
                bar.update(len(indices))
                yield number, run_chunk(exp_data, indices, grid)
        else:
            try:
                with _pool(exp) as parallel:
                    grid = _decide_grid(exp, exp_data, parallel) if needs_grid else None
                    clock["grid_seconds"] = time.perf_counter() - t0
                    snapshot = list(pending.items())  # pending shrinks as results arrive
                    tasks = (delayed(_numbered)(n, exp_data, c, grid) for n, c in snapshot)
                    for number, result in parallel(tasks):
                        del pending[number]
                        bar.update(len(chunks[number]))
                        yield number, result
            except TerminatedWorkerError:
                for number, indices in list(pending.items()):
                    try:
                        # n_jobs=1 would run in this process; 2 keeps the chunk in a worker.
                        with Parallel(n_jobs=2, backend="loky") as alone:
                            (result,) = alone([delayed(run_chunk)(exp_data, indices, grid)])
                    except TerminatedWorkerError as err:
                        reason = str(err).strip().splitlines()[0][:300]
                        result = failed_chunk(indices, f"worker died twice: {reason}")
                    del pending[number]
                    bar.update(len(indices))
                    yield number, result
        clock["simulate_seconds"] = time.perf_counter() - t0 - clock["grid_seconds"]


def _grid_row(
    number: int, exp_data: dict[str, Any], points: list[list[float]]
) -> tuple[int, list[bool]]:
    return number, _grid_part(exp_data, points)


def run_experiment(
    exp: Experiment,
    out: Path,
    *,
    force: bool = False,
    resume: bool = False,
    progress: bool = True,
    command: list[str] | None = None,
) -> dict[str, Any]:
    """Run the whole study into the run directory ``out``; returns its manifest.

    Chunks are saved as they finish, so an interruption loses only the chunks in
    flight; ``resume`` computes only the chunks not yet on disk. A chunk's results
    depend only on (seed, sample index), so a resumed run equals an uninterrupted one.
    """
    meta = new_meta(exp.model_dump(mode="json"), command or [])
    writer = RunWriter(out, meta, force=force, resume=resume)
    meta = writer.meta
    t0 = time.perf_counter()
    chunks = chunk_indices(exp.sampling.n_samples, exp.parallel.chunk_size)
    done = writer.done_chunks()
    todo = {n: c for n, c in enumerate(chunks) if n not in done}
    phases: dict[str, float] = {}
    for number, result in iter_chunks(exp, todo, progress=progress, timings=phases):
        writer.write_chunk(
            number,
            {"samples": result.samples, "trajectories": result.trajectories, "steps": result.steps},
        )
    meta["wall_seconds"] = time.perf_counter() - t0
    meta["phases"] = phases
    meta["chunks_resumed"] = len(done)
    return writer.finalize(meta)
