"""Saturation analysis on hand-made input sequences."""

from __future__ import annotations

import numpy as np
import pytest

from satmpc_bench.core.policies import Saturation, all_saturated, reused_inputs, saturation

LO, HI = np.array([-0.5]), np.array([0.5])


def seq(*vals: float) -> np.ndarray:
    return np.array(vals, dtype=float).reshape(-1, 1)


@pytest.mark.parametrize(
    ("u", "bound", "run"),
    [
        (seq(-0.5, -0.5, -0.5, 0.1), "lower", 3),
        (seq(0.5, 0.5, 0.2, 0.5), "upper", 2),  # only the leading run counts
        (seq(0.5, 0.1, 0.5), "upper", 1),
        (seq(0.3, 0.5, 0.5), "none", 0),
        (seq(-0.5, -0.5, -0.5), "lower", 3),  # the whole horizon
        (seq(-0.5, 0.5, 0.5), "lower", 1),  # the other bound does not extend the run
    ],
)
def test_hand_made(u: np.ndarray, bound: str, run: int) -> None:
    s = saturation(u, LO, HI, 1e-6)
    assert (s.bounds, s.run) == ((bound,), run)
    assert s.label == bound


def test_tolerance_boundary() -> None:
    # IPOPT returns active bounds ~1e-8 off; 1e-6 counts them, 1e-5 away does not.
    assert saturation(seq(-0.5 + 1e-8, -0.50000001, 0.0), LO, HI, 1e-6).run == 2
    assert saturation(seq(-0.5 + 1e-5, -0.5), LO, HI, 1e-6).bounds == ("none",)
    assert saturation(seq(-0.5 + 1e-5, -0.5), LO, HI, 1e-4).run == 2


def test_reused_inputs_are_the_predicted_tail_of_the_run() -> None:
    u = seq(-0.5, -0.5, -0.5, -0.2, -0.5)
    np.testing.assert_array_equal(reused_inputs(u, LO, HI, 1e-6), seq(-0.5, -0.5))
    assert reused_inputs(seq(0.1, 0.5), LO, HI, 1e-6).shape == (0, 1)
    assert reused_inputs(seq(0.5, 0.1), LO, HI, 1e-6).shape == (0, 1)


def test_several_inputs_need_all_saturated_and_take_the_shortest_run() -> None:
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    u = np.array([[-1.0, 2.0], [-1.0, 2.0], [-1.0, 0.3], [-1.0, 2.0]])
    s = saturation(u, lo, hi, 1e-9)
    assert (s.bounds, s.run) == (("lower", "upper"), 2)
    assert s.label == "lower,upper"
    both_low = np.array([[-1.0, -2.0], [-1.0, -2.0], [0.0, -2.0]])
    assert saturation(both_low, lo, hi, 1e-9) == saturation(both_low, lo, hi, 1e-9)
    assert saturation(both_low, lo, hi, 1e-9).bounds == ("lower", "lower")
    assert saturation(both_low, lo, hi, 1e-9).run == 2
    one_free = np.array([[-1.0, 0.0], [-1.0, -2.0]])
    assert saturation(one_free, lo, hi, 1e-9) == Saturation(("lower", "none"), 0)
    assert not all_saturated(("lower", "none")) and all_saturated(("lower", "upper"))
    with pytest.raises(TypeError, match="one entry per input"):
        all_saturated("lower")  # a label where a class is expected


def test_min_run_and_max_reuse_variants() -> None:
    u = seq(-0.5, -0.5, -0.5, -0.5, 0.2)  # a saturated run of 4
    np.testing.assert_array_equal(reused_inputs(u, LO, HI, 1e-6), seq(-0.5, -0.5, -0.5))
    # The defaults are the paper's Algorithm 1; min_run raises the bar, max_reuse caps.
    assert reused_inputs(u, LO, HI, 1e-6, min_run=4).shape == (3, 1)
    assert reused_inputs(u, LO, HI, 1e-6, min_run=5).shape == (0, 1)
    np.testing.assert_array_equal(reused_inputs(u, LO, HI, 1e-6, max_reuse=1), seq(-0.5))
    assert reused_inputs(u, LO, HI, 1e-6, max_reuse=0).shape == (0, 1)
    assert reused_inputs(u, LO, HI, 1e-6, max_reuse=10).shape == (3, 1)
