"""Dynamics of every registered system against hand-computed steps; YAML systems; plugins."""

from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import yaml

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import apply_overrides, load_config, read_yaml
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.core.problem import Problem
from satmpc_bench.core.systems import Model, equilibrium, get_system
from satmpc_bench.core.systems.expressions import FLOAT_OPS
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.storage.runs import read_run
from tests.helpers import CONFIGS, assert_same_results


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


# ------------------------------------------------------------------ the library


def _problem(name: str) -> Problem:
    from satmpc_bench.config.problem import problem_of, resolve_terminal

    exp, _ = resolve_terminal(load_config(CONFIGS / "smoke" / f"{name}.yaml"))
    return problem_of(exp)


def test_cstr_euler_step_by_hand() -> None:
    # dcA/dt = Q/V (cAf - cA) - kr cA, dcB/dt = Q/V (cBf - cB) + kr cA (Diehl et al.)
    # at cA = 0.3, cB = 0.6, Q = 10: dcA = 1.0*0.7 - 0.36 = 0.34, dcB = -0.6 + 0.36 = -0.24
    s = get_system("cstr")
    m = Model(s, s.defaults, "euler", 0.1, (0.5, 0.5), (12.0,))
    # deviation variables about (0.5, 0.5; 12): x~ = (-0.2, 0.1), u~ = -2
    got = m.step(np.array([-0.2, 0.1]), np.array([-2.0]))
    np.testing.assert_allclose(got, [0.334 - 0.5, 0.576 - 0.5], rtol=0, atol=1e-15)


def test_cart_pendulum_at_upright_rest_by_hand() -> None:
    # theta = omega = v = 0: v' = F / M = 1.1, omega' = F / (l M) = 1.375 (M = 1, l = 0.8)
    s = get_system("cart_pendulum")
    m = Model(s, s.defaults, "euler", 0.05)
    got = m.step(np.zeros(4), np.array([1.1]))
    np.testing.assert_allclose(got, [0.0, 0.0, 0.05 * 1.1, 0.05 * 1.375], rtol=0, atol=1e-15)
    # gravity alone: omega' = (M + m) g sin(theta) / (l (M + m - m cos^2)) at theta = 0.1
    th = 0.1
    den = 1.1 - 0.1 * np.cos(th) ** 2
    want = [0.0, th, 0.05 * (0.1 * 9.81 * np.cos(th) * np.sin(th)) / den,
            0.05 * (1.1 * 9.81 * np.sin(th)) / (0.8 * den)]  # fmt: skip
    np.testing.assert_allclose(m.step(np.array([0, th, 0, 0]), np.zeros(1)), want, atol=1e-15)


def test_quadruple_tank_by_hand_and_its_exact_equilibrium() -> None:
    s = get_system("quadruple_tank")
    p = s.defaults
    h, v = (12.4, 12.7, 1.8, 1.4), (3.0, 3.0)
    # Johansson eq. (1), dh1/dt = (-a1 sqrt(2 g h1) + a3 sqrt(2 g h3) + gamma1 k1 v1) / A1
    d1 = (-0.071 * np.sqrt(2 * 981 * 12.4) + 0.071 * np.sqrt(2 * 981 * 1.8) + 0.7 * 3.33 * 3) / 28
    d4 = (-0.057 * np.sqrt(2 * 981 * 1.4) + 0.3 * 3.33 * 3) / 32
    m = Model(s, p, "euler", 1.0)
    got = m.step(np.array(h), np.array(v))
    assert got[0] == pytest.approx(12.4 + d1, abs=1e-13)
    assert got[3] == pytest.approx(1.4 + d4, abs=1e-13)
    # The published point is rounded: the exact one for v = (3, 3) differs.
    x_eq = equilibrium(s, p, h, v)
    assert np.max(np.abs(s.rhs(list(x_eq), list(v), p, FLOAT_OPS))) < 1e-12
    assert np.max(np.abs(x_eq - np.array(h))) > 0.1  # h3: 1.634 vs 1.8


def test_van_de_vusse_equilibrium_and_one_derivative_by_hand() -> None:
    s = get_system("van_de_vusse")
    p = s.defaults
    x = [1.0, 0.5, 120.0, 110.0]
    k1 = 1.287e12 * np.exp(-9758.3 / 393.15)
    k3 = 9.043e9 * np.exp(-8560.0 / 393.15)
    d_ca = 18.0 * (5.1 - 1.0) - k1 * 1.0 - k3 * 1.0
    d_tk = (-4500.0 + 4032.0 * 0.215 * 10.0) / (5.0 * 2.0)
    got = s.rhs(x, [18.0, -4500.0], p, FLOAT_OPS)
    assert got[0] == pytest.approx(d_ca, rel=1e-13)
    assert got[3] == pytest.approx(d_tk, rel=1e-13)
    x_eq = equilibrium(s, p, s.operating_point[0], s.operating_point[1])  # type: ignore[index]
    assert np.max(np.abs(s.rhs(list(x_eq), [18.0, -4500.0], p, FLOAT_OPS))) < 1e-8


def test_rk4_on_a_linear_ode_is_the_taylor_polynomial(tmp_path: Path) -> None:
    """dx/dt = -a x: one RK4 step multiplies by 1 - ah + (ah)^2/2 - (ah)^3/6 + (ah)^4/24."""
    from satmpc_bench.core.systems.user import user_system

    s = user_system("decay", ["x"], ["u"], {"a": 2.0}, ["-a * x + u"], "continuous")
    z = 2.0 * 0.1
    for method, factor in (("rk4", 1 - z + z**2 / 2 - z**3 / 6 + z**4 / 24), ("euler", 1 - z)):
        got = Model(s, s.defaults, method, 0.1).step(np.array([1.5]), np.zeros(1))  # type: ignore[arg-type]
        assert got[0] == pytest.approx(1.5 * factor, rel=1e-14)


@pytest.mark.parametrize("name", ["cstr", "cart_pendulum", "quadruple_tank", "van_de_vusse"])
def test_symbolic_and_float_maps_agree(name: str) -> None:
    pb = _problem(name)
    n, m = pb.n, pb.m
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    f = ca.Function("f", [xs, us], [ca.vertcat(*pb.model.map(ca.vertsplit(xs), ca.vertsplit(us)))])
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.uniform(pb.box_min, pb.box_max)
        u = rng.uniform(pb.u_min, pb.u_max)
        np.testing.assert_allclose(
            pb.step(x, u), np.asarray(f(x, u)).ravel(), rtol=1e-13, atol=1e-13
        )
    np.testing.assert_allclose(pb.step(np.zeros(n), np.zeros(m)), np.zeros(n), atol=1e-9)


# ------------------------------------------------------------------ YAML and plugins


def test_paper_as_yaml_equals_the_registered_system(smoke_exp: Experiment, tmp_path: Path) -> None:
    yaml_exp = load_config(CONFIGS / "paper-as-yaml.yaml")
    data = smoke_exp.model_dump(mode="json")
    data["system"] = yaml_exp.system.model_dump(mode="json")
    out_yaml, out_reg = tmp_path / "yaml", tmp_path / "registered"
    small = {"samples": 12, "jobs": 1}
    run_experiment(
        apply_overrides(Experiment.model_validate(data), **small), out_yaml, progress=False
    )
    run_experiment(apply_overrides(smoke_exp, **small), out_reg, progress=False)
    assert_same_results(out_yaml, out_reg)


PLUGINS = Path(__file__).resolve().parent / "plugins"


def test_entry_point_plugin_system(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A tiny installed-looking package (dist-info + entry point) registers a system."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    from satmpc_bench.core.systems import available

    assert "double_integrator" in available()
    data = read_yaml(CONFIGS / "smoke.yaml")
    data["system"] = {"name": "double_integrator", "params": {"h": 0.1}}
    data["cost"] = {"Q": [[1.0, 0.0], [0.0, 1.0]], "R": 1.0, "terminal": {"method": "auto"}}
    data["disturbance"]["bound"] = [0.001, 0.001]
    data["solver"]["feasibility"]["grid"] = 0
    data["sampling"]["n_samples"] = 4
    data["parallel"] = {"jobs": 1, "chunk_size": 2}
    path = tmp_path / "plugin.yaml"
    path.write_text(yaml.safe_dump(data))
    exp = load_config(path)
    manifest = run_experiment(exp, tmp_path / "run", progress=False)
    assert manifest["problem"]["origin"].startswith("plugin ")
    assert set(read_run(tmp_path / "run").samples["status"]) == {"ok"}


def test_plugin_that_raises_on_import_is_named(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.syspath_prepend(str(PLUGINS))
    monkeypatch.delitem(sys.modules, "satmpc_demo_plugin", raising=False)  # import it afresh
    monkeypatch.setenv("SATMPC_DEMO_PLUGIN_BROKEN", "1")
    data = read_yaml(CONFIGS / "smoke.yaml")
    data["system"] = {"name": "double_integrator"}
    path = tmp_path / "plugin.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"plugin 'double_integrator' .* failed to load"):
        load_config(path)
