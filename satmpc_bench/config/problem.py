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
    from satmpc_bench.core.systems.terminal import TerminalError, terminal_ingredients

    model = exp.system.model()
    x_min, x_max, u_min, u_max, _ = _shifted_bounds(exp, model)
    K = exp.cost.terminal.K
    try:
        t = terminal_ingredients(
            model,
            np.array(exp.cost.Q, dtype=float),
            np.array(exp.cost.R, dtype=float),
            x_min,
            x_max,
            u_min,
            u_max,
            kappa=exp.cost.terminal.kappa,
            K=None if K is None else np.array(K, dtype=float),
        )
    except TerminalError as err:
        raise ConfigError(f"cost.terminal: {err}") from None
    data = exp.model_dump(mode="json")
    data["cost"] = {**data["cost"], "P": t.P.tolist(), "alpha": t.alpha,
                    "terminal": {**data["cost"]["terminal"], "method": "given"}}  # fmt: skip
    return Experiment.model_validate(data), t.record()
