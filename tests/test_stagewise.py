"""The phase-1 problem by FATROP in stage order (4-state systems) against IPOPT's answer on
the same problem, and the decider's use of it."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from satmpc_bench.config.problem import resolve_terminal
from satmpc_bench.config.reading import load_config
from satmpc_bench.execution.bench import prepare_machine
from satmpc_bench.execution.plan import Method, Role
from satmpc_bench.execution.worker import Worker
from satmpc_bench.feasibility.phase1 import (
    FATROP_SURE_ABOVE,
    PHASE1_CONFIRM_BELOW,
    PHASE1_SQP_CLEAR,
)
from satmpc_bench.feasibility.quick import rollout, violation
from satmpc_bench.native.cache import large_sources
from tests.helpers import CONFIGS

# The cart-pendulum's sample 228 (2000-sample reference run, seed 0): feasible (IPOPT on
# the OCP converges from the phase-1 solution of its second start), and there FATROP
# ends in another local minimum of the violation than IPOPT from that start.
CART_228 = [-0.8142179937253871, 0.7411551620377288, 0.2971463241864063, -0.6528626139585181]
# Its sample 603's first draw (see test_fatrops_infeasible_is_confirmed_by_ipopt_...).
CART_603 = [0.552602800831165, -0.7368097341616437, 0.3144608433682623, 0.5568720618349845]
# Its sample 1007's first draw (the same run; see test_a_small_phase1_violation_...).
CART_1007 = [0.749681936781577, -0.5840795896248843, -0.5949530280116408, -0.8091257390588771]


@cache
def _worker(name: str) -> Worker:
    """The fast setup's worker, its solvers from the library (nothing large compiled)."""
    exp = resolve_terminal(load_config(CONFIGS / "systems" / f"{name}.yaml"))[0]
    data = exp.model_dump(mode="json")
    data["solver"]["sqp"]["compiled"] = "off"
    with large_sources(False):
        return Worker(type(exp).model_validate(data))


def _uncertified(worker: Worker, count: int, seed: int) -> list[np.ndarray]:
    """States of the box the quick test cannot certify: the ones that reach phase 1."""
    pb, quick = worker.problem, worker.decide.quick
    assert quick is not None
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < count:
        x0 = pb.box_min + (pb.box_max - pb.box_min) * rng.random(pb.n)
        if quick.test(x0)[0] != "feasible":
            out.append(x0)
    return out


def test_fatrop_finds_ipopts_minimum_violation() -> None:
    """The quadruple tank passes the trust check, and at 10 uncertified states FATROP
    converges, its verdict is decisive (within the threshold, or PHASE1_SQP_CLEAR times
    above it) and equals the verdict of IPOPT's two starts; where the state is
    infeasible, FATROP finds the local minimum IPOPT finds from the same start (1e-6
    relative); its plan is a plan: the inputs in U (relaxed by 1e-8), the states its
    inputs' rollout (1e-6)."""
    worker = _worker("quadruple_tank")
    phase1, pb = worker.decide.phase1, worker.problem
    assert phase1 is not None and phase1._use_fatrop
    assert worker.plan[Role.PHASE1].method is Method.PHASE1_FATROP
    with large_sources(False):
        assert phase1._fatrop_trusted()
    threshold = phase1.infeasible_above
    kinds = set()
    for x0 in _uncertified(worker, 10, seed=5):
        with large_sources(False):
            value, clear, _ = phase1._fatrop_violation(x0, True)
        assert value <= threshold or clear
        assert value <= threshold or value > PHASE1_SQP_CLEAR * threshold
        phase1._last = None
        reference = phase1.solve_at(x0)[0]  # IPOPT's verdict: two starts, the smaller
        assert (value > threshold) == (reference > threshold)
        if reference > threshold:
            # The same local minimum as IPOPT's from the same start (the cold start).
            cold, _ = phase1._solve(x0, np.tile(x0, (pb.horizon + 1, 1)))
            assert abs(value - cold) <= 1e-6 * max(1.0, cold)
        kinds.add(value > threshold)
        fatrop = phase1._fatrop
        assert fatrop is not None and not fatrop.compiled
        _, w, _ = fatrop.solve(x0, phase1._cold_start(x0))
        u, xs = pb.layout.split(w, x0)
        # (Like IPOPT, FATROP relaxes every bound by 1e-8 of its size: bound_relax_factor.)
        slack = 2e-8 * np.maximum(1.0, np.maximum(np.abs(pb.u_min), np.abs(pb.u_max)))
        assert np.all(u >= pb.u_min - slack) and np.all(u <= pb.u_max + slack)
        assert np.max(np.abs(rollout(pb, x0, u) - xs)) <= 1e-6 * max(1.0, np.abs(xs).max())
        if value <= threshold:  # its plan meets X and T up to the threshold
            assert violation(pb, xs) <= threshold
    assert kinds == {True}  # (the quick test certifies every feasible state of its box)


def test_the_trust_check_refuses_fatrop_where_its_minima_are_not_ipopts() -> None:
    """On the cart-pendulum the violation has several local minima, and FATROP does not
    always end in IPOPT's: at sample 228's state, from IPOPT's second start (the rollout
    of u = 0) IPOPT finds a violation of 0 and FATROP one above 1e-3, a wrong
    "infeasible". The check at 40 states of the box finds such a state, so IPOPT decides
    there, and the state is feasible, as in the baseline."""
    worker = _worker("cart_pendulum")
    phase1, pb = worker.decide.phase1, worker.problem
    assert phase1 is not None
    with large_sources(False):
        assert not phase1._fatrop_trusted()
    fatrop = phase1._fatrop
    assert fatrop is not None
    x0 = np.array(CART_228)
    xs = rollout(pb, x0, phase1._u0)
    start = np.r_[pb.layout.join(phase1._u0, xs), phase1._slacks(xs)]
    value, _, ok = fatrop.solve(x0, start)
    ipopt, _ = phase1._solve(x0, xs)
    assert ok and value > PHASE1_SQP_CLEAR * phase1.infeasible_above
    assert ipopt <= phase1.infeasible_above
    assert phase1.violation(x0) <= phase1.infeasible_above  # IPOPT's two starts decide


def test_a_state_fatrop_finds_feasible_is_decided_by_the_reference() -> None:
    """Where FATROP's violation is within the threshold, the decision is the baseline's own
    computation, trust check or not (refused on this system, see above): IPOPT on the OCP
    from its cold start (here converged: feasible, its solution the sample's first NLP,
    as in the baseline)."""
    worker = _worker("cart_pendulum")
    phase1 = worker.decide.phase1
    assert phase1 is not None
    with large_sources(False):
        assert not phase1._fatrop_trusted()
    for x0 in _uncertified(worker, 40, seed=5):
        with large_sources(False):
            value, _, _ = phase1._fatrop_violation(x0, False)
        if value <= phase1.infeasible_above:
            break
    else:
        pytest.fail("no uncertified feasible state among 40")
    decision = worker.decide(x0)
    assert decision.how == "phase1+reference" and decision.feasible
    cold = worker.reference.solve(x0)
    assert cold.success and decision.solution is not None
    np.testing.assert_array_equal(decision.solution.u, cold.u)


def test_fatrops_infeasible_is_confirmed_by_ipopt_where_untrusted() -> None:
    """The cart-pendulum's sample 603, first draw (the 2000-sample reference run): from
    IPOPT's cold start FATROP ends in a local minimum of the violation of 0.051 (above
    PHASE1_CONFIRM_BELOW: a wrong "infeasible"), IPOPT at 0. The trust check is refused
    on this system, so IPOPT's two starts confirm any violation FATROP leaves: the
    violation is IPOPT's 0, and the OCP decides the draw (feasible, as in the baseline)."""
    worker = _worker("cart_pendulum")
    phase1, pb = worker.decide.phase1, worker.problem
    assert phase1 is not None
    x0 = np.array(CART_603)
    with large_sources(False):
        assert not phase1._fatrop_trusted()
        fatrop, _, _ = phase1._fatrop_violation(x0, False)
        phase1._last = None
        value = phase1.violation(x0)
    assert fatrop > PHASE1_CONFIRM_BELOW
    cold, _ = phase1._solve(x0, np.tile(x0, (pb.horizon + 1, 1)))
    assert cold <= phase1.infeasible_above
    assert value <= phase1.infeasible_above
    decision = worker.decide(x0)
    assert decision.feasible and decision.how == "phase1+reference"


def test_where_untrusted_fatrop_decides_only_clearly_infeasible_states() -> None:
    """The cart-pendulum (trust check refused): at 30 uncertified states of its box, a
    state FATROP finds above FATROP_SURE_ABOVE from both starts is infeasible without an
    IPOPT solve, and IPOPT's own two starts (asked afterwards, independently) find it
    above PHASE1_CONFIRM_BELOW, a verdict by itself; any other violation FATROP leaves is
    IPOPT's to confirm, as are sample 228's and 603's (FATROP's misses, below the
    level)."""
    worker = _worker("cart_pendulum")
    phase1 = worker.decide.phase1
    assert phase1 is not None
    with large_sources(False):
        assert not phase1._fatrop_trusted()
    asked: list[int] = []
    solve = phase1._solve

    def counted(x0: np.ndarray, xs: np.ndarray) -> tuple[float, np.ndarray]:
        asked.append(1)
        return solve(x0, xs)

    phase1._solve = counted  # type: ignore[method-assign]
    kinds = set()
    for x0 in [*_uncertified(worker, 30, seed=7), np.array(CART_228), np.array(CART_603)]:
        phase1._last = None
        asked.clear()
        fatrop, clear, _ = phase1._fatrop_violation(x0, False)
        value = phase1.violation(x0)
        if clear:
            assert asked == [] and value == fatrop > FATROP_SURE_ABOVE
            phase1._last = None
            assert phase1.solve_at(x0)[0] > PHASE1_CONFIRM_BELOW
        elif fatrop > phase1.infeasible_above:
            assert len(asked) >= 1  # IPOPT's verdict
        kinds.add((clear, fatrop > phase1.infeasible_above))
        if list(x0) in (CART_228, CART_603):
            assert not clear and value <= phase1.infeasible_above
    assert (True, True) in kinds and (False, True) in kinds  # both routes were taken


def test_a_small_phase1_violation_is_confirmed_on_the_ocp() -> None:
    """The cart-pendulum's sample 1007, first draw: the minimum violation IPOPT finds from
    both of its starts is 3.1e-3, above the threshold, yet IPOPT on the OCP converges
    from its cold start (the baseline's verdict: feasible). Below PHASE1_CONFIRM_BELOW the
    violation is not a verdict; the OCP decides, and the draw is accepted with IPOPT's
    cold solution as its first NLP, as in the baseline."""
    worker = _worker("cart_pendulum")
    phase1 = worker.decide.phase1
    assert phase1 is not None
    x0 = np.array(CART_1007)
    phase1._last = None
    value = phase1.solve_at(x0)[0]
    assert phase1.infeasible_above < value <= PHASE1_CONFIRM_BELOW
    cold = worker.reference.solve(x0)
    assert cold.success
    decision = worker.decide(x0)
    assert decision.feasible and decision.how == "phase1+reference"
    assert decision.solution is not None
    np.testing.assert_array_equal(decision.solution.u, cold.u)


@pytest.mark.parametrize(("name", "trusted"), [("quadruple_tank", True), ("cart_pendulum", False)])
def test_prepare_runs_the_trust_check_before_any_decision(name: str, trusted: bool) -> None:
    """Worker.prepare (a bench's untimed warm-up) leaves FATROP built and its trust check
    decided, with the verdict the first decision would reach (quadruple tank: trusted;
    cart-pendulum: refused), so that no timed run pays for it."""
    _worker.cache_clear()  # a worker no other test has asked a phase-1 question yet
    worker = _worker(name)
    phase1 = worker.decide.phase1
    assert phase1 is not None and phase1._trusted is None and phase1._fatrop is None
    with large_sources(False):
        worker.prepare()
    assert phase1._fatrop is not None
    assert phase1._trusted is trusted
    assert phase1._fatrop_trusted() is trusted


def test_the_benchs_warm_up_prepares_a_config_as_written() -> None:
    """bench.prepare_machine takes the config as the user wrote it (a computed terminal
    set, resolved here as the runner resolves it) and leaves the trust check decided."""
    exp = load_config(CONFIGS / "systems" / "quadruple_tank.yaml")
    data = exp.model_dump(mode="json")
    data["solver"]["sqp"]["compiled"] = "off"
    with large_sources(False):
        worker = prepare_machine(type(exp).model_validate(data))
    phase1 = worker.decide.phase1
    assert phase1 is not None and phase1._trusted is True
