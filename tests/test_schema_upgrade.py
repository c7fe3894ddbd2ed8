"""Runs written by older versions of the tool read in today's form (schema version 3):
a sample's class as a list (one entry per input), retries as fields, not text.

The committed reference runs are version 2, the plotting fixture version 1: both are
read here, and a hand-made version-2 table with every form of retry text is parsed back
into fields, value for value.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from satmpc_bench.storage import runs
from satmpc_bench.storage.runs import SCHEMA_VERSION, read_run
from tests.helpers import ROOT

FIXTURE = ROOT / "tests" / "data" / "fixture-run"


def test_the_committed_reference_run_reads_in_todays_form() -> None:
    r = read_run(ROOT / "results" / "paper")
    assert r.manifest["schema_version"] == 2 < SCHEMA_VERSION
    ok = r.samples[r.samples["status"] == "ok"]
    assert len(ok) == 5000
    assert {tuple(b) for b in ok["bound"]} == {("lower",), ("upper",), ("none",)}
    assert r.samples["first_retried_from"].isna().all()  # the paper's study has none
    assert not r.samples["first_status"].str.contains("retry").any()
    assert r.trajectories["retried_nlps"].map(len).sum() == 0


def test_a_version_one_run_reads_too() -> None:
    r = read_run(FIXTURE)
    assert r.manifest["schema_version"] == 1
    assert all(len(b) == 1 for b in r.samples.loc[r.samples["status"] == "ok", "bound"])


def test_version_two_retry_text_becomes_fields(tmp_path: Path) -> None:
    """Every form version 2 wrote: "<status> (retry from <start>)" in first_status,
    "NLP k (retry from <start>)" joined by "; " in a trajectory's detail (a failure's
    detail stays a detail), "upper,none" in bound (null where the sample is not ok)."""
    run = tmp_path / "v2"
    shutil.copytree(FIXTURE, run)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["schema_version"] = 2
    samples = pq.read_table(run / "samples.parquet").to_pandas()
    samples = samples.iloc[:3].copy()
    samples["status"] = ["ok", "ok", "no_feasible_draw"]
    samples["bound"] = ["upper,none", "lower", "none"]
    samples["first_status"] = ["Solve_Succeeded (retry from phase-1 solution)",
                               "Solve_Succeeded", None]  # fmt: skip
    traj = pq.read_table(run / "trajectories.parquet").to_pandas().iloc[:3].copy()
    traj["detail"] = [
        "NLP 4 (retry from shifted plan); NLP 9 (retry from LQR rollout)",
        "Infeasible_Problem_Detected",
        "",
    ]
    for name, df in (("samples", samples), ("trajectories", traj)):
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), run / f"{name}.parquet")
    # (the checksums in the manifest are the fixture's: read the tables directly)
    s = runs._read_table(run, "samples", 2)
    t = runs._read_table(run, "trajectories", 2)
    assert s["bound"].tolist() == [["upper", "none"], ["lower"], None]
    assert s["first_status"].tolist()[:2] == ["Solve_Succeeded", "Solve_Succeeded"]
    starts = [v if isinstance(v, str) else None for v in s["first_retried_from"]]
    assert starts[:2] == ["phase-1 solution", None]
    assert t["retried_nlps"].tolist() == [[4, 9], [], []]
    assert t["retried_from"].tolist() == [["shifted plan", "LQR rollout"], [], []]
    assert t["detail"].tolist() == ["", "Infeasible_Problem_Detected", ""]
    assert isinstance(s, pd.DataFrame)
