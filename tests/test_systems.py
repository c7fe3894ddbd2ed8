"""Dynamics of the paper's benchmark (eq. 12) against hand-computed steps."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from satmpc_bench.ocp import Problem
from satmpc_bench.systems import get_system


def test_paper_step_by_hand(problem: Problem) -> None:
    # x1+ = 1 + 0.1*1 + 0.1*(0.5 + 0.5*1)*0.5 = 1.15
    # x2+ = 1 + 0.1*1 + 0.1*(0.5 - 2.0*1)*0.5 = 1.025
    got = problem.step(np.array([1.0, 1.0]), np.array([0.5]))
    np.testing.assert_allclose(got, [1.15, 1.025], rtol=0, atol=1e-15)


def test_origin_is_equilibrium(problem: Problem) -> None:
    np.testing.assert_array_equal(problem.step(np.zeros(2), np.zeros(1)), [0.0, 0.0])


@pytest.mark.parametrize("x", [(-1.3, 0.7), (0.2, -1.9), (2.0, 2.0)])
@pytest.mark.parametrize("u", [-0.5, 0.0, 0.31])
def test_casadi_and_numpy_agree(problem: Problem, x: tuple[float, float], u: float) -> None:
    xs, us = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.Function(
        "f",
        [xs, us],
        [ca.vertcat(*problem.model.map(ca.vertsplit(xs), [us]))],
    )
    sym = np.asarray(f(np.array(x), u)).ravel()
    np.testing.assert_allclose(problem.step(np.array(x), np.array([u])), sym, rtol=0, atol=1e-15)


def test_unknown_system_lists_known() -> None:
    with pytest.raises(KeyError, match="chen_allgower"):
        get_system("nope")
