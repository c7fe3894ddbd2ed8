"""The policies in real closed loops: semantics pinned by properties, plugins, bad input.

One small study (the paper's system, the smoke config, disturbances for every sample)
runs every policy whose behaviour a property fixes; each property is checked on the
trajectories it produced, step for step. Solver answers are deterministic for a given
state and warm start, so "equals classic" means the same floats, not close ones.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from satmpc_bench.config.reading import load_config, read_yaml
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.reporting.report import build_report
from satmpc_bench.storage.runs import read_run
from tests.helpers import CONFIGS, ROOT

PLUGINS = Path(__file__).resolve().parent / "plugins"
N = 12  # the smoke config's horizon

CONTROLLERS: list[Any] = [
    "reuse",
    {"policy": "periodic", "name": "periodic-1", "every": 1},
    {"policy": "periodic", "name": "periodic-N", "every": N},
    {"policy": "event", "name": "event-0", "threshold": 0.0},
    {"policy": "event", "name": "event-inf", "threshold": math.inf},
    {"policy": "event", "name": "event", "threshold": 0.01},
    {"policy": "reuse+event", "threshold": 0.01},
    "rti",
    "one_step",  # the test plugin: plan() always 1
    {"policy": "wrong", "after": 3},  # the test plugin: an invalid plan at its 3rd NLP
]


def _config(tmp: Path, controllers: list[Any], samples: int = 16, **extra: Any) -> Path:
    data = read_yaml(CONFIGS / "smoke.yaml")
    data["controllers"] = controllers
    data["sampling"]["n_samples"] = samples
    data["disturbance"]["samples"] = "all"  # a disturbed loop for every sample
    data["parallel"] = {"jobs": 1, "chunk_size": 8}  # in this process: the plugin is on its path
    data.update(extra)
    path = tmp / "policies.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def policy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    mp = pytest.MonkeyPatch()
    mp.syspath_prepend(str(PLUGINS))
    try:
        tmp = tmp_path_factory.mktemp("policies")
        exp = load_config(_config(tmp, CONTROLLERS))
        run_experiment(exp, tmp / "run", progress=False)
    finally:
        mp.undo()
    return tmp / "run"


def _loops(run: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    r = read_run(run)
    return r.trajectories, r.steps()


def _same_loops(steps: pd.DataFrame, a: str, b: str, scenario: str) -> None:
    s = steps[steps["scenario"] == scenario]
    x = s[s["controller"] == a].sort_values(["sample_id", "k"]).reset_index(drop=True)
    y = s[s["controller"] == b].sort_values(["sample_id", "k"]).reset_index(drop=True)
    assert len(x) == len(y) > 0
    assert (x["sample_id"] == y["sample_id"]).all() and (x["k"] == y["k"]).all()
    assert (x["nlp"] == y["nlp"]).all(), f"{a} and {b} solve at different steps"
    for col in ("x", "u"):
        for p, q in zip(x[col], y[col], strict=True):
            assert (p is None) == (q is None)
            if p is not None:
                np.testing.assert_array_equal(p, q)


def _ok_first(t: pd.DataFrame) -> None:
    """Solver success first: the loops the properties compare ended ok (or as classic)."""
    statuses = t.groupby("controller")["status"].apply(lambda s: (s == "ok").mean())
    assert statuses["classic"] > 0.9, statuses


@pytest.mark.parametrize("policy", ["periodic-1", "one_step"])
@pytest.mark.parametrize("scenario", ["nominal", "disturbed"])
def test_applying_one_input_is_classic(policy_run: Path, policy: str, scenario: str) -> None:
    t, steps = _loops(policy_run)
    _ok_first(t)
    _same_loops(steps, "classic", policy, scenario)


def test_event_with_threshold_zero_resolves_every_step_under_disturbances(
    policy_run: Path,
) -> None:
    t, steps = _loops(policy_run)
    _ok_first(t)
    d = steps[(steps["scenario"] == "disturbed") & (steps["controller"] == "event-0")]
    applied = d[d["u"].notna()]
    assert len(applied) > 0 and applied["nlp"].all()
    _same_loops(steps, "classic", "event-0", "disturbed")


def test_nominal_event_with_infinite_threshold_is_periodic_every_n(policy_run: Path) -> None:
    t, steps = _loops(policy_run)
    _ok_first(t)
    _same_loops(steps, "event-inf", "periodic-N", "nominal")
    # ... and it solves once per horizon: at k = 0, N, 2N, ...
    e = steps[(steps["scenario"] == "nominal") & (steps["controller"] == "event-inf")]
    solved = e[e["nlp"]]
    assert (solved["k"] % N == 0).all()


def test_every_policy_starts_from_the_same_samples_and_first_nlp(policy_run: Path) -> None:
    _, steps = _loops(policy_run)
    first = steps[steps["k"] == 0]
    for (_, scenario), g in first.groupby(["sample_id", "scenario"]):
        assert g["controller"].nunique() == 1 + len(CONTROLLERS), scenario
        xs = np.array(g["x"].tolist())
        us = [u for u in g["u"] if u is not None]
        assert (xs == xs[0]).all()
        if us:  # the first NLP is shared: u(0) is the same for every policy
            assert all(np.array_equal(u, us[0]) for u in us)


def test_event_rule_reacts_to_the_prediction_error(policy_run: Path) -> None:
    """With threshold 0.01, a disturbance of at most 0.01 per state and step: the event
    rule keeps the plan at least sometimes and re-solves at least sometimes."""
    t, steps = _loops(policy_run)
    d = steps[(steps["scenario"] == "disturbed") & (steps["controller"] == "event")]
    applied = d[d["u"].notna()]
    assert 0 < applied["nlp"].mean() < 1
    e = t[(t["scenario"] == "disturbed") & (t["controller"] == "event")]
    c = t[(t["scenario"] == "disturbed") & (t["controller"] == "classic")]
    assert e["n_nlp"].sum() < c["n_nlp"].sum()


def test_rti_one_iteration_per_step_close_to_the_converged_input(policy_run: Path) -> None:
    t, _ = _loops(policy_run)
    r = t[t["controller"] == "rti"]
    c = t[t["controller"] == "classic"]
    assert (r["status"] == "ok").mean() > 0.9
    # No NLP skipped: within a step or two of classic's count per trajectory.
    merged = r.merge(c, on=["sample_id", "scenario"], suffixes=("_r", "_c"))
    assert (merged["n_nlp_r"] - merged["n_nlp_c"]).abs().max() <= 3
    # Every step after the shared first NLP has a gap to the converged u(0), small on
    # average on this smooth problem (bounds of 0.5): measured ~1e-3.
    assert r["u_gap_max"].notna().all()
    assert float(r["u_gap_mean"].mean()) < 0.01
    assert (t.loc[t["controller"] != "rti", "u_gap_max"].isna()).all()


def test_invalid_plugin_decision_is_a_status_naming_the_policy(policy_run: Path) -> None:
    t, _ = _loops(policy_run)
    w = t[t["controller"] == "wrong"]
    bad = w[w["status"] == "policy_error"]
    assert len(bad) > 0
    assert all("policy 'wrong'" in d and "plan() returned 0" in d for d in bad["detail"])
    # The run went on: every other policy has its trajectories.
    assert t.groupby("controller").size().nunique() == 1


def test_report_compares_every_policy_with_classic(policy_run: Path) -> None:
    r = read_run(policy_run)
    rep = build_report(r.samples, r.trajectories, r.manifest)
    pol = rep["policies"]
    labels = [c if isinstance(c, str) else c.get("name") or c["policy"] for c in CONTROLLERS]
    assert pol["order"] == labels
    for scenario in ("nominal", "disturbed"):
        row = pol[scenario]["periodic-1"]  # equals classic: nothing saved, nothing lost
        assert row["nlp_saving_pct"] == 0.0 and row["cost_change_pct"] == 0.0
        ev = pol[scenario]["periodic-N"]
        t = r.trajectories
        ok = set(t[(t.scenario == scenario) & (t.controller == "classic") & (t.status == "ok")]
                 .sample_id) & set(t[(t.scenario == scenario) & (t.controller == "periodic-N")
                                     & (t.status == "ok")].sample_id)  # fmt: skip
        c = t[(t.scenario == scenario) & (t.controller == "classic") & t.sample_id.isin(ok)]
        p = t[(t.scenario == scenario) & (t.controller == "periodic-N") & t.sample_id.isin(ok)]
        want = 100.0 * (c.n_nlp.mean() - p.n_nlp.mean()) / c.n_nlp.mean()
        assert ev["n"] == len(ok)
        assert ev["nlp_saving_pct"] == pytest.approx(want, rel=1e-12)
        lo, hi = ev["nlp_saving_pct_ci"]
        assert lo <= ev["nlp_saving_pct"] <= hi
    # The paper's pair keeps its tables (classic vs reuse) next to the comparison.
    assert set(rep["tables"]) == {"lower/nominal", "upper/nominal", "lower/disturbed",
                                  "upper/disturbed"}  # fmt: skip


# ------------------------------------------------------------------ bad input


def _bad(tmp: Path, controllers: list[Any]) -> str:
    with pytest.raises(ConfigError) as err:
        load_config(_config(tmp, controllers))
    return str(err.value)


def test_unknown_policy_lists_the_known_ones_plugins_included(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(PLUGINS))
    msg = _bad(tmp_path, ["evnt"])
    assert "controllers[0]: unknown policy 'evnt'" in msg
    for name in ("classic", "event", "periodic", "reuse", "reuse+event", "rti", "one_step"):
        assert name in msg


@pytest.mark.parametrize(
    ("controllers", "expected"),
    [
        ([{"policy": "event", "treshold": 0.1}], "policy 'event' takes no option 'treshold'"),
        ([{"policy": "event", "threshold": -0.1}], "option 'threshold': Input should be greater"),
        ([{"policy": "event", "threshold": float("nan")}], "option 'threshold'"),
        ([{"policy": "event", "threshold": "a lot"}], "option 'threshold': Input should be"),
        ([{"policy": "event"}], "option 'threshold': Field required"),
        ([{"policy": "periodic", "every": 0}], "option 'every'"),
        ([{"policy": "rti", "window": 3}], "policy 'rti' takes no option 'window'"),
        (["reuse", {"policy": "reuse"}], "two controllers are named 'reuse'"),
        ([{"policy": "event", "name": "a/b", "threshold": 1}], "name 'a/b'"),
    ],
)
def test_bad_controller_entries(tmp_path: Path, controllers: list[Any], expected: str) -> None:
    msg = _bad(tmp_path, controllers)
    assert str(tmp_path / "policies.yaml") in msg and expected in msg, msg
    assert len(msg.splitlines()) == 1


def test_a_plugin_that_raises_on_import_stops_the_run_with_one_line(tmp_path: Path) -> None:
    import os

    path = _config(tmp_path, ["one_step"])
    env = {**os.environ, "PYTHONPATH": str(PLUGINS), "SATMPC_DEMO_PLUGIN_BROKEN": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "satmpc_bench", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "policy plugin 'one_step'" in lines[0] and "failed to load" in lines[0]
    assert not (tmp_path / "o").exists()  # the run did not start


def test_old_configs_compare_classic_and_reuse(tmp_path: Path) -> None:
    exp = load_config(CONFIGS / "paper.yaml")
    assert exp.controllers is None
    assert [c.label for c in exp.controller_list()] == ["classic", "reuse"]
    reuse = exp.controller_list()[1]
    assert reuse.options == {"reuse_rule": "first", "min_run": 2, "max_reuse": None}
