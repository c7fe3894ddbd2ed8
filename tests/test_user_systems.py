"""Bad input for user systems and terminal sets: one line naming file, field, reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from satmpc_bench.config.reading import read_yaml
from satmpc_bench.core.systems import Model
from satmpc_bench.core.systems.expressions import CASADI_OPS, FLOAT_OPS, parse
from satmpc_bench.core.systems.terminal import dlqr, lyapunov, terminal_ingredients
from satmpc_bench.core.systems.user import user_system
from satmpc_bench.interface.cli import app
from tests.helpers import CONFIGS

runner = CliRunner()


def _yaml_paper() -> dict[str, Any]:
    data: dict[str, Any] = read_yaml(CONFIGS / "paper-as-yaml.yaml")
    return data


def _map(x1: str, x2: str = "x2 + h * x1") -> dict[str, str]:
    return {"x1": x1, "x2": x2}


BAD_SYSTEMS: list[tuple[str, dict[str, Any], str]] = [
    ("unknown name", {"map": _map("x1 + z")}, r"system\.map\.x1: unknown name 'z' \(column 6\)"),
    ("function", {"map": _map("system(x1)")}, r"function 'system' is not allowed \(allowed: abs"),
    ("attribute", {"map": _map("().__class__")}, r"map\.x1: attribute access is not allowed"),
    ("import", {"map": _map("__import__('os').system('x')")}, r"only plain function calls"),
    ("lambda", {"map": _map("(lambda: 1)()")}, r"only plain function calls|a lambda"),
    ("lambda2", {"map": _map("lambda: x1")}, r"map\.x1: a lambda is not allowed"),
    ("string", {"map": _map("'x1'")}, r"map\.x1: a string literal is not allowed"),
    ("overflow", {"map": _map("x1 + 10**10**10")}, r"exponent 1e\+10 is too large"),
    ("syntax", {"map": _map("x1 + * 2")}, r"map\.x1: syntax error: invalid syntax \(column 6\)"),
    ("count", {"map": ["x1"]}, r"system\.map: 1 equation\(s\) for 2 state\(s\)"),
    ("twice", {"states": ["x1", "x1"], "map": ["x1", "x1"]}, r"state 'x1' is named twice"),
    ("comprehension", {"map": _map("[x1 for x1 in x2]")}, r"a comprehension is not allowed"),
    ("keyword", {"map": _map("sin(x=x1)")}, r"sin takes 1 positional argument"),
    ("both", {"ode": _map("x1")}, r"either ode \(continuous\) or map \(discrete\), not both"),
    (
        "not an equilibrium",
        {"map": _map("x1 + 0.1", "x2"), "operating_point": {"x": [0.0, 0.0], "u": [0.0]}},
        r"operating_point: x = \[0.0, 0.0\] is not an equilibrium for u = \[0.0\]",
    ),
]


@pytest.mark.parametrize(
    ("what", "change", "message"), BAD_SYSTEMS, ids=[b[0] for b in BAD_SYSTEMS]
)
def test_bad_user_system_is_one_line_exit_2(
    tmp_path: Path, what: str, change: dict[str, Any], message: str
) -> None:
    data = _yaml_paper()
    data["system"].update(change)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    r = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and "Traceback" not in line
    assert line.startswith(f"error: {path}: ")
    assert __import__("re").search(message, line), line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        (
            "sampling.box",
            {"x_min": [-3.0, -1.0], "x_max": [1.0, 1.0]},
            r"sampling\.box: \[-3\.0, 1\.0\] in state 0 is not a box inside X",
        ),
        (
            "cost.terminal",
            {"method": "auto", "kappa": 1.0},
            r"cost\.terminal: no alpha > 0: the decrease condition",
        ),
        ("cost.P", None, r"cost: .*P is needed \(or terminal: \{method: auto\}\)"),
    ],
)
def test_bad_sampling_box_and_terminal(
    tmp_path: Path, field: str, value: Any, message: str
) -> None:
    data = read_yaml(CONFIGS / "smoke.yaml")
    section, key = field.split(".")
    if field == "cost.terminal":
        del data["cost"]["P"], data["cost"]["alpha"]
    if value is None:
        del data[section][key]
    else:
        data[section][key] = value
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    r = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and line.startswith(f"error: {path}: "), line
    assert __import__("re").search(message, line), line


def test_expressions_build_the_same_on_floats_and_symbols() -> None:
    e = parse("atan2(x, y) + max(x, 2) * exp(-y**2) / sqrt(abs(x) + 1)", ["x", "y"])
    import casadi as ca

    xs, ys = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("f", [xs, ys], [e({"x": xs, "y": ys}, CASADI_OPS)])
    for x, y in ((0.3, -1.2), (-2.0, 0.5), (3.0, 3.0)):
        want = np.arctan2(x, y) + max(x, 2) * np.exp(-(y**2)) / np.sqrt(abs(x) + 1)
        assert e({"x": x, "y": y}, FLOAT_OPS) == pytest.approx(want, rel=1e-15)
        assert float(f(x, y)) == pytest.approx(want, rel=1e-14)


# ------------------------------------------------------------------ terminal ingredients


def test_dlqr_and_lyapunov_against_closed_forms() -> None:
    # x+ = 2x + u, Q = R = 1: X = 2 + sqrt(5), K = -2X/(1+X) = -(1 + sqrt(5))/2.
    K = dlqr(np.array([[2.0]]), np.array([[1.0]]), np.eye(1), np.eye(1))
    assert K[0, 0] == pytest.approx(-(1 + np.sqrt(5)) / 2, rel=1e-12)
    A_K = np.array([[0.3, 0.2], [-0.1, 0.5]])
    S = np.array([[2.0, 0.3], [0.3, 1.0]])
    P = lyapunov(A_K, S)
    np.testing.assert_allclose(A_K.T @ P @ A_K - P, -S, atol=1e-12)


def test_terminal_set_of_a_linear_system_is_known_in_closed_form() -> None:
    """x+ = 2x + u: the decrease condition holds on every level (exactly -(kappa-1) l),
    so alpha = min(input bound, state box) = min(b^2 P / K^2, c^2 P), by hand."""
    s = user_system("scalar", ["x"], ["u"], {}, ["2 * x + u"], "discrete")
    model = Model(s, {})
    kappa = 1.5
    t = terminal_ingredients(model, np.eye(1), np.eye(1), np.array([-3.0]), np.array([3.0]),
                             np.array([-0.4]), np.array([0.5]), kappa=kappa)  # fmt: skip
    k = -(1 + np.sqrt(5)) / 2
    a_k = 2 + k
    p = kappa * (1 + k * k) / (1 - a_k * a_k)
    assert t.P[0, 0] == pytest.approx(p, rel=1e-10)
    alpha_u = 0.4**2 * p / k**2  # |K x| <= 0.4 on x^2 P <= alpha
    alpha_x = 3.0**2 * p
    assert t.alpha == pytest.approx(min(alpha_u, alpha_x), rel=1e-12)
    assert t.bound_by == "input bounds"
    assert t.max_decrease <= 0.0


def test_terminal_set_of_the_paper_system_meets_every_condition() -> None:
    from satmpc_bench.core.systems import get_system

    s = get_system("chen_allgower")
    model = Model(s, s.defaults)
    Q, R = np.eye(2) * 0.05, np.array([[0.1]])
    t = terminal_ingredients(model, Q, R, np.array([-2.0, -2.0]), np.array([2.0, 2.0]),
                             np.array([-0.5]), np.array([0.5]), kappa=2.506)  # fmt: skip
    # The paper's P is kappa ~ 2.5 times the LQR Lyapunov matrix (README): 4 digits.
    np.testing.assert_allclose(t.P, [[5.9353, 5.2774], [5.2774, 5.9353]], rtol=2e-3)
    # Independent check of the decrease condition on a fine shell of T.
    rng = np.random.default_rng(7)
    L = np.linalg.cholesky(np.linalg.inv(t.P))
    for r in (0.1, 0.5, 1.0):
        z = rng.standard_normal((2000, 2))
        x = (z / np.linalg.norm(z, axis=1, keepdims=True)) @ L.T * np.sqrt(r * t.alpha)
        for xi in x[:200]:
            u = t.K @ xi
            xn = model.step(xi, u)
            dec = xn @ t.P @ xn - xi @ t.P @ xi + xi @ Q @ xi + u @ R @ u
            assert dec <= 1e-12
            assert abs(u[0]) <= 0.5 + 1e-12
