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
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from satmpc_bench.config.models import ClosedLoopConfig, Experiment
from satmpc_bench.config.problem import problem_of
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
from satmpc_bench.execution.plan import (
    Capabilities,
    Fallback,
    Method,
    PlanRecord,
    Role,
    SolverPlan,
    plan_solvers,
    resolve_solver,
)
from satmpc_bench.feasibility.decider import Decider
from satmpc_bench.feasibility.phase1 import Phase1
from satmpc_bench.feasibility.quick import SqpFeasibility
from satmpc_bench.feasibility.rescue import Rescue
from satmpc_bench.native.cache import NothingToCompileAheadError, build_rules, compile_ahead
from satmpc_bench.simulation.closed_loop import Trajectory, closed_loop
from satmpc_bench.simulation.compiled_loop import CompiledLoop, Handback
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
# half a minute of gcc in all, once per machine); shorter runs use CasADi's library
# solver (the same answers) unless the compiled ones are in the cache already, or the
# config says ``solver.sqp.compiled: always``. A compile pays within one run from about
# 1000 samples on the quadruple tank, 460 on van de Vusse and 200 on the cart-pendulum
# (docs/performance-log.md, "LARGE_COMPILE_MIN_SAMPLES"). 500 is the middle of that: a
# first short run is not kept waiting, a study of the library's size (2000) pays it back.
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
        """Build what the solver plan says (execution.plan), role by role, and record
        what was built (``self.plan``, the manifest's ``plan``; ``self.solvers``, its
        labels): a candidate that does not build leaves the next one.

        One function of about 130 lines on purpose: each role takes a few lines, and
        each uses what the roles before it built (the reference, the retries, the SQP
        solver and its stage-wise view, the closed loop's solver for the C loop), in the
        plan's order; split into a function per role, each would take and return most
        of the others'."""
        self.exp = exp
        self.problem = pb = problem_of(exp)
        s, f = exp.solver, exp.solver.feasibility
        plan = plan_solvers(exp, Capabilities.detect(exp))
        compiled = s.sqp.compiled != "off"
        ref_plan = plan[Role.REFERENCE]
        self.reference: OCPSolver = IpoptSolver(
            pb, tol=s.reference.tol, max_iter=s.reference.max_iter, compiled=ref_plan.compiled
        )
        plan = plan.realised(Role.REFERENCE, Method.IPOPT, self.reference.compiled)
        first_by: dict[Method, Literal["sqp", "fatrop", "ipopt"]] = {
            Method.PHASE1_SQP: "sqp",
            Method.PHASE1_FATROP: "fatrop",
        }
        phase1_any = None
        if plan.phase1_object:
            phase1_any = Phase1(
                pb,
                compiled=compiled,
                compiled_ipopt=ref_plan.compiled,
                first=first_by.get(plan.phase1_method, "ipopt"),
            )
        self.rescue: Rescue | None = None
        if s.reference.retry and phase1_any is not None:
            self.rescue = Rescue(pb, self.reference, phase1_any)
        # One SQP solver serves the first and the closed-loop NLPs (same NLP, same options).
        sqp_roles = [r for r in (Role.FIRST, Role.CLOSED_LOOP)
                     if plan[r].method is not Method.REFERENCE]  # fmt: skip
        sqp = (
            SqpSolver(pb, tol=s.sqp.tol, max_iter=s.sqp.max_iter, compiled=compiled)
            if sqp_roles
            else None
        )
        # -- the closed loop: the first candidate that builds, and the C loop around it
        tm = (s.sqp.tol, s.sqp.max_iter)
        self.closed_loop_solver: OCPSolver = self.reference
        self.fast_loop: CompiledLoop | None = None
        if sqp is not None and Role.CLOSED_LOOP in sqp_roles:
            cl_sqp = self._first_built(sqp, plan[Role.CLOSED_LOOP].candidates, *tm)
            plan = plan.realised(Role.CLOSED_LOOP, _method_of(cl_sqp), cl_sqp.compiled)
            self.closed_loop_solver = FallbackSolver(cl_sqp, self.reference, rescue=self.rescue)
            if plan.compiled_loop and cl_sqp.generated is not None:
                handback = Handback(
                    stall_check=cl_sqp.stall_check,
                    restart=cl_sqp,
                    # A failed Riccati solve goes to multiple shooting from the same
                    # start, as RiccatiSqp's own call does on the Python path.
                    second=sqp if cl_sqp.is_riccati else None,
                    rescue=self.rescue,
                )
                self.fast_loop = CompiledLoop.build(
                    pb, cl_sqp.generated, *cl_sqp.tolerances, self.reference, handback
                )
        plan = replace(plan, compiled_loop=self.fast_loop is not None)
        self.warm_start = plan.warm_start
        # -- the quick feasibility test and the decision's phase-1 problem
        quick: SqpFeasibility | None = None
        q_plan = plan[Role.FEASIBILITY]
        if q_plan.method is not Method.REFERENCE:
            quick = SqpFeasibility(
                pb, max_iter=f.max_iter, tol=f.tol, compiled=compiled,
                condensed=Method.QUICK_CONDENSED in q_plan.candidates,
                stage_wise=Method.QUICK_STAGEWISE in q_plan.candidates,
            )  # fmt: skip
            got = (
                Method.QUICK_CONDENSED if quick.condensed
                else Method.QUICK_STAGEWISE if quick.stage_wise
                else Method.SQP
            )  # fmt: skip
            plan = plan.realised(Role.FEASIBILITY, got, quick.compiled)
        decision_phase1 = plan.get(Role.PHASE1) is not None and Fallback.PHASE1 in q_plan.fallback
        phase1 = phase1_any if quick is not None and decision_phase1 else None
        self._phase1_of_plan = phase1
        # -- the first NLP: the reference with its retries (``first: ipopt``), as the
        # baseline's verdict is (a state it fails on is not rejected before them), or
        # the SQP from the certificate with the reference behind it
        self.first_solver: OCPSolver = with_retries(self.reference, self.rescue)
        fast_first: SqpSolver | None = None
        if sqp is not None and Role.FIRST in sqp_roles:
            # Multiple shooting from the same start where the stage-wise SQP does not
            # converge: RiccatiSqp's own call. Measured on 175 / 200 certified states of
            # the quadruple tank / van de Vusse: converged at 164 / 195, to multiple
            # shooting's answer (w within 4e-10 relative), in a fifth of its time
            # (docs/performance-log.md, "the first NLP, stage-wise").
            fast = fast_first = self._first_built(sqp, plan[Role.FIRST].candidates, *tm)
            plan = plan.realised(Role.FIRST, _method_of(fast), fast.compiled)
            # The first NLP classifies the sample: where SQP and IPOPT could classify a
            # weakly active bound differently, the reference decides.
            self.first_solver = FallbackSolver(
                fast,
                self.reference,
                weak_bounds_of=(pb, exp.saturation.tol),
                rescue=self.rescue,
            )
        attempt = None
        if fast_first is not None and Fallback.FIRST in q_plan.fallback:
            attempt = fast_first.attempt
        self.decide = Decider(
            pb,
            self.reference,
            self.first_solver,
            quick,
            phase1,
            Role.FIRST in sqp_roles,
            rescue=self.rescue,
            attempt=attempt,
        )
        self.classic: Policy = Classic(NoOptions(), exp.horizon, "classic")
        self.rti_solver: OCPSolver | None = None
        if plan.get(Role.RTI) is not None:
            rti = RtiSolver(pb, tol=s.sqp.tol, compiled=compiled)
            plan = plan.realised(Role.RTI, Method.RTI, rti.compiled)
            self.rti_solver = rti
        self._built_plan = plan
        self._policies: dict[str, list[tuple[str, str, Policy]]] = {}

    @staticmethod
    def _first_built(
        sqp: SqpSolver, candidates: Sequence[Method], tol: float, max_iter: int
    ) -> SqpSolver:
        """The first of the plan's candidates that builds (the plain SQP always does)."""
        for method in candidates:
            if method is Method.SQP_STAGEWISE:
                got = sqp.riccati(tol=tol, max_iter=max_iter)
                if got.is_riccati:
                    return got
            elif method is Method.SQP_CONDENSED:
                got = sqp.condensed(tol=tol, max_iter=max_iter)
                if got.is_condensed:
                    return got
        return sqp

    @property
    def plan(self) -> SolverPlan:
        """The solver plan as built (the phase-1 SQP is built when a draw first needs
        it: until then it is named as planned; built and failed, IPOPT)."""
        plan = self._built_plan
        phase1 = self._phase1_of_plan
        if phase1 is not None and plan.get(Role.PHASE1) is not None:
            got = {"sqp": Method.PHASE1_SQP, "fatrop": Method.PHASE1_FATROP}.get(
                phase1.first, Method.IPOPT
            )
            plan = plan.realised(Role.PHASE1, got, got is Method.PHASE1_SQP)
        return plan

    @property
    def solvers(self) -> dict[str, str]:
        """Which solver answers each kind of NLP, as labels (rendered from the plan)."""
        return self.plan.labels()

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
        row = _sample_row(index, "ok", draw.x0, first, draw, pb.horizon, sat.bounds, sat.run)
        for srow, _, _ in out:
            append_row(srow, row)
        scenarios: list[tuple[str, np.ndarray | None]] = [("nominal", None)]
        d = exp.disturbance
        if d.enabled and (d.samples == "all" or all_saturated(sat.bounds)):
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
                got.append((c.label, c.model_dump_json(), policy))
            self._policies[vkey] = got
        return got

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
    bounds: Sequence[str] | None = None,
    run: int = 0,
) -> dict[str, Any]:
    return {
        "sample_id": index,
        "status": status,
        "detail": "",
        "x0": None if x0 is None else x0.tolist(),
        # The class, one entry per input; null where the sample has no first NLP.
        "bound": None if bounds is None else list(bounds),
        "sat_run": run,
        "n_draws": draw.n_draws,
        "decide_seconds": draw.decide_seconds,
        "decision_routes": [str(r) for r in draw.routes],
        "decision_seconds": list(draw.route_seconds),
        "u_pred": None if first is None else first.u.ravel().tolist(),
        "first_status": None if first is None else first.status,
        # The start a retry answered the first NLP from (feasibility.rescue), else null.
        "first_retried_from": None if first is None else first.retried_from,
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
        # Each NLP a retry answered (feasibility.rescue): its number and the start.
        "retried_nlps": [nlp for nlp, _ in t.retried],
        "retried_from": [start for _, start in t.retried],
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
) -> tuple[ChunkRows, PlanRecord]:
    """A chunk once per closed-loop variant (plain dicts), sharing samples and classic
    loops: its rows per variant, and the worker's solver plan as built (plain data)."""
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
    return acc, worker.plan.record()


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


def _method_of(sqp: SqpSolver) -> Method:
    """Which of the plan's SQP methods ``sqp`` is, as built."""
    if sqp.is_riccati:
        return Method.SQP_STAGEWISE
    return Method.SQP_CONDENSED if sqp.is_condensed else Method.SQP
