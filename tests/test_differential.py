"""Differential tests of the hand-written C solvers on generated OCPs.

Hypothesis writes small nonlinear systems (2-3 states, 1-2 inputs, N = 4..10, random
dynamics, weights and bounds, some of them tight: weakly active and degenerate input
bounds are common), and each is solved by our C and by an independent solver:

- the Riccati SQP (``solvers/riccati_sqp.c``, without its self-check) against IPOPT:
  from a start near IPOPT's solution (perturbed by 1e-4 of the box), a converged answer
  is finite, feasible, IPOPT's minimum (cost to 1e-9, point to 1e-4: see below) and the
  multiple-shooting sqpmethod's point from the same start (to 1e-8); from the cold
  start of a state IPOPT finds infeasible, a "converged" answer must be feasible;
- the quick test's condensed SQP (``feasibility/quick_sqp.c``) against CasADi's library
  ``sqpmethod`` with DAQP on the multiple-shooting QP (the same algorithm, written
  independently): the same iterate wherever the library converges, and a certificate
  only where the inputs, rolled out in Python, meet every constraint, never at a state
  IPOPT (two starts) and the phase-1 problem call infeasible.

Never a crash, never a NaN reported as converged. ``make test`` runs a few examples of
each (derandomised: the same ones every run); ``make test-slow`` runs many more.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.config.reading import parse_config
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.core.problem import Problem, cold_guess, join_w
from satmpc_bench.feasibility import quick as feasibility
from satmpc_bench.feasibility import quick_sqp
from satmpc_bench.feasibility.phase1 import Phase1
from satmpc_bench.feasibility.quick import SqpFeasibility
from satmpc_bench.native.cache import quick_builds
from satmpc_bench.solvers import riccati
from satmpc_bench.solvers.buffered import BufferedSqp
from satmpc_bench.solvers.ipopt import IpoptSolver
from satmpc_bench.solvers.nlp import build_nlp
from satmpc_bench.solvers.sqp import SqpSolver

pytestmark = pytest.mark.native  # needs a C compiler: skipped without one

FEW = settings(
    max_examples=4, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck)
)
MANY = settings(
    max_examples=40, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck)
)
FEASIBLE = 1e-7  # a converged answer's largest bound or dynamics violation (tol 1e-10)


@st.composite
def systems(draw: st.DrawFn) -> dict[str, Any]:
    """A config of a small nonlinear system: x+ = x + h (A x + B u + c * x_next**2)."""
    n = draw(st.integers(2, 3))
    m = draw(st.integers(1, 2))
    coef = st.floats(-1.0, 1.0, allow_nan=False).map(lambda v: round(v, 3))
    a = [[draw(coef) for _ in range(n)] for _ in range(n)]
    b = [[draw(coef) for _ in range(m)] for _ in range(n)]
    c = [draw(st.floats(-0.3, 0.3).map(lambda v: round(v, 3))) for _ in range(n)]
    states = [f"x{i + 1}" for i in range(n)]
    inputs = [f"u{k + 1}" for k in range(m)]
    ode = {}
    for i, name in enumerate(states):
        terms = [f"({a[i][j]}) * {states[j]}" for j in range(n)]
        terms += [f"({b[i][k]}) * {inputs[k]}" for k in range(m)]
        terms.append(f"({c[i]}) * {states[(i + 1) % n]}**2")
        ode[name] = " + ".join(terms)
    x_bound = draw(st.sampled_from([1.0, 2.0, 3.0]))
    u_bound = [draw(st.sampled_from([0.05, 0.2, 0.5, 2.0])) for _ in range(m)]
    return {
        "system": {
            "name": "generated",
            "states": states,
            "inputs": inputs,
            "ode": ode,
            "discretization": {"method": draw(st.sampled_from(["euler", "rk4"])), "h": 0.1},
        },
        "constraints": {
            "x_min": [-x_bound] * n,
            "x_max": [x_bound] * n,
            "u_min": [-v for v in u_bound],
            "u_max": u_bound,
        },
        "cost": {
            "Q": [draw(st.sampled_from([0.01, 0.1, 1.0])) for _ in range(n)],
            "R": [draw(st.sampled_from([0.01, 0.1, 1.0])) for _ in range(m)],
        },
        "horizon": draw(st.integers(4, 10)),
        "parallel": {"jobs": 1},
    }


def _problem(config: dict[str, Any]) -> Problem:
    """The generated config's problem; the example is dropped where the model has no
    terminal set of its own (an unstabilisable linearisation, a tiny alpha): a config the
    tool refuses with one line is not a solver's test case."""
    try:
        exp = parse_config(config, Path("<generated>"))
        return problem_of(resolve_terminal(exp)[0])
    except ConfigError:
        assume(False)
        raise  # (unreachable: assume raises)


def _states(problem: Problem, seed: int, count: int) -> np.ndarray:
    """Seeded states, half near the equilibrium (within 1/10 of the box: mostly feasible,
    solutions to compare), half anywhere in the box (mostly infeasible: verdicts)."""
    rng = np.random.default_rng(seed)
    lo, hi = problem.box_min, problem.box_max
    mid, span = (lo + hi) / 2, hi - lo
    inner = mid + span / 10 * (rng.random((count // 2, problem.n)) - 0.5)
    anywhere = lo + span * rng.random((count - count // 2, problem.n))
    return np.vstack([inner, anywhere])


def _violation(problem: Problem, w: np.ndarray, x0: np.ndarray) -> float:
    """The largest violation of the OCP's bounds and dynamics at w (NumPy, independent
    of both solvers)."""
    nlp, bounds = build_nlp(problem)
    g = np.asarray(ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"]])(w, x0)).ravel()
    lo = np.r_[bounds["lbx"], bounds["lbg"]]
    hi = np.r_[bounds["ubx"], bounds["ubg"]]
    z = np.r_[w, g]
    return float(max(np.max(lo - z), np.max(z - hi)))


def _objective(problem: Problem, w: np.ndarray, x0: np.ndarray) -> float:
    nlp = build_nlp(problem)[0]
    return float(ca.Function("f", [nlp["x"], nlp["p"]], [nlp["f"]])(w, x0))


class _StrictIpopt:
    """IPOPT on the same NLP with its bounds not relaxed (``bound_relax_factor`` 0; its
    default 1e-8 lets it answer 1e-8 outside the terminal set, seen ~2e-6 cheaper than
    the feasible optimum where that constraint's multiplier is large) and a tight
    tolerance: the independent reference of an exact comparison."""

    def __init__(self, problem: Problem) -> None:
        nlp, self.bounds = build_nlp(problem)
        opts = {"print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 500,
                          "bound_relax_factor": 0.0}}  # fmt: skip
        self.solver = ca.nlpsol("strict", "ipopt", nlp, opts)
        self.problem = problem

    def solve(self, x0: np.ndarray) -> np.ndarray | None:
        res = self.solver(x0=cold_guess(self.problem, x0), p=x0, **self.bounds)
        if not self.solver.stats()["success"]:
            return None
        w = np.asarray(res["x"], dtype=float).ravel()
        return w if np.all(np.isfinite(w)) else None


def _riccati_against_ipopt(config: dict[str, Any]) -> None:
    problem = _problem(config)
    with quick_builds(True):  # -O0: the same numbers, a quarter of the compile
        ms = SqpSolver(problem, compiled=False)
        rq = riccati.unchecked(problem, ms._sqp, 1e-10, 50)
    assert rq is not None  # a compiler is there (native): it must compile
    ipopt = _StrictIpopt(problem)
    rng = np.random.default_rng(3)
    bounds = build_nlp(problem)[1]
    lo, hi = bounds["lbx"], bounds["ubx"]
    compared = 0
    for x0 in _states(problem, 7, 8):
        ref_w = ipopt.solve(x0)
        if ref_w is None:
            # No solution to start near: a "converged" answer from the cold start must
            # at least be feasible (IPOPT's "infeasible" is a local verdict).
            w, ok, *_ = rq.stage_wise(np.clip(np.zeros(len(lo)), lo, hi), x0)
            if ok:
                assert np.all(np.isfinite(w)) and _violation(problem, w, x0) <= FEASIBLE
            continue
        start = np.clip(ref_w + 1e-4 * (hi - lo) * rng.standard_normal(ref_w.size), lo, hi)
        w, ok, *_ = rq.stage_wise(start, x0)  # (IPOPT's multipliers are not kept)
        if not ok:
            continue  # a failed solve goes to the next solver in the product: allowed
        assert np.all(np.isfinite(w)), "a NaN answer reported as converged"
        assert _violation(problem, w, x0) <= FEASIBLE
        # The same minimum: the same cost to 1e-9 (relative) and the same point to 1e-4
        # as IPOPT's. Not closer: IPOPT, an interior point method, stops ~1e-5 inside a
        # weakly active bound (multiplier ~0) where an active-set method lands on it
        # (seen: u = 0.049991 against 0.05), at the same cost to rounding.
        f_c, f_ref = _objective(problem, w, x0), _objective(problem, ref_w, x0)
        assert abs(f_c - f_ref) <= 1e-9 * max(1.0, abs(f_ref)), (f_c, f_ref)
        scale = max(1.0, float(np.abs(ref_w).max()))
        np.testing.assert_allclose(w, ref_w, rtol=0, atol=1e-4 * scale)
        # ... and the active-set solver of the same problem (CasADi's multiple-shooting
        # sqpmethod + qrqp) from the same start: the same point, to 1e-8.
        w_ms, ok_ms, *_ = ms._sqp(start, x0)
        if ok_ms:
            np.testing.assert_allclose(w, w_ms, rtol=0, atol=1e-8 * scale)
        compared += 1
    assume(compared > 0)  # an example with nothing to compare tests nothing: find others


def _quick_against_library(config: dict[str, Any]) -> None:
    problem = _problem(config)
    assume(problem.horizon * problem.layout.block <= feasibility.DAQP_MAX_VARIABLES)
    with quick_builds(True):  # -O0: the same numbers, a quarter of the compile
        quick = SqpFeasibility(problem, compiled=True)
    assert quick.condensed  # the condensed C SQP is what is under test
    library = BufferedSqp(
        problem, "ocp_feasibility", qp_max_iter=feasibility.QP_MAX_ITER, convex_hessian=True,
        tol_pr=1e-8, tol_du=1e-6, max_iter=15, **feasibility.DAQP_OPTIONS,
    )  # fmt: skip
    phase1 = Phase1(problem)
    ipopt = IpoptSolver(problem)
    u0 = np.zeros((problem.horizon, problem.m))
    compared = 0
    for x0 in _states(problem, 5, 8):
        w0 = join_w(u0, feasibility.rollout(problem, x0, u0))
        w_lib, ok, *_ = library(w0, x0)
        if ok:
            assert quick._c is not None
            w_c, iters = quick._c(w0, x0)
            assert 0 <= iters <= 15
            np.testing.assert_allclose(w_c, w_lib, rtol=0, atol=1e-8)
            compared += 1
        verdict, solution, _ = quick.test(x0)
        if verdict != "feasible":
            continue
        assert solution is not None
        # The certificate, checked independently: its inputs rolled out in Python.
        u = np.clip(solution.u, problem.u_min, problem.u_max)
        xs = problem.rollout(x0, u)
        assert np.all(np.isfinite(xs))
        assert feasibility.violation(problem, xs) <= quick.tol
        # ... so no independent solver may call the state infeasible with confidence.
        if not ipopt.solve(x0).success:
            assert phase1.violation(x0) <= max(phase1.infeasible_above, 1e-2)
    assume(compared > 0)  # an example with nothing to compare tests nothing: find others


pytestmark_quick = pytest.mark.skipif(
    not quick_sqp.daqp_available(), reason="DAQP's headers do not ship with this CasADi"
)


@FEW
@given(config=systems())
def test_the_riccati_sqp_agrees_with_ipopt_on_generated_ocps(
    config: dict[str, Any],
) -> None:
    _riccati_against_ipopt(config)


@pytestmark_quick
@FEW
@given(config=systems())
def test_the_condensed_quick_sqp_agrees_with_the_library_on_generated_ocps(
    config: dict[str, Any],
) -> None:
    _quick_against_library(config)


@pytest.mark.slow
@MANY
@given(config=systems())
def test_the_riccati_sqp_agrees_with_ipopt_on_many_generated_ocps(
    config: dict[str, Any],
) -> None:
    _riccati_against_ipopt(config)


@pytest.mark.slow
@pytestmark_quick
@MANY
@given(config=systems())
def test_the_condensed_quick_sqp_agrees_with_the_library_on_many_generated_ocps(
    config: dict[str, Any],
) -> None:
    _quick_against_library(config)


def test_a_generated_system_is_a_valid_config() -> None:
    """The strategy writes configs the tool accepts (else every example above would be
    dropped and the tests would test nothing)."""
    data = {
        "system": {
            "name": "generated", "states": ["x1", "x2"], "inputs": ["u1"],
            "ode": {"x1": "(0.5) * x1 + (1.0) * x2 + (0.2) * u1 + (0.1) * x2**2",
                    "x2": "(-0.3) * x1 + (0.1) * x2 + (1.0) * u1 + (-0.1) * x1**2"},
            "discretization": {"method": "rk4", "h": 0.1},
        },
        "constraints": {"x_min": [-2.0, -2.0], "x_max": [2.0, 2.0], "u_min": [-0.5],
                        "u_max": [0.5]},
        "cost": {"Q": [0.1, 0.1], "R": [0.1]},
        "horizon": 5,
    }  # fmt: skip
    problem = _problem(data)
    assert problem.n == 2 and problem.m == 1 and math.isfinite(problem.alpha)
