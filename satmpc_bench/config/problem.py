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

FAST_SETUP = (
    "SQP for the first and the closed-loop NLPs (warm-started; IPOPT as reference and "
    "fallback, retried from other starts before any NLP counts as infeasible), feasibility "
    "by a quick SQP test whose certificate is a feasible plan, a proven outer bound of F "
    "and the phase-1 problem; compiled C where a compiler is found"
)


def resolve_solver(exp: Experiment) -> tuple[Experiment, str | None]:
    """The experiment with every ``auto`` solver choice made, and the one line saying
    which setup was chosen and why (None where the config chose everything itself).

    The fast setup gives the baseline's answers by construction where it can (a
    feasible verdict needs a certificate, an infeasible one a proof or the phase-1
    problem IPOPT's own verdict rests on, every failed SQP solve is answered by IPOPT)
    and measured everywhere else (``satmpc-bench bench CONFIG`` runs both and counts
    every disagreement). ``sqp.compiled`` and ``sqp.condensed`` are ``auto`` already:
    chosen per machine and problem where the solvers are built (the manifest records it).
    """
    s = exp.solver
    auto = [k for k in ("first", "closed_loop") if getattr(s, k) == "auto"]
    if s.feasibility.method == "auto":
        auto.append("feasibility.method")
    if not auto:
        return exp, None
    method = "sqp" if s.feasibility.method == "auto" else s.feasibility.method
    first = s.first if s.first != "auto" else ("sqp" if method == "sqp" else "ipopt")
    closed_loop = s.closed_loop if s.closed_loop != "auto" else "sqp"
    feasibility = s.feasibility.model_copy(update={"method": method})
    solver = s.model_copy(
        update={"first": first, "closed_loop": closed_loop, "feasibility": feasibility}
    )
    resolved = exp.model_copy(update={"solver": solver})
    if len(auto) == 3:
        line = (
            f"setup: fast, the default ({FAST_SETUP}); solver: {{preset: baseline}} asks for "
            "IPOPT everywhere"
        )
    else:
        chosen = ", ".join(f"{k}: {'sqp' if k != 'first' else first}" for k in auto)
        line = f"setup: {chosen} (auto: the fast choice where the config leaves it open)"
    return resolved, line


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


def preflight(exp: Experiment) -> tuple[Experiment, dict[str, Any] | None, str | None]:
    """Everything a run settles before its first sample, in the order it settles it: the
    terminal ingredients (computed where ``terminal: auto``: linearisation,
    stabilisability, LQR, Lyapunov, the level alpha), the solver setup, and the problem
    in the NLP's variables. ``validate`` calls it too, so a config that validates does not
    fail at the start of ``run``.

    Returns the resolved experiment, the record of the terminal computation (None where
    given) and the one line naming the solver setup (None where the config chose it).
    """
    resolved, terminal = resolve_terminal(exp)
    resolved, setup = resolve_solver(resolved)
    problem_of(resolved)
    return resolved, terminal, setup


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
