"""Property tests (Hypothesis) for the saturation analysis and Algorithm 1."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from satmpc_bench.core.policies import reused_inputs, saturation
from satmpc_bench.core.problem import Problem
from satmpc_bench.simulation.closed_loop import closed_loop
from tests.helpers import Replay

LO, HI = np.array([-0.5]), np.array([0.5])
TOL = 1e-6

# Inputs drawn from the bounds themselves, values within the tolerance, and the interior.
value = st.one_of(
    st.sampled_from([-0.5, 0.5, -0.5 + 1e-8, 0.5 - 1e-8]),
    st.floats(-0.5, 0.5, allow_nan=False),
)
plan = st.lists(value, min_size=1, max_size=12).map(lambda v: np.array(v).reshape(-1, 1))


@given(plan)
def test_run_is_the_leading_block_at_u0s_bound(u: np.ndarray) -> None:
    s = saturation(u, LO, HI, TOL)
    assert 0 <= s.run <= len(u)
    if s.bounds == ("none",):
        assert s.run == 0
        assert abs(u[0, 0] - LO[0]) > TOL and abs(u[0, 0] - HI[0]) > TOL
        return
    bound = LO[0] if s.bounds == ("lower",) else HI[0]
    assert np.all(np.abs(u[: s.run, 0] - bound) <= TOL)
    if s.run < len(u):
        assert abs(u[s.run, 0] - bound) > TOL


@given(plan)
def test_reused_inputs_are_the_run_after_u0(u: np.ndarray) -> None:
    r = reused_inputs(u, LO, HI, TOL)
    s = saturation(u, LO, HI, TOL)
    assert len(r) == max(s.run - 1, 0)
    np.testing.assert_array_equal(r, u[1 : 1 + len(r)])


states = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)).map(np.array)


@settings(max_examples=60, deadline=None)
@given(plan, states, st.sampled_from(["first", "every"]))
def test_algorithm1_properties(problem: Problem, u: np.ndarray, x0: np.ndarray, rule: str) -> None:
    solver = Replay(u)
    c = closed_loop(problem, solver, x0, "classic", max_steps=15)
    r = closed_loop(problem, solver, x0, "reuse", max_steps=15, reuse_rule=rule)  # type: ignore[arg-type]
    for t in (c, r):
        assert t.n_nlp <= t.n_steps or (t.n_steps == 0 and t.n_nlp == 0)
        assert t.n_nlp == int(t.nlp.sum())
    s = saturation(u, LO, HI, TOL)
    if s.run < 2:
        np.testing.assert_array_equal(c.x, r.x)
        np.testing.assert_array_equal(r.nlp, c.nlp)
        assert (c.cost, c.n_nlp) == (r.cost, r.n_nlp)
    elif r.n_steps > 0:
        k = min(s.run, r.n_steps)
        # The reuse trajectory applies the first NLP's saturated inputs, without solving.
        np.testing.assert_array_equal(r.u[:k], np.clip(u[:k], LO, HI))
        assert r.nlp[:k].tolist() == [True] + [False] * (k - 1)


@settings(max_examples=40, deadline=None)
@given(plan, states, st.integers(0, 14), st.integers(2, 14))
def test_max_reuse_and_min_run_bound_the_open_loop_runs(
    problem: Problem, u: np.ndarray, x0: np.ndarray, cap: int, min_run: int
) -> None:
    solver = Replay(u)
    c = closed_loop(problem, solver, x0, "classic", max_steps=15)
    zero = closed_loop(problem, solver, x0, "reuse", max_steps=15, max_reuse=0)
    np.testing.assert_array_equal(zero.x, c.x)  # nothing reused: classic NMPC
    assert (zero.n_nlp, zero.cost) == (c.n_nlp, c.cost)
    r = closed_loop(problem, solver, x0, "reuse", max_steps=15, max_reuse=cap, min_run=min_run)
    # No open-loop stretch longer than the cap (an NLP at least every cap + 1 steps).
    gaps = np.diff(np.flatnonzero(np.r_[r.nlp, True]))
    assert (gaps <= cap + 1).all()
    if saturation(u, LO, HI, TOL).run < min_run:
        np.testing.assert_array_equal(r.x, c.x)
