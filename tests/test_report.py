"""Report numbers on synthetic results with a hand-computed answer."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from satmpc_bench.reporting.formats import FORMATS
from satmpc_bench.reporting.paper import PAPER
from satmpc_bench.reporting.render import render
from satmpc_bench.reporting.report import build_report


def _synthetic() -> tuple[pd.DataFrame, pd.DataFrame]:
    samples = pd.DataFrame(
        {
            "sample_id": [0, 1, 2, 3, 4],
            "status": ["ok", "ok", "ok", "ok", "no_feasible_draw"],
            "bound": [["lower"], ["lower"], ["upper"], ["none"], None],
            "n_draws": [3, 1, 4, 2, 10],
        }
    )
    rows = [
        # id, controller, scenario, status, n_nlp, cost
        (0, "classic", "nominal", "ok", 10, 1.0),
        (0, "reuse", "nominal", "ok", 8, 1.1),
        (1, "classic", "nominal", "ok", 14, 3.0),
        (1, "reuse", "nominal", "ok", 12, 3.1),
        (2, "classic", "nominal", "ok", 12, 2.0),
        (2, "reuse", "nominal", "ok", 6, 2.0),
        (3, "classic", "nominal", "ok", 4, 0.5),
        (3, "reuse", "nominal", "ok", 4, 0.5),
        (0, "classic", "disturbed", "ok", 11, 1.0),
        (0, "reuse", "disturbed", "ok", 9, 1.2),
        (1, "classic", "disturbed", "infeasible", 3, 0.4),
        (1, "reuse", "disturbed", "ok", 12, 3.3),
        (2, "classic", "disturbed", "ok", 12, 2.0),
        (2, "reuse", "disturbed", "state_violation", 6, 1.0),
    ]
    traj = pd.DataFrame(
        rows, columns=["sample_id", "controller", "scenario", "status", "n_nlp", "cost"]
    )
    return samples, traj


def test_hand_computed_tables() -> None:
    rep = build_report(*_synthetic())
    d = rep["distribution"]
    assert (d["lower_pct"], d["upper_pct"], d["other_pct"]) == (50.0, 25.0, 25.0)
    assert (d["n_feasible"], d["n_draws"]) == (4, 20)
    lo = rep["tables"]["lower/nominal"]
    assert (lo["n"], lo["n_removed"]) == (2, 0)
    assert lo["cost_classic"] == pytest.approx(2.0) and lo["cost_reuse"] == pytest.approx(2.1)
    assert lo["cost_change_pct"] == pytest.approx(5.0)
    assert (lo["nlp_classic"], lo["nlp_reuse"]) == (12.0, 10.0)
    assert lo["nlp_saving_pct"] == pytest.approx(100 * 2 / 12)
    up = rep["tables"]["upper/nominal"]
    assert up["nlp_saving_pct"] == pytest.approx(50.0) and up["cost_change_pct"] == pytest.approx(
        0.0
    )
    # A pair with a non-ok trajectory is removed as a whole, on either side.
    ld = rep["tables"]["lower/disturbed"]
    assert (ld["n"], ld["n_removed"], ld["nlp_classic"], ld["nlp_reuse"]) == (1, 1, 11.0, 9.0)
    ud = rep["tables"]["upper/disturbed"]
    assert (ud["n"], ud["n_removed"], ud["cost_classic"]) == (0, 1, None)
    o = rep["overall"]
    assert o["nlp_saving_pct"] == pytest.approx(0.5 * 100 * 2 / 12 + 0.25 * 50.0)
    assert o["nlp_saving_total_pct"] == pytest.approx(100 * (40 - 30) / 40)
    st = rep["statuses"]
    assert st["trajectories"]["disturbed/classic"] == {"infeasible": 1, "ok": 2}
    assert st["samples"] == {"ok": 4, "no_feasible_draw": 1}


def test_paper_overall_is_the_share_weighted_sum() -> None:
    t = PAPER["tables"]
    d = PAPER["distribution"]
    weighted = (
        d["lower_pct"] / 100 * t["lower/nominal"]["nlp_saving_pct"]
        + d["upper_pct"] / 100 * t["upper/nominal"]["nlp_saving_pct"]
    )
    assert round(weighted, 2) == PAPER["overall"]["nlp_saving_pct"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_renders(fmt: str) -> None:
    out = render(build_report(*_synthetic()), fmt)
    # CSV holds the numbers themselves, the text formats round them to 4 decimals.
    assert ("16.66666" if fmt == "csv" else "16.6667") in out or fmt == "json"
    if fmt == "json":
        data = json.loads(out)
        assert set(data["tables"]) == {
            "lower/nominal",
            "upper/nominal",
            "lower/disturbed",
            "upper/disturbed",
        }
        assert set(data["tables"]["lower/nominal"]) >= set(data["paper"]["tables"]["lower/nominal"])


def test_bootstrap_interval_matches_the_normal_theory() -> None:
    # n iid NLP counts with known spread: the 95 % interval of the mean is
    # mean +- 1.96 sd / sqrt(n) (CLT); the percentile bootstrap must agree to ~10 %.
    rng = np.random.default_rng(0)
    n = 4000
    c = rng.integers(5, 20, size=n).astype(float)
    samples = pd.DataFrame(
        {"sample_id": range(n), "status": "ok", "bound": [["lower"]] * n, "n_draws": 1}
    )
    traj = pd.concat(
        [
            pd.DataFrame({"sample_id": range(n), "controller": "classic", "scenario": "nominal",
                          "status": "ok", "n_nlp": c, "cost": 1.0, "solve_seconds": 0.01}),
            pd.DataFrame({"sample_id": range(n), "controller": "reuse", "scenario": "nominal",
                          "status": "ok", "n_nlp": c, "cost": 1.0, "solve_seconds": 0.01}),
        ]
    )  # fmt: skip
    t = build_report(samples, traj)["tables"]["lower/nominal"]
    lo, hi = t["nlp_classic_ci"]
    half = 1.96 * c.std(ddof=1) / np.sqrt(n)
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)
    assert lo < c.mean() < hi
    # Identical controllers: every change is exactly 0, so its interval collapses to 0.
    assert t["nlp_saving_pct_ci"] == [0.0, 0.0] and t["cost_change_pct_ci"] == [0.0, 0.0]
    assert t["time_saving_pct"] == 0.0


def test_flags_name_paper_values_outside_our_interval() -> None:
    rep = build_report(*_synthetic())
    # One upper-bound pair saving exactly 50 %: its interval is [50, 50], the paper's 29.3 % out.
    assert "upper/nominal.nlp_saving_pct" in rep["flags"]
    # Four samples: the share interval is wide enough to hold the paper's 12.5 %.
    assert "distribution.lower_pct" not in rep["flags"]
    assert "* paper value outside" in render(rep, "text")


GOLDEN_TEXT = Path(__file__).resolve().parent / "data" / "report-synthetic.txt"


def test_text_report_golden() -> None:
    samples, traj = _synthetic()
    traj = traj.assign(solve_seconds=traj["n_nlp"] * 0.002)
    got = render(build_report(samples, traj), "text")
    if not GOLDEN_TEXT.exists():  # first run: write it, and fail so it gets reviewed
        GOLDEN_TEXT.write_text(got)
        pytest.fail(f"wrote {GOLDEN_TEXT}; review and commit it")
    assert got == GOLDEN_TEXT.read_text()


def test_text_report_fits_100_columns_and_keeps_every_number() -> None:
    samples, traj = _synthetic()
    traj = traj.assign(solve_seconds=traj["n_nlp"] * 0.002)
    rep = build_report(samples, traj, {"path": "/home/someone/studies/" + "x" * 50, "config": {}})
    text = render(rep, "text")
    assert max(len(line) for line in text.splitlines()) <= 100
    # Every number of the side-by-side markdown tables is in the text report too.
    number = re.compile(r"-?\d+\.\d+\*?|\b\d+\b")
    assert Counter(number.findall(render(rep, "markdown"))) <= Counter(number.findall(text))


@pytest.mark.parametrize("n", [1, 7, 2001, 30001])
def test_batched_resamples_are_the_one_shot_draw(n: int) -> None:
    """The bootstrap draws its resamples in batches (memory flat in n); the indices, and
    so every interval, are those of one (B, n) draw from the same seed."""
    from satmpc_bench.reporting.report import (
        BOOTSTRAP,
        BOOTSTRAP_SEED,
        batch_rows,
        resample_batches,
    )

    assert batch_rows(n) % 2 == 0
    if n > 1000:
        assert batch_rows(n) < BOOTSTRAP  # several batches
    one_shot = np.random.default_rng([BOOTSTRAP_SEED, 3, n]).integers(0, n, (BOOTSTRAP, n))
    batched = np.concatenate(list(resample_batches(n, salt=3)))
    np.testing.assert_array_equal(batched, one_shot)


def test_decision_routes_counted_and_timed_by_hand() -> None:
    """Every draw's route is counted once, with the median and total of its seconds; the
    text report shows a line per route (most used first) and one for all decisions."""
    samples, trajectories = _synthetic()
    samples["decision_routes"] = [
        ["phase1", "phase1", "certificate"], ["certificate"],
        ["screen", "phase1", "screen", "certificate"], ["phase1+reference", "certificate"],
        ["screen"] * 10,
    ]  # fmt: skip
    samples["decision_seconds"] = [
        [0.010, 0.030, 0.001], [0.002], [0.0001, 0.020, 0.0001, 0.003], [0.050, 0.004],
        [0.0001] * 10,
    ]  # fmt: skip
    rep = build_report(samples, trajectories)
    d = rep["decisions"]
    assert d["n"] == 20 and list(d["routes"]) == [
        "screen", "certificate", "phase1", "phase1+reference"
    ]  # fmt: skip
    screen, cert, phase1 = (d["routes"][k] for k in ("screen", "certificate", "phase1"))
    assert screen["n"] == 12 and screen["share_pct"] == pytest.approx(60.0)
    assert cert["n"] == 4 and cert["median_ms"] == pytest.approx(2.5)  # 1, 2, 3, 4 ms
    assert phase1["n"] == 3 and phase1["median_ms"] == pytest.approx(20.0)
    assert phase1["total_seconds"] == pytest.approx(0.060)
    assert d["total_seconds"] == pytest.approx(0.1212)
    assert d["median_ms"] == pytest.approx(0.1)  # 12 screened draws of 0.1 ms: the middle
    text = render(rep, "text")
    assert re.search(r"^  phase1 +3 +15\.0 +20\.000 +", text, re.M)
    assert re.search(r"^  all decisions +20 +100\.0 +0\.100 ", text, re.M)
    # a run without routes (schema version < 4) has no such section
    old = build_report(*_synthetic())
    assert old["decisions"] is None and "Feasibility decisions by route" not in render(old, "text")


def test_a_report_of_its_columns_is_the_report_of_every_column(smoke_run: Path) -> None:
    """A report reads only REPORT_COLUMNS (its memory at large sizes): the same report,
    every number, as from every column of a real run; and only those columns read."""
    from satmpc_bench.reporting.report import REPORT_COLUMNS
    from satmpc_bench.storage.runs import read_run

    full, part = read_run(smoke_run), read_run(smoke_run, columns=REPORT_COLUMNS)
    assert list(part.samples.columns) == list(REPORT_COLUMNS["samples"])
    assert list(part.trajectories.columns) == list(REPORT_COLUMNS["trajectories"])
    assert len(full.samples.columns) > len(part.samples.columns)
    meta = {"config": full.manifest.get("config", {})}
    a = build_report(full.samples, full.trajectories, meta)
    b = build_report(part.samples, part.trajectories, meta)
    assert a["decisions"] is not None and a["tables"]  # a run with routes and tables
    assert json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)
