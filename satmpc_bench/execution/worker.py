"""What a worker process runs: its solvers, one sample's rows, a chunk, a lattice row.

Workers receive plain data (the experiment as a dict and a list of sample indices),
build their CasADi solvers once per thread, in a worker-local cache, and send plain rows
back (column lists; :mod:`satmpc_bench.execution.runner` makes the tables). Every outcome, a
failed NLP included, comes back as rows; nothing a worker computes raises. This module
imports no pandas: a worker starts in about half the time.
"""

from __future__ import annotations

import json
import os
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from satmpc_bench.config.models import ClosedLoopConfig, Experiment
from satmpc_bench.config.problem import problem_of, resolve_solver
from satmpc_bench.core.policies import (
    Classic,
    NoOptions,
    Policy,
    Reuse,
    ReuseOptions,
    all_saturated,
    policy_class,
    saturation,
)
from satmpc_bench.core.problem import OCPSolver, Solution
from satmpc_bench.feasibility.decider import Decider
from satmpc_bench.feasibility.phase1 import Phase1
from satmpc_bench.feasibility.quick import SqpFeasibility
from satmpc_bench.feasibility.rescue import Rescue
from satmpc_bench.native.cache import NothingToCompileAheadError, build_rules, compile_ahead
from satmpc_bench.simulation.closed_loop import Trajectory, closed_loop
from satmpc_bench.simulation.compiled_loop import CompiledLoop
from satmpc_bench.simulation.sampling import (
    disturbance_rng,
    disturbance_sequence,
    draw_feasible,
    state_rng,
)
from satmpc_bench.solvers.fallback import FallbackSolver, with_retries
from satmpc_bench.solvers.ipopt import IpoptSolver
from satmpc_bench.solvers.nlp import BUILD_LOCK
from satmpc_bench.solvers.sqp import RtiSolver, SqpSolver
from satmpc_bench.storage.schema import column_names

Rows = dict[str, list[Any]]
# Per closed-loop variant: (samples, trajectories, steps) columns of one chunk.
ChunkRows = list[tuple[Rows, Rows, Rows]]
GridValues = list[list[bool | None]]


# Samples from which a run compiles its large generated solvers (above
# native.cache.SMALL_SOURCE: the 4-state systems' at N = 20, three solvers of 0.5-2.7 MB,
# 25-36 s of gcc -O1 in all, once per machine); shorter runs use CasADi's library solver
# (the same answers) unless the compiled ones are in the cache already, or the config
# says ``solver.sqp.compiled: always``. Where a compile pays within one run (measured,
# 200 samples each, library against compiled): quadruple tank 27 ms saved per sample
# against ~28 s of compiling (~1000 samples), van de Vusse 78 ms against ~36 s (~460),
# cart-pendulum 155 ms against ~30 s (~200). 500 is the middle of that: a first short
# run is not kept waiting, a study of the library's size (2000) pays it back.
LARGE_COMPILE_MIN_SAMPLES = 500


# Samples below which a run compiles what is missing without optimisation
# (native.cache.quick_builds; a fully optimised library in the cache is used all the
# same). -O3's longer compile pays back in solve time only over hundreds of samples;
# 100 keeps every study and every packaged config (200 samples and more) fully
# optimised, and makes the first try of a new model (a few samples) wait for -O0 only
# (docs/performance-log.md, "QUICK_COMPILE_MAX_SAMPLES").
QUICK_COMPILE_MAX_SAMPLES = 100


def compiles_quick(exp: Experiment) -> bool:
    """Does a run of ``exp`` compile its missing libraries without optimisation? Not
    where the config asks for compiled solvers ``always`` (the bench's warm-up does, so
    that what it times is fully optimised)."""
    sqp = exp.solver.sqp
    return sqp.compiled == "auto" and exp.sampling.n_samples < QUICK_COMPILE_MAX_SAMPLES


def compiles_large(exp: Experiment) -> bool:
    """Does a run of ``exp`` compile its large generated solvers (see above)?"""
    sqp = exp.solver.sqp
    if sqp.compiled == "off":
        return False
    return sqp.compiled == "always" or exp.sampling.n_samples >= LARGE_COMPILE_MIN_SAMPLES


class Worker:
    """Everything a worker process builds once: the problem and its solvers."""

    def __init__(self, exp: Experiment) -> None:
        exp = resolve_solver(exp)[0]  # the driver resolved it already; a test may not have
        self._rules = (compiles_large(exp), compiles_quick(exp))
        with build_rules(self._rules):
            self._build(exp)

    def _build(self, exp: Experiment) -> None:
        self.exp = exp
        self.problem = problem_of(exp)
        s = exp.solver
        compiled = s.sqp.compiled != "off"
        # The fast setup's IPOPT evaluates the NLP's functions as compiled C (the same
        # iterates, bit for bit); the baseline's stays CasADi's plain IPOPT.
        fast_ipopt = compiled and s.preset != "baseline"
        self.reference: OCPSolver = IpoptSolver(
            self.problem, tol=s.reference.tol, max_iter=s.reference.max_iter, compiled=fast_ipopt
        )
        f = s.feasibility
        # One phase-1 problem serves the feasibility decision and the retries before
        # "infeasible" (the same computation: both setups reach the same verdict).
        phase1_any = (
            Phase1(self.problem, compiled=compiled, compiled_ipopt=fast_ipopt)
            if s.reference.retry or f.confirm == "phase1"
            else None
        )
        self.rescue: Rescue | None = None
        if s.reference.retry and phase1_any is not None:
            self.rescue = Rescue(self.problem, self.reference, phase1_any)
        # One SQP solver serves the first and the closed-loop NLPs (same NLP, same options).
        sqp = (
            SqpSolver(self.problem, tol=s.sqp.tol, max_iter=s.sqp.max_iter, compiled=compiled)
            if "sqp" in (s.first, s.closed_loop)
            else None
        )
        self.closed_loop_solver: OCPSolver = self.reference
        # The closed loop in C around the compiled solver, for the policies it can run.
        self.fast_loop: CompiledLoop | None = None
        cl_sqp = sqp  # the closed loop's SQP (the stage-wise one where it builds)
        stage_wise = s.sqp.riccati == "auto" and compiled  # (closed loop, first NLP)
        if sqp is not None and s.closed_loop == "sqp":
            cl_sqp = sqp  # narrowed: not None here
            if stage_wise:
                # The stage-wise SQP with its active-set QPs, the fastest warm solve
                # wherever measured (docs/performance.md): ~2x the condensed solver on
                # the paper's system at N = 6 and 12, ~2.5x compiled multiple shooting on
                # the 4-state systems, where no condensed solver is built.
                cl_sqp = sqp.riccati(tol=s.sqp.tol, max_iter=s.sqp.max_iter)
            if s.sqp.condensed == "auto" and not cl_sqp.is_riccati:
                cl_sqp = sqp.condensed(tol=s.sqp.tol, max_iter=s.sqp.max_iter)
            self.closed_loop_solver = FallbackSolver(cl_sqp, self.reference, rescue=self.rescue)
            if cl_sqp.generated is not None:
                self.fast_loop = CompiledLoop.build(
                    self.problem, cl_sqp.generated, *cl_sqp.tolerances, self.reference
                )
                if self.fast_loop is not None:
                    self.fast_loop.rescue = self.rescue
                    self.fast_loop.stall_check = cl_sqp.stall_check
                    self.fast_loop.restart = cl_sqp
                    # A failed Riccati solve goes to multiple shooting from the same start,
                    # as RiccatiSqp's own call does on the Python path.
                    self.fast_loop.second = sqp if cl_sqp.is_riccati else None
        self.warm_start = s.warm_start or s.closed_loop == "sqp"
        quick = (
            SqpFeasibility(
                self.problem,
                max_iter=f.max_iter,
                tol=f.tol,
                compiled=compiled,
                # (its verdicts but "feasible" are then confirmed by the phase-1 problem)
                stage_wise=s.sqp.riccati == "auto" and f.confirm == "phase1" and not f.grid,
            )
            if f.method == "sqp"
            else None
        )
        phase1 = phase1_any if quick is not None and f.confirm == "phase1" else None
        # The reference's first NLP (``first: ipopt``) brings its retries, as the
        # baseline's verdict does: a state it fails on is not rejected before them.
        self.first_solver: OCPSolver = with_retries(self.reference, self.rescue)
        first_sqp = sqp
        if sqp is not None and s.first == "sqp":
            # The stage-wise SQP from the certificate too (multiple shooting from the
            # same start where it does not converge: RiccatiSqp's own call). Measured on
            # 175 / 200 certified states of the quadruple tank / van de Vusse: converged
            # at 164 / 195, to multiple shooting's answer (w within 4e-10 relative), in
            # 0.27 / 0.29 ms against 1.45 / 1.78 ms.
            fast = sqp.riccati(tol=s.sqp.tol, max_iter=s.sqp.max_iter) if stage_wise else sqp
            first_sqp = fast
            # The first NLP classifies the sample: where SQP and IPOPT could classify a
            # weakly active bound differently, the reference decides.
            self.first_solver = FallbackSolver(
                fast,
                self.reference,
                weak_bounds_of=(self.problem, exp.saturation.tol),
                rescue=self.rescue,
            )
        self.decide = Decider(
            self.problem,
            self.reference,
            self.first_solver,
            quick,
            phase1,
            s.first == "sqp",
            rescue=self.rescue,
        )

        def path(kind: str, fast: SqpSolver | SqpFeasibility | None) -> str:
            if kind == "ipopt" or fast is None:
                return "ipopt"
            if isinstance(fast, SqpSolver) and fast.is_condensed:
                return "sqp, condensed + DAQP first (compiled C)"
            if isinstance(fast, SqpSolver) and fast.is_riccati:
                return "sqp, stage-wise QPs (active set, else interior point; Riccati; compiled C)"
            if isinstance(fast, SqpFeasibility) and fast.condensed:
                return "sqp, condensed QPs by DAQP (compiled C)"
            if isinstance(fast, SqpFeasibility) and fast.stage_wise:
                return "sqp, convex Hessian, stage-wise QPs (Riccati; compiled C)"
            return "sqp (compiled C)" if fast.compiled else "sqp (CasADi library)"

        # Recorded in the manifest: the compiled path is chosen per machine and problem.
        compiled_reference = isinstance(self.reference, IpoptSolver) and self.reference.compiled
        self.solvers = {
            "reference": "ipopt, NLP functions in compiled C" if compiled_reference else "ipopt",
            "feasibility": path(f.method, quick),
            "first": path(s.first, first_sqp),
            "closed_loop": path(s.closed_loop, cl_sqp),
        }
        if phase1_any is not None:  # the decision's phase-1 solve (the retries': IPOPT)
            self.solvers["phase1"] = phase1.description if phase1 is not None else "ipopt"
        self.classic: Policy = Classic(NoOptions(), exp.horizon, "classic")
        self.rti_solver: OCPSolver | None = None  # built when a policy needs it
        self._policies: dict[str, list[tuple[str, str, Policy]]] = {}

    def prepare(self) -> None:
        """Compute now what this machine computes once per problem on first use (checks
        remembered in storage.memo), for a bench's untimed warm-up."""
        if self.decide.phase1 is not None:
            self.decide.phase1.prepare()

    def use_outer(self, data: dict[str, Any] | None) -> None:
        """The proven outer bound of F (plain data): the fast setup's draws outside it
        are infeasible without a solve, and no NLP at a state outside it is retried."""
        self.decide.use_outer(data)
        if self.rescue is not None:
            self.rescue.outer = self.decide.outer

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
        rng_x = state_rng(exp.sampling.seed, index)
        draw = draw_feasible(
            rng_x, pb.box_min, pb.box_max, self.decide, exp.sampling.max_draws, self.decide.screen
        )
        out: list[tuple[Rows, Rows, Rows]] = [_empty_rows() for _ in loops]
        if draw.x0 is None or draw.solution is None:
            row = _sample_row(index, "no_feasible_draw", None, None, draw, pb.horizon)
            for srow, _, _ in out:
                append_row(srow, row)
            return out
        first = draw.solution
        sat = saturation(first.u, pb.u_min, pb.u_max, exp.saturation.tol)
        row = _sample_row(index, "ok", draw.x0, first, draw, pb.horizon, sat.bound, sat.run)
        for srow, _, _ in out:
            append_row(srow, row)
        scenarios: list[tuple[str, np.ndarray | None]] = [("nominal", None)]
        d = exp.disturbance
        if d.enabled and (d.samples == "all" or all_saturated(sat.bound)):
            rng_w = disturbance_rng(exp.sampling.seed, index)
            w = disturbance_sequence(rng_w, np.array(d.bound), exp.closed_loop.max_steps)
            scenarios.append(("disturbed", w))
        per_loop = [self.policies(cl) for cl in loops]
        for scenario, dist in scenarios:
            classic = self._loop(draw.x0, self.classic, dist, first, exp.closed_loop)
            classic_rows = _step_rows(index, "classic", scenario, classic)
            # A policy that does not depend on the reuse options runs once for all variants.
            shared: dict[str, Trajectory] = {}
            for cl, policies, (_, trows, steps) in zip(loops, per_loop, out, strict=True):
                append_row(trows, _trajectory_row(index, "classic", scenario, classic, False))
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
                    append_row(trows, _trajectory_row(index, label, scenario, t, copied))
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
        with build_rules(self._rules):
            return RtiSolver(self.problem, tol=s.sqp.tol, compiled=s.sqp.compiled != "off")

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
        common: dict[str, Any] = {
            "sat_tol": self.exp.saturation.tol,
            "max_steps": cl.max_steps,
            "state_tol": cl.state_tol,
            "disturbance": w,
        }
        loop = self.fast_loop  # the C loop: its policies, warm-started, from a solved first NLP
        if loop is not None and loop.supports(policy) and self.warm_start and first.success:
            return loop.run(x0, policy, first, **common)
        return closed_loop(
            self.problem,
            self.rti_solver if rti and self.rti_solver is not None else self.closed_loop_solver,
            x0,
            policy,
            **common,
            first=first,
            warm_start=self.warm_start or rti,
            converged=self.closed_loop_solver,
            rescue=self.rescue,
        )


SAMPLE_COLUMNS = column_names("samples")
TRAJECTORY_COLUMNS = column_names("trajectories")
STEP_COLUMNS = column_names("steps")


def _empty_rows() -> tuple[Rows, Rows, Rows]:
    """Empty (samples, trajectories, steps) columns."""
    return (
        {k: [] for k in SAMPLE_COLUMNS},
        {k: [] for k in TRAJECTORY_COLUMNS},
        {k: [] for k in STEP_COLUMNS},
    )


def append_row(rows: Rows, row: dict[str, Any]) -> None:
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
        # Null where the solver keeps no count (compiled generated code: -1), not a number.
        "first_iterations": None if first is None or first.iterations < 0 else first.iterations,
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
        # The sum where every NLP's count is known; null where one of them is not.
        "iterations": None if (t.iterations < 0).any() else int(t.iterations.sum()),
        "n_fallback": int(t.fallbacks.sum()),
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


def _worker_for(exp_data: dict[str, Any]) -> Worker:
    key = json.dumps(exp_data, sort_keys=True)
    cached: tuple[str, Worker] | None = getattr(_LOCAL, "worker", None)
    if cached is not None and cached[0] == key:
        return cached[1]
    _LOCAL.worker = None  # at most one experiment's solvers per thread
    with BUILD_LOCK:  # (solvers.nlp: one build at a time per process)
        worker = Worker(Experiment.model_validate(exp_data))
    _LOCAL.worker = (key, worker)
    return worker


def chunk_rows(
    exp_data: dict[str, Any],
    variants: Sequence[dict[str, Any]] | None,
    indices: Sequence[int],
    grid: GridValues | None = None,
    outer: dict[str, Any] | None = None,
) -> tuple[ChunkRows, dict[str, str]]:
    """A chunk once per closed-loop variant (plain dicts), sharing samples and classic
    loops: its rows per variant, and which solver ran each kind of NLP."""
    worker = _worker_for(exp_data)
    worker.decide.use_grid(grid)
    worker.use_outer(outer)
    loops = None if variants is None else [ClosedLoopConfig.model_validate(v) for v in variants]
    n = 1 if loops is None else len(loops)
    acc = [_empty_rows() for _ in range(n)]
    for i in indices:
        for (s, t, st), (a, b, c) in zip(acc, worker.run_sample(int(i), loops), strict=True):
            _extend(s, a)
            _extend(t, b)
            _extend(st, c)
    return acc, dict(worker.solvers)


def warm_up(exp_data: dict[str, Any], ahead: bool = False) -> None:
    """Build this worker's solvers now (a task sent while the driver prepares the run).

    ``ahead`` (every worker of a run with several): first a throwaway build that
    compiles the generated solvers no other worker is compiling (native.cache.
    compile_ahead), so that a new problem's compiles run on all cores instead of one
    after the other; then the worker's own build, which waits for and loads every
    library as any build does."""
    if ahead:
        try:
            with BUILD_LOCK, compile_ahead():
                Worker(Experiment.model_validate(exp_data))
        except NothingToCompileAheadError:
            pass  # compiled already: the worker's own build only loads
    _worker_for(exp_data)


def grid_row(
    exp_data: dict[str, Any],
    row: int,
    points: list[list[float]],
    outer: dict[str, Any] | None = None,
    ruled_out: list[bool] | None = None,
) -> list[bool]:
    """The quick feasibility test at one row of lattice points (a task of the grid phase);
    ``ruled_out``: the points the reachability bound rules out, where the driver has it."""
    _maybe_die(row, "grid")
    worker = _worker_for(exp_data)
    worker.use_outer(outer)
    return worker.decide.lattice_row(points, ruled_out)
