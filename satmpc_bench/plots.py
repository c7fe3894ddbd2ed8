"""The paper's figures from result tables (matplotlib, Agg: no display needed).

The figure functions take DataFrames and return matplotlib Figures; only
:func:`plot_run` reads a run directory and writes files (PNG and PDF).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .errors import UserError
from .results import read_run

COLOURS = {"upper": "tab:red", "lower": "tab:blue", "none": "black", "mixed": "tab:purple"}
LABELS = {"upper": "u(0) at upper bound", "lower": "u(0) at lower bound", "none": "unsaturated"}
COLUMN = (3.5, 3.0)  # inches: one column of a two-column paper


def _ellipse(P: np.ndarray, alpha: float, n: int = 200) -> np.ndarray:
    """Points of {x : x'Px = alpha}."""
    w, v = np.linalg.eigh(P)
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.vstack([np.cos(t), np.sin(t)])
    pts: np.ndarray = (v @ np.diag(np.sqrt(alpha / w)) @ circle).T
    return pts


def _frame(ax: Any, config: dict[str, Any]) -> None:
    c, cost = config["constraints"], config["cost"]
    lo, hi = c["x_min"], c["x_max"]
    ax.plot(
        [lo[0], hi[0], hi[0], lo[0], lo[0]],
        [lo[1], lo[1], hi[1], hi[1], lo[1]],
        color="0.5",
        lw=0.8,
        label="state box X",
    )
    e = _ellipse(np.array(cost["P"]), float(cost["alpha"]))
    ax.fill(e[:, 0], e[:, 1], color="tab:green", alpha=0.6, lw=0, label="terminal set T")
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.set_aspect("equal", adjustable="box")


def feasible_set(samples: pd.DataFrame, config: dict[str, Any]) -> Figure:
    """Fig. 1: sampled feasible initial states coloured by where u(0) sits."""
    fig, ax = plt.subplots(figsize=(COLUMN[0], COLUMN[0]), layout="constrained")
    ok = samples[samples["status"] == "ok"]
    for bound in ("none", "lower", "upper"):
        pts = np.array(ok.loc[ok["bound"] == bound, "x0"].tolist()).reshape(-1, 2)
        ax.scatter(
            pts[:, 0],
            pts[:, 1],
            s=1.5,
            color=COLOURS[bound],
            lw=0,
            label=f"{LABELS[bound]} ({len(pts)})",
            rasterized=True,
        )
    _frame(ax, config)
    ax.set_title(f"Feasible initial states (n = {len(ok)})", fontsize=9)
    ax.legend(fontsize=6, markerscale=4, loc="upper right")
    return fig


def default_sample(samples: pd.DataFrame, trajectories: pd.DataFrame) -> int:
    """A lower-bound sample with a long reused run, as the paper's Fig. 2."""
    t = trajectories[(trajectories["scenario"] == "nominal") & (trajectories["status"] == "ok")]
    ok_ids = set(t.groupby("sample_id").size().loc[lambda s: s == 2].index)
    cand = samples[(samples["bound"] == "lower") & samples["sample_id"].isin(ok_ids)]
    if cand.empty:
        cand = samples[(samples["bound"] != "none") & samples["sample_id"].isin(ok_ids)]
    if cand.empty:
        raise UserError("no saturated sample with ok trajectories to plot (give --sample)")
    best = cand.sort_values(["sat_run", "sample_id"], ascending=[False, True]).iloc[0]
    return int(best["sample_id"])


def trajectory(steps: pd.DataFrame, sample_id: int, scenario: str = "nominal") -> Figure:
    """Fig. 2: input, both states and the NLP marker over k, classic (black) vs reuse (red)."""
    s = steps[(steps["sample_id"] == sample_id) & (steps["scenario"] == scenario)]
    if s.empty:
        raise UserError(f"sample {sample_id}: no {scenario} trajectory in this run")
    fig, axes = plt.subplots(4, 1, figsize=(COLUMN[0], 4.6), sharex=True, layout="constrained")
    for ctrl, colour, style in (("classic", "black", "-"), ("reuse", "tab:red", "--")):
        t = s[s["controller"] == ctrl].sort_values("k")
        k = t["k"].to_numpy()
        x = np.array(t["x"].tolist())
        u = np.array([v[0] if v is not None else np.nan for v in t["u"]])
        label = "classic NMPC" if ctrl == "classic" else "reuse (Algorithm 1)"
        axes[0].step(k, u, where="post", color=colour, ls=style, label=label)
        axes[1].plot(k, x[:, 0], color=colour, ls=style, marker=".", ms=3)
        axes[2].plot(k, x[:, 1], color=colour, ls=style, marker=".", ms=3)
        nlp = t["nlp"].to_numpy(dtype=float)[:-1]
        axes[3].step(k[:-1], nlp, where="post", color=colour, ls=style)
    axes[0].set_ylabel("$u$")
    axes[1].set_ylabel("$x_1$")
    axes[2].set_ylabel("$x_2$")
    axes[3].set_ylabel("NLP solved")
    axes[3].set_yticks([0, 1])
    axes[3].set_xlabel("time step $k$")
    axes[0].legend(fontsize=6)
    axes[0].set_title(f"Sample {sample_id} ({scenario})", fontsize=9)
    return fig


def trajectories_over_set(
    samples: pd.DataFrame, steps: pd.DataFrame, config: dict[str, Any], n: int = 8
) -> Figure:
    """Fig. 3: a handful of state trajectories of both controllers over the feasible set."""
    fig, ax = plt.subplots(figsize=(COLUMN[0], COLUMN[0]), layout="constrained")
    ok = samples[samples["status"] == "ok"]
    pts = np.array(ok["x0"].tolist()).reshape(-1, 2)
    ax.scatter(pts[:, 0], pts[:, 1], s=1, color="0.85", lw=0, rasterized=True, label="feasible x0")
    sat = ok[ok["bound"] != "none"].sort_values("sample_id")
    ids = sat["sample_id"].to_numpy()[np.linspace(0, len(sat) - 1, min(n, len(sat))).astype(int)]
    nominal = steps[steps["scenario"] == "nominal"]
    for i, sid in enumerate(ids):
        for ctrl, colour, style in (("classic", "black", "-"), ("reuse", "tab:red", "--")):
            t = nominal[(nominal["sample_id"] == sid) & (nominal["controller"] == ctrl)]
            x = np.array(t.sort_values("k")["x"].tolist())
            lab = ("classic NMPC" if ctrl == "classic" else "reuse") if i == 0 else None
            ax.plot(x[:, 0], x[:, 1], color=colour, ls=style, lw=0.8, label=lab)
    _frame(ax, config)
    ax.legend(fontsize=6, loc="upper right")
    ax.set_title("State trajectories", fontsize=9)
    return fig


def plot_run(run_dir: Path, out: Path, sample: int | None = None) -> list[Path]:
    """Write Fig. 1-3 of a run as PNG and PDF into ``out``; returns the files written."""
    r = read_run(run_dir)
    config = r.manifest["config"]
    if len(config["constraints"]["x_min"]) != 2:
        raise UserError(f"{run_dir}: figures need a system with 2 states")
    steps = r.steps()
    sid = sample if sample is not None else default_sample(r.samples, r.trajectories)
    figs = {
        "fig1-feasible-set": feasible_set(r.samples, config),
        "fig2-trajectory": trajectory(steps, sid),
        "fig3-trajectories": trajectories_over_set(r.samples, steps, config),
    }
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in figs.items():
        for ext in ("png", "pdf"):
            path = out / f"{name}.{ext}"
            fig.savefig(path, dpi=200)
            written.append(path)
        plt.close(fig)
    return written
