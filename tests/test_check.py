"""``satmpc-bench check``: the gate on table numbers.

Its numbers are checked against a second formulation (the report's own code), its
statistics against hand-derived values and a normal-theory test, its verdicts on runs
that did and did not change, and its exit codes, outputs and errors through the CLI.
The calibration over 20 seeds is ``make calibrate`` (docs: Use in CI).
"""

from __future__ import annotations

import json
import math
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from satmpc_bench.interface import api
from satmpc_bench.interface.cli import app
from satmpc_bench.reporting import check as ck
from satmpc_bench.reporting.report import build_report, class_labels
from satmpc_bench.storage.runs import file_digest, read_run
from tests.helpers import ROOT

runner = CliRunner()


def synthetic(n: int, seed: int, reuse_factor: float = 1.0, shift: float = 0.0) -> tuple[
    pd.DataFrame, pd.DataFrame
]:  # fmt: skip
    """A run's tables with heavy-tailed costs: classes drawn 15/30/55 %, lognormal costs,
    reuse costs a little above classic (times ``reuse_factor`` in the lower class)."""
    rng = np.random.default_rng(seed)
    bound = rng.choice(["lower", "upper", "none"], size=n, p=[0.15, 0.30, 0.55])
    samples = pd.DataFrame({
        "sample_id": np.arange(n), "status": "ok", "bound": [[b] for b in bound],
        "n_draws": rng.geometric(0.13, size=n), "x0": rng.uniform(-2, 2, (n, 2)).tolist(),
    })  # fmt: skip
    rows = []
    for scenario in ("nominal", "disturbed"):
        for i in range(n):
            cost = float(rng.lognormal(-1.0, 1.0)) + shift
            nlp = int(rng.integers(8, 18))
            extra = 1.0 + abs(float(rng.standard_t(3))) * 0.003
            factor = reuse_factor if bound[i] == "lower" else 1.0
            saved = int(rng.integers(0, 5)) if bound[i] != "none" else 0
            for ctrl, c, k in (
                ("classic", cost, nlp),
                ("reuse", cost * extra * factor, nlp - saved),
            ):
                rows.append({"sample_id": i, "controller": ctrl, "scenario": scenario,
                             "status": "ok", "cost": c, "n_nlp": k,
                             "solve_seconds": 1e-3 * k})  # fmt: skip
    return samples, pd.DataFrame(rows)


def test_numbers_from_sums_are_the_reports_numbers(smoke_run: Path) -> None:
    """Two formulations of every table number: the report's, and ratios of per-sample
    sums (what the permutation test resamples). They must agree."""
    r = read_run(smoke_run)
    rep = build_report(r.samples, r.trajectories, {"config": r.manifest["config"]})
    from_report = ck.report_numbers(rep)
    from_sums = ck._point(ck.sample_sums(r.samples, r.trajectories))
    assert len(from_sums) >= 25
    for key, value in from_sums.items():
        assert key in from_report, key
        expected = from_report[key]
        if expected is None:
            assert value is None, key
        else:
            assert value == pytest.approx(expected, rel=1e-12, abs=1e-12), key
    # and on heavy-tailed synthetic data, three classes present
    s, t = synthetic(900, 1)
    rep = build_report(s, t)
    for key, value in ck._point(ck.sample_sums(s, t)).items():
        assert value == pytest.approx(ck.report_numbers(rep)[key], rel=1e-12), key


def test_holm_by_hand() -> None:
    rows = [ck.Row(f"n{i}", 0.0, 0.0, 0.0, p_value=p) for i, p in enumerate([0.04, 0.001, 0.01])]
    out = {r.number: r.adjusted for r in ck._holm(rows, 0.05)}
    assert out == pytest.approx({"n1": 0.003, "n2": 0.02, "n0": 0.04})
    # step-down: the adjusted values never decrease along the sorted p-values
    rows = [ck.Row(f"n{i}", 0.0, 0.0, 1.0, p_value=p) for i, p in enumerate([0.011, 0.012])]
    out = {r.number: (r.adjusted, r.verdict) for r in ck._holm(rows, 0.05)}
    assert out["n0"] == (pytest.approx(0.022), "regression")
    assert out["n1"] == (pytest.approx(0.022), "regression")


def test_paper_bands_by_hand() -> None:
    """The paper's 0.295 % comes from the means 0.4407 and 0.442: with 0.442 standing for
    [0.4415, 0.4425) and 0.4407 for [0.44065, 0.44075), the percentage is anything in
    (0.4415 - 0.44075) / 0.44075 = 0.1702 % .. (0.4425 - 0.44065) / 0.44065 = 0.4198 %."""
    value, lo, hi = ck.paper_bands()["tables.upper/nominal.cost_change_pct"]
    assert value == 0.295
    assert lo == pytest.approx(100 * (0.4415 - 0.44075) / 0.44075, abs=1e-9)
    assert hi == pytest.approx(100 * (0.4425 - 0.44065) / 0.44065, abs=1e-9)
    # a printed share: its last digit's half, 12.5 % -> [12.45, 12.55]
    assert ck.paper_bands()["distribution.lower_pct"] == pytest.approx((12.5, 12.45, 12.55))


def test_permutation_p_value_matches_normal_theory_on_a_mean() -> None:
    """For a plain mean (mean classic NLPs of a class) on two independent runs, the
    permutation p-value is the two-sample z-test's to within resampling noise."""
    a_s, a_t = synthetic(3000, 2)
    b_s, b_t = synthetic(3000, 3)
    b_t = b_t.copy()
    lower = set(b_s.loc[class_labels(b_s) == "lower", "sample_id"])
    bump = (b_t["controller"] == "classic") & b_t["sample_id"].isin(lower)
    b_t.loc[bump & (b_t["sample_id"] % 7 == 0), "n_nlp"] += 2  # a small shift of the mean
    res = ck.permutation(ck.sample_sums(b_s, b_t), ck.sample_sums(a_s, a_t), permutations=4000)
    row = {r.number: r for r in res.rows}["tables.lower/nominal.nlp_classic"]
    assert "relabelling" in res.how
    lower_a = set(a_s.loc[class_labels(a_s) == "lower", "sample_id"])
    x = a_t[(a_t.controller == "classic") & (a_t.scenario == "nominal")
            & a_t.sample_id.isin(lower_a)]["n_nlp"]  # fmt: skip
    y = b_t[
        (b_t.controller == "classic") & (b_t.scenario == "nominal") & b_t.sample_id.isin(lower)
    ]["n_nlp"]
    z = (y.mean() - x.mean()) / math.sqrt(x.var() / len(x) + y.var() / len(y))
    p_normal = math.erfc(abs(z) / math.sqrt(2))
    assert row.difference == pytest.approx(y.mean() - x.mean(), rel=1e-12)
    assert 0.001 < p_normal < 0.5  # a regime where both are well resolved
    assert row.p_value == pytest.approx(p_normal, rel=0.35)


def test_same_distribution_passes_and_a_real_change_fails() -> None:
    a = ck.sample_sums(*synthetic(1500, 4))
    b = ck.sample_sums(*synthetic(1500, 5))
    same = ck.permutation(b, a, permutations=4000)
    assert not same.failed and all(r.p_value is not None for r in same.rows)
    # reuse costs 5 % more in the lower class: the cost change there must be caught
    s, t = synthetic(1500, 6, reuse_factor=1.05)
    moved = ck.permutation(ck.sample_sums(s, t), a, permutations=4000)
    failed = {r.number for r in moved.failed}
    assert "tables.lower/nominal.cost_change_pct" in failed
    assert not any(k.startswith("tables.upper") for k in failed)  # only what moved
    # paired: the same samples (same ids and x0), reuse 0.5 % dearer in the lower class
    s0, t0 = synthetic(1500, 7)
    t1 = t0.copy()
    lower = set(s0.loc[class_labels(s0) == "lower", "sample_id"])
    t1.loc[(t1["controller"] == "reuse") & t1["sample_id"].isin(lower), "cost"] *= 1.005
    paired = ck.permutation(ck.sample_sums(s0, t1), ck.sample_sums(s0, t0), permutations=4000)
    assert "sign flips" in paired.how
    assert "tables.lower/nominal.cost_change_pct" in {r.number for r in paired.failed}


def test_a_declared_tolerance_lets_a_small_move_pass() -> None:
    a = ck.sample_sums(*synthetic(1500, 4))
    s, t = synthetic(1500, 6, reuse_factor=1.05)
    key = "tables.lower/nominal.cost_change_pct"
    res = ck.permutation(ck.sample_sums(s, t), a, tols={key: 50.0})
    assert {r.number: r.verdict for r in res.rows}[key] == "within tolerance"


def _doctored(src: Path, dest: Path, factor: float) -> Path:
    """A copy of a run whose reuse costs are multiplied by ``factor``: a behaviour change."""
    shutil.copytree(src, dest)
    t = pd.read_parquet(dest / "trajectories.parquet")
    t.loc[t["controller"] == "reuse", "cost"] *= factor
    t.to_parquet(dest / "trajectories.parquet")
    manifest = json.loads((dest / "manifest.json").read_text())
    if "sha256" in manifest:  # as a run that computed these costs would have recorded
        manifest["sha256"]["trajectories"] = file_digest(dest / "trajectories.parquet")[1]
        (dest / "manifest.json").write_text(json.dumps(manifest))
    return dest


def test_cli_exact_mode_and_exit_codes(smoke_run: Path, tmp_path: Path) -> None:
    ok = runner.invoke(app, ["check", str(smoke_run), "--against", str(smoke_run)])
    assert ok.exit_code == 0, ok.output
    assert "no regression" in ok.output and "(exact)" in ok.output
    bad = _doctored(smoke_run, tmp_path / "doctored", 1.0 + 1e-6)
    junit = tmp_path / "ci" / "check.xml"
    res = runner.invoke(
        app, ["check", str(bad), "--against", str(smoke_run), "--junit", str(junit)]
    )
    assert res.exit_code == 1, res.output
    assert "REGRESSION" in res.output and "cost_reuse" in res.output
    suite = ET.parse(junit).getroot()
    cases = suite.findall("testcase")
    failures = [c for c in cases if c.find("failure") is not None]
    assert len(cases) == int(suite.get("tests", "0")) >= 25
    assert len(failures) == int(suite.get("failures", "0")) >= 1
    assert all("cost_reuse" in c.get("name", "") or "cost_change" in c.get("name", "")
               for c in failures)  # fmt: skip
    # the same move declared fine
    key = next(c.get("name") for c in failures)
    res = runner.invoke(app, ["check", str(bad), "--against", str(smoke_run), "--tol", f"{key}=1"])
    assert "within tolerance" in res.output
    md = runner.invoke(
        app, ["check", str(smoke_run), "--against", str(smoke_run), "-f", "markdown"]
    )
    assert md.exit_code == 0 and "| number |" in md.output


def test_cli_bad_input_is_one_line_and_exit_2(smoke_run: Path, tmp_path: Path) -> None:
    cases = [
        (["--against", str(tmp_path / "nothing")], "no such run directory"),
        (["--against", str(smoke_run), "--tol", "x"], "KEY=VALUE"),
        (["--against", str(smoke_run), "--tol", "overall.time_saving_total_pct=1"], "timings"),
        (["--against", str(smoke_run), "--tol", "nope=1"], "not a number of this run"),
        (["--against", str(smoke_run), "--alpha", "2"], "--alpha"),
        (["--against", str(smoke_run), "-f", "xml"], "--format"),
    ]
    not_json = tmp_path / "x.json"
    not_json.write_text("[1, 2]")
    cases.append((["--against", str(not_json)], "not a report JSON"))
    checks = tmp_path / "checks.yaml"
    checks.write_text("tolerances: {a: b}\n")
    cases.append((["--against", str(smoke_run), "--checks", str(checks)], "is not a number"))
    for args, words in cases:
        res = runner.invoke(app, ["check", str(smoke_run), *args])
        assert res.exit_code == 2, (args, res.output)
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and words in lines[0], args
        assert "Traceback" not in res.output


def test_against_a_report_json(smoke_run: Path, tmp_path: Path) -> None:
    """A report JSON of the same run is the same config: exact; of a changed run, a
    z-test from the intervals."""
    doc = tmp_path / "ref.json"
    doc.write_text(api.report(smoke_run, "json"))
    same = api.check(smoke_run, str(doc))
    assert same.code == 0 and "(exact)" in same.text
    bad = _doctored(smoke_run, tmp_path / "doctored", 1.0 + 1e-6)
    assert api.check(bad, str(doc)).code == 1


def test_check_against_the_paper_fails_on_a_broken_run(tmp_path: Path) -> None:
    """Not only a pass: the paper gate catches a run whose reuse costs are 10 % off."""
    bad = _doctored(ROOT / "results/paper", tmp_path / "bad", 1.10)
    out = api.check(bad, "paper")
    assert out.code == 1 and "cost_change_pct" in out.text


def test_todays_code_gives_the_reference_run_and_the_papers_numbers(tmp_path: Path) -> None:
    """The project's own gate: the full paper study, run now, against the committed
    results/paper (exact: same config and seed) and against the paper's tables."""
    from satmpc_bench.config.reading import load_config
    from satmpc_bench.execution.runner import run_experiment

    out = tmp_path / "paper"
    run_experiment(load_config(ROOT / "configs/paper.yaml"), out, progress=False)
    exact = api.check(out, str(ROOT / "results/paper"))
    assert "(exact)" in exact.text, exact.text
    assert exact.code == 0, exact.text
    paper = api.check(out, "paper")
    assert paper.code == 0, paper.text


def test_the_documented_paper_disagreement_is_reported_as_known() -> None:
    """The lower-bound cost penalty (docs/findings.md) is named as a known disagreement,
    with whether it is significant, and does not fail the gate."""
    out = api.check(ROOT / "results/paper", "paper", fmt="json")
    doc = json.loads(out.text)
    rows = {r["number"]: r for r in doc["numbers"]}
    known = rows["tables.lower/nominal.cost_change_pct"]
    assert known["verdict"] == "known" and "docs/findings.md" in known["reason"]
    assert out.code == 0 and doc["passed"]
    assert sum(r["verdict"] == "known" for r in doc["numbers"]) == 2


def test_check_says_what_it_can_detect_and_warns_when_that_is_little() -> None:
    """Each tested number gets the smallest move its test catches with 80 % power at
    Holm's strictest level (alpha / m), from the spread of its null distribution; it
    shrinks as 1/sqrt(n); a check of tiny runs says a pass means little."""
    from statistics import NormalDist

    key = "tables.lower/nominal.cost_change_pct"
    res = ck.permutation(
        ck.sample_sums(*synthetic(1500, 5)), ck.sample_sums(*synthetic(1500, 4)), permutations=4000
    )
    m = sum(r.p_value is not None for r in res.rows)
    row = {r.number: r for r in res.rows}[key]
    assert row.interval is not None and row.detectable is not None
    sd = (row.interval[1] - row.interval[0]) / (2 * ck.Z95)
    z = NormalDist().inv_cdf(1 - ck.DEFAULT_ALPHA / (2 * m)) + NormalDist().inv_cdf(0.8)
    assert row.detectable == pytest.approx(z * sd, rel=1e-12)
    big = ck.permutation(
        ck.sample_sums(*synthetic(6000, 5)), ck.sample_sums(*synthetic(6000, 4)), permutations=4000
    )
    ratio = row.detectable / {r.number: r for r in big.rows}[key].detectable  # type: ignore[operator]
    assert ratio == pytest.approx(2.0, rel=0.25)  # four times the samples: half the move
    note = ck.power_note(res)
    assert note is not None and note.startswith("power: at these sample sizes")
    tiny = ck.permutation(
        ck.sample_sums(*synthetic(12, 9)), ck.sample_sums(*synthetic(12, 8)), permutations=2000
    )
    warning = ck.power_note(tiny)
    assert warning is not None and warning.startswith("warning: little power")
    text = ck.render_text(tiny)
    assert "detectable" in text.splitlines()[2] and warning in text
    assert ck.to_json(tiny)["power"] == warning
