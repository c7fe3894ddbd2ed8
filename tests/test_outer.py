"""The proven outer bound of the feasible set: it never rules out a feasible state, it
matches a hand-derived feasible set, and it rules out most infeasible draws.

Soundness is checked against independent evidence: the committed paper run's 5000
feasible initial states (each with a converged IPOPT or SQP solve), and a 1-D system whose
feasible set follows by hand.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import pytest

from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.config.reading import parse_config
from satmpc_bench.core.problem import Problem
from satmpc_bench.feasibility.outer import OuterSet, build_outer
from satmpc_bench.feasibility.phase1 import Phase1
from satmpc_bench.feasibility.quick import SqpFeasibility
from satmpc_bench.solvers.ipopt import IpoptSolver
from tests.helpers import ROOT


def test_no_feasible_paper_state_is_ruled_out(problem: Problem) -> None:
    outer = build_outer(problem)
    x0 = np.stack(pd.read_parquet(ROOT / "results/paper/samples.parquet")["x0"].to_numpy())
    assert len(x0) == 5000
    assert not any(outer.excludes(x) for x in x0)
    # The paper run took 39,813 draws for its 5000 feasible states: F is 12.6 % of X, and
    # the bound must hold at least that much (it does, with cells on F's edge to spare).
    assert 5000 / 39813 <= outer.share <= 0.25


def test_ruled_out_states_are_infeasible_for_ipopt(problem: Problem, ipopt: IpoptSolver) -> None:
    outer = build_outer(problem)
    rng = np.random.default_rng(11)
    states = rng.uniform(problem.x_min, problem.x_max, size=(600, 2))
    out = np.array([outer.excludes(x) for x in states])
    assert 0.6 < out.mean() < 0.9
    for x in states[out][:30]:
        assert not ipopt.solve(x).success, x


def _integrator(horizon: int) -> dict[str, Any]:
    # x+ = x + u, |u| <= 0.1, X = [-1, 1], T = {x^2 <= 0.01} = [-0.1, 0.1]: the states that
    # reach T in N steps are |x| <= 0.1 (N + 1), by hand.
    return {
        "name": "integrator",
        "system": {"name": "integrator", "states": ["x"], "inputs": ["u"], "map": ["x + u"]},
        "constraints": {"x_min": [-1.0], "x_max": [1.0], "u_min": [-0.1], "u_max": [0.1]},
        "cost": {"Q": [[1.0]], "R": 1.0, "P": [[1.0]], "alpha": 0.01},
        "horizon": horizon,
        "disturbance": {"enabled": False, "bound": [0.0]},
    }


def test_a_hand_derived_feasible_set() -> None:
    for horizon in (1, 3, 6):
        exp = parse_config(_integrator(horizon), ROOT / "test")
        pb = problem_of(resolve_terminal(exp)[0])
        outer = build_outer(pb)
        edge = 0.1 * (horizon + 1)
        xs = np.linspace(-1.0, 1.0, 2001)
        kept = np.array([not outer.excludes(np.array([x])) for x in xs])
        assert kept[np.abs(xs) <= edge].all()  # sound: all of F kept
        # Tight: beyond F by at most what the margins allow (1e-4 on x^2 <= 0.01 at the
        # end, 1e-4 on every step's image) and a cell per step for the grid's rounding.
        cell = 2.0 / outer.cells
        slack = (np.sqrt(0.01 + 1e-4) - 0.1) + horizon * (1e-4 + cell) + cell
        assert not kept[np.abs(xs) > edge + slack].any(), horizon


def test_plain_data_round_trip(problem: Problem) -> None:
    outer = build_outer(problem, cells=64)
    again = OuterSet.from_data(outer.to_data())
    assert np.array_equal(again.possible, outer.possible)
    assert np.array_equal(again.x_min, outer.x_min) and np.array_equal(again.x_max, outer.x_max)


@pytest.mark.native
def test_the_compiled_phase1_sqp_gives_ipopts_verdicts(problem: Problem) -> None:
    """Near F (inside the outer bound, no certificate) the phase-1 problem decides; its
    compiled SQP answers where it converges clearly above the threshold, IPOPT elsewhere:
    the verdicts must be those of the phase-1 problem by IPOPT alone."""
    outer = build_outer(problem)
    quick = SqpFeasibility(problem, compiled=True)
    rng = np.random.default_rng(5)
    near = [
        x
        for x in rng.uniform(problem.x_min, problem.x_max, size=(2000, 2))
        if not outer.excludes(x) and quick.test(x)[0] != "feasible"
    ][:40]
    assert len(near) == 40
    fast, plain = Phase1(problem, compiled=True, first="sqp"), Phase1(problem)
    sqp = fast.phase1_sqp()  # (built when first asked)
    assert sqp is not None and sqp.compiled
    by_sqp = 0
    for x in near:
        v_fast, _, _ = fast.solve_at(x)
        v_plain = plain.violation(x)
        assert (v_fast > fast.infeasible_above) == (v_plain > plain.infeasible_above), x
        by_sqp += v_fast != v_plain  # the SQP's own value: IPOPT was not asked
    assert by_sqp >= 20  # the compiled path answered most of them


def test_the_vectorised_exclusion_is_the_pointwise_one(problem: Problem) -> None:
    """Rejection sampling screens a batch of draws at once (``excludes_many``); each
    verdict must be :meth:`OuterSet.excludes`'s, also on cell edges and outside X."""
    outer = build_outer(problem, cells=64)
    rng = np.random.default_rng(11)
    edges = problem.x_min + (problem.x_max - problem.x_min) * rng.integers(0, 65, (400, 2)) / 64
    xs = np.r_[rng.uniform(problem.x_min - 0.5, problem.x_max + 0.5, (4000, 2)), edges]
    many = outer.excludes_many(xs)
    assert many.tolist() == [outer.excludes(x) for x in xs]
    assert 0 < many.sum() < len(xs)  # both verdicts occur
