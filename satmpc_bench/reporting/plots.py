"""The paper's figures from result tables (matplotlib, Agg: no display needed).

The figure functions take DataFrames (or an opened run) and return matplotlib Figures;
reading a run directory and writing the files is the storage layer's
(:func:`satmpc_bench.storage.figures.save_figures`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from satmpc_bench.core.errors import UserError
from satmpc_bench.core.policies import class_label
from satmpc_bench.reporting.model import Policies, Report
from satmpc_bench.reporting.report import class_labels, has_class, several_inputs
from satmpc_bench.storage.runs import Run

COLOURS = {"upper": "tab:red", "lower": "tab:blue", "none": "black"}
LABELS = {"upper": "u(0) at upper bound", "lower": "u(0) at lower bound", "none": "unsaturated"}
COLUMN = (3.5, 3.0)  # inches: one column of a two-column paper


@dataclass(frozen=True)
class View:
    """What the figures need to know about a run's problem, in the NLP's variables."""

    names: tuple[str, ...]
    x_min: np.ndarray
    x_max: np.ndarray
    P: np.ndarray
    alpha: float
    pair: tuple[int, int]
    shifted: bool

    def label(self, i: int) -> str:
        name = self.names[i]
        return f"$\\Delta${name}" if self.shifted else name


def view_of(manifest: dict[str, Any], states: Sequence[str] | None = None) -> View:
    """The problem of a run (new runs record it; older ones only have their config)."""
    config = manifest["config"]
    prob = manifest.get("problem")
    if prob is not None:
        names = tuple(prob["states"])
        lo, hi = np.array(prob["x_min"]), np.array(prob["x_max"])
        P, alpha, shifted = (
            np.array(prob["P"]),
            float(prob["alpha"]),
            bool(prob["deviation_variables"]),
        )
    else:
        c, cost = config["constraints"], config["cost"]
        names = tuple(f"x{i + 1}" for i in range(len(c["x_min"])))
        lo, hi = np.array(c["x_min"]), np.array(c["x_max"])
        P, alpha, shifted = np.array(cost["P"]), float(cost["alpha"]), False
    if len(names) < 2:
        raise UserError("figures need a system with at least 2 states")
    pair = (0, 1)
    if states is not None:
        if len(states) != 2:
            raise UserError(f"--states: give two states, got {len(states)}")
        idx = []
        for s in states:
            if s in names:
                idx.append(names.index(s))
            elif s.isdigit() and 1 <= int(s) <= len(names):
                idx.append(int(s) - 1)
            else:
                raise UserError(f"--states: {s!r} is not a state (states: {', '.join(names)})")
        if idx[0] == idx[1]:
            raise UserError("--states: give two different states")
        pair = (idx[0], idx[1])
    return View(names, lo, hi, P, alpha, pair, shifted)


def _colour(bounds: tuple[str, ...]) -> str:
    """One input: the paper's colours. Several: grey unless every input is saturated."""
    if len(bounds) == 1 and bounds[0] in COLOURS:
        return COLOURS[bounds[0]]
    parts = set(bounds)
    if parts == {"none"}:
        return "black"
    if "none" in parts:
        return "0.6"
    return {frozenset({"upper"}): "tab:red", frozenset({"lower"}): "tab:blue"}.get(
        frozenset(parts), "tab:purple"
    )


def _label(bounds: tuple[str, ...]) -> str:
    label = class_label(bounds)
    return LABELS.get(label, f"u(0) at ({label})")


def _ellipse(P: np.ndarray, alpha: float, n: int = 200) -> np.ndarray:
    """Points of {x : x'Px = alpha}."""
    w, v = np.linalg.eigh(P)
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.vstack([np.cos(t), np.sin(t)])
    pts: np.ndarray = (v @ np.diag(np.sqrt(alpha / w)) @ circle).T
    return pts


def _projected(P: np.ndarray, pair: tuple[int, int]) -> np.ndarray:
    """The shadow of {x'Px <= a} on two coordinates is {y' M y <= a}, M = (P^-1 block)^-1."""
    idx = list(pair)
    out: np.ndarray = np.linalg.inv(np.linalg.inv(P)[np.ix_(idx, idx)])
    return out


def _frame(ax: Any, view: View) -> None:
    i, j = view.pair
    lo, hi = view.x_min, view.x_max
    ax.plot(
        [lo[i], hi[i], hi[i], lo[i], lo[i]],
        [lo[j], lo[j], hi[j], hi[j], lo[j]],
        color="0.5",
        lw=0.8,
        label="state box X",
    )
    e = _ellipse(_projected(view.P, view.pair), view.alpha)
    ax.fill(e[:, 0], e[:, 1], color="tab:green", alpha=0.6, lw=0, label="terminal set T")
    ax.set_xlabel(view.label(i))
    ax.set_ylabel(view.label(j))
    if len(view.names) == 2:
        ax.set_aspect("equal", adjustable="box")


def feasible_set(samples: pd.DataFrame, view: View) -> Figure:
    """Fig. 1: sampled feasible initial states coloured by where u(0) sits."""
    fig, ax = plt.subplots(figsize=(COLUMN[0], COLUMN[0]), layout="constrained")
    ok = samples[samples["status"] == "ok"]
    i, j = view.pair
    present = {tuple(b) for b in ok["bound"] if has_class(b)}
    if several_inputs(present):
        kinds = sorted(present, key=lambda b: ("none" not in b, b))
    else:  # one input: the paper's three classes, even an empty one
        kinds = [("none",), ("lower",), ("upper",)]
    label_of = class_labels(ok)
    for bounds in kinds:
        members = label_of == class_label(bounds)
        pts = np.array(ok.loc[members, "x0"].tolist()).reshape(-1, len(view.names))
        ax.scatter(
            pts[:, i],
            pts[:, j],
            s=1.5,
            color=_colour(bounds),
            lw=0,
            label=f"{_label(bounds)} ({len(pts)})",
            rasterized=True,
        )
    _frame(ax, view)
    title = f"Feasible initial states (n = {len(ok)})"
    if len(view.names) > 2:
        title += ", projected"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=5 if len(kinds) > 3 else 6, markerscale=4, loc="upper right")
    return fig


def default_sample(samples: pd.DataFrame, trajectories: pd.DataFrame) -> int:
    """A saturated sample with a long reused run (lower bound first), as the paper's Fig. 2."""
    t = trajectories[(trajectories["scenario"] == "nominal") & (trajectories["status"] == "ok")]
    pair = [c for c in ("classic", "reuse") if (trajectories["controller"] == c).any()]
    t = t[t["controller"].isin(pair)]
    ok_ids = set(t.groupby("sample_id").size().loc[lambda s: s == len(pair)].index)
    label = class_labels(samples)
    cand = samples[(label == "lower") & samples["sample_id"].isin(ok_ids)]
    if cand.empty:
        cand = samples[(samples["sat_run"] >= 2) & samples["sample_id"].isin(ok_ids)]
    if cand.empty:
        cand = samples[(label != "none") & samples["sample_id"].isin(ok_ids)]
    if cand.empty:  # nothing saturated (a small run): any sample whose loops both reached T
        cand = samples[samples["sample_id"].isin(ok_ids)]
    if cand.empty:
        raise UserError("no sample with ok trajectories to plot (give --sample)")
    best = cand.sort_values(["sat_run", "sample_id"], ascending=[False, True]).iloc[0]
    return int(best["sample_id"])


def trajectory(
    steps: pd.DataFrame, sample_id: int, scenario: str = "nominal", view: View | None = None
) -> Figure:
    """Fig. 2: every input, every state and the NLP marker over k, classic vs reuse."""
    s = steps[(steps["sample_id"] == sample_id) & (steps["scenario"] == scenario)]
    if s.empty:
        raise UserError(f"sample {sample_id}: no {scenario} trajectory in this run")
    first = s.iloc[0]
    n = len(first["x"])
    m = len(next(v for v in s["u"] if v is not None))
    names = view.names if view is not None else tuple(f"x{i + 1}" for i in range(n))
    rows = m + n + 1
    fig, axes = plt.subplots(
        rows, 1, figsize=(COLUMN[0], 1.15 * rows + 0.3), sharex=True, layout="constrained"
    )
    for ctrl, colour, style in (("classic", "black", "-"), ("reuse", "tab:red", "--")):
        t = s[s["controller"] == ctrl].sort_values("k")
        if t.empty:  # a run that compares other policies, without Algorithm 1
            continue
        k = t["k"].to_numpy()
        x = np.array(t["x"].tolist())
        u = np.array([v if v is not None else [np.nan] * m for v in t["u"]])
        label = "classic NMPC" if ctrl == "classic" else "reuse (Algorithm 1)"
        for a in range(m):
            axes[a].step(k, u[:, a], where="post", color=colour, ls=style,
                         label=label if a == 0 else None)  # fmt: skip
        for b in range(n):
            axes[m + b].plot(k, x[:, b], color=colour, ls=style, marker=".", ms=3)
        nlp = t["nlp"].to_numpy(dtype=float)[:-1]
        axes[-1].step(k[:-1], nlp, where="post", color=colour, ls=style)
    for a in range(m):
        axes[a].set_ylabel(f"$u_{a + 1}$" if m > 1 else "$u$")
    for b in range(n):
        axes[m + b].set_ylabel(view.label(b) if view is not None else names[b])
    axes[-1].set_ylabel("NLP solved")
    axes[-1].set_yticks([0, 1])
    axes[-1].set_xlabel("time step $k$")
    axes[0].legend(fontsize=6)
    axes[0].set_title(f"Sample {sample_id} ({scenario})", fontsize=9)
    return fig


def trajectories_over_set(
    samples: pd.DataFrame, steps: pd.DataFrame, view: View, n: int = 8
) -> Figure:
    """Fig. 3: a handful of state trajectories of both controllers over the feasible set."""
    fig, ax = plt.subplots(figsize=(COLUMN[0], COLUMN[0]), layout="constrained")
    ok = samples[samples["status"] == "ok"]
    i, j = view.pair
    pts = np.array(ok["x0"].tolist()).reshape(-1, len(view.names))
    ax.scatter(pts[:, i], pts[:, j], s=1, color="0.85", lw=0, rasterized=True, label="feasible x0")
    sat = ok[ok["sat_run"] >= 1].sort_values("sample_id")
    ids = sat["sample_id"].to_numpy()[np.linspace(0, len(sat) - 1, min(n, len(sat))).astype(int)]
    nominal = steps[steps["scenario"] == "nominal"]
    for c, sid in enumerate(ids):
        for ctrl, colour, style in (("classic", "black", "-"), ("reuse", "tab:red", "--")):
            t = nominal[(nominal["sample_id"] == sid) & (nominal["controller"] == ctrl)]
            if t.empty:
                continue
            x = np.array(t.sort_values("k")["x"].tolist())
            lab = ("classic NMPC" if ctrl == "classic" else "reuse") if c == 0 else None
            ax.plot(x[:, i], x[:, j], color=colour, ls=style, lw=0.8, label=lab)
    _frame(ax, view)
    ax.legend(fontsize=6, loc="upper right")
    ax.set_title("State trajectories", fontsize=9)
    return fig


def run_figures(
    r: Run, sample: int | None = None, states: Sequence[str] | None = None
) -> dict[str, Figure]:
    """Fig. 1-3 of a run, by file stem (Fig. 1 alone where the run keeps no per-step
    table: :attr:`Run.has_steps`), and the policies' figure where it compares policies.

    ``states`` names the two states Fig. 1 and 3 show (names or 1-based numbers;
    default the first two); Fig. 2 shows every input and state.
    """
    view = view_of(r.manifest, states)
    figs = {"fig1-feasible-set": feasible_set(r.samples, view)}
    if r.has_steps:  # a reference run may be kept without its per-step table
        steps = r.steps()
        sid = sample if sample is not None else default_sample(r.samples, r.trajectories)
        figs["fig2-trajectory"] = trajectory(steps, sid, view=view)
        figs["fig3-trajectories"] = trajectories_over_set(r.samples, steps, view)
    if set(r.trajectories["controller"]) - {"classic", "reuse"}:
        from satmpc_bench.reporting.report import build_report

        policies = Report.from_json(build_report(r.samples, r.trajectories, r.manifest)).policies
        if policies is not None:
            figs["policies"] = policy_figure(policies)
    return figs


def policy_figure(pol: Policies) -> Figure:
    """NLP saving against cost change, one point per policy with its 95 % interval bars,
    one panel per scenario; to the right and down is cheaper and better. An open marker
    at the same height shows the solver-time saving, since a policy such as RTI saves
    seconds without skipping NLPs."""
    scenarios = [s for s in ("nominal", "disturbed") if pol.by_scenario.get(s)]
    fig, axes = plt.subplots(
        1, len(scenarios), figsize=(COLUMN[0] * 1.1 * len(scenarios), 3.2),
        layout="constrained", squeeze=False,
    )  # fmt: skip
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        for i, name in enumerate(pol.order):
            r = pol.by_scenario[scenario][name]
            x, y = r.numbers["nlp_saving_pct"].value, r.numbers["cost_change_pct"].value
            if x is None or y is None:
                continue
            xci = r.numbers["nlp_saving_pct"].ci or (x, x)
            yci = r.numbers["cost_change_pct"].ci or (y, y)
            ax.errorbar(
                [x], [y], xerr=[[x - xci[0]], [xci[1] - x]], yerr=[[y - yci[0]], [yci[1] - y]],
                fmt="o", ms=4, capsize=2, color=f"C{i}", label=name,
            )  # fmt: skip
            ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=6)
            t = r.numbers["time_saving_pct"].value
            if t is not None:
                ax.plot([x, t], [y, y], ":", color=f"C{i}", lw=0.8)
                ax.plot([t], [y], "o", mfc="none", ms=4, color=f"C{i}")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.axvline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel("saving % vs classic: NLPs (filled), solver time (open)", fontsize=7)
        ax.set_ylabel("closed-loop cost change %")
        ax.set_title(f"{scenario} (paired, 95 % intervals)", fontsize=9)
    axes[0][-1].legend(fontsize=6)
    return fig


def sweep_figure(rows: list[dict[str, Any]], axes: list[str]) -> Figure:
    """Saving and cost change against the first swept parameter, 95 % bands.

    One line per combination of the other axes; a non-numeric axis is drawn on evenly
    spaced positions with its values as tick labels.
    """
    first, others = axes[0], axes[1:]
    xs_all = [r[first] for r in rows]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in xs_all)
    labels = list(dict.fromkeys(map(str, xs_all)))
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(COLUMN[0] * 1.3, 4.6), sharex=True, layout="constrained"
    )
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        key = ", ".join(f"{a.split('.')[-1]}={r[a]}" for a in others)
        groups.setdefault(key, []).append(r)
    for key, members in groups.items():
        x = np.array([m[first] if numeric else labels.index(str(m[first])) for m in members],
                     dtype=float)  # fmt: skip
        order = np.argsort(x)
        for ax, field, name in (
            (top, "nlp_saving_total_pct", "NLP saving"),
            (top, "time_saving_total_pct", "solver-time saving"),
            (bottom, "cost_change_total_pct", "cost change"),
        ):
            y = np.array([np.nan if m[field] is None else m[field] for m in members])[order]
            ci = [m[f"{field}_ci"] or [np.nan, np.nan] for m in members]
            lo = np.array([c[0] for c in ci])[order]
            hi = np.array([c[1] for c in ci])[order]
            label = f"{name} ({key})" if key else name
            style = "--" if field.startswith("time") else "-"
            (line,) = ax.plot(x[order], y, style, marker=".", label=label)
            ax.fill_between(x[order], lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    top.set_ylabel("saving %")
    bottom.set_ylabel("cost change %")
    bottom.set_xlabel(first)
    if not numeric:
        bottom.set_xticks(range(len(labels)), labels)
    top.legend(fontsize=6)
    bottom.legend(fontsize=6)
    top.set_title("Sweep: over all feasible samples, nominal (95 % bands)", fontsize=9)
    return fig
