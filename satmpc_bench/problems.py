"""From a validated experiment to the plain problem data the solvers take.

The solvers (``ocp``), the feasibility tests and the closed loop know nothing of the
YAML schema: they take a :class:`~satmpc_bench.ocp.Problem` of arrays. This module is
the one place that reads an :class:`~satmpc_bench.config.Experiment` for them: the
model about its equilibrium, the shifted bounds, and the terminal ingredients
(computed once, in the driver, when ``terminal: auto``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .config import Experiment
from .errors import ConfigError
from .ocp import Problem


def problem_of(exp: Experiment) -> Problem:
    """The problem of an experiment whose terminal ingredients are known (P, alpha)."""
    if exp.cost.P is None or exp.cost.alpha is None:
        raise ValueError("terminal ingredients not resolved: call resolve_terminal first")
    model = exp.system.model()
    c = exp.constraints
    box = exp.sampling.box
    x_eq, u_eq = np.array(model.x_eq), np.array(model.u_eq)
    shift_x = x_eq if model.shifted else 0.0
    shift_u = u_eq if model.shifted else 0.0
    return Problem(
        model=model,
        x_min=np.array(c.x_min, dtype=float) - shift_x,
        x_max=np.array(c.x_max, dtype=float) - shift_x,
        u_min=np.array(c.u_min, dtype=float) - shift_u,
        u_max=np.array(c.u_max, dtype=float) - shift_u,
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
    from .systems.terminal import TerminalError, terminal_ingredients

    model = exp.system.model()
    c = exp.constraints
    shift_x = np.array(model.x_eq) if model.shifted else 0.0
    shift_u = np.array(model.u_eq) if model.shifted else 0.0
    K = exp.cost.terminal.K
    try:
        t = terminal_ingredients(
            model,
            np.array(exp.cost.Q, dtype=float),
            np.array(exp.cost.R, dtype=float),
            np.array(c.x_min, dtype=float) - shift_x,
            np.array(c.x_max, dtype=float) - shift_x,
            np.array(c.u_min, dtype=float) - shift_u,
            np.array(c.u_max, dtype=float) - shift_u,
            kappa=exp.cost.terminal.kappa,
            K=None if K is None else np.array(K, dtype=float),
        )
    except TerminalError as err:
        raise ConfigError(f"cost.terminal: {err}") from None
    data = exp.model_dump(mode="json")
    data["cost"] = {**data["cost"], "P": t.P.tolist(), "alpha": t.alpha,
                    "terminal": {**data["cost"]["terminal"], "method": "given"}}  # fmt: skip
    return Experiment.model_validate(data), t.record()
