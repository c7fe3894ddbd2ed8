"""The fast setup by default: a config that says nothing about solvers gets it (one line
says so), gives the baseline's answers, and ``preset: baseline`` still asks for IPOPT."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from satmpc_bench.config.reading import parse_config, read_yaml
from satmpc_bench.execution.bench import agreement_of, baseline_of
from satmpc_bench.execution.plan import resolve_solver
from satmpc_bench.execution.runner import run_experiment
from tests.helpers import CONFIGS, ROOT


def _without_solver(samples: int = 12) -> dict[str, Any]:
    data = read_yaml(CONFIGS / "paper.yaml")
    data.pop("solver")
    data["sampling"]["n_samples"] = samples
    data["parallel"] = {"jobs": 1, "chunk_size": samples}
    return data


def test_no_solver_block_is_the_fast_setup() -> None:
    exp = parse_config(_without_solver(), ROOT / "test")
    assert (exp.solver.first, exp.solver.closed_loop) == ("auto", "auto")
    resolved, line = resolve_solver(exp)
    s = resolved.solver
    assert (s.first, s.closed_loop, s.feasibility.method) == ("sqp", "sqp", "sqp")
    assert line is not None and line.startswith("setup: fast, the default")
    assert "preset: baseline" in line


def test_stated_choices_are_kept_and_the_rest_is_named() -> None:
    data = _without_solver()
    data["solver"] = {"first": "ipopt"}
    resolved, line = resolve_solver(parse_config(data, ROOT / "test"))
    assert resolved.solver.first == "ipopt" and resolved.solver.closed_loop == "sqp"
    assert line == (
        "setup: closed_loop: sqp, feasibility.method: sqp (auto: the fast choice where the "
        "config leaves it open)"
    )
    base = baseline_of(parse_config(_without_solver(), ROOT / "test"))
    assert resolve_solver(base) == (base, None)
    assert (base.solver.first, base.solver.closed_loop) == ("ipopt", "ipopt")
    assert base.solver.feasibility.method == "ipopt"


def test_the_default_gives_the_baselines_answers(tmp_path: Path) -> None:
    exp = parse_config(_without_solver(), ROOT / "test")
    fast = run_experiment(exp, tmp_path / "fast", progress=False)
    assert fast["setup"].startswith("setup: fast")
    assert fast["config"]["solver"]["first"] == "auto"  # the config as given
    run_experiment(baseline_of(exp), tmp_path / "base", progress=False)
    agree = agreement_of(tmp_path / "fast", tmp_path / "base")
    assert agree["same_samples"]
    assert all(not where for where in agree["disagreements"].values()), agree
    assert agree["trajectories_agreeing_share"] == 1.0


def test_the_benchmarked_user_configs_have_no_solver_block() -> None:
    # docs/performance.md's "Fast by default" figures come from these: the defaults.
    for name in ("oscillator", "three_state"):
        path = ROOT / "benchmarks" / "configs" / f"{name}.yaml"
        data = read_yaml(path)
        assert "solver" not in data
        resolved, line = resolve_solver(parse_config(data, path))
        assert line is not None and line.startswith("setup: fast")
        assert resolved.solver.closed_loop == "sqp"
