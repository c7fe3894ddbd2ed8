"""The Monte-Carlo study: work list, chunks, workers, progress, streaming results.

Workers (see :mod:`satmpc_bench.execution.backends` for where they run,
:mod:`satmpc_bench.execution.worker` for what they run) receive plain data (the experiment
as a dict and a list of sample indices) and send column lists back, which become the tables
here. Every outcome, a
failed NLP included, comes back as table rows; nothing a worker computes raises.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import pandas as pd
import pyarrow as pa
from tqdm import tqdm

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.problem import preflight, problem_of, problem_record
from satmpc_bench.execution.backends import Executor, Task, TaskFailed, make_executor
from satmpc_bench.execution.plan import (
    PlanRecord,
    label_of_record,
    labels_of,
    merged_record,
    resolve_solver,
)
from satmpc_bench.execution.worker import (
    FAULT_ENV,
    SAMPLE_COLUMNS,
    STEP_COLUMNS,
    TRAJECTORY_COLUMNS,
    ChunkRows,
    GridValues,
    Rows,
    Worker,
    append_row,
    chunk_rows,
    grid_row,
    warm_up,
)
from satmpc_bench.feasibility.lattice import FeasibilityGrid
from satmpc_bench.feasibility.outer import budget_for, build_outer
from satmpc_bench.feasibility.quick import DAQP_MAX_VARIABLES
from satmpc_bench.feasibility.reach import ReachBound
from satmpc_bench.storage.runs import RunWriter, new_meta, rows_to_table, to_table
from satmpc_bench.storage.schema import TABLES

__all__ = ["FAULT_ENV", "Worker", "run_chunk", "run_experiment"]  # FAULT_ENV, Worker: re-exported


@dataclass
class ChunkResult:
    """Rows of the three result tables for one chunk of sample indices."""

    samples: pd.DataFrame
    trajectories: pd.DataFrame
    steps: pd.DataFrame
    plan: PlanRecord | None = None  # the worker's solver plan as built (Worker.plan)

    @property
    def solvers(self) -> dict[str, str]:
        """Which solver ran each kind of NLP, as labels rendered from the plan."""
        return labels_of(self.plan or {})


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
    """A chunk once per closed-loop variant (plain dicts), in this process, as tables."""
    return tables(chunk_rows(exp_data, variants, indices, grid))


def tables(rows: tuple[ChunkRows, PlanRecord]) -> list[ChunkResult]:
    """A worker's chunk rows as the three tables, once per closed-loop variant."""
    acc, plan = rows
    return [
        ChunkResult(pd.DataFrame(s), pd.DataFrame(t), pd.DataFrame(st), dict(plan))
        for s, t, st in acc
    ]


@dataclass(frozen=True)
class ChunkTables:
    """A chunk's three tables as Arrow, as the run directory stores them."""

    tables: dict[str, pa.Table]
    plan: PlanRecord | None = None


def arrow_tables(rows: tuple[ChunkRows, PlanRecord]) -> list[ChunkTables]:
    """:func:`tables` for the run directory: Arrow straight from the rows, no pandas."""
    acc, plan = rows
    return [
        ChunkTables(
            {name: rows_to_table(name, part) for name, part in zip(TABLES, parts, strict=True)},
            dict(plan),
        )
        for parts in acc
    ]


def _failed_tables(indices: Sequence[int], reason: str) -> ChunkTables:
    r = failed_chunk(indices, reason)
    frames = {"samples": r.samples, "trajectories": r.trajectories, "steps": r.steps}
    return ChunkTables({name: to_table(name, frames[name], None) for name in TABLES})


def chunk_indices(n_samples: int, chunk_size: int) -> list[list[int]]:
    """Consecutive chunks of sample indices 0..n_samples-1."""
    return [list(range(a, min(a + chunk_size, n_samples))) for a in range(0, n_samples, chunk_size)]


def _needs_outer(exp: Experiment) -> bool:
    """Does this run build the proven outer bound of F? (See the reasons inside.)"""
    f = exp.solver.feasibility
    # Used for draws by the fast setup without a lattice (with one, its trusted blocks
    # already answer the draws far from F at a lookup: on the paper's system the bound
    # bought nothing measurable), and by the baseline to spare the retries before
    # "infeasible" at states it proves infeasible (its verdicts are IPOPT's either way).
    # Beyond 3 states the cells are too coarse to rule much out: on the library's 4-state
    # systems (32 cells per axis) the bound kept 71-100 % of X, at seconds of cost
    # (docs/performance-log.md, "_needs_outer").
    # With a lattice too where its quick test is beyond the condensed C's size (the
    # multiple-shooting QP above DAQP_MAX_VARIABLES: CasADi's sqpmethod with qrqp, which
    # spends its iteration limit at every lattice point far from F): the paper's system
    # at N = 48 spent most of its lattice there, and the bound's proof rules out 1686 of
    # its 1829 such points (docs/performance-log.md, "outer bound with a lattice"). A
    # point it rules out is one every test calls infeasible: the lattice is the same.
    pb = problem_of(exp)
    beyond = exp.horizon * (pb.n + pb.m) > DAQP_MAX_VARIABLES
    fast = f.method == "sqp" and (not f.grid or beyond)
    baseline = f.method == "ipopt" and exp.solver.reference.retry
    return f.outer == "auto" and (fast or baseline) and pb.n <= 3


def _outer_bound(exp: Experiment, bar: Any) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """The proven outer bound of the feasible set (plain data for the workers) and what
    the manifest says about it; named on the bar while it is built (a fixed cost)."""
    shown = not getattr(bar, "disable", False)
    desc = bar.desc if shown else ""
    if shown:
        bar.set_description_str(f"{desc.removesuffix(': ')} (proving an outer bound of F)")
        bar.refresh()
    t0 = time.perf_counter()
    outer = build_outer(problem_of(exp), budget=budget_for(exp.sampling.n_samples))
    seconds = time.perf_counter() - t0
    if shown:
        bar.set_description_str(desc)
    record = {"cells_per_axis": outer.cells, "share_of_X": outer.share, "seconds": seconds}
    return outer.to_data(), record


def _decide_grid(
    exp: Experiment,
    exp_data: dict[str, Any],
    executor: Executor,
    bar: Any,
    outer: dict[str, Any] | None = None,
) -> tuple[GridValues, list[int]]:
    """The feasibility lattice, one row of points per task, split among the workers.

    A row whose task killed its workers is unknown (``None``): no draw near it is trusted
    to the grid, the quick test decides there instead. Returns (values, failed rows).
    The progress bar names the phase while it runs: a fixed cost before the first sample,
    which a user should not wait through without knowing why.
    """
    points = exp.solver.feasibility.grid
    pb = problem_of(exp)
    lattice = FeasibilityGrid.lattice(pb.x_min, pb.x_max, points)
    # The reachability bound at every point at once, in the driver: its interval program
    # is vectorised, so all points cost about what one row costs in a worker.
    ruled_out = ReachBound(pb).infeasible(lattice).tolist()
    rows_of = lattice.tolist()
    tasks = [
        Task(n, grid_row, (exp_data, n, rows_of[i : i + points], outer, ruled_out[i : i + points]))
        for n, i in enumerate(range(0, len(rows_of), points))
    ]
    rows: dict[int, list[bool | None]] = {}
    failed = []
    shown = not getattr(bar, "disable", False)  # a quiet bar keeps no description
    desc = bar.desc if shown else ""
    if shown:
        bar.set_description_str(f"{desc.removesuffix(': ')} (feasibility lattice)")
    for key, result in executor.run(tasks):
        n = int(cast(int, key))
        if isinstance(result, TaskFailed):
            failed.append(n)
            rows[n] = [None] * points
        else:
            rows[n] = list(result)
        if shown:
            bar.set_postfix_str(f"lattice rows {len(rows)}/{len(tasks)}")
    if shown:
        bar.set_postfix_str("", refresh=False)
        bar.set_description_str(desc)
    return [rows[n] for n in sorted(rows)], sorted(failed)


def failed_chunk(indices: Sequence[int], reason: str) -> ChunkResult:
    """Rows for a chunk whose worker died twice: its samples, marked, with the reason."""
    rows: Rows = {k: [] for k in SAMPLE_COLUMNS}
    for i in indices:
        append_row(
            rows,
            {
                **{k: None for k in SAMPLE_COLUMNS},
                "sample_id": i,
                "status": "worker_failed",
                "sat_run": 0,
                "n_draws": 0,
                "decide_seconds": 0.0,
                "detail": reason,
            },
        )
    empty_t: Rows = {k: [] for k in TRAJECTORY_COLUMNS}
    empty_s: Rows = {k: [] for k in STEP_COLUMNS}
    return ChunkResult(pd.DataFrame(rows), pd.DataFrame(empty_t), pd.DataFrame(empty_s))


def jobs_for(exp: Experiment, n_chunks: int) -> int:
    """How many workers the run starts: the configured number (every core for -1), but
    on one machine (loky) never more than it has tasks. A run of one chunk and no
    lattice (at most ``chunk_size`` samples: a first try of a new model) then runs in
    this process: two workers, each importing CasADi and building every solver, would
    cost a third of such a run (docs/performance-log.md, "jobs_for"), and the numbers are
    the same (seeds depend on the sample only). What such a run gives up
    is a worker's isolation: a crash of the solver's C is the run's, not one chunk's."""
    par = exp.parallel
    jobs = par.jobs if par.jobs > 0 else (os.cpu_count() or 1)
    if par.backend == "loky" and not exp.solver.feasibility.grid:
        jobs = max(1, min(jobs, n_chunks))
    return jobs


def iter_chunks(
    exp: Experiment,
    chunks: Mapping[int, Sequence[int]],
    progress: bool = True,
    timings: dict[str, Any] | None = None,
    bar: Any = None,
    variants: Sequence[dict[str, Any]] | None = None,
) -> Iterator[tuple[int, list[ChunkTables]]]:
    """Run chunks on the configured workers and yield (chunk number, results) as they complete.

    One result per closed-loop variant (``variants``: closed_loop blocks as dicts; by
    default the experiment's own, one result).

    ``bar`` is a progress bar to advance (a sweep's, over all its points); without one,
    the run has its own.

    With a feasibility grid configured, the workers first decide the lattice and every
    chunk receives it as plain data. A chunk that kills its workers (segfault, OOM kill)
    comes back as ``worker_failed`` rows with the reason; the others complete, on every
    backend (see :mod:`satmpc_bench.execution.backends`).
    """
    exp_data = exp.model_dump(mode="json")
    clock = timings if timings is not None else {}
    own = bar is None
    copies = 1 if variants is None else len(variants)  # runs advanced by each chunk
    if own:
        bar = progress_bar(sum(len(c) for c in chunks.values()) * copies, exp.name, progress)
    t0 = time.perf_counter()
    jobs = jobs_for(exp, len(chunks))
    executor = make_executor(exp.parallel.backend, jobs, exp.parallel.scheduler)
    try:
        with bar if own else contextlib.nullcontext():
            grid: GridValues | None = None
            outer: dict[str, Any] | None = None
            if chunks:
                # The workers start and build their solvers (a warm-up task each) while
                # the outer bound is built here, where the run uses one: the two fixed
                # costs overlap instead of adding up. With several workers each compiles
                # ahead first, skipping what another compiles, so a new problem's solvers
                # compile on every core (the answers are the same: see warm_up).
                with ThreadPoolExecutor(1) as pool:
                    pending = pool.submit(_outer_bound, exp, bar) if _needs_outer(exp) else None
                    warm = [Task(("warm", i), warm_up, (exp_data, jobs > 1))
                            for i in range(jobs)]  # fmt: skip
                    for _ in executor.run(warm):
                        pass  # a warm-up lost with its worker costs nothing: chunks retry
                    if pending is not None:
                        outer, clock["outer"] = pending.result()
                clock["warm_up_seconds"] = time.perf_counter() - t0
            if exp.solver.feasibility.grid and chunks:
                t_lattice = time.perf_counter()
                grid, failed_rows = _decide_grid(exp, exp_data, executor, bar, outer)
                clock["lattice_seconds"] = time.perf_counter() - t_lattice
                if failed_rows:
                    clock["grid_failed_rows"] = failed_rows
            clock["grid_seconds"] = time.perf_counter() - t0
            tasks = [
                Task(n, chunk_rows, (exp_data, variants, c, grid, outer)) for n, c in chunks.items()
            ]
            shown = own and not getattr(bar, "disable", False)
            if shown:  # until the first chunk: workers start, a new problem compiles
                bar.set_postfix_str("starting workers (a new problem's solvers compile once)")
            for key, result in executor.run(tasks):
                if shown:
                    bar.set_postfix_str("", refresh=False)
                    shown = False
                number = int(cast(int, key))
                indices = chunks[number]
                if isinstance(result, TaskFailed):
                    result = [_failed_tables(indices, result.reason)] * copies
                else:
                    result = arrow_tables(cast(tuple[ChunkRows, PlanRecord], result))
                if result[0].plan:
                    clock.setdefault("plans", []).append(result[0].plan)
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
    # The terminal ingredients do not depend on the reuse options: resolved once; so is
    # the solver setup (the manifest keeps the config as given, and the choice).
    resolved, terminal = preflight(exps[0])
    resolved, setup = resolve_solver(resolved)
    if setup is not None and progress and bar is None:
        print(setup, file=sys.stderr)
    problem = problem_record(resolved, terminal)
    terminal_seconds = time.perf_counter() - t0
    writers: list[RunWriter] = []
    metas: list[dict[str, Any]] = []
    for i, (exp, out) in enumerate(zip(exps, outs, strict=True)):
        meta = new_meta(exp.model_dump(mode="json"), command or [])
        meta["problem"] = problem
        if setup is not None:
            meta["setup"] = setup
        if len(exps) > 1:
            meta["shared_with"] = [str(o) for o in outs if o != out]
        try:
            writer = RunWriter(out, meta, force=force, resume=bool(resume and resume[i]))
        except BaseException:
            for w in writers:
                w.release()
            raise
        if writer.lock.note:
            print(writer.lock.note, file=sys.stderr)
        writers.append(writer)
        metas.append(writer.meta)
    exp = exps[0]
    chunks = chunk_indices(exp.sampling.n_samples, exp.parallel.chunk_size)
    done = set.intersection(*(w.done_chunks() for w in writers))
    for w in writers:
        for number, why in w.damaged:
            print(f"{w.path}: chunk {number}: {why}: computed again", file=sys.stderr)
    todo = {n: c for n, c in enumerate(chunks) if n not in done}
    phases: dict[str, Any] = {"terminal_seconds": terminal_seconds}
    if bar is not None:  # a sweep's bar: this point's finished chunks are done already
        bar.update(sum(len(chunks[n]) for n in done if n < len(chunks)) * len(exps))
    variants = None if len(exps) == 1 else [e.closed_loop.model_dump(mode="json") for e in exps]
    base = resolved
    if variants is not None:  # the worker's own closed loop is the first variant's
        base = resolved.model_copy(update={"closed_loop": exps[0].closed_loop})
    try:
        for number, results in iter_chunks(
            base, todo, progress=progress, timings=phases, bar=bar, variants=variants
        ):
            for writer, result in zip(writers, results, strict=True):
                writer.write_chunk(number, result.tables)
    except BaseException:  # interrupted or failed: the chunks stay, the locks go
        for writer in writers:
            writer.release()
        raise
    wall = time.perf_counter() - t0
    manifests = []
    for writer, meta in zip(writers, metas, strict=True):
        meta["wall_seconds"] = wall
        extra = dict(phases)
        if "grid_failed_rows" in extra:  # lattice rows lost with their workers
            meta["grid_failed_rows"] = extra.pop("grid_failed_rows")
        # Each kind of NLP and the solver(s) that answered it in this run's workers: the
        # plan as data, and its labels.
        plan = merged_record(extra.pop("plans", []))
        meta["plan"] = plan
        meta["solvers"] = {
            role: sorted({label_of_record(role, e) for e in entries})
            for role, entries in plan.items()
        }
        meta["phases"] = extra
        meta["chunks_resumed"] = len(done)
        manifests.append(writer.finalize(meta))
    return manifests
