"""The notebook example of the docs (Getting started), run as written, in a temporary folder."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from satmpc_bench.config.reading import read_yaml
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.interface.api import RunResult, SweepResult, open_results, run_study
from tests.helpers import ROOT


def _example() -> str:
    text = (ROOT / "docs" / "getting-started.md").read_text()
    section = text.split("## In a notebook", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match is not None
    return match.group(1)


@pytest.mark.slow  # ~11 s: keeps make test within its 5-minute budget
def test_docs_notebook_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "smoke.yaml").write_text((ROOT / "configs" / "smoke.yaml").read_text())
    monkeypatch.chdir(tmp_path)
    scope: dict[str, object] = {}
    exec(compile(_example(), "getting-started.md", "exec"), scope)
    run = scope["run"]
    assert isinstance(run, RunResult) and len(run.samples) == 20
    assert run.manifest["config"]["closed_loop"]["max_reuse"] == 4
    assert isinstance(scope["report"], dict) and "tables" in scope["report"]  # type: ignore[operator]
    assert all(Path(f).exists() for f in scope["files"])  # type: ignore[attr-defined]
    assert isinstance(scope["same"], RunResult)
    overall = run.tables()["overall"]
    assert (
        overall.loc["nlp_saving_total_pct", "value"]
        == run.report()["overall"]["nlp_saving_total_pct"]
    )
    assert os.path.isdir(tmp_path / "results" / "notebook-demo")


def test_run_study_of_a_sweep_dict_and_bad_dicts(tmp_path: Path) -> None:

    data = read_yaml(ROOT / "configs" / "smoke.yaml")
    data["solver"]["feasibility"]["grid"] = 0
    data["parallel"] = {"jobs": 1, "chunk_size": 5}
    data["sweep"] = {"axes": {"closed_loop.max_reuse": [0, 3]}}
    sweep = run_study(data, tmp_path / "sweep", samples=6)
    assert isinstance(sweep, SweepResult)
    table = sweep.table()
    assert list(table["closed_loop.max_reuse"]) == [0, 3]
    assert table.loc[0, "nlp_saving_total_pct"] == 0.0
    assert {"nlp_saving_total_pct_lo", "nlp_saving_total_pct_hi"} <= set(table.columns)
    assert len(sweep.points()) == 2 and isinstance(open_results(tmp_path / "sweep"), SweepResult)
    bad = {k: v for k, v in data.items() if k != "sweep"} | {"horizon": 0}
    with pytest.raises(ConfigError, match=r"^<dict>: horizon: Input should be greater"):
        run_study(bad, tmp_path / "bad")
