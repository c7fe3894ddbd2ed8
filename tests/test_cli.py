"""The CLI through Typer's CliRunner: contracts of the files and of the JSON report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from satmpc_bench.interface.cli import app
from tests.helpers import CONFIGS

runner = CliRunner()

JSON_KEYS = {
    "distribution": {"lower_pct", "upper_pct", "other_pct", "n_feasible", "n_draws"},
    "table": {
        "n",
        "n_removed",
        "cost_classic",
        "cost_reuse",
        "cost_change_pct",
        "nlp_classic",
        "nlp_reuse",
        "nlp_saving_pct",
    },
    "overall": {"nlp_saving_pct", "nlp_saving_total_pct"},
}


def test_validate_ok() -> None:
    r = runner.invoke(app, ["validate", str(CONFIGS / "paper.yaml")])
    assert r.exit_code == 0, r.output
    assert "ok" in r.output
    # the solver plan, rendered from the same pure function the workers build from
    plan = next(line for line in r.output.splitlines() if line.startswith("solvers planned"))
    assert "closed loop:" in plan and "first:" in plan and "reference: ipopt" in plan


def test_validate_bad_is_one_line_exit_2(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text((CONFIGS / "paper.yaml").read_text().replace("horizon: 12", "horizon: -1"))
    r = runner.invoke(app, ["validate", str(p)])
    assert r.exit_code == 2
    assert r.output.strip().count("\n") == 0
    assert "horizon: Input should be greater than or equal to 1" in r.output
    assert "Traceback" not in r.output


def test_report_missing_dir(tmp_path: Path) -> None:
    r = runner.invoke(app, ["report", str(tmp_path / "nope")])
    assert r.exit_code == 2
    assert "no such run directory" in r.output


def test_report_bad_format(smoke_run: Path) -> None:
    r = runner.invoke(app, ["report", str(smoke_run), "--format", "xml"])
    assert r.exit_code == 2 and "--format" in r.output


def test_json_contract(smoke_run: Path) -> None:
    r = runner.invoke(app, ["report", str(smoke_run), "--format", "json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    for part in (rep, rep["paper"]):
        assert set(part["distribution"]) >= JSON_KEYS["distribution"]
        assert set(part["tables"]) == {
            "lower/nominal",
            "upper/nominal",
            "lower/disturbed",
            "upper/disturbed",
        }
        for t in part["tables"].values():
            assert set(t) >= JSON_KEYS["table"]
        assert set(part["overall"]) >= JSON_KEYS["overall"]
    # Every number of ours has its interval beside it.
    for t in rep["tables"].values():
        for k in JSON_KEYS["table"] - {"n", "n_removed"}:
            ci = t[f"{k}_ci"]
            assert ci is None or (len(ci) == 2 and ci[0] <= t[k] <= ci[1])
    assert isinstance(rep["flags"], list)


def test_parquet_contract(smoke_run: Path) -> None:
    s = pq.read_table(smoke_run / "samples.parquet")
    assert str(s.schema.field("sample_id").type) == "int64"
    x0_type = s.schema.field("x0").type
    assert pa.types.is_list(x0_type) and x0_type.value_type == pa.float64()
    # the class: one entry per input (one here), null where no first NLP was solved
    assert s.schema.field("bound").type == pa.list_(pa.string())
    ok = [b for b, st in zip(s.column("bound").to_pylist(), s.column("status").to_pylist(),
                             strict=True) if st == "ok"]  # fmt: skip
    assert ok and all(b in (["lower"], ["upper"], ["none"]) for b in ok)
    assert str(s.schema.field("sat_run").type) == "int64"
    t = pq.read_table(smoke_run / "trajectories.parquet")
    for col, typ in (
        ("sample_id", "int64"),
        ("controller", "string"),
        ("scenario", "string"),
        ("status", "string"),
        ("n_nlp", "int64"),
        ("cost", "double"),
        ("n_steps", "int64"),
        ("u_gap_max", "double"),
        ("u_gap_mean", "double"),
        ("retried_nlps", "list<element: int64>"),
        ("retried_from", "list<element: string>"),
    ):
        assert str(t.schema.field(col).type) == typ
    assert str(s.schema.field("first_retried_from").type) == "string"
    # every draw's decision: its route and seconds, one entry per draw
    routes, seconds = s.column("decision_routes").to_pylist(), s.column("decision_seconds")
    assert [len(r) for r in routes] == s.column("n_draws").to_pylist()
    assert [len(t) for t in seconds.to_pylist()] == s.column("n_draws").to_pylist()
    known = {"screen", "proof", "grid", "grid+first", "cell+first", "certificate", "quick test",
             "phase1", "phase1+reference", "reference"}  # fmt: skip
    assert {r for rs in routes for r in rs} <= known
    assert set(t.column("controller").to_pylist()) == {"classic", "reuse"}
    meta = json.loads(s.schema.metadata[b"satmpc_bench"])
    assert meta["schema_version"] == 4 and meta["config"]["name"] == "smoke"
    assert {"casadi", "numpy", "python"} <= set(meta["versions"])
    manifest = json.loads((smoke_run / "manifest.json").read_text())
    assert manifest["complete"] is True and manifest["wall_seconds"] > 0
    # Timings are this machine's: the manifest names the processor and every package.
    assert manifest["host"]["cpu"] and manifest["host"]["cpu"] != "unknown"
    packages = manifest["packages"]
    assert packages["casadi"] == meta["versions"]["casadi"] and "pydantic" in packages
    steps = pq.read_table(smoke_run / "steps.parquet").to_pandas()
    # Per-step NLP flags add up to the trajectory's NLP count.
    tr = t.to_pandas().set_index(["sample_id", "controller", "scenario"])
    got = steps.groupby(["sample_id", "controller", "scenario"])["nlp"].sum()
    ok = tr["status"] == "ok"
    assert (got[ok[ok].index] == tr.loc[ok, "n_nlp"]).all()


def test_run_refuses_existing_directory(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    r = runner.invoke(
        app, ["run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--samples", "1"]
    )
    assert r.exit_code == 2
    assert str(out) in r.output and "exists" in r.output
    assert (out / "keep.txt").read_text() == "mine"


def test_run_small_via_cli(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [
        "run",
        str(CONFIGS / "smoke.yaml"),
        "--out",
        str(out),
        "--samples",
        "3",
        "--jobs",
        "1",
        "--seed",
        "5",
        "--quiet",
    ]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "Table 1" in r.stdout
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["sampling"]["n_samples"] == 3
    assert manifest["config"]["sampling"]["seed"] == 5
    assert manifest["rows"]["samples"] == 3


def test_version() -> None:
    from satmpc_bench import __version__

    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"satmpc-bench {__version__}"


@pytest.mark.parametrize("command", ["run", "report", "validate", "plot"])
def test_help_has_examples(command: str) -> None:
    r = runner.invoke(app, [command, "--help"])
    assert r.exit_code == 0
    assert "Example: satmpc-bench" in r.output


def test_python_dash_m() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "satmpc_bench", "--help"], capture_output=True, text=True, check=True
    )
    assert "run" in out.stdout and "report" in out.stdout


def test_plot_via_cli(tmp_path: Path) -> None:
    fixture = Path(__file__).resolve().parent / "data" / "fixture-run"
    r = runner.invoke(app, ["plot", str(fixture), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "fig1-feasible-set.png").is_file()


def test_bench_times_a_config_against_its_baseline(tmp_path: Path) -> None:
    out = tmp_path / "figures" / "bench.json"
    r = runner.invoke(
        app, ["bench", "smoke", "--samples", "2", "--jobs", "1", "--json", str(out), "--quiet"]
    )
    assert r.exit_code == 0, r.output
    result = json.loads(out.read_text())
    fast, base = result["setups"]["fast"], result["setups"]["baseline"]
    assert result["speedup"] == pytest.approx(base["wall_seconds"] / fast["wall_seconds"])
    # the same two samples, decided alike, the same classes and trajectories
    assert result["agreement"]["same_samples"] is True
    assert result["agreement"]["samples_with_all_decisions_agreeing_share"] == 1.0
    assert result["agreement"]["same_class_share"] == 1.0
    assert result["agreement"]["trajectories_agreeing_share"] == 1.0
    assert fast["feasibility_decisions"] == base["feasibility_decisions"] >= 2
    assert "ratio (baseline wall / fast wall)" in r.output


def test_bench_refuses_an_unwritable_json_path_before_running() -> None:
    r = runner.invoke(app, ["bench", "smoke", "--json", "/proc/nonesuch/bench.json"])
    assert r.exit_code == 2
    assert (
        r.output.strip()
        == "error: /proc/nonesuch/bench.json: cannot write: No such file or directory"
    )


def test_a_repeated_first_setup_takes_the_median_of_its_walls() -> None:
    from satmpc_bench.config.reading import apply_overrides, load_config
    from satmpc_bench.execution.bench import baseline_of, compare_setups, summary

    exp = apply_overrides(load_config(CONFIGS / "smoke.yaml"), samples=2, jobs=1)
    result = compare_setups([("fast", exp), ("baseline", baseline_of(exp))], False, None, 3)
    walls = result["wall_seconds_runs"]["fast"]
    assert len(walls) == 3 and all(w > 0 for w in walls)
    fast, base = result["setups"]["fast"], result["setups"]["baseline"]
    assert fast["wall_seconds"] == sorted(walls)[1]
    assert result["speedup"] == pytest.approx(base["wall_seconds"] / sorted(walls)[1])
    assert result["agreement"]["trajectories_agreeing_share"] == 1.0
    assert "fast walls (first before baseline, the rest after)" in summary(result)
