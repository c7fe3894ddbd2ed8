"""The Monte-Carlo study: work list, chunks, workers, progress, streaming results.

Workers (see :mod:`satmpc_bench.execution` for where they run) receive plain data (the
experiment as a dict and a list of sample indices) and build their CasADi solvers once
per thread, in a worker-local cache. Every outcome, a failed NLP included, comes back as
table rows; nothing a worker computes raises.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd
from tqdm import tqdm

from .compiled_loop import CompiledLoop
from .config import ClosedLoopConfig, Experiment
from .execution import Executor, Task, TaskFailed, make_executor
from .feasibility import Decider, FeasibilityGrid, Phase1, SqpFeasibility
from .ocp import (
    FallbackSolver,
    IpoptSolver,
    OCPSolver,
    RtiSolver,
    Solution,
    SqpSolver,
)
from .policies import (
    Classic,
    NoOptions,
    Policy,
    Reuse,
    ReuseOptions,
    all_saturated,
    policy_class,
    saturation,
)
from .problems import problem_of, resolve_terminal
from .results import RunWriter, new_meta
from .sampling import (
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
    solvers: dict[str, str] | None = None  # which solver ran each kind of NLP (Worker.solvers)


class Worker:
    """Everything a worker process builds once: the problem and its solvers."""

    def __init__(self, exp: Experiment) -> None:
        self.exp = exp
        self.problem = problem_of(exp)
        s = exp.solver
        compiled = s.sqp.compiled == "auto"
        self.reference: OCPSolver = IpoptSolver(
            self.problem, tol=s.reference.tol, max_iter=s.reference.max_iter
        )
        # One SQP solver serves the first and the closed-loop NLPs (same NLP, same options).
        sqp = (
            SqpSolver(self.problem, tol=s.sqp.tol, max_iter=s.sqp.max_iter, compiled=compiled)
            if "sqp" in (s.first, s.closed_loop)
            else None
        )
        self.closed_loop_solver: OCPSolver = self.reference
        # The closed loop in C around the compiled solver, for the policies it can run.
        self.fast_loop: CompiledLoop | None = None
        if sqp is not None and s.closed_loop == "sqp":
            self.closed_loop_solver = FallbackSolver(sqp, self.reference)
            if sqp.generated is not None:
                self.fast_loop = CompiledLoop.build(
                    self.problem, sqp.generated, *sqp.tolerances, self.reference
                )
        self.warm_start = s.warm_start or s.closed_loop == "sqp"
        f = s.feasibility
        quick = (
            SqpFeasibility(self.problem, max_iter=f.max_iter, tol=f.tol, compiled=compiled)
            if f.method == "sqp"
            else None
        )
        phase1 = Phase1(self.problem) if quick is not None and f.confirm == "phase1" else None
        self.first_solver: OCPSolver = self.reference
        if sqp is not None and s.first == "sqp":
            # The first NLP classifies the sample: where SQP and IPOPT could classify a
            # weakly active bound differently, the reference decides.
            self.first_solver = FallbackSolver(
                sqp, self.reference, weak_bounds_of=(self.problem, exp.saturation.tol)
            )
        self.decide = Decider(
            self.problem, self.reference, self.first_solver, quick, phase1, s.first == "sqp"
        )

        def path(kind: str, fast: SqpSolver | SqpFeasibility | None) -> str:
            if kind == "ipopt" or fast is None:
                return "ipopt"
            return "sqp (compiled C)" if fast.compiled else "sqp (CasADi library)"

        # Recorded in the manifest: the compiled path is chosen per machine and problem.
        self.solvers = {
            "feasibility": path(f.method, quick),
            "first": path(s.first, sqp),
            "closed_loop": path(s.closed_loop, sqp),
        }
        self.classic: Policy = Classic(NoOptions(), exp.horizon, "classic")
        self.rti_solver: OCPSolver | None = None  # built when a policy needs it
        self._policies: dict[str, list[tuple[str, str, Policy]]] = {}

    def run_sample(
        self, index: int, variants: Sequence[ClosedLoopConfig] | None = None
    ) -> list[tuple[Rows, Rows, Rows]]:
        """Rows of one sample, once per closed-loop variant (default: the experiment's).

        The draw, the first NLP and the classic trajectories do not depend on the reuse
        options, so they are computed once and shared by every variant (a sweep over
        ``reuse_rule``, ``min_run`` or ``max_reuse``); only the reuse loops differ.
        """
        _maybe_die(index)
        exp, pb = self.exp, self.problem
        loops = list(variants) if variants is not None else [exp.closed_loop]
        rng_x, rng_w = sample_rngs(exp.sampling.seed, index)
        draw = draw_feasible(rng_x, pb.box_min, pb.box_max, self.decide, exp.sampling.max_draws)
        out: list[tuple[Rows, Rows, Rows]] = [_empty_rows() for _ in loops]
        if draw.x0 is None or draw.solution is None:
            row = _sample_row(index, "no_feasible_draw", None, None, draw, pb.horizon)
            for srow, _, _ in out:
                _append(srow, row)
            return out
        first = draw.solution
        sat = saturation(first.u, pb.u_min, pb.u_max, exp.saturation.tol)
        row = _sample_row(index, "ok", draw.x0, first, draw, pb.horizon, sat.bound, sat.run)
        for srow, _, _ in out:
            _append(srow, row)
        scenarios: list[tuple[str, np.ndarray | None]] = [("nominal", None)]
        d = exp.disturbance
        if d.enabled and (d.samples == "all" or all_saturated(sat.bound)):
            w = disturbance_sequence(rng_w, np.array(d.bound), exp.closed_loop.max_steps)
            scenarios.append(("disturbed", w))
        per_loop = [self.policies(cl) for cl in loops]
        for scenario, dist in scenarios:
            classic = self._loop(draw.x0, self.classic, dist, first, exp.closed_loop)
            classic_rows = _step_rows(index, "classic", scenario, classic)
            # A policy that does not depend on the reuse options runs once for all variants.
            shared: dict[str, Trajectory] = {}
            for cl, policies, (_, trows, steps) in zip(loops, per_loop, out, strict=True):
                _append(trows, _trajectory_row(index, "classic", scenario, classic, False))
                _extend(steps, classic_rows)
                for label, key, policy in policies:
                    copied = False
                    if type(policy) is Reuse:
                        # Algorithm 1 only deviates from classic NMPC when u(0) and u(1)
                        # share a bound; otherwise its trajectory is the classic one.
                        may = self._may_reuse(sat.run, cast(ReuseOptions, policy.options))
                        t = self._loop(draw.x0, policy, dist, first, cl) if may else classic
                        copied = t is classic
                    elif key in shared:
                        t = shared[key]
                    else:
                        t = shared[key] = self._loop(draw.x0, policy, dist, first, cl)
                    _append(trows, _trajectory_row(index, label, scenario, t, copied))
                    _extend(steps, _step_rows(index, label, scenario, t))
        return out

    def policies(self, cl: ClosedLoopConfig) -> list[tuple[str, str, Policy]]:
        """(label, key, policy) of every controller but classic, for this closed-loop
        variant (Algorithm 1's unset options come from it); built once per variant."""
        vkey = cl.model_dump_json()
        got = self._policies.get(vkey)
        if got is None:
            exp = self.exp.model_copy(update={"closed_loop": cl})
            got = []
            for c in exp.controller_list()[1:]:
                cls = policy_class(c.policy)
                policy = cls(cls.Options.model_validate(c.options), exp.horizon, c.label)
                if cls.solver == "rti" and self.rti_solver is None:
                    rti = self._make_rti()
                    self.rti_solver = rti
                    self.solvers["rti"] = (
                        "sqp 1 iteration (compiled C)" if rti.compiled
                        else "sqp 1 iteration (CasADi library)"
                    )  # fmt: skip
                got.append((c.label, c.model_dump_json(), policy))
            self._policies[vkey] = got
        return got

    def _make_rti(self) -> RtiSolver:
        s = self.exp.solver
        return RtiSolver(self.problem, tol=s.sqp.tol, compiled=s.sqp.compiled == "auto")

    @staticmethod
    def _may_reuse(run: int, o: ReuseOptions) -> bool:
        """Can the reuse loop differ from the classic one? (Else it is copied, row for row.)

        With ``reuse_rule: every`` a later NLP may saturate even when the first did not.
        """
        if o.max_reuse == 0:
            return False
        return o.reuse_rule == "every" or run >= o.min_run

    def _loop(
        self,
        x0: np.ndarray,
        policy: Policy,
        w: np.ndarray | None,
        first: Solution,
        cl: ClosedLoopConfig,
    ) -> Trajectory:
        rti = policy.solver == "rti"
        if self.fast_loop is not None and self.fast_loop.supports(policy) and self.warm_start:
            return self.fast_loop.run(
                x0,
                policy,
                first,
                sat_tol=self.exp.saturation.tol,
                max_steps=cl.max_steps,
                state_tol=cl.state_tol,
                disturbance=w,
            )
        return closed_loop(
            self.problem,
            self.rti_solver if rti and self.rti_solver is not None else self.closed_loop_solver,
            x0,
            policy,
            sat_tol=self.exp.saturation.tol,
            max_steps=cl.max_steps,
            state_tol=cl.state_tol,
            disturbance=w,
            first=first,
            warm_start=self.warm_start or rti,
            converged=self.closed_loop_solver,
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
    "u_gap_max",
    "u_gap_mean",
)
STEP_COLUMNS = ("sample_id", "controller", "scenario", "k", "x", "u", "nlp")


def _empty_rows() -> tuple[Rows, Rows, Rows]:
    """Empty (samples, trajectories, steps) columns."""
    return (
        {k: [] for k in SAMPLE_COLUMNS},
        {k: [] for k in TRAJECTORY_COLUMNS},
        {k: [] for k in STEP_COLUMNS},
    )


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
        "u_gap_max": float(t.u_gaps.max()) if t.u_gaps.size else None,
        "u_gap_mean": float(t.u_gaps.mean()) if t.u_gaps.size else None,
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


def _maybe_die(index: int, phase: str = "") -> None:
    """Fault injection for the worker-crash tests: ``SATMPC_BENCH_KILL_AT=[grid]i[:marker]``.

    The worker processing sample i (``grid<i>``: row i of the feasibility lattice) kills
    itself (as a segfault would), every time, or only while the marker file does not
    exist yet (it creates it first).
    """
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    at, _, marker = spec.partition(":")
    if at != f"{phase}{index}":
        return
    if marker:
        if Path(marker).exists():
            return
        Path(marker).touch()
    os.kill(os.getpid(), signal.SIGKILL)


# Worker-local caches, built on first use inside each worker, never at import: one per
# thread, since a solver's buffers and memory are not to be shared (Dask workers run
# several threads; CasADi releases the GIL while it solves, so threads do run in parallel).
_LOCAL = threading.local()
# Building the symbolic NLP is not guaranteed thread-safe in CasADi: one thread at a time.
_BUILD_LOCK = threading.Lock()


def _worker_for(exp_data: dict[str, Any]) -> Worker:
    key = json.dumps(exp_data, sort_keys=True)
    cached: tuple[str, Worker] | None = getattr(_LOCAL, "worker", None)
    if cached is not None and cached[0] == key:
        return cached[1]
    _LOCAL.worker = None  # at most one experiment's solvers per thread
    with _BUILD_LOCK:
        worker = Worker(Experiment.model_validate(exp_data))
    _LOCAL.worker = (key, worker)
    return worker


GridValues = list[list[bool | None]]


def run_chunk(
    exp_data: dict[str, Any], indices: Sequence[int], grid: GridValues | None = None
) -> ChunkResult:
    """Simulate a chunk of samples in this process; plain data in, DataFrames out."""
    return run_chunk_variants(exp_data, None, indices, grid)[0]


def run_chunk_variants(
    exp_data: dict[str, Any],
    variants: Sequence[dict[str, Any]] | None,
    indices: Sequence[int],
    grid: GridValues | None = None,
) -> list[ChunkResult]:
    """A chunk once per closed-loop variant (plain dicts), sharing samples and classic loops."""
    worker = _worker_for(exp_data)
    worker.decide.use_grid(grid)
    loops = None if variants is None else [ClosedLoopConfig.model_validate(v) for v in variants]
    n = 1 if loops is None else len(loops)
    acc = [_empty_rows() for _ in range(n)]
    for i in indices:
        for (s, t, st), (a, b, c) in zip(acc, worker.run_sample(int(i), loops), strict=True):
            _extend(s, a)
            _extend(t, b)
            _extend(st, c)
    return [
        ChunkResult(pd.DataFrame(s), pd.DataFrame(t), pd.DataFrame(st), dict(worker.solvers))
        for s, t, st in acc
    ]


def chunk_indices(n_samples: int, chunk_size: int) -> list[list[int]]:
    """Consecutive chunks of sample indices 0..n_samples-1."""
    return [list(range(a, min(a + chunk_size, n_samples))) for a in range(0, n_samples, chunk_size)]


def grid_row(exp_data: dict[str, Any], row: int, points: list[list[float]]) -> list[bool]:
    """The quick feasibility test at one row of lattice points (a task of the grid phase)."""
    _maybe_die(row, "grid")
    return _worker_for(exp_data).decide.lattice_row(points)


def _decide_grid(
    exp: Experiment, exp_data: dict[str, Any], executor: Executor
) -> tuple[GridValues, list[int]]:
    """The feasibility lattice, one row of points per task, split among the workers.

    A row whose task killed its workers is unknown (``None``): no draw near it is trusted
    to the grid, the quick test decides there instead. Returns (values, failed rows).
    """
    points = exp.solver.feasibility.grid
    pb = problem_of(exp)
    lattice = FeasibilityGrid.lattice(pb.x_min, pb.x_max, points).tolist()
    tasks = [
        Task(n, grid_row, (exp_data, n, lattice[i : i + points]))
        for n, i in enumerate(range(0, len(lattice), points))
    ]
    rows: dict[int, list[bool | None]] = {}
    failed = []
    for key, result in executor.run(tasks):
        n = int(cast(int, key))
        if isinstance(result, TaskFailed):
            failed.append(n)
            rows[n] = [None] * points
        else:
            rows[n] = list(result)
    return [rows[n] for n in sorted(rows)], sorted(failed)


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


def _executor_for(exp: Experiment) -> Executor:
    par = exp.parallel
    jobs = par.jobs if par.jobs > 0 else (os.cpu_count() or 1)
    return make_executor(par.backend, jobs, par.scheduler)


def iter_chunks(
    exp: Experiment,
    chunks: Mapping[int, Sequence[int]],
    progress: bool = True,
    timings: dict[str, Any] | None = None,
    bar: Any = None,
    variants: Sequence[dict[str, Any]] | None = None,
) -> Iterator[tuple[int, list[ChunkResult]]]:
    """Run chunks on the configured workers and yield (chunk number, results) as they complete.

    One result per closed-loop variant (``variants``: closed_loop blocks as dicts; by
    default the experiment's own, one result).

    ``bar`` is a progress bar to advance (a sweep's, over all its points); without one,
    the run has its own.

    With a feasibility grid configured, the workers first decide the lattice and every
    chunk receives it as plain data. A chunk that kills its workers (segfault, OOM kill)
    comes back as ``worker_failed`` rows with the reason; the others complete, on every
    backend (see :mod:`satmpc_bench.execution`).
    """
    exp_data = exp.model_dump(mode="json")
    clock = timings if timings is not None else {}
    own = bar is None
    copies = 1 if variants is None else len(variants)  # runs advanced by each chunk
    if own:
        bar = progress_bar(sum(len(c) for c in chunks.values()) * copies, exp.name, progress)
    t0 = time.perf_counter()
    executor = _executor_for(exp)
    try:
        with bar if own else contextlib.nullcontext():
            grid: GridValues | None = None
            if exp.solver.feasibility.grid and chunks:
                grid, failed_rows = _decide_grid(exp, exp_data, executor)
                if failed_rows:
                    clock["grid_failed_rows"] = failed_rows
            clock["grid_seconds"] = time.perf_counter() - t0
            tasks = [
                Task(n, run_chunk_variants, (exp_data, variants, c, grid))
                for n, c in chunks.items()
            ]
            for key, result in executor.run(tasks):
                number = int(cast(int, key))
                indices = chunks[number]
                if isinstance(result, TaskFailed):
                    result = [failed_chunk(indices, result.reason)] * copies
                seen = clock.setdefault("solvers", {})
                for kind, name in (result[0].solvers or {}).items():
                    seen.setdefault(kind, set()).add(name)
                bar.update(len(indices) * copies)
                yield number, result
            clock["simulate_seconds"] = time.perf_counter() - t0 - clock["grid_seconds"]
    finally:
        executor.close()


def progress_bar(total: int, name: str, progress: bool) -> Any:
    """The progress bar on stderr (rate, ETA), quiet when stderr is no terminal."""
    return tqdm(
        total=total,
        unit="sample",
        file=sys.stderr,
        disable=None if progress else True,  # None: quiet when stderr is no terminal
        desc=name,
        smoothing=0.05,
    )


def problem_record(exp: Experiment, terminal: dict[str, Any] | None) -> dict[str, Any]:
    """What the manifest says about the problem solved: model, shift, terminal set.

    States, bounds and the terminal set are in the NLP's variables: deviation variables
    about (x_eq, u_eq) when ``deviation_variables`` is true.
    """
    pb = problem_of(exp)
    return {
        **pb.model.record(),
        "x_min": pb.x_min.tolist(),
        "x_max": pb.x_max.tolist(),
        "u_min": pb.u_min.tolist(),
        "u_max": pb.u_max.tolist(),
        "P": pb.P.tolist(),
        "alpha": pb.alpha,
        "terminal": terminal or {"method": "given"},
    }


def run_experiment(
    exp: Experiment,
    out: Path,
    *,
    force: bool = False,
    resume: bool = False,
    progress: bool = True,
    command: list[str] | None = None,
    bar: Any = None,
) -> dict[str, Any]:
    """Run the whole study into the run directory ``out``; returns its manifest.

    Chunks are saved as they finish, so an interruption loses only the chunks in
    flight; ``resume`` computes only the chunks not yet on disk. A chunk's results
    depend only on (seed, sample index), so a resumed run equals an uninterrupted one.
    """
    return run_shared([exp], [out], force=force, resume=[resume], progress=progress,
                      command=command, bar=bar)[0]  # fmt: skip


SHARED_AXES = ("reuse_rule", "min_run", "max_reuse")  # closed_loop fields of reuse only


def share_key(exp: Experiment) -> str:
    """Experiments with the same key differ at most in the reuse controller's options:
    their samples, first NLPs and classic trajectories are the same, computed once."""
    data = exp.model_dump(mode="json")
    data["closed_loop"] = {k: v for k, v in data["closed_loop"].items() if k not in SHARED_AXES}
    data["name"] = ""
    return json.dumps(data, sort_keys=True)


def run_shared(
    exps: Sequence[Experiment],
    outs: Sequence[Path],
    *,
    force: bool = False,
    resume: Sequence[bool] | None = None,
    progress: bool = True,
    command: list[str] | None = None,
    bar: Any = None,
) -> list[dict[str, Any]]:
    """Run experiments that differ only in the reuse options in one pass, one run each.

    Each run directory is exactly what a run of its own would give (tested); the
    draws, first NLPs and classic loops are computed once for all of them.
    """
    if len({share_key(e) for e in exps}) != 1:
        raise ValueError("run_shared: the experiments differ beyond the reuse options")
    t0 = time.perf_counter()
    # The terminal ingredients do not depend on the reuse options: resolved once.
    resolved, terminal = resolve_terminal(exps[0])
    problem = problem_record(resolved, terminal)
    terminal_seconds = time.perf_counter() - t0
    writers, metas = [], []
    for i, (exp, out) in enumerate(zip(exps, outs, strict=True)):
        meta = new_meta(exp.model_dump(mode="json"), command or [])
        meta["problem"] = problem
        if len(exps) > 1:
            meta["shared_with"] = [str(o) for o in outs if o != out]
        writer = RunWriter(out, meta, force=force, resume=bool(resume and resume[i]))
        writers.append(writer)
        metas.append(writer.meta)
    exp = exps[0]
    chunks = chunk_indices(exp.sampling.n_samples, exp.parallel.chunk_size)
    done = set.intersection(*(w.done_chunks() for w in writers))
    todo = {n: c for n, c in enumerate(chunks) if n not in done}
    phases: dict[str, Any] = {"terminal_seconds": terminal_seconds}
    if bar is not None:  # a sweep's bar: this point's finished chunks are done already
        bar.update(sum(len(chunks[n]) for n in done if n < len(chunks)) * len(exps))
    variants = None if len(exps) == 1 else [e.closed_loop.model_dump(mode="json") for e in exps]
    base = resolved
    if variants is not None:  # the worker's own closed loop is the first variant's
        base = resolved.model_copy(update={"closed_loop": exps[0].closed_loop})
    for number, results in iter_chunks(
        base, todo, progress=progress, timings=phases, bar=bar, variants=variants
    ):
        for writer, result in zip(writers, results, strict=True):
            writer.write_chunk(
                number,
                {"samples": result.samples, "trajectories": result.trajectories,
                 "steps": result.steps},
            )  # fmt: skip
    wall = time.perf_counter() - t0
    manifests = []
    for writer, meta in zip(writers, metas, strict=True):
        meta["wall_seconds"] = wall
        extra = dict(phases)
        if "grid_failed_rows" in extra:  # lattice rows lost with their workers
            meta["grid_failed_rows"] = extra.pop("grid_failed_rows")
        # Each kind of NLP and the solver(s) that answered it in this run's workers.
        meta["solvers"] = {k: sorted(v) for k, v in extra.pop("solvers", {}).items()}
        meta["phases"] = extra
        meta["chunks_resumed"] = len(done)
        manifests.append(writer.finalize(meta))
    return manifests
