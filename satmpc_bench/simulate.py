"""One closed loop from one initial state under one controller; pure, no I/O.

The loop runs until the state enters the terminal set T = {x : x'Px <= alpha}. Cost is
the sum of x'Qx + u'Ru over the applied steps k = 0..k_hat-1 (k_hat steps to reach T),
so a state already in T costs 0 and needs 0 NLPs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .ocp import OCPSolver, Problem, Solution
from .policies import Controller, reused_inputs

FloatArray = NDArray[np.float64]
Status = Literal["ok", "infeasible", "max_steps", "state_violation", "nonfinite"]
STATUSES: tuple[Status, ...] = ("ok", "infeasible", "max_steps", "state_violation", "nonfinite")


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
    solvers: list[str] = field(default_factory=list)  # which solver answered each NLP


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


def closed_loop(
    problem: Problem,
    solver: OCPSolver,
    x0: FloatArray,
    controller: Controller,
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
) -> Trajectory:
    """Simulate classic or saturation-reuse NMPC from ``x0``.

    ``first`` is the NLP at x0 when the caller already has it (sampling solved it to
    decide feasibility): both controllers share it, and it is counted as an NLP.
    ``disturbance`` has shape (max_steps, n); row k is added to f(x(k), u(k)).
    Applied inputs are clipped to the input box (IPOPT may overshoot a bound by ~1e-8).
    """
    n, m = problem.n, problem.m
    xs = [np.asarray(x0, dtype=float)]
    us: list[FloatArray] = []
    flags: list[bool] = []
    secs: list[float] = []
    iters: list[int] = []
    names: list[str] = []
    queue: list[FloatArray] = []
    cost = 0.0
    status: Status = "ok"
    detail = ""
    prev: Solution | None = None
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
            if queue:
                u = queue.pop(0)
                solved = False
                if warm_start and prev is not None:
                    # Keep the warm start aligned with the open-loop plan being applied.
                    prev = shifted_guess(problem, prev, x)
            else:
                if k == 0 and first is not None:
                    sol = first
                else:
                    guess = shifted_guess(problem, prev, x) if (warm_start and prev) else None
                    sol = solver.solve(x, guess)
                secs.append(sol.seconds)
                iters.append(sol.iterations)
                names.append(sol.solver)
                if not sol.success:
                    status = "infeasible"
                    detail = sol.status
                    break
                prev = sol
                u = sol.u[0]
                solved = True
                if controller == "reuse" and (reuse_rule == "every" or len(secs) == 1):
                    queue = list(
                        reused_inputs(
                            sol.u, problem.u_min, problem.u_max, sat_tol, min_run, max_reuse
                        )
                    )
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
        solvers=names,
    )
