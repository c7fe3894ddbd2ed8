"""Every library system end to end on its smoke config: run, report (every format), plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from satmpc_bench.config.reading import load_config
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.interface import api
from satmpc_bench.reporting.formats import FORMATS
from satmpc_bench.storage.runs import read_run
from tests.helpers import CONFIGS

SMOKE = sorted(p.stem for p in (CONFIGS / "smoke").glob("*.yaml"))


def test_every_system_has_a_config_and_a_smoke_config() -> None:
    systems = {p.stem for p in (CONFIGS / "systems").glob("*.yaml")}
    assert systems == set(SMOKE)
    assert {"chen_allgower", "cstr", "cart_pendulum", "quadruple_tank"} <= systems


# The slowest system's end-to-end smoke run is in make test-slow (the 5-minute budget);
# its solvers and config are checked in make test by test_systems.py.
@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n == "cart_pendulum" else n for n in SMOKE]
)
def test_smoke_run_report_plot(name: str, tmp_path: Path) -> None:
    exp = load_config(CONFIGS / "smoke" / f"{name}.yaml")
    if name == "chen_allgower":
        # The library solvers: the paper's system runs compiled in many tests of make
        # test, and its computed terminal set here is another problem, whose five
        # solvers this session's fresh compile cache would spend ~12 s of gcc on.
        sqp = exp.solver.sqp.model_copy(update={"compiled": "off"})
        exp = exp.model_copy(update={"solver": exp.solver.model_copy(update={"sqp": sqp})})
    out = tmp_path / name
    manifest = run_experiment(exp, out, progress=False)
    r = read_run(out)
    assert len(r.samples) == exp.sampling.n_samples
    assert set(r.samples["status"]) == {"ok"}  # every sample found a feasible state
    # Every trajectory ended with a status, and the nominal ones of this box reach T.
    nominal = r.trajectories[r.trajectories["scenario"] == "nominal"]
    assert len(nominal) == 2 * exp.sampling.n_samples
    assert (nominal["status"] == "ok").mean() >= 0.5
    prob = manifest["problem"]
    assert prob["system"] == exp.system.name and prob["alpha"] > 0
    if exp.cost.terminal.method == "auto":
        assert prob["terminal"]["bound_by"] in ("input bounds", "state box", "decrease condition")
    # Every feasible sample's u(0) class has one entry per input of the system.
    m = len(exp.constraints.u_min)
    ok = r.samples[r.samples["status"] == "ok"]
    assert all(len(b) == m and set(b) <= {"lower", "upper", "none"} for b in ok["bound"])
    for fmt in FORMATS:
        text = api.report(out, fmt)
        assert text.strip()
    rep = json.loads(api.report(out, "json"))
    assert (rep["paper"] is not None) == (exp.system.name == "chen_allgower")
    files = api.plot(out, tmp_path / "fig", states=None)
    assert len(files) == 6 and all(f.stat().st_size > 5000 for f in files)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cstr", "cart_pendulum", "quadruple_tank", "van_de_vusse"])
def test_fast_setup_equals_ipopt_everywhere(name: str, tmp_path: Path) -> None:
    """The central claim per system, on 20 samples: same draws, classes, NLPs, costs."""
    from satmpc_bench.config.reading import apply_overrides
    from satmpc_bench.execution.bench import agreement_of, baseline_of

    exp = apply_overrides(load_config(CONFIGS / "systems" / f"{name}.yaml"), samples=20)
    run_experiment(exp, tmp_path / "fast", progress=False)
    run_experiment(baseline_of(exp), tmp_path / "base", progress=False)
    agree = agreement_of(tmp_path / "fast", tmp_path / "base")
    assert agree["same_samples"] and agree["samples_with_all_decisions_agreeing_share"] == 1.0
    assert agree["same_class_share"] == 1.0
    if name != "cart_pendulum":
        assert agree["trajectories_agreeing_share"] == 1.0
        return
    # The pendulum's OCP has several local optima: a warm-started SQP and a cold IPOPT
    # can settle in different ones mid-trajectory. Both must then still reach T.
    a, b = read_run(tmp_path / "fast"), read_run(tmp_path / "base")
    keys = ["sample_id", "controller", "scenario"]
    m = a.trajectories.merge(b.trajectories, on=keys, suffixes=("_f", "_b"))
    differ = (m["n_nlp_f"] != m["n_nlp_b"]) | ~np.isclose(m["cost_f"], m["cost_b"], rtol=1e-6)
    assert (m.loc[differ, "status_f"] == m.loc[differ, "status_b"]).all()
