"""The interval reachability bound: every interval rule contains its function's values,
and a state the bound rules out is one IPOPT cannot solve the OCP at.

The bound only ever removes lattice points the quick test would have called infeasible,
so the lattice it builds must equal the one without it, point for point.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from satmpc_bench.core.problem import Problem
from satmpc_bench.feasibility.decider import Decider
from satmpc_bench.feasibility.lattice import FeasibilityGrid
from satmpc_bench.feasibility.quick import SqpFeasibility
from satmpc_bench.feasibility.reach import IntervalFunction, ReachBound
from satmpc_bench.solvers.ipopt import IpoptSolver

a, b = ca.SX.sym("a"), ca.SX.sym("b")
# Every operation the systems' language can produce, on two arguments.
EXPRESSIONS = {
    "add": a + b, "sub": a - b, "mul": a * b, "div": a / b, "neg": -a, "sq": a * a,
    "pow2": a**2, "pow3": a**3, "pow-1": a**-1, "pow1.5": ca.fabs(a) ** 1.5,
    "sqrt": ca.sqrt(ca.fabs(a)), "exp": ca.exp(a), "log": ca.log(ca.fabs(a) + 1e-3),
    "abs": ca.fabs(a), "sin": ca.sin(a), "cos": ca.cos(3 * a), "tan": ca.tan(a),
    "atan": ca.atan(a), "tanh": ca.tanh(a), "sinh": ca.sinh(a), "cosh": ca.cosh(a),
    "asin": ca.asin(ca.sin(a)), "acos": ca.acos(ca.cos(a)), "min": ca.fmin(a, b),
    "max": ca.fmax(a, b), "atan2": ca.atan2(a, b), "powab": ca.fabs(a) ** b,
    "nested": ca.sin(a * b) / (1 + a * a) - ca.exp(-b) * a,
    # Partly or wholly outside the domain (NaN there): bounds of the defined part, or dead.
    "sqrt_raw": ca.sqrt(a), "log_raw": ca.log(a), "asin_raw": ca.asin(a / 2),
    "acos_raw": ca.acos(a / 3), "frac_raw": a**0.5 * b,
}  # fmt: skip
FUNCTIONS = {k: ca.Function("f", [a, b], [e]) for k, e in EXPRESSIONS.items()}
BOUNDS = {k: IntervalFunction(f) for k, f in FUNCTIONS.items()}

edge = st.floats(-4.0, 4.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(sorted(EXPRESSIONS)), edge, edge, edge, edge)
def test_every_interval_rule_contains_the_functions_values(
    name: str, a1: float, a2: float, b1: float, b2: float
) -> None:
    lo_a, hi_a = min(a1, a2), max(a1, a2)
    lo_b, hi_b = min(b1, b2), max(b1, b2)
    box = [[(np.array([lo_a]), np.array([hi_a])), (np.array([lo_b]), np.array([hi_b]))]]
    dead = np.zeros(1, dtype=bool)
    lo, hi = BOUNDS[name]([box[0][:1], box[0][1:]], dead)[0][0]
    # Values on a grid of the box, its corners included: all inside the bounds.
    grid_a = np.linspace(lo_a, hi_a, 41)
    grid_b = np.linspace(lo_b, hi_b, 41)
    f = FUNCTIONS[name]
    with np.errstate(all="ignore"):
        values = np.array(f(grid_a[:, None].repeat(41, 1).ravel(), np.tile(grid_b, 41))).ravel()
    values = values[np.isfinite(values)]
    assert not dead[0] or values.size == 0
    if values.size:
        slack = 1e-9 * (1 + np.abs(values).max())
        assert lo[0] <= values.min() + slack and values.max() <= hi[0] + slack, (lo, hi)


def test_hand_derived_bounds() -> None:
    def bounds(
        name: str, ab: tuple[float, float], bb: tuple[float, float] = (0.0, 0.0)
    ) -> tuple[float, float]:
        dead = np.zeros(1, dtype=bool)
        box_a = [(np.array([ab[0]]), np.array([ab[1]]))]
        box_b = [(np.array([bb[0]]), np.array([bb[1]]))]
        lo, hi = BOUNDS[name]([box_a, box_b], dead)[0][0]
        return float(lo[0]), float(hi[0])

    assert bounds("sin", (0.0, math.pi)) == pytest.approx((0.0, 1.0), abs=1e-15)
    assert bounds("sin", (-1.0, 1.0)) == pytest.approx((-math.sin(1.0), math.sin(1.0)))
    assert bounds("sq", (-1.0, 2.0)) == (0.0, 4.0)  # CasADi makes a * a a square
    assert bounds("pow2", (-1.0, 2.0)) == (0.0, 4.0)
    assert bounds("pow3", (-1.0, 2.0)) == (-4.0, 8.0)  # CasADi writes it a * a^2: loose
    assert bounds("mul", (-1.0, 2.0), (3.0, 4.0)) == (-4.0, 8.0)
    assert bounds("div", (1.0, 2.0), (-1.0, 1.0)) == (-math.inf, math.inf)  # through 0
    assert bounds("div", (1.0, 2.0), (2.0, 4.0)) == (0.25, 1.0)
    assert bounds("tan", (0.0, 2.0)) == (-math.inf, math.inf)  # a pole at pi/2
    assert bounds("atan2", (0.0, 1.0), (1.0, 2.0)) == (-math.inf, math.inf)  # no rule: all


def test_ruled_out_states_are_infeasible_for_ipopt(problem: Problem, ipopt: IpoptSolver) -> None:
    reach = ReachBound(problem)
    rng = np.random.default_rng(7)
    states = rng.uniform(problem.x_min, problem.x_max, size=(400, 2))
    out = reach.infeasible(states)
    assert 0.3 < out.mean() < 0.95  # it rules out many states, not all
    for x in states[out][:40]:
        assert not ipopt.solve(x).success, x
    # States in the terminal set, and the paper's own saturated example, are never ruled out.
    assert not reach.infeasible(np.array([[0.0, 0.0], [0.05, -0.05], [1.004, -0.6015]])).any()


def test_the_lattice_is_the_same_with_and_without_the_bound(
    problem: Problem, ipopt: IpoptSolver
) -> None:
    quick = SqpFeasibility(problem, compiled=True)
    decider = Decider(problem, ipopt, ipopt, quick, None)
    lattice = FeasibilityGrid.lattice(problem.x_min, problem.x_max, 21).tolist()
    with_bound = decider.lattice_row(lattice)

    class Nothing:
        def infeasible(self, points: np.ndarray) -> np.ndarray:
            return np.zeros(len(points), dtype=bool)

    decider._reach = Nothing()  # type: ignore[assignment]
    assert decider.lattice_row(lattice) == with_bound
    assert 0 < sum(with_bound) < len(lattice)


def test_the_bound_of_a_whole_lattice_is_the_bound_of_each_row(problem: Problem) -> None:
    # The driver bounds the lattice at once and hands each row task its slice: the
    # interval program is elementwise, so batching must not change a single verdict.
    reach = ReachBound(problem)
    lattice = FeasibilityGrid.lattice(problem.x_min, problem.x_max, 31)
    whole = reach.infeasible(lattice)
    rows = np.concatenate([reach.infeasible(lattice[i : i + 31]) for i in range(0, 961, 31)])
    assert np.array_equal(whole, rows)
    assert 0 < whole.sum() < len(whole)
