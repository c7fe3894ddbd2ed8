"""The fast closed-loop solver (SQP + qrqp, warm-started) against the IPOPT reference."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from satmpc_bench.core.policies import saturation
from satmpc_bench.core.problem import Problem
from satmpc_bench.simulation.closed_loop import closed_loop
from satmpc_bench.solvers.fallback import FallbackSolver
from satmpc_bench.solvers.ipopt import IpoptSolver
from satmpc_bench.solvers.nlp import build_nlp
from satmpc_bench.solvers.sqp import SqpSolver
from tests.helpers import STATES


@pytest.fixture(
    scope="module",
    params=[False, pytest.param(True, marks=pytest.mark.native)],
    ids=["library", "compiled"],
)
def sqp(problem: Problem, request: pytest.FixtureRequest) -> SqpSolver:
    """Both solver paths: CasADi's library sqpmethod and the same as compiled C."""
    solver = SqpSolver(problem, compiled=request.param)
    assert solver.compiled == request.param  # native tests skip where no compiler is found
    return solver


@pytest.mark.parametrize("x0", STATES)
def test_same_inputs_and_class(
    problem: Problem, ipopt: IpoptSolver, sqp: SqpSolver, x0: tuple[float, float]
) -> None:
    x = np.array(x0)
    ref = ipopt.solve(x)
    assert ref.success, ref.status
    # Cold start. (Warm-starting from the converged primal with zero multipliers can
    # end in "Search_Direction_Becomes_Too_Small": the fallback covers that case.)
    fast = sqp.solve(x)
    assert fast.success, fast.status
    # IPOPT stops 1e-8 inside/outside active bounds; inputs agree far below the 1e-6 class tol.
    np.testing.assert_allclose(fast.u, ref.u, rtol=0, atol=1e-6)
    lo, hi = problem.u_min, problem.u_max
    assert saturation(fast.u, lo, hi, 1e-6) == saturation(ref.u, lo, hi, 1e-6)


@pytest.mark.parametrize("controller", ["classic", "reuse"])
@pytest.mark.parametrize("x0", STATES[:5])
def test_closed_loop_nlp_counts_and_costs_agree(
    problem: Problem, ipopt: IpoptSolver, sqp: SqpSolver, x0: tuple[float, float], controller: str
) -> None:
    x = np.array(x0)
    first = ipopt.solve(x)
    assert first.success
    ref = closed_loop(problem, ipopt, x, controller, first=first)  # type: ignore[arg-type]
    fast = closed_loop(
        problem, FallbackSolver(sqp, ipopt), x, controller, first=first, warm_start=True
    )  # type: ignore[arg-type]
    assert ref.status == fast.status == "ok"
    assert (ref.n_nlp, ref.n_steps) == (fast.n_nlp, fast.n_steps)
    np.testing.assert_array_equal(ref.nlp, fast.nlp)
    assert fast.cost == pytest.approx(ref.cost, rel=1e-6)
    assert all(name == "sqp" for name in fast.solvers[1:])


def test_fallback_answers_when_the_fast_solver_fails(problem: Problem, ipopt: IpoptSolver) -> None:
    crippled = SqpSolver(problem, max_iter=1)  # cannot converge from a cold start
    x = np.array(STATES[0])
    assert not crippled.solve(x).success
    sol = FallbackSolver(crippled, ipopt).solve(x)
    ref = ipopt.solve(x)
    assert sol.success and sol.solver == "ipopt" and sol.fallback
    np.testing.assert_array_equal(sol.u, ref.u)
    assert sol.seconds > ref.seconds * 0.5


def test_infeasible_state_fails_in_both(problem: Problem, ipopt: IpoptSolver) -> None:
    x = np.array([2.0, 2.0])
    sol = FallbackSolver(SqpSolver(problem, max_iter=5), ipopt).solve(x)
    assert not sol.success


def test_a_stalled_iterate_converged_to_precision_is_accepted() -> None:
    """sqpmethod's dual test is absolute (1e-10); on the cart-pendulum (objective gradient
    ~3e3) its stalled iterates at KKT points failed it and went to IPOPT. The scaled test
    accepts a dual residual up to 1e-10 max(1, |grad f|) and nothing else: here checked
    at a converged SQP solution, with its multipliers moved by hand."""
    from satmpc_bench.config.problem import problem_of, resolve_terminal
    from satmpc_bench.config.reading import load_config
    from satmpc_bench.solvers.buffered import BufferedSqp
    from tests.helpers import CONFIGS

    exp, _ = resolve_terminal(load_config(CONFIGS / "systems/cart_pendulum.yaml"))
    pb = problem_of(exp)
    sqp = BufferedSqp(pb, "ocp_sqp", hessian_approximation="exact", tol_pr=1e-10,
                      tol_du=1e-10, max_iter=50, min_step_size=1e-20)  # fmt: skip
    x0 = np.array([0.25, -0.12, 0.1, 0.1])
    ipopt = IpoptSolver(pb)
    ref = ipopt.solve(x0)
    assert ref.success and ref.w is not None
    _, ok, status, _, _ = sqp(ref.w, x0)
    assert ok and status == "Solve_Succeeded"  # converged by sqpmethod's own test
    assert sqp._converged_to_precision()
    assert sqp._scaled_test is not None

    def residuals() -> tuple[float, float, float]:
        assert sqp._scaled_test is not None
        out = np.asarray(sqp._scaled_test(sqp.w, sqp.p, sqp.g, sqp.lam_w, sqp.lam_g), float)
        return tuple(out.ravel().tolist())  # type: ignore[return-value]

    primal, dual, grad = residuals()
    assert primal < 1e-10 and dual < 1e-10 and grad > 1e3  # a big gradient, as claimed
    # The Lagrangian gradient is linear in lam_w: a shift of d in one entry moves the
    # dual residual by d there.
    lam = sqp.lam_w.copy()
    sqp.lam_w[0] = lam[0] + 1e-8  # absolute test fails (1e-8 > 1e-10), scaled passes
    assert residuals()[1] == pytest.approx(1e-8, rel=1e-2)
    assert sqp._converged_to_precision()
    sqp.lam_w[0] = lam[0] + 1e-10 * grad * 2  # twice the scaled threshold: rejected
    assert not sqp._converged_to_precision()
    sqp.lam_w[0] = lam[0]
    assert sqp._converged_to_precision()
    sqp.g[0] += 1e-9  # a dynamics residual of 1e-9: the primal test stays absolute
    assert residuals()[0] == pytest.approx(1e-9, rel=1e-2)
    assert not sqp._converged_to_precision()
    sqp.g[0] -= 1e-9
    sqp.w[0] = np.nan
    assert not sqp._converged_to_precision()


def test_a_warm_solve_that_fails_with_its_multipliers_is_restarted_without_them() -> None:
    """Van de Vusse near its operating point: from the shifted plan and multipliers
    sqpmethod stalls after 2 iterations (a recorded closed-loop warm start); the
    fallback solver tries the same plan without multipliers before IPOPT, which
    converges, to IPOPT's own cold-start answer (an independent solver and start)."""
    import json

    from satmpc_bench.config.problem import problem_of, resolve_terminal
    from satmpc_bench.config.reading import load_config
    from satmpc_bench.core.problem import Solution
    from tests.helpers import CONFIGS

    exp, _ = resolve_terminal(load_config(CONFIGS / "systems/van_de_vusse.yaml"))
    pb = problem_of(exp)
    data = json.loads((Path(__file__).parent / "data/vdv_restart.json").read_text())
    x0, w = np.array(data["x"]), np.array(data["w"])
    u, x = pb.layout.split(w, x0)
    warm = Solution(u, x, True, "guess", 0, 0.0, "shift", w=w,
                    lam_w=np.array(data["lam_w"]), lam_g=np.array(data["lam_g"]))  # fmt: skip
    sqp = SqpSolver(pb)  # the library solver: its status says why it stopped
    stalled = sqp.solve(x0, warm)
    assert not stalled.success and stalled.status == "Search_Direction_Becomes_Too_Small"
    ipopt = IpoptSolver(pb)
    sol = FallbackSolver(sqp, ipopt).solve(x0, warm)
    assert sol.success and sol.solver == "sqp" and not sol.fallback, sol.status
    assert sol.seconds > stalled.seconds * 0.5  # both attempts' time
    ref = ipopt.solve(x0)
    assert ref.success, ref.status
    assert sol.w is not None and ref.w is not None
    scale = np.maximum(1.0, np.abs(ref.w))  # inputs in the thousands (kJ/h)
    np.testing.assert_allclose(sol.w / scale, ref.w / scale, rtol=0, atol=1e-6)
    nlp, _ = build_nlp(pb)
    cost = ca.Function("J", [nlp["x"], nlp["p"]], [nlp["f"]])
    assert float(cost(sol.w, x0)) == pytest.approx(float(cost(ref.w, x0)), rel=1e-9)


@pytest.mark.parametrize("config", ["paper.yaml", "systems/quadruple_tank.yaml"])
def test_the_nlp_is_the_one_traced_stage_by_stage(config: str) -> None:
    """build_nlp traces the model's map once and calls it per stage; the NLP (objective
    and constraints) is the one tracing the map at every stage gives, to the byte of
    CasADi's serialisation, so generated code and cache keys do not change."""
    from satmpc_bench.config.problem import problem_of, resolve_terminal
    from satmpc_bench.config.reading import load_config
    from tests.helpers import CONFIGS

    pb = problem_of(resolve_terminal(load_config(CONFIGS / config))[0])
    nlp, _ = build_nlp(pb)
    m, block = pb.m, pb.n + pb.m
    w = ca.vertsplit(nlp["x"])
    Q, R, P = (ca.DM(a) for a in (pb.Q, pb.R, pb.P))
    xk, cost, g = nlp["p"], ca.SX(0), []
    for k in range(pb.horizon):
        u, x = (
            ca.vertcat(*w[k * block : k * block + m]),
            ca.vertcat(*w[k * block + m : (k + 1) * block]),
        )
        cost += ca.bilin(Q, xk, xk) + ca.bilin(R, u, u)
        g.append(x - ca.vertcat(*pb.model.map(ca.vertsplit(xk), ca.vertsplit(u))))
        xk = x
    cost += ca.bilin(P, xk, xk)
    g.append(ca.bilin(P, xk, xk))
    built = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).serialize()
    traced = ca.Function("nlp", [nlp["x"], nlp["p"]], [cost, ca.vertcat(*g)]).serialize()
    assert built == traced
