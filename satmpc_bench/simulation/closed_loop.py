"""One closed loop from one initial state under one controller; pure, no I/O.

The loop runs until the state enters the terminal set T = {x : x'Px <= alpha}. Cost is
the sum of x'Qx + u'Ru over the applied steps k = 0..k_hat-1 (k_hat steps to reach T),
so a state already in T costs 0 and needs 0 NLPs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.policies import (
    BUILTIN,
    Classic,
    Controller,
    NoOptions,
    Policy,
    Reuse,
    ReuseOptions,
    SolveInfo,
)
from satmpc_bench.core.problem import OCPSolver, Problem, Solution
from satmpc_bench.solvers.fallback import RescueFn, answer_failed

Status = Literal["ok", "infeasible", "max_steps", "state_violation", "nonfinite", "policy_error"]
STATUSES: tuple[Status, ...] = (
    "ok", "infeasible", "max_steps", "state_violation", "nonfinite", "policy_error"
)  # fmt: skip


@dataclass
class Trajectory:
    """A closed-loop result. Arrays are per applied step k = 0..n_steps-1."""

    status: Status
    n_nlp: int
    cost: float
    n_steps: int
    x: FloatArray  # (n_steps + 1, n): every visited state, the final one included
    u: FloatArray  # (n_steps, m): applied inputs
    nlp: NDArray[np.bool_]  # (n_steps,): an NLP was solved at step k
    solve_seconds: FloatArray  # (n_nlp,): wall time of each NLP, a failed last one included
    iterations: NDArray[np.int64]  # (n_nlp,)
    detail: str = ""  # the failing solver status for "infeasible"
    # (NLP number from 1, the start that answered) of each NLP a retry answered
    # (feasibility.rescue): the trajectories' retried_nlps and retried_from columns
    retried: tuple[tuple[int, str], ...] = ()
    solvers: list[str] = field(default_factory=list)  # which solver answered each NLP
    # (n_nlp,): the NLP was answered by the reference after the fast solver failed
    fallbacks: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    # RTI only: |u_rti(0) - u*(0)|_inf at each step where both were solved.
    u_gaps: FloatArray = field(default_factory=lambda: np.zeros(0))


def shifted_guess(problem: Problem, sol: Solution, x_next: FloatArray) -> Solution:
    """Warm start for the next step: drop u(0), repeat the last input, restart at x_next;
    the multipliers shifted alike when the solver returned them.

    Done on the decision vector [u(0), x(1), ..., u(N-1), x(N)]; x_next is the NLP's
    parameter, not part of it.
    """
    layout = problem.layout
    old = sol.w if sol.w is not None else layout.join(sol.u, sol.x)
    w = layout.shift(old, problem.step)
    u, x = layout.split(w, x_next)
    lam_w = lam_g = None
    if sol.lam_w is not None and sol.lam_g is not None:  # shifted multipliers too (SQP)
        lam_w, lam_g = layout.shift_duals(sol.lam_w, sol.lam_g)
    return Solution(u, x, True, "guess", 0, 0.0, "shift", w=w, lam_w=lam_w, lam_g=lam_g)


def _as_policy(
    controller: Controller | Policy,
    reuse_rule: Literal["first", "every"],
    min_run: int,
    max_reuse: int | None,
    horizon: int,
) -> Policy:
    """A policy object for the string shorthands "classic" and "reuse"."""
    if isinstance(controller, Policy):
        return controller
    if controller == "classic":
        return Classic(NoOptions(), horizon)
    opts = ReuseOptions(reuse_rule=reuse_rule, min_run=min_run, max_reuse=max_reuse)
    return Reuse(opts, horizon)


def _checked_plan(policy: Policy, info: SolveInfo, horizon: int, trusted: bool) -> int | str:
    """The policy's plan, or (for a plugin) the reason it is not a valid one."""
    try:
        p = policy.plan(info)
    except Exception as err:
        if trusted:
            raise  # a built-in policy's bug keeps its traceback
        return f"plan() raised {type(err).__name__}: {err}"
    if isinstance(p, bool) or not isinstance(p, int | np.integer) or not 1 <= p <= horizon:
        return f"plan() returned {p!r}, not an integer in 1..{horizon}"
    return int(p)


def _checked_keep(
    policy: Policy, j: int, x: FloatArray, info: SolveInfo, trusted: bool
) -> bool | str:
    try:
        keep = policy.keep(j, x, info)
    except Exception as err:
        if trusted:
            raise
        return f"keep() raised {type(err).__name__}: {err}"
    if not isinstance(keep, bool | np.bool_):
        return f"keep() returned {keep!r}, not a bool"
    return bool(keep)


def closed_loop(
    problem: Problem,
    solver: OCPSolver,
    x0: FloatArray,
    controller: Controller | Policy,
    *,
    reuse_rule: Literal["first", "every"] = "first",
    min_run: int = 2,
    max_reuse: int | None = None,
    sat_tol: float = 1e-6,
    max_steps: int = 200,
    state_tol: float = 1e-6,
    disturbance: FloatArray | None = None,
    first: Solution | None = None,
    warm_start: bool = False,
    converged: OCPSolver | None = None,
    rescue: RescueFn | None = None,
) -> Trajectory:
    """Simulate one policy's closed loop from ``x0`` (``"classic"`` / ``"reuse"``: the
    paper's two, with the reuse options given here).

    ``first`` is the NLP at x0 when the caller already has it (sampling solved it to
    decide feasibility): every policy shares it, and it is counted as an NLP.
    ``disturbance`` has shape (max_steps, n); row k is added to f(x(k), u(k)).
    Applied inputs are clipped to the input box (IPOPT may overshoot a bound by ~1e-8).

    A policy with ``solver == "rti"`` gets ``solver`` as its one-iteration solver and
    ``converged`` as the converged one: its fallback where an iteration is not finite,
    and (with the ``suboptimality`` option) solved beside it at every step, untimed and
    uncounted, for the gap between the applied and the converged u(0).

    ``rescue`` retries a failed NLP from other starts (the shifted previous plan first)
    before the trajectory ends ``infeasible`` (see :mod:`satmpc_bench.feasibility.rescue`).
    """
    n, m, N = problem.n, problem.m, problem.horizon
    policy = _as_policy(controller, reuse_rule, min_run, max_reuse, N)
    trusted = type(policy) in BUILTIN.values()
    policy.reset()
    classic = type(policy) is Classic
    watches = policy.watches_state
    rti = policy.solver == "rti"
    gaps: list[float] = []
    check = converged if rti and getattr(policy.options, "suboptimality", False) else None
    xs = [np.asarray(x0, dtype=float)]
    us: list[FloatArray] = []
    flags: list[bool] = []
    secs: list[float] = []
    iters: list[int] = []
    names: list[str] = []
    fell: list[bool] = []
    cost = 0.0
    status: Status = "ok"
    detail = ""
    retried: list[tuple[int, str]] = []  # (NLP number, start) of NLPs a retry answered
    prev: Solution | None = None
    plan_u: FloatArray | None = None  # the inputs of the current plan
    plan_len = 0  # how many of them may be applied
    j = 0  # the next one to apply
    info: SolveInfo | None = None
    x = xs[0]
    k = 0
    # Plain floats on the hot path: NumPy reductions on 2-vectors cost more than the math.
    lo = (problem.x_min - state_tol).tolist()
    hi = (problem.x_max + state_tol).tolist()
    u_lo, u_hi = problem.u_min, problem.u_max
    # A model may overflow: that is a status (nonfinite), not a warning per step.
    with np.errstate(over="ignore", invalid="ignore"):
        while True:
            xl = x.tolist()
            if any(v < a or v > b for v, a, b in zip(xl, lo, hi, strict=True)):
                status = "state_violation"
                break
            if not all(math.isfinite(v) for v in xl):  # a model that overflowed or hit NaN
                status = "nonfinite"
                detail = detail or "the simulated state is not finite"
                break
            if problem.in_terminal_set(x):
                break
            if k >= max_steps:
                status = "max_steps"
                break
            go_on = j < plan_len
            if go_on and watches:
                assert info is not None
                verdict = _checked_keep(policy, j, x, info, trusted)
                if isinstance(verdict, str):
                    status, detail = "policy_error", f"policy {policy.label!r}: {verdict}"
                    break
                go_on = verdict
            if go_on:
                assert plan_u is not None
                u = plan_u[j]
                j += 1
                solved = False
                if (warm_start or rescue is not None) and prev is not None:
                    # Keep the warm start (and a rescue's start) aligned with the open-loop
                    # plan being applied.
                    prev = shifted_guess(problem, prev, x)
            else:
                if k == 0 and first is not None:
                    sol = first
                else:
                    guess = shifted_guess(problem, prev, x) if (warm_start and prev) else None
                    sol = solver.solve(x, guess)
                    if rti:
                        sol = _rti_answer(sol, x, guess, converged, check, gaps)
                    if not sol.success and rescue is not None and not sol.rescued:
                        plan = guess or (shifted_guess(problem, prev, x) if prev else None)
                        sol = answer_failed(x, sol, reference=None, rescue=rescue,
                                            starts=[("shifted plan", plan)])  # fmt: skip
                if sol.retried_from is not None and sol is not first:  # first: samples
                    retried.append((len(secs) + 1, sol.retried_from))
                secs.append(sol.seconds)
                iters.append(sol.iterations)
                names.append(sol.solver)
                fell.append(sol.fallback)
                if not sol.success:
                    status = "infeasible"
                    detail = sol.status
                    break
                prev = sol
                u = sol.u[0]
                solved = True
                plan_u, j, plan_len = sol.u, 1, 1
                if not classic:
                    info = SolveInfo(k, x, sol.u, sol.x, len(secs), sol.status, sol.solver,
                                     u_lo, u_hi, sat_tol, tuple(xs))  # fmt: skip
                    planned = _checked_plan(policy, info, N, trusted)
                    if isinstance(planned, str):
                        status, detail = "policy_error", f"policy {policy.label!r}: {planned}"
                        break
                    plan_len = planned
            u = np.minimum(np.maximum(u, u_lo), u_hi)
            cost += problem.stage_cost(x, u)
            try:
                x = problem.step(x, u)
            except (OverflowError, ValueError, ZeroDivisionError) as err:  # math domain errors
                x = np.full(n, np.nan)
                detail = f"the model raised {type(err).__name__}: {err}"
            if disturbance is not None:
                x = x + disturbance[k]
            xs.append(x)
            us.append(u)
            flags.append(solved)
            k += 1
    return Trajectory(
        status=status,
        n_nlp=len(secs),
        cost=cost,
        n_steps=k,
        x=np.array(xs).reshape(-1, n),
        u=np.array(us).reshape(-1, m),
        nlp=np.array(flags, dtype=bool),
        solve_seconds=np.array(secs, dtype=float),
        iterations=np.array(iters, dtype=np.int64),
        detail=detail,
        retried=tuple(retried),
        solvers=names,
        fallbacks=np.array(fell, dtype=bool),
        u_gaps=np.array(gaps, dtype=float),
    )


def _rti_answer(
    sol: Solution,
    x: FloatArray,
    guess: Solution | None,
    converged: OCPSolver | None,
    check: OCPSolver | None,
    gaps: list[float],
) -> Solution:
    """The real-time iteration's answer at ``x``: its own iterate when finite, else the
    converged solve (a fallback, its time added); the gap to the converged u(0) noted."""
    ref = check.solve(x, guess) if check is not None else None
    if sol.success:
        if ref is not None and ref.success:
            gaps.append(float(np.abs(sol.u[0] - ref.u[0]).max()))
        return sol
    if converged is None:
        return sol
    if ref is None:
        ref = converged.solve(x, guess)
    return replace(ref, seconds=ref.seconds + sol.seconds, fallback=True)
