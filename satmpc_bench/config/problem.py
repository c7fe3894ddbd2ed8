"""From a validated experiment to the plain problem data the solvers take.

The solvers (``ocp``), the feasibility tests and the closed loop know nothing of the
YAML schema: they take a :class:`~satmpc_bench.core.problem.Problem` of arrays. This module is
the one place that reads an :class:`~satmpc_bench.config.models.Experiment` for them: the
model about its equilibrium, the shifted bounds, and the terminal ingredients
(computed once, in the driver, when ``terminal: auto``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from satmpc_bench.config.models import Experiment
from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.core.problem import Problem
from satmpc_bench.core.systems import Model


def _shifted_bounds(exp: Experiment, model: Model) -> tuple[FloatArray, ...]:
    """(x_min, x_max, u_min, u_max, x shift) in the NLP's variables (about the equilibrium)."""
    c = exp.constraints
    shift_x = np.array(model.x_eq) if model.shifted else np.zeros(len(c.x_min))
    shift_u = np.array(model.u_eq) if model.shifted else np.zeros(len(c.u_min))
    return (
        np.array(c.x_min, dtype=float) - shift_x,
        np.array(c.x_max, dtype=float) - shift_x,
        np.array(c.u_min, dtype=float) - shift_u,
        np.array(c.u_max, dtype=float) - shift_u,
        shift_x,
    )


def problem_of(exp: Experiment) -> Problem:
    """The problem of an experiment whose terminal ingredients are known (P, alpha)."""
    if exp.cost.P is None or exp.cost.alpha is None:
        raise ValueError("terminal ingredients not resolved: call resolve_terminal first")
    model = exp.system.model()
    x_min, x_max, u_min, u_max, shift_x = _shifted_bounds(exp, model)
    c, box = exp.constraints, exp.sampling.box
    return Problem(
        model=model,
        x_min=x_min,
        x_max=x_max,
        u_min=u_min,
        u_max=u_max,
        Q=np.array(exp.cost.Q, dtype=float),
        R=np.array(exp.cost.R, dtype=float),
        P=np.array(exp.cost.P, dtype=float),
        alpha=float(exp.cost.alpha or 0.0),
        horizon=int(exp.horizon),
        box_min=np.array(box.x_min if box else c.x_min, dtype=float) - shift_x,
        box_max=np.array(box.x_max if box else c.x_max, dtype=float) - shift_x,
    )


def resolve_terminal(exp: Experiment) -> tuple[Experiment, dict[str, Any] | None]:
    """The experiment with P and alpha filled in (computed when ``terminal: auto``).

    Computed once, in the driver; workers receive the resolved experiment as plain data.
    Returns the experiment and the record of the computation (None when given).
    """
    if exp.cost.terminal.method == "given":
        return exp, None
    import hashlib
    from pathlib import Path

    from satmpc_bench.core.systems import terminal
    from satmpc_bench.native.cache import CASADI_VERSION
    from satmpc_bench.storage.memo import remembered

    model = exp.system.model()
    x_min, x_max, u_min, u_max, _ = _shifted_bounds(exp, model)
    K = None if exp.cost.terminal.K is None else np.array(exp.cost.terminal.K, dtype=float)
    Q, R = np.array(exp.cost.Q, dtype=float), np.array(exp.cost.R, dtype=float)
    kappa = exp.cost.terminal.kappa

    def compute() -> dict[str, Any]:
        return terminal.terminal_ingredients(
            model, Q, R, x_min, x_max, u_min, u_max, kappa=kappa, K=K
        ).record()

    # Remembered per machine (storage.memo): the same inputs and code give the same set.
    parts = terminal.terminal_key(model, Q, R, x_min, x_max, u_min, u_max, kappa, K)
    code = Path(terminal.__file__).read_bytes()
    versions = f"{CASADI_VERSION} {np.__version__}".encode()
    key = hashlib.sha256(b"\0".join([*parts, code, versions])).hexdigest()[:24]
    try:
        record, _ = remembered("terminal", key, compute)
    except terminal.TerminalError as err:
        raise ConfigError(f"cost.terminal: {err}") from None
    t = terminal.Terminal.from_record(record)
    data = exp.model_dump(mode="json")
    data["cost"] = {**data["cost"], "P": t.P.tolist(), "alpha": t.alpha,
                    "terminal": {**data["cost"]["terminal"], "method": "given"}}  # fmt: skip
    return Experiment.model_validate(data), t.record()


def preflight(exp: Experiment) -> tuple[Experiment, dict[str, Any] | None]:
    """Everything about the problem a run settles before its first sample: the terminal
    ingredients (computed where ``terminal: auto``: linearisation, stabilisability, LQR,
    Lyapunov, the level alpha) and the problem in the NLP's variables. ``validate``
    calls it too, so a config that validates does not fail at the start of ``run``; the
    solver setup is settled next (:func:`satmpc_bench.execution.plan.resolve_solver`).

    Returns the resolved experiment and the record of the terminal computation (None
    where given).
    """
    resolved, terminal = resolve_terminal(exp)
    problem_of(resolved)
    return resolved, terminal


def problem_record(exp: Experiment, terminal: dict[str, Any] | None) -> dict[str, Any]:
    """What the manifest says about the problem solved: model, shift, terminal set.

    States, bounds and the terminal set are in the NLP's variables: deviation variables
    about (x_eq, u_eq) when ``deviation_variables`` is true.
    """
    pb = problem_of(exp)
    return {
        **pb.model.record(),
        "x_min": pb.x_min.tolist(),
        "x_max": pb.x_max.tolist(),
        "u_min": pb.u_min.tolist(),
        "u_max": pb.u_max.tolist(),
        "P": pb.P.tolist(),
        "alpha": pb.alpha,
        "terminal": terminal or {"method": "given"},
    }
