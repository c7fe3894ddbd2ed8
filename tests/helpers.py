"""What several test modules share: paths, configs made for a test, a worker, the table of
bad configs, and the check that two run directories hold the same results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pandas as pd
import yaml

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.problem import resolve_terminal
from satmpc_bench.config.reading import load_config, read_yaml
from satmpc_bench.core.problem import Solution
from satmpc_bench.execution.worker import Worker
from satmpc_bench.storage.runs import read_run

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

TIMING = {"decide_seconds", "decision_seconds", "first_seconds", "solve_seconds"}


def tables_without_timings(path: Path) -> dict[str, pd.DataFrame]:
    """The three tables of a run directory, timing columns dropped."""
    r = read_run(path)
    out = {"samples": r.samples, "trajectories": r.trajectories, "steps": r.steps()}
    return {k: v.drop(columns=[c for c in v.columns if c in TIMING]) for k, v in out.items()}


CONTROLLERS: list[Any] = [
    "reuse",
    {"policy": "reuse", "name": "reuse-every", "reuse_rule": "every"},
    {"policy": "reuse", "name": "reuse-run3", "min_run": 3, "max_reuse": 1},
    {"policy": "periodic", "name": "periodic-3", "every": 3},
    {"policy": "periodic", "name": "periodic-99", "every": 99},  # longer than N: N
]


def rows_of(worker: Worker, samples: range) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(trajectories, steps) of these samples."""
    acc: list[dict[str, list[Any]]] = [{}, {}]
    for i in samples:
        _, t, s = worker.run_sample(i)[0]
        for table, rows in zip(acc, (t, s), strict=True):
            for k, v in rows.items():
                table.setdefault(k, []).extend(v)
    return pd.DataFrame(acc[0]), pd.DataFrame(acc[1])


def library_sqpmethod(nlp: dict[str, Any]) -> ca.Function:
    """CasADi's library sqpmethod on ``nlp`` with qrqp, silent, at 1e-9: the independent
    judge of a compiled solver's answer (given as the start with its multipliers, it must
    accept it before any iteration)."""
    quiet = {"print_iter": False, "print_header": False, "print_info": False}
    options = {"qpsol": "qrqp", "print_time": False, "print_header": False,
               "print_iteration": False, "print_status": False, "error_on_fail": False,
               "tol_pr": 1e-9, "tol_du": 1e-9, "qpsol_options": quiet}  # fmt: skip
    return ca.nlpsol("check", "sqpmethod", nlp, options)


def worker_for(config: Path, samples: int | None = None, **solver: Any) -> Worker:
    """A worker of ``config`` with every controller and disturbed loops for all samples;
    ``samples``: the run's size, which decides whether large solvers are compiled."""
    exp = resolve_terminal(load_config(config))[0]
    data = exp.model_dump(mode="json")
    if samples is not None:
        data["sampling"]["n_samples"] = samples
    data["controllers"] = CONTROLLERS
    data["disturbance"] = {**data["disturbance"], "enabled": True, "samples": "all"}
    data["solver"]["sqp"].update(solver)
    return Worker(Experiment.model_validate(data))


def two_inputs_config(tmp: Path) -> Path:
    """The paper's system with a second input on x2 (two inputs, both saturating)."""
    data = read_yaml(CONFIGS / "paper-as-yaml.yaml")
    data["system"]["inputs"] = ["u1", "u2"]
    data["system"]["map"] = {
        "x1": "x1 + h * x2 + h * (mu + (1.0 - mu) * x1) * u1",
        "x2": "x2 + h * x1 + h * (mu - 4.0 * (1.0 - mu) * x2) * u1 + h * u2",
    }
    data["constraints"].update(u_min=[-0.5, -0.1], u_max=[0.5, 0.1])
    data["cost"]["R"] = [[0.1, 0.0], [0.0, 0.1]]
    data["solver"]["feasibility"]["grid"] = 0
    path = tmp / "two-inputs.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


BAD: list[tuple[str, Any, str]] = [
    ("horizonn", 12, r": horizonn: unknown key; did you mean horizon\?$"),
    # the paper's config states the fast solvers: the baseline preset cannot take them
    ("solver.preset", "baseline", r"solver: .*preset baseline sets first: ipopt; remove first"),
    ("solver.preset", "fast", r"solver\.preset: Input should be 'baseline'"),
    ("sampling.n_sample", 5, r"sampling\.n_sample: unknown key; did you mean n_samples\?$"),
    ("horizon", "twelve", r"horizon: Input should be a valid integer"),
    ("horizon", 0, r"horizon: Input should be greater than or equal to 1"),
    ("sampling.n_samples", 0, r"sampling\.n_samples: Input should be greater than or equal to 1"),
    ("parallel.jobs", 0, r"parallel: .*jobs must be >= 1 or -1"),
    ("cost.alpha", 0.0, r"cost\.alpha: Input should be greater than 0"),
    ("cost.Q", [[0.05, 0.0]], r"Q must be 2x2"),
    ("cost.Q", [[0.05, 0.01], [0.0, 0.05]], r"cost\.Q is not symmetric"),
    ("cost.P", [[1.0, 2.0], [2.0, 1.0]], r"cost\.P is not positive definite"),
    ("cost.R", -0.1, r"cost\.R is not positive definite"),
    ("constraints.x_min", [2.0, -2.0], r"x_min\[0\] = 2.0 is not below x_max\[0\]"),
    ("constraints.u_min", [0.1], r"0 is not inside \[u_min\[0\], u_max\[0\]\]"),
    ("constraints.u_min", [-0.5, -0.5], r"u_min and u_max differ in length"),
    (
        "disturbance.bound",
        [-0.01, 0.01],
        r"disturbance\.bound\[0\]: Input should be greater than or equal to 0",
    ),
    ("system.name", "vdp", r"system: .*unknown system 'vdp'"),
    ("system.params", {"g": 9.81}, r"unknown parameter\(s\) \['g'\]"),
    # values, not just types: no boolean for a number, nothing infinite, sane sizes
    ("horizon", True, r"horizon: a boolean \(true/false\) is not a number"),
    ("horizon", 1_000_000_000, r"horizon: 1000000000 is more than 1000 \(the NLP is built"),
    ("constraints.x_min", [-2.0, True], r"constraints\.x_min\[1\]: a boolean"),
    ("system.params", {"h": True, "mu": 0.5}, r"system\.params\.h: a boolean"),
    ("cost.Q", [[float("inf"), 0.0], [0.0, 0.05]], r"cost\.Q\[0\]\[0\]: Input should be a finite"),
    ("cost.alpha", float("nan"), r"cost\.alpha: Input should be a finite number"),
    ("disturbance.bound", [0.01, float("inf")], r"disturbance\.bound\[1\]: .*finite"),
    ("sampling.n_samples", 10_000_000, r"step rows per controller, more than 1000000000"),
    ("closed_loop.max_steps", 1_000_000, r"closed_loop\.max_steps: 1000000 is more than"),
]


def set_dotted(d: dict[str, Any], dotted: str, value: Any) -> None:
    *path, last = dotted.split(".")
    for key in path:
        d = d[key]
    d[last] = value


def base_config() -> dict[str, Any]:
    return read_yaml(CONFIGS / "paper.yaml")


def assert_same_results(a: Path, b: Path, ignore: tuple[str, ...] = ()) -> None:
    """Identical Parquet contents, every column but the timings (and ``ignore``)."""
    ta, tb = tables_without_timings(a), tables_without_timings(b)
    for name in ta:
        left, right = ta[name], tb[name]
        drop = [c for c in ignore if c in left]
        pd.testing.assert_frame_equal(
            left.drop(columns=drop), right.drop(columns=drop), check_exact=True, obj=name
        )


# Feasible states of both classes and unsaturated ones (from the smoke run's samples).
STATES = [
    (1.004, -0.6015),
    (-0.227325, -0.110735),
    (0.815111, -1.971987),
    (0.859944, -1.971793),
    (0.687045, -0.329289),
    (0.912585, -0.646912),
    (-0.222416, 0.0845),
    (0.285381, -0.633347),
    (-0.915435, 0.979427),
    (1.069467, -1.260795),
]


class Replay:
    """A fake solver that answers the same plan at every state."""

    name = "replay"

    def __init__(self, u: np.ndarray) -> None:
        self.u = u

    def solve(self, x0: np.ndarray, guess: Solution | None = None) -> Solution:
        x = np.tile(x0, (len(self.u) + 1, 1))
        return Solution(self.u, x, True, "ok", 1, 0.0, self.name)
