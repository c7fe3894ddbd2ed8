"""Figures from a small checked-in run (tests/data/fixture-run: smoke, 12 samples)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pytest

from satmpc_bench.reporting.plots import (
    default_sample,
    feasible_set,
    run_figures,
    trajectory,
    view_of,
)
from satmpc_bench.reporting.report import class_labels
from satmpc_bench.storage.figures import save_figures
from satmpc_bench.storage.runs import read_run

matplotlib.use("Agg")

FIXTURE = Path(__file__).resolve().parent / "data" / "fixture-run"


def test_plot_run_writes_every_figure(tmp_path: Path) -> None:
    files = save_figures(run_figures(read_run(FIXTURE)), tmp_path)
    names = {f.name for f in files}
    for stem in ("fig1-feasible-set", "fig2-trajectory", "fig3-trajectories"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names
    for f in files:
        assert 5_000 < f.stat().st_size < 2_000_000, f  # drawn, not empty, not absurd


def test_fig1_points_are_the_samples_by_class() -> None:
    r = read_run(FIXTURE)
    fig = feasible_set(r.samples, view_of(r.manifest))
    ax = fig.axes[0]
    plotted = {c.get_label().split(" (")[0]: c.get_offsets() for c in ax.collections[:3]}
    for bound, label in (("none", "unsaturated"), ("lower", "u(0) at lower bound"),
                         ("upper", "u(0) at upper bound")):  # fmt: skip
        members = class_labels(r.samples) == bound
        want = np.array(r.samples.loc[members, "x0"].tolist()).reshape(-1, 2)
        np.testing.assert_allclose(np.asarray(plotted[label]), want)


def test_fig2_shows_the_stored_trajectory() -> None:
    r = read_run(FIXTURE)
    sid = default_sample(r.samples, r.trajectories)
    assert list(r.samples.set_index("sample_id").loc[sid, "bound"]) != ["none"]
    steps = r.steps()
    fig = trajectory(steps, sid)
    x1_lines = fig.axes[1].get_lines()
    t = steps[(steps["sample_id"] == sid) & (steps["controller"] == "classic")
              & (steps["scenario"] == "nominal")].sort_values("k")  # fmt: skip
    np.testing.assert_allclose(x1_lines[0].get_ydata(), np.array(t["x"].tolist())[:, 0])
    nlp_lines = fig.axes[3].get_lines()
    assert set(np.asarray(nlp_lines[1].get_ydata()).tolist()) <= {0.0, 1.0}


def test_unknown_sample_is_a_user_error() -> None:
    from satmpc_bench.core.errors import UserError

    with pytest.raises(UserError, match="sample 999"):
        trajectory(read_run(FIXTURE).steps(), 999)
