"""The committed reference run (results/paper) against the paper, within sampling error.

Our run and the paper's are two independent samples of 5000 feasible initial states, so
a table value of ours differs from the paper's by sampling error of *both*. For each
statistic we estimate its standard error (SE) from our own per-sample data, take the SE
of the difference of two independent estimates of equal size as sqrt(2) * SE, and
accept |ours - paper| <= 4 * sqrt(2) * SE (a 4-sigma band: a failure means a real
discrepancy, not bad luck, at ~6e-5 probability per check). Shares use the binomial SE.
Ratios of means (savings, cost changes) use the delta method on the paired samples.
The paper's reported 17.033 % (Table 2) is checked as printed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from satmpc_bench.reporting.paper import PAPER
from satmpc_bench.reporting.report import build_report, class_labels, paired
from satmpc_bench.storage.runs import read_run

RUN = Path(__file__).resolve().parents[1] / "results" / "paper"
K = 4.0 * math.sqrt(2.0)


@pytest.fixture(scope="module")
def run() -> tuple[pd.DataFrame, pd.DataFrame]:
    r = read_run(RUN)
    return r.samples, r.trajectories


def _ratio_se(num: np.ndarray, den: np.ndarray) -> float:
    """SE of 100 * (mean(den) - mean(num)) / mean(den) by the delta method, paired samples."""
    n = len(num)
    mn, md = num.mean(), den.mean()
    # f = 1 - mn/md ; df/dmn = -1/md ; df/dmd = mn/md^2
    g = np.array([-1.0 / md, mn / md**2])
    cov = np.cov(np.vstack([num, den])) / n
    return 100.0 * float(np.sqrt(g @ cov @ g))


def test_reference_run_is_complete(run: tuple[pd.DataFrame, pd.DataFrame]) -> None:
    samples, traj = run
    assert len(samples) == 5000 and (samples["status"] == "ok").all()
    assert set(traj["controller"]) == {"classic", "reuse"}
    # Classic NMPC solves at every applied step.
    ok = traj[(traj["controller"] == "classic") & (traj["status"] == "ok")]
    assert (ok["n_nlp"] == ok["n_steps"]).all()


@pytest.mark.parametrize("bound", ["lower", "upper"])
def test_share_of_saturated_states(run: tuple[pd.DataFrame, pd.DataFrame], bound: str) -> None:
    samples, traj = run
    rep = build_report(samples, traj)
    p = PAPER["distribution"][f"{bound}_pct"] / 100.0
    se = 100.0 * math.sqrt(p * (1 - p) / len(samples))
    assert rep["distribution"][f"{bound}_pct"] == pytest.approx(100 * p, abs=K * se)


@pytest.mark.parametrize(
    "key", ["lower/nominal", "upper/nominal", "lower/disturbed", "upper/disturbed"]
)
def test_nlp_saving_and_cost_change(run: tuple[pd.DataFrame, pd.DataFrame], key: str) -> None:
    samples, traj = run
    bound, scenario = key.split("/")
    ids = samples.loc[class_labels(samples) == bound, "sample_id"]
    w = paired(traj, scenario, ids)
    w = w[w["ok"]]
    assert len(w) > 100
    rep = build_report(samples, traj)["tables"][key]
    paper = PAPER["tables"][key]
    c_nlp, r_nlp = w["n_nlp_classic"].to_numpy(float), w["n_nlp_reuse"].to_numpy(float)
    se_saving = _ratio_se(r_nlp, c_nlp)
    assert rep["nlp_saving_pct"] == pytest.approx(paper["nlp_saving_pct"], abs=K * se_saving)
    c_cost, r_cost = w["cost_classic"].to_numpy(float), w["cost_reuse"].to_numpy(float)
    se_cost = _ratio_se(r_cost, c_cost)  # SE of the (negated) cost change
    assert rep["cost_change_pct"] == pytest.approx(paper["cost_change_pct"], abs=K * se_cost)
    se_mean = float(c_nlp.std(ddof=1) / math.sqrt(len(c_nlp)))
    assert rep["nlp_classic"] == pytest.approx(paper["nlp_classic"], abs=K * se_mean)
    # The paper's finding holds in ours too: reuse saves NLPs and costs a little more.
    assert rep["nlp_saving_pct"] > 10.0 and 0.0 <= rep["cost_change_pct"] < 5.0


def test_removed_disturbed_trajectories_are_few(run: tuple[pd.DataFrame, pd.DataFrame]) -> None:
    samples, traj = run
    rep = build_report(samples, traj)["tables"]
    removed = rep["lower/disturbed"]["n_removed"] + rep["upper/disturbed"]["n_removed"]
    size = removed + rep["lower/disturbed"]["n"] + rep["upper/disturbed"]["n"]
    # Paper: 7 of 2034 (0.34 %). A Poisson count: 4-sigma band around the paper's rate.
    expected = 7 / 2034 * size
    assert abs(removed - expected) <= 4 * math.sqrt(expected) + 1
