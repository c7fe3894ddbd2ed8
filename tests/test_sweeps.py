"""Sweeps: expansion and validation, runs into point directories, the tidy report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from satmpc_bench.config.reading import read_yaml
from satmpc_bench.interface import api
from satmpc_bench.interface.cli import app
from satmpc_bench.storage.runs import read_run
from tests.helpers import CONFIGS

runner = CliRunner()


def _sweep(tmp_path: Path, sweep: dict[str, Any], **changes: Any) -> Path:
    data: dict[str, Any] = read_yaml(CONFIGS / "smoke.yaml")
    data["sweep"] = sweep
    data["parallel"] = {"jobs": 1, "chunk_size": 5}
    data["solver"]["feasibility"]["grid"] = 0
    data.update(changes)
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))  # axes keep their order
    return path


def test_sweep_runs_every_point_and_reports_them(tmp_path: Path) -> None:
    path = _sweep(tmp_path, {"axes": {"closed_loop.max_reuse": [0, 12], "horizon": [12]}})
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", str(path), "--out", str(out), "--samples", "10", "--quiet"])
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["complete"] and [p["values"] for p in manifest["points"]] == [
        {"closed_loop.max_reuse": 0, "horizon": 12},
        {"closed_loop.max_reuse": 12, "horizon": 12},
    ]
    runs = [read_run(out / "points" / p["slug"]) for p in manifest["points"]]
    # Common random numbers: both points drew the same samples.
    assert [list(x) for x in runs[0].samples["x0"]] == [list(x) for x in runs[1].samples["x0"]]
    rows = json.loads(api.report(out, "json"))["points"]
    assert rows[0]["nlp_saving_total_pct"] == 0.0  # nothing reused: exactly classic NMPC
    assert rows[1]["nlp_saving_total_pct"] > 0.0
    # Each point is an ordinary run directory, and the sweep renders in every format.
    assert "Table 2" in api.report(out / "points" / manifest["points"][1]["slug"])
    for fmt in ("text", "markdown", "csv", "latex"):
        assert "max_reuse" in api.report(out, fmt)
    # compare: two points share their samples, so the comparison is paired.
    a, b = (out / "points" / p["slug"] for p in manifest["points"])
    cmp = json.loads(api.compare(a, b, "json"))
    assert cmp["paired"] and cmp["n_common"] == 10
    saving = next(r for r in cmp["numbers"] if r["number"] == "nlp_saving_total_pct")
    assert saving["a"] == 0.0 and saving["difference"] == pytest.approx(
        rows[1]["nlp_saving_total_pct"]
    )
    lo, hi = saving["difference_ci"]
    assert lo <= saving["difference"] <= hi and hi > 0  # reuse can only save NLPs here
    assert saving["verdict"] == ("differs" if lo > 0 else "does not differ")
    same = next(r for r in cmp["numbers"] if r["number"] == "saturated_pct")
    assert same["difference"] == 0.0 and same["verdict"] == "does not differ"
    text = runner.invoke(app, ["compare", str(a), str(b)])
    assert text.exit_code == 0 and "paired over 10 common samples" in " ".join(text.output.split())
    other = runner.invoke(
        app, ["compare", str(a), str(CONFIGS.parent / "results" / "systems" / "cstr")]
    )
    assert other.exit_code == 2 and "not comparable" in other.output
    files = api.plot(out, tmp_path / "figs")
    assert [f.name for f in files] == ["sweep.png", "sweep.pdf"]
    assert all(f.stat().st_size > 5000 for f in files)
    # Resume at point level: a complete sweep resumes to the same place.
    r = runner.invoke(app, ["run", str(path), "--out", str(out), "--samples", "10", "--resume",
                            "--quiet"])  # fmt: skip
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(
    ("sweep", "message"),
    [
        ({"axes": {"closed_loop.nope": [1]}}, r"sweep\.axes: axis 'closed_loop\.nope': no such"),
        ({"axes": {"horizon": ["twelve"]}}, r"sweep point horizon = 'twelve': horizon: Input"),
        ({"axes": {"horizon": []}}, r"sweep\.axes\.horizon: the axis has no values"),
        (
            {"combine": "zip", "axes": {"horizon": [4, 6], "closed_loop.max_reuse": [1]}},
            r"zip axes differ in length \(horizon 2, closed_loop\.max_reuse 1\)",
        ),
        ({"axes": {}}, r"sweep\.axes: give at least one axis"),
        ({"axes": {"horizon": [4, 6, 8]}, "max_points": 2}, r"sweep has 3 points, more than"),
        (
            {"axes": {"horizon": [4]}, "bogus": 1},
            r"sweep\.bogus: unknown key \(known keys: combine, axes, max_points\)",
        ),
    ],
)
def test_bad_sweeps_are_one_line_exit_2(
    tmp_path: Path, sweep: dict[str, Any], message: str
) -> None:
    import re

    path = _sweep(tmp_path, sweep)
    r = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and line.startswith(f"error: {path}: "), line
    assert re.search(message, line), line
    assert not (tmp_path / "out" / "points").exists()


def test_a_huge_sweep_is_refused_before_any_point_is_built(tmp_path: Path) -> None:
    """Two long axes, ~2 million points: validate and run refuse at once (the count
    comes from the axes' lengths), with --yes too (beyond the hard limit)."""
    import time

    axes = {"horizon": list(range(2, 1416)), "closed_loop.max_reuse": list(range(1415))}
    path = _sweep(tmp_path, {"axes": axes})
    for args in (["validate", str(path)], ["run", str(path), "--yes", "--quiet",
                                           "--out", str(tmp_path / "o")]):  # fmt: skip
        t0 = time.perf_counter()
        r = runner.invoke(app, args)
        assert time.perf_counter() - t0 < 30  # no hang (a bound, not a benchmark)
        assert r.exit_code == 2, r.output
        assert "2000810 points" in r.output and "\n" not in r.output.strip()
    small = _sweep(tmp_path, {"axes": {"horizon": [4, 6, 8]}, "max_points": 2})
    r = runner.invoke(app, ["validate", str(small)])
    assert r.exit_code == 2 and "--yes" in r.output


@pytest.mark.slow  # ~8 s: keeps make test within its 5-minute budget
def test_report_of_a_partial_sweep_names_the_point(tmp_path: Path) -> None:
    path = _sweep(tmp_path, {"axes": {"horizon": [10, 12]}})
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", str(path), "--out", str(out), "--samples", "4", "--quiet"])
    assert r.exit_code == 0, r.output
    import shutil

    shutil.rmtree(out / "points" / "horizon=10")
    r = runner.invoke(app, ["report", str(out)])
    assert r.exit_code == 2 and "point horizon=10 is missing" in r.output


def test_points_that_differ_only_in_reuse_options_share_one_pass(tmp_path: Path) -> None:
    """Shared work: the same run directories as separate runs, samples computed once."""
    from satmpc_bench.config.reading import apply_overrides
    from satmpc_bench.config.sweeps import expand
    from satmpc_bench.execution.runner import run_experiment
    from tests.helpers import assert_same_results

    axes = {"closed_loop.reuse_rule": ["first", "every"], "closed_loop.max_reuse": [0, 3]}
    path = _sweep(tmp_path, {"axes": axes})
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", str(path), "--out", str(out), "--samples", "12", "--quiet"])
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "sweep.json").read_text())
    assert [sorted(g) for g in manifest["shared_work"]] == [
        sorted(p["slug"] for p in manifest["points"])
    ]
    _, points = expand(read_yaml(path), path, samples=12)
    for p in points:
        alone = tmp_path / "alone" / p.slug
        run_experiment(apply_overrides(p.exp), alone, progress=False)
        assert_same_results(out / "points" / p.slug, alone)
        m = json.loads((out / "points" / p.slug / "manifest.json").read_text())
        assert m["config"]["closed_loop"] == p.exp.closed_loop.model_dump(mode="json")
        assert len(m["shared_with"]) == 3
