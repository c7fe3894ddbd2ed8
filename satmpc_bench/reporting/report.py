"""The paper's tables from result DataFrames, next to the paper's own numbers; pure.

Percentages follow the paper's tables: the cost change is
(mean reuse cost - mean classic cost) / mean classic cost and the NLP saving is
(mean classic NLPs - mean reuse NLPs) / mean classic NLPs, both over the samples of one
class whose classic *and* reuse trajectories ended ``ok`` (pairs stay pairs).
"""

from __future__ import annotations

import csv
import io
import json
import math
import textwrap
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from satmpc_bench.core.policies import all_saturated

BOUNDS = ("lower", "upper")
SCENARIOS = ("nominal", "disturbed")
TABLE_KEYS = tuple(f"{b}/{s}" for s in SCENARIOS for b in BOUNDS)
TABLE_TITLES = {
    "lower/nominal": "Table 2: u(0) at the lower bound, nominal",
    "upper/nominal": "Table 3: u(0) at the upper bound, nominal",
    "lower/disturbed": "Table 4: u(0) at the lower bound, disturbed",
    "upper/disturbed": "Table 5: u(0) at the upper bound, disturbed",
}
TABLE_FIELDS = (
    "n",
    "n_removed",
    "cost_classic",
    "cost_reuse",
    "cost_change_pct",
    "nlp_classic",
    "nlp_reuse",
    "nlp_saving_pct",
)
# The per-sample numbers of a classic/reuse pair, as columns of ``paired``.
PAIR_NUMBERS = (
    "cost_classic",
    "cost_reuse",
    "n_nlp_classic",
    "n_nlp_reuse",
    "time_classic",
    "time_reuse",
)
FORMATS = ("text", "markdown", "latex", "csv", "json", "html")


def _paper_table(
    cost: tuple[float, float, float], nlp: tuple[float, float, float], n: int | None
) -> dict[str, Any]:
    return {
        "n": n,
        "n_removed": 0 if n is not None else None,
        "cost_classic": cost[0],
        "cost_reuse": cost[1],
        "cost_change_pct": cost[2],
        "nlp_classic": nlp[0],
        "nlp_reuse": nlp[1],
        "nlp_saving_pct": nlp[2],
    }


# Dyrska, Mitze, Moennigmann, "Accelerated Nonlinear Model Predictive Control by
# Exploiting Saturation", Section 4: Table 1 (distribution of u(0)), Tables 2-5 (mean
# cost and mean number of solved NLPs, classic vs. "here"), and the text's 10.38 %
# overall saving. Nominal n is Table 1's share of the 5000 samples (12.5 % -> 625,
# 28.18 % -> 1409; 625 + 1409 = 2034, the disturbed study's size). The paper does not
# split its 7 removed disturbed trajectories (of 2034) between Tables 4 and 5.
PAPER: dict[str, Any] = {
    "distribution": {
        "lower_pct": 12.5,
        "upper_pct": 28.18,
        "other_pct": 59.32,
        "n_feasible": 5000,
        "n_draws": None,
    },
    "tables": {
        "lower/nominal": _paper_table((0.377, 0.386, 2.3873), (12.8688, 10.6752, 17.033), 625),
        "upper/nominal": _paper_table((0.4407, 0.442, 0.295), (12.1001, 8.5578, 29.275), 1409),
        "lower/disturbed": _paper_table((0.3799, 0.3892, 2.3895), (13.0516, 10.8806, 16.634), None),
        "upper/disturbed": _paper_table((0.4425, 0.4438, 0.2929), (12.2011, 8.6468, 29.131), None),
    },
    "overall": {"nlp_saving_pct": 10.38, "nlp_saving_total_pct": None},
    "disturbed_removed": {"removed": 7, "of": 2034},
}

PAPER_NOTES = (
    "Paper Table 2's 17.033 % does not follow from its own means "
    "(12.8688 -> 10.6752 is 17.046 %); Table 4's 2.3895 % neither "
    "(0.3799 -> 0.3892 is 2.448 %). The other percentages agree with their means.",
    "nlp_saving_pct is the paper's overall figure: share(lower) x saving(lower) + "
    "share(upper) x saving(upper) (0.125 x 17.033 + 0.2818 x 29.275 = 10.38). "
    "nlp_saving_total_pct is NLPs saved / classic NLPs over all feasible samples.",
)


def _split(key: str) -> tuple[str, str]:
    bound, scenario = key.split("/")
    return bound, scenario


def classes(samples: pd.DataFrame) -> tuple[str, ...]:
    """The saturation classes that get a table.

    One input: lower and upper (always, as in the paper). Several inputs: every tuple
    of bounds of u(0) (``upper,none``, ...) that has samples, except all-unsaturated.
    """
    labels = sorted(set(samples.loc[samples["status"] == "ok", "bound"].astype(str)))
    if not any("," in b for b in labels):
        return BOUNDS
    return tuple(b for b in labels if set(b.split(",")) != {"none"})


def table_keys(samples: pd.DataFrame) -> tuple[str, ...]:
    """Table keys ``class/scenario``: with one input exactly the paper's four."""
    return tuple(f"{b}/{s}" for s in SCENARIOS for b in classes(samples))


def table_title(key: str) -> str:
    if key in TABLE_TITLES:
        return TABLE_TITLES[key]
    bound, scenario = _split(key)
    return f"u(0) at ({bound}), {scenario}"


def is_paper_system(meta: dict[str, Any] | None) -> bool:
    """The paper's values are shown only for the paper's system (eq. 12)."""
    config = (meta or {}).get("config") or {}
    return bool((config.get("system") or {}).get("name", "chen_allgower") == "chen_allgower")


def _wilson(successes: int, trials: int, z: float = 1.959963984540054) -> list[float] | None:
    """The Wilson score interval of a binomial share, in percent."""
    if trials == 0:
        return None
    p = successes / trials
    den = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / den
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / den
    return [100.0 * max(0.0, centre - half), 100.0 * min(1.0, centre + half)]


def _pct(a: float, b: float) -> float | None:
    return None if b == 0 else 100.0 * a / b


def distribution(samples: pd.DataFrame) -> dict[str, Any]:
    """Table 1: where u(0) sits, in percent of the feasible samples, and the draws.

    With several inputs every class (tuple of bounds) present gets its share. The
    feasible share of the sampled box (feasible samples / draws, a binomial estimate
    of the box's part inside the NMPC's region of attraction) has a Wilson interval.
    """
    ok = samples[samples["status"] == "ok"]
    n = len(ok)
    draws = int(samples["n_draws"].sum())
    out: dict[str, Any] = {}
    labels = sorted(set(ok["bound"].astype(str)))
    if any("," in b for b in labels):
        shares = {b: (ok["bound"] == b).to_numpy(dtype=float) for b in labels}
        out |= {f"{b}_pct": _pct(float(v.sum()), n) for b, v in shares.items()}
        if n:
            boot = _bootstrap(
                n, 1, lambda idx: {b: 100.0 * v[idx].mean(axis=1) for b, v in shares.items()}
            )
            out |= {f"{b}_pct_ci": _interval(boot[b]) for b in shares}
    else:
        is_lower = (ok["bound"] == "lower").to_numpy(dtype=float)
        is_upper = (ok["bound"] == "upper").to_numpy(dtype=float)
        out |= {
            "lower_pct": _pct(float(is_lower.sum()), n),
            "upper_pct": _pct(float(is_upper.sum()), n),
            "other_pct": _pct(float(n - is_lower.sum() - is_upper.sum()), n),
        }
        if n == 0:
            out |= {"lower_pct_ci": None, "upper_pct_ci": None, "other_pct_ci": None}
        else:
            boot = _bootstrap(
                n,
                1,
                lambda idx: {
                    "lo": 100.0 * is_lower[idx].mean(axis=1),
                    "up": 100.0 * is_upper[idx].mean(axis=1),
                },
            )
            lo, up = boot["lo"], boot["up"]
            out |= {
                "lower_pct_ci": _interval(lo),
                "upper_pct_ci": _interval(up),
                "other_pct_ci": _interval(100.0 - lo - up),
            }
    return out | {
        "n_feasible": n,
        "n_draws": draws,
        "draws_per_sample": draws / len(samples) if len(samples) else None,
        "feasible_share_pct": _pct(float(n), draws),
        "feasible_share_pct_ci": _wilson(n, draws),
    }


def paired(trajectories: pd.DataFrame, scenario: str, ids: pd.Series | None) -> pd.DataFrame:
    """One row per sample: classic and reuse status, cost and NLP count side by side."""
    t = trajectories[trajectories["scenario"] == scenario]
    if ids is not None:
        t = t[t["sample_id"].isin(ids)]
    values = ["status", "cost", "n_nlp"]
    if "solve_seconds" in t:
        values.append("solve_seconds")
    wide = t.pivot(index="sample_id", columns="controller", values=values)
    wide.columns = [
        f"{'time' if col[0] == 'solve_seconds' else col[0]}_{col[1]}"
        for col in wide.columns.to_flat_index()
    ]
    for col in ("status_classic", "status_reuse", *PAIR_NUMBERS):
        if col not in wide:
            # No timings (synthetic data) read as NaN; no rows at all as empty columns.
            wide[col] = np.nan if col.startswith("time") else pd.Series(dtype=object)
    wide["ok"] = (wide["status_classic"] == "ok") & (wide["status_reuse"] == "ok")
    return wide


# Bootstrap: resample the samples (pairs stay pairs), B times, with a fixed seed so the
# report is reproducible; 95 % percentile intervals.
BOOTSTRAP = 2000
BOOTSTRAP_SEED = 20190612
LEVEL = 0.95


# Resamples are drawn and reduced a batch of rows at a time, so a report's memory does not
# grow with B x n (20,000 samples: 320 MB per index array at once). The generator's stream
# does not depend on the batching as long as every batch draws an even number of values
# (numpy draws bounded 32-bit integers in pairs), so the intervals are the same as from
# one (B, n) draw: tested.
BATCH_VALUES = 2_000_000


def batch_rows(n: int) -> int:
    rows = max(2, min(BOOTSTRAP, BATCH_VALUES // max(n, 1)))
    return rows - rows % 2  # an even number of rows: an even number of values


def resample_batches(n: int, salt: int) -> Iterator[NDArray[np.intp]]:
    """The B resamples of n indices, in batches of rows (shape (rows, n))."""
    rng = np.random.default_rng([BOOTSTRAP_SEED, salt, n])
    rows = batch_rows(n)
    for start in range(0, BOOTSTRAP, rows):
        yield rng.integers(0, n, size=(min(rows, BOOTSTRAP - start), n))


Stat = Callable[[NDArray[np.intp]], dict[str, Any]]


def _bootstrap(n: int, salt: int, stat: Stat) -> dict[str, NDArray[np.float64]]:
    """``stat`` of every resample, computed batch by batch: arrays of shape (B,)."""
    parts: dict[str, list[NDArray[np.float64]]] = {}
    for idx in resample_batches(n, salt):
        for key, value in stat(idx).items():
            parts.setdefault(key, []).append(np.asarray(value, dtype=float))
    return {key: np.concatenate(v) for key, v in parts.items()}


def _interval(values: NDArray[np.float64]) -> list[float] | None:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    a = (1.0 - LEVEL) / 2.0
    lo, hi = np.quantile(v, [a, 1.0 - a])
    return [float(lo), float(hi)]


def _change(new: NDArray[np.float64], old: NDArray[np.float64]) -> NDArray[np.float64]:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(100.0 * (new - old) / old, dtype=float)


def _table_numbers(cols: dict[str, NDArray[np.float64]]) -> dict[str, Any]:
    """The table's statistics from per-pair columns, each of shape (..., n)."""
    m = {k: v.mean(axis=-1) for k, v in cols.items()}
    nlp_c, nlp_r = cols["n_nlp_classic"].sum(axis=-1), cols["n_nlp_reuse"].sum(axis=-1)
    t_c, t_r = cols["time_classic"].sum(axis=-1), cols["time_reuse"].sum(axis=-1)
    return {
        "cost_classic": m["cost_classic"],
        "cost_reuse": m["cost_reuse"],
        "cost_change_pct": _change(m["cost_reuse"], m["cost_classic"]),
        "nlp_classic": m["n_nlp_classic"],
        "nlp_reuse": m["n_nlp_reuse"],
        "nlp_saving_pct": -_change(m["n_nlp_reuse"], m["n_nlp_classic"]),
        "time_classic_s": t_c,
        "time_reuse_s": t_r,
        "time_mean_classic_ms": 1e3 * m["time_classic"],
        "time_mean_reuse_ms": 1e3 * m["time_reuse"],
        "time_saving_pct": -_change(t_r, t_c),
        "time_per_nlp_classic_ms": 1e3 * t_c / np.where(nlp_c > 0, nlp_c, np.nan),
        "time_per_nlp_reuse_ms": 1e3 * t_r / np.where(nlp_r > 0, nlp_r, np.nan),
    }


TIME_FIELDS = (
    "time_classic_s",
    "time_reuse_s",
    "time_mean_classic_ms",
    "time_mean_reuse_ms",
    "time_saving_pct",
    "time_per_nlp_classic_ms",
    "time_per_nlp_reuse_ms",
)


def table(
    samples: pd.DataFrame, trajectories: pd.DataFrame, bound: str, scenario: str
) -> dict[str, Any]:
    """One of Tables 2-5, with a 95 % bootstrap interval (``*_ci``) beside every number.

    Besides the paper's columns: the solver wall time of both controllers (total, per
    trajectory, per NLP) and the share of it saved, since users pay in seconds.
    """
    ids = samples.loc[(samples["status"] == "ok") & (samples["bound"] == bound), "sample_id"]
    w = paired(trajectories, scenario, ids)
    ok = w[w["ok"]]
    out: dict[str, Any] = {"n": len(ok), "n_removed": int(len(w) - len(ok))}
    fields = (*TABLE_FIELDS[2:], *TIME_FIELDS)
    return out | _pair_stats(ok, f"{bound}/{scenario}", fields, fields)


def _pair_stats(
    ok: pd.DataFrame, salt: str, fields: tuple[str, ...], ci_fields: tuple[str, ...]
) -> dict[str, Any]:
    """``fields`` of :func:`_table_numbers` over the ok pairs, and a paired-bootstrap
    interval (``*_ci``) for each of ``ci_fields``; None where there are no pairs."""
    if len(ok) == 0:
        return {f: None for f in fields} | {f"{f}_ci": None for f in ci_fields}
    cols = {k: ok[k].to_numpy(dtype=float) for k in PAIR_NUMBERS}
    point = _table_numbers(cols)

    def stat(idx: NDArray[np.intp]) -> dict[str, Any]:
        boot = _table_numbers({k: v[idx] for k, v in cols.items()})
        return {f: boot[f] for f in ci_fields}

    boot = _bootstrap(len(ok), sum(map(ord, salt)), stat)
    out: dict[str, Any] = {}
    for f in fields:
        value = float(point[f])
        out[f] = value if math.isfinite(value) else None
        if f in ci_fields:
            out[f"{f}_ci"] = _interval(np.asarray(boot[f], dtype=float))
    return out


def overall(
    dist: dict[str, Any],
    tables: dict[str, dict[str, Any]],
    samples: pd.DataFrame,
    trajectories: pd.DataFrame,
) -> dict[str, Any]:
    """The NLP saving over the whole feasible set, both ways (see PAPER_NOTES)."""
    weighted: float | None = 0.0
    bounds = classes(samples)
    for b in bounds:
        share, saving = dist[f"{b}_pct"], tables[f"{b}/nominal"]["nlp_saving_pct"]
        if share is None or saving is None:
            if share:  # a class that exists but has no usable pairs: undefined
                weighted = None
                break
            continue
        weighted = None if weighted is None else weighted + share / 100.0 * saving
    feasible = samples[samples["status"] == "ok"].set_index("sample_id")
    w = paired(trajectories, "nominal", feasible.index.to_series()).reindex(feasible.index)
    ok = w["ok"].fillna(False).to_numpy(dtype=bool)
    c = np.where(ok, w["n_nlp_classic"].to_numpy(dtype=float), 0.0)
    r = np.where(ok, w["n_nlp_reuse"].to_numpy(dtype=float), 0.0)
    total_c, total_r = float(c.sum()), float(r.sum())
    # The same over all feasible samples for seconds and cost: what a user pays and loses.
    tc = np.where(ok, w["time_classic"].to_numpy(dtype=float), 0.0)
    tr = np.where(ok, w["time_reuse"].to_numpy(dtype=float), 0.0)
    jc = np.where(ok, w["cost_classic"].to_numpy(dtype=float), 0.0)
    jr = np.where(ok, w["cost_reuse"].to_numpy(dtype=float), 0.0)
    sat = feasible["bound"].astype(str).map(all_saturated).to_numpy(dtype=float)
    out: dict[str, Any] = {
        "nlp_saving_pct": weighted,
        "nlp_saving_total_pct": _pct(total_c - total_r, total_c),
        "nlp_saving_pct_ci": None,
        "nlp_saving_total_pct_ci": None,
        "saturated_pct": _pct(float(sat.sum()), len(sat)),
        "saturated_pct_ci": None,
        "time_saving_total_pct": _pct(float(tc.sum() - tr.sum()), float(tc.sum())),
        "time_saving_total_pct_ci": None,
        "cost_change_total_pct": _pct(float(jr.sum() - jc.sum()), float(jc.sum())),
        "cost_change_total_pct_ci": None,
    }
    # The disturbed scenario (the samples it was run for): NLP saving over its pairs.
    wd = paired(trajectories, "disturbed", None)
    okd = wd["ok"].to_numpy(dtype=bool) if len(wd) else np.zeros(0, dtype=bool)
    cd = np.where(okd, wd["n_nlp_classic"].to_numpy(dtype=float), 0.0) if len(wd) else okd * 0.0
    rd = np.where(okd, wd["n_nlp_reuse"].to_numpy(dtype=float), 0.0) if len(wd) else okd * 0.0
    out["disturbed_nlp_saving_pct"] = _pct(float(cd.sum() - rd.sum()), float(cd.sum()))
    out["disturbed_nlp_saving_pct_ci"] = None
    if len(wd):
        bd = _bootstrap(len(wd), 7, lambda i: {"d": -_change(rd[i].sum(axis=1), cd[i].sum(axis=1))})
        out["disturbed_nlp_saving_pct_ci"] = _interval(bd["d"])
    if len(feasible) == 0:
        return out
    boot = _bootstrap(
        len(feasible),
        3,
        lambda i: {
            "sat": 100.0 * sat[i].mean(axis=1),
            "time": -_change(tr[i].sum(axis=1), tc[i].sum(axis=1)),
            "cost": _change(jr[i].sum(axis=1), jc[i].sum(axis=1)),
        },
    )
    out["saturated_pct_ci"] = _interval(boot["sat"])
    out["time_saving_total_pct_ci"] = _interval(boot["time"])
    out["cost_change_total_pct_ci"] = _interval(boot["cost"])
    # Bootstrap over all feasible samples: shares and savings move together.
    members = [(feasible["bound"] == b).to_numpy() for b in bounds]

    def savings(idx: NDArray[np.intp]) -> dict[str, Any]:
        cb, rb = c[idx], r[idx]
        acc = np.zeros(len(idx))
        for member_of in members:
            member = member_of[idx]
            share = 100.0 * member.mean(axis=1)
            saving = -_change((rb * member).sum(axis=1), (cb * member).sum(axis=1))
            acc += np.where(share > 0, share / 100.0 * np.nan_to_num(saving), 0.0)
        return {"total": -_change(rb.sum(axis=1), cb.sum(axis=1)), "weighted": acc}

    sv = _bootstrap(len(feasible), 2, savings)
    out["nlp_saving_total_pct_ci"] = _interval(sv["total"])
    out["nlp_saving_pct_ci"] = _interval(sv["weighted"]) if weighted is not None else None
    return out


def flags(rep: dict[str, Any]) -> list[str]:
    """Paper values that fall outside our 95 % interval, as 'section.field' names."""
    out: list[str] = []
    paper = rep["paper"]
    if paper is None:
        return out
    parts = [("distribution", rep["distribution"], paper["distribution"])]
    parts += [(k, rep["tables"][k], paper["tables"][k]) for k in TABLE_KEYS]
    parts += [("overall", rep["overall"], paper["overall"])]
    for name, ours, theirs in parts:
        for field, value in theirs.items():
            ci = ours.get(f"{field}_ci")
            if value is not None and ci is not None and not ci[0] <= value <= ci[1]:
                out.append(f"{name}.{field}")
    return out


def status_counts(samples: pd.DataFrame, trajectories: pd.DataFrame) -> dict[str, Any]:
    """Every status, counted: trajectories by scenario and controller, samples by status."""
    t = trajectories.groupby(["scenario", "controller", "status"]).size()
    traj: dict[str, dict[str, int]] = {}
    for key, count in zip(t.index.to_flat_index(), t.to_numpy(), strict=True):
        sc, ctrl, st = (str(part) for part in key)
        traj.setdefault(f"{sc}/{ctrl}", {})[st] = int(count)
    return {
        "samples": {str(k): int(v) for k, v in samples["status"].value_counts().items()},
        "trajectories": traj,
    }


def controllers_of(trajectories: pd.DataFrame, meta: dict[str, Any] | None) -> list[str]:
    """The run's controllers in the config's order (classic first), else as found."""
    found = [str(c) for c in pd.unique(trajectories["controller"])] if len(trajectories) else []
    order = ["classic", "reuse"]
    config = (meta or {}).get("config") or {}
    for c in config.get("controllers") or []:
        label = c.get("name") or c.get("policy")
        if label and label not in order:
            order.append(label)
    return [c for c in order if c in found] + sorted(c for c in found if c not in order)


POLICY_FIELDS = ("nlp_saving_pct", "time_saving_pct", "cost_change_pct")


def policy_row(
    samples: pd.DataFrame, trajectories: pd.DataFrame, policy: str, scenario: str
) -> dict[str, Any]:
    """One policy against classic NMPC over every feasible sample of a scenario, paired:
    the same samples, disturbances and solver; intervals from the paired bootstrap.

    ``n_removed``: pairs left out because either trajectory did not end ``ok``;
    ``n_not_ok``: the policy's own trajectories that did not (its failures);
    ``n_fallback``: its NLPs answered by the fallback solver.
    """
    t = trajectories[trajectories["controller"].isin(["classic", policy])]
    t = t.replace({"controller": {policy: "reuse"}}) if policy != "reuse" else t
    ids = samples.loc[samples["status"] == "ok", "sample_id"]
    w = paired(t, scenario, ids)
    mine = trajectories[
        (trajectories["controller"] == policy) & (trajectories["scenario"] == scenario)
    ]
    ok = w[w["ok"]]
    out: dict[str, Any] = {
        "n": len(ok),
        "n_removed": int(len(w) - len(ok)),
        "n_not_ok": int((mine["status"] != "ok").sum()),
        "n_fallback": int(mine["n_fallback"].sum()),
    }
    gaps = mine["u_gap_max"].to_numpy(dtype=float) if "u_gap_max" in mine else np.zeros(0)
    if np.isfinite(gaps).any():  # the real-time iteration's distance to the converged u(0)
        means = mine["u_gap_mean"].to_numpy(dtype=float)
        out["u_gap_max"] = float(np.nanmax(gaps))
        out["u_gap_mean"] = float(np.nanmean(means))
    fields = ("nlp_classic", "nlp_reuse", "cost_classic", "cost_reuse", *POLICY_FIELDS)
    return out | _pair_stats(ok, f"{policy}/{scenario}", fields, POLICY_FIELDS)


def policy_comparison(
    samples: pd.DataFrame, trajectories: pd.DataFrame, controllers: list[str]
) -> dict[str, Any]:
    """Every policy against classic NMPC, per scenario (see :func:`policy_row`)."""
    scenarios = [s for s in SCENARIOS if (trajectories["scenario"] == s).any()]
    others = [c for c in controllers if c != "classic"]
    return {
        "order": others,
        **{s: {c: policy_row(samples, trajectories, c, s) for c in others} for s in scenarios},
    }


def build_report(
    samples: pd.DataFrame, trajectories: pd.DataFrame, meta: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The whole report as a JSON-ready dict (the JSON format is a contract).

    The paper's tables compare classic NMPC with Algorithm 1 (``reuse``); a run that
    compares other policies too gets ``policies``: each against classic, per scenario.
    """
    controllers = controllers_of(trajectories, meta)
    pair = trajectories
    if set(controllers) - {"classic", "reuse"}:
        pair = trajectories[trajectories["controller"].isin(["classic", "reuse"])]
    has_reuse = "reuse" in controllers or not len(trajectories)
    dist = distribution(samples)
    tables = {k: table(samples, pair, *_split(k)) for k in table_keys(samples)} if has_reuse else {}
    rep: dict[str, Any] = {
        "distribution": dist,
        "tables": tables,
        "overall": overall(dist, tables, samples, pair) if has_reuse else None,
        "paper": PAPER
        if is_paper_system(meta) and set(tables) == set(TABLE_KEYS) and has_reuse
        else None,
        "statuses": status_counts(samples, trajectories),
        "run": meta or {},
    }
    if set(controllers) - {"classic", "reuse"}:
        rep["policies"] = policy_comparison(samples, trajectories, controllers)
    rep["flags"] = flags(rep)
    return rep


# ---------------------------------------------------------------- rendering


@dataclass(frozen=True)
class Section:
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, tuple[Any, ...]], ...]


def _fmt(v: Any, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def _ci(v: list[float] | None, digits: int) -> str:
    return "-" if v is None else f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]"


def _paper(ours: dict[str, Any], theirs: dict[str, Any], field: str, digits: int) -> str:
    """The paper's value, starred when it lies outside our 95 % interval."""
    value, ci = theirs.get(field), ours.get(f"{field}_ci")
    text = _fmt(value, digits)
    if value is not None and ci is not None and not ci[0] <= value <= ci[1]:
        text += "*"
    return text


def _paper_cell(
    ours: dict[str, Any], theirs: dict[str, Any], field: str, paper: Any
) -> tuple[str, ...]:
    return (_paper(ours, theirs, field, 2),) if paper else ()


def sections(rep: dict[str, Any]) -> list[Section]:
    """The report as titled tables of (label, values), shared by every text format.

    Every number has its 95 % bootstrap interval on the row below ("95% CI"); a paper
    value outside our interval is starred. Paper columns only for the paper's system.
    """
    paper = rep["paper"]
    d = rep["distribution"]
    pd_ = paper["distribution"] if paper else {}
    theirs = ("paper",) if paper else ()
    shares = [(f"{f[:-4]} %" if "," in f else f"{f[:-4]} bound %", f) for f in d
              if f.endswith("_pct") and f != "feasible_share_pct"]  # fmt: skip
    shares = [("other %", f) if f == "other_pct" else (lab, f) for lab, f in shares]

    def paper_of(f: str, digits: int) -> tuple[str, ...]:
        return (_paper(d, pd_, f, digits),) if paper else ()

    dist_rows: list[tuple[str, tuple[Any, ...]]] = [
        (label, (_fmt(d[f], 2), _ci(d.get(f"{f}_ci"), 2), *paper_of(f, 2))) for label, f in shares
    ]
    dist_rows += [
        ("feasible samples", (_fmt(d["n_feasible"], 0), "", *paper_of("n_feasible", 0))),
        ("draws", (_fmt(d["n_draws"], 0), "", *paper_of("n_draws", 0))),
        ("draws per sample", (_fmt(d.get("draws_per_sample"), 2), "", *(("",) if paper else ()))),
        (
            "feasible share of box %",
            (
                _fmt(d.get("feasible_share_pct"), 2),
                _ci(d.get("feasible_share_pct_ci"), 2),
                *(("",) if paper else ()),
            ),
        ),
    ]
    out = [
        Section(
            "Table 1: u(0) over the feasible samples (% of feasible samples)",
            ("ours", "95% CI", *theirs),
            tuple(dist_rows),
        )
    ]
    triples = (
        ("cost (change %)", ("cost_classic", "cost_reuse", "cost_change_pct"), True),
        ("NLPs (saving %)", ("nlp_classic", "nlp_reuse", "nlp_saving_pct"), True),
        ("solver time s (saved %)", ("time_classic_s", "time_reuse_s", "time_saving_pct"), False),
        ("time per NLP ms", ("time_per_nlp_classic_ms", "time_per_nlp_reuse_ms", None), False),
    )
    for key in rep["tables"]:
        t = rep["tables"][key]
        p = paper["tables"][key] if paper else {}
        title = f"{table_title(key)} (n = {t['n']}, removed {t['n_removed']})"
        rows: list[tuple[str, tuple[Any, ...]]] = []
        for label, fields, in_paper in triples:
            ours = tuple(_fmt(t[f], 4) if f else "" for f in fields)
            extra = tuple(_paper(t, p, f, 4) if in_paper and f else "" for f in fields)
            rows.append((label, ours + (extra if paper else ())))
            cis = tuple(_ci(t[f"{f}_ci"], 4) if f else "" for f in fields)
            rows.append(("  95% CI", cis + (("", "", "") if paper else ())))
        columns: tuple[str, ...] = ("classic", "reuse", "%")
        if paper:
            columns += ("paper classic", "paper reuse", "paper %")
        out.append(Section(title, columns, tuple(rows)))
    o = rep["overall"]
    po = paper["overall"] if paper else {}
    if o is not None:
        out.append(
            Section(
                "Over all feasible samples, nominal (%)",
                ("ours", "95% CI", *theirs),
                tuple(
                    (
                        label,
                        (
                            _fmt(o[f], 2),
                            _ci(o[f"{f}_ci"], 2),
                            *((_paper(o, po, f, 2),) if paper else ()),
                        ),
                    )
                    for label, f in (
                        ("nlp_saving_pct (share-weighted)", "nlp_saving_pct"),
                        ("nlp_saving_total_pct (plain ratio)", "nlp_saving_total_pct"),
                        ("saturated_pct (all inputs at a bound)", "saturated_pct"),
                        ("time_saving_total_pct (solver time)", "time_saving_total_pct"),
                        ("cost_change_total_pct", "cost_change_total_pct"),
                        ("disturbed_nlp_saving_pct (disturbed pairs)", "disturbed_nlp_saving_pct"),
                    )
                ),
            )
        )
    out += policy_sections(rep)
    rows = []
    for group, counts in sorted(rep["statuses"]["trajectories"].items()):
        for st, c in sorted(counts.items()):
            rows.append((f"{group} {st}", (str(c),)))
    for st, c in sorted(rep["statuses"]["samples"].items()):
        rows.append((f"samples {st}", (str(c),)))
    disturbed = [k for k in rep["tables"] if k.endswith("disturbed")]
    removed = sum(rep["tables"][k]["n_removed"] for k in disturbed)
    size = removed + sum(rep["tables"][k]["n"] for k in disturbed)
    text = f"{removed} of {size}"
    if paper:
        pr = paper["disturbed_removed"]
        text += f" (paper: {pr['removed']} of {pr['of']})"
    rows.append(("disturbed saturated samples removed", (text,)))
    out.append(
        Section(
            "Statuses (non-ok trajectories are left out of the class tables)",
            ("count",),
            tuple(rows),
        )
    )
    return out


def policy_sections(rep: dict[str, Any]) -> list[Section]:
    """One table per scenario: every policy against classic NMPC on the same samples."""
    pol = rep.get("policies")
    if not pol:
        return []
    out = []
    for scenario in SCENARIOS:
        rows_of = pol.get(scenario)
        if not rows_of:
            continue
        rows: list[tuple[str, tuple[Any, ...]]] = []
        for name in pol["order"]:
            r = rows_of[name]
            rows.append((name, (
                *(_fmt(r[f], 2) for f in POLICY_FIELDS),
                _fmt(r["nlp_reuse"], 2), str(r["n"]), str(r["n_removed"]), str(r["n_fallback"]),
            )))  # fmt: skip
            rows.append(("  95% CI", (*(_ci(r[f"{f}_ci"], 2) for f in POLICY_FIELDS),
                                      "", "", "", "")))  # fmt: skip
        classic = next(iter(rows_of.values()))
        out.append(
            Section(
                f"Policies against classic NMPC, {scenario} (paired; classic "
                f"{_fmt(classic['nlp_classic'], 2)} NLPs per trajectory)",
                (
                    "NLP saving %",
                    "time saved %",
                    "cost change %",
                    "NLPs",
                    "n",
                    "removed",
                    "fallbacks",
                ),
                tuple(rows),
            )
        )
    gaps = [
        (f"{name} {scenario}", (_fmt(r["u_gap_mean"], 5), _fmt(r["u_gap_max"], 5)))
        for scenario in SCENARIOS
        for name, r in (pol.get(scenario) or {}).items()
        if "u_gap_max" in r
    ]
    if gaps:
        out.append(
            Section(
                "Real-time iteration: |u(0) - converged u(0)| per step (inf-norm)",
                ("mean", "max"),
                tuple(gaps),
            )
        )
    return out


def report_notes(rep: dict[str, Any]) -> list[str]:
    if rep["paper"] is None:
        return []
    flagged = rep.get("flags") or []
    star = (
        "* paper value outside our 95 % bootstrap interval: " + ", ".join(flagged)
        if flagged
        else "every paper value lies inside our 95 % bootstrap interval"
    )
    return [star, *PAPER_NOTES]


def _header(rep: dict[str, Any]) -> str:
    run = rep.get("run") or {}
    if not run:
        return "satmpc-bench report"
    cfg = run.get("config", {})
    wall = run.get("wall_seconds")
    wall_s = f", wall {wall:.1f} s" if isinstance(wall, int | float) else ""
    return (
        f"satmpc-bench report: {run.get('path', '?')} (config {cfg.get('name', '?')!r}, "
        f"seed {cfg.get('sampling', {}).get('seed', '?')}{wall_s})"
    )


TEXT_WIDTH = 100  # the text report fits a 100-column terminal


def _fold_paper(s: Section) -> Section:
    """Paper columns ("paper X" beside each X) as a "paper" row under each row's interval.

    Six columns side by side need ~120 terminal columns; folded, every number stays and
    the table fits in TEXT_WIDTH.
    """
    n = len(s.columns) // 2
    ours, theirs = s.columns[:n], s.columns[n:]
    if n == 0 or len(s.columns) != 2 * n or theirs != tuple(f"paper {c}" for c in ours):
        return s
    rows: list[tuple[str, tuple[Any, ...]]] = []
    waiting: tuple[Any, ...] | None = None
    for label, vals in s.rows:
        if waiting is not None and not label.startswith("  "):
            rows.append(("  paper", waiting))
            waiting = None
        rows.append((label, vals[:n]))
        if any(str(v) for v in vals[n:]):
            waiting = vals[n:]
    if waiting is not None:
        rows.append(("  paper", waiting))
    return Section(s.title, ours, tuple(rows))


def render_text(rep: dict[str, Any]) -> str:
    head = _header(rep)
    if len(head) > TEXT_WIDTH and " (config " in head:
        where, _, what = head.partition(" (config ")
        head = f"{where}\n  (config {what}"
    lines = [head, ""]
    for s in map(_fold_paper, sections(rep)):
        width = max(len(r[0]) for r in s.rows)
        colw = [max(len(c), *(len(str(r[1][i])) for r in s.rows)) for i, c in enumerate(s.columns)]
        lines.append(s.title)
        lines.append(
            "  "
            + " " * width
            + "  "
            + "  ".join(c.rjust(w) for c, w in zip(s.columns, colw, strict=True))
        )
        for label, vals in s.rows:
            lines.append(
                (
                    "  "
                    + label.ljust(width)
                    + "  "
                    + "  ".join(str(v).rjust(w) for v, w in zip(vals, colw, strict=True))
                ).rstrip()
            )
        lines.append("")
    for note in report_notes(rep):
        lines += textwrap.wrap(
            f"Note: {note}", TEXT_WIDTH, subsequent_indent="  ", break_on_hyphens=False
        )
    return "\n".join(lines) + "\n"


def render_markdown(rep: dict[str, Any]) -> str:
    lines = [f"# {_header(rep)}", ""]
    for s in sections(rep):
        lines += [
            f"## {s.title}",
            "",
            "| | " + " | ".join(s.columns) + " |",
            "|---|" + "---:|" * len(s.columns),
        ]
        lines += [
            f"| {label} | " + " | ".join(str(v) for v in vals) + " |" for label, vals in s.rows
        ]
        lines.append("")
    lines += [f"- {n}" for n in report_notes(rep)]
    return "\n".join(lines) + "\n"


def _tex(s: str) -> str:
    return (
        s.replace("\\", r"\textbackslash{}")
        .replace("_", r"\_")
        .replace("%", r"\%")
        .replace("&", r"\&")
    )


def render_latex(rep: dict[str, Any]) -> str:
    lines = [f"% {_header(rep)}"]
    for s in sections(rep):
        lines += [
            r"\begin{table}[t]",
            r"\centering",
            rf"\caption{{{_tex(s.title)}}}",
            r"\begin{tabular}{l" + "r" * len(s.columns) + "}",
            r"\toprule",
            " & " + " & ".join(_tex(c) for c in s.columns) + r" \\",
            r"\midrule",
        ]
        lines += [
            _tex(label) + " & " + " & ".join(_tex(str(v)) for v in vals) + r" \\"
            for label, vals in s.rows
        ]
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def render_csv(rep: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "row", "column", "value"])
    for s in sections(rep):
        for label, vals in s.rows:
            for col, v in zip(s.columns, vals, strict=True):
                w.writerow([s.title, label, col, v])
    return buf.getvalue()


def render_json(rep: dict[str, Any]) -> str:
    return json.dumps(rep, indent=2, sort_keys=False) + "\n"


RENDERERS = {
    "text": render_text,
    "markdown": render_markdown,
    "latex": render_latex,
    "csv": render_csv,
    "json": render_json,
}


def render_html(rep: dict[str, Any]) -> str:
    """The self-contained page without figures (``satmpc-bench report`` adds them)."""
    from satmpc_bench.reporting.html import run_page

    return run_page(rep, {}, {})


RENDERERS["html"] = render_html


def render(rep: dict[str, Any], fmt: str) -> str:
    """Render the report in one of FORMATS."""
    return RENDERERS[fmt](rep)


# ---------------------------------------------------------------- sweeps

SWEEP_NUMBERS = (
    ("saturated %", "saturated_pct"),
    ("NLP saving %", "nlp_saving_total_pct"),
    ("time saving %", "time_saving_total_pct"),
    ("cost change %", "cost_change_total_pct"),
    ("disturbed saving %", "disturbed_nlp_saving_pct"),
)


def sweep_rows(points: list[tuple[dict[str, Any], dict[str, Any]]]) -> list[dict[str, Any]]:
    """One tidy row per sweep point: the swept values, then the key numbers and intervals.

    ``points`` pairs each point's axis values with its report (:func:`build_report`).
    """
    rows = []
    for values, rep in points:
        o = rep["overall"]
        disturbed = [t for k, t in rep["tables"].items() if k.endswith("disturbed")]
        removed = sum(t["n_removed"] for t in disturbed)
        row: dict[str, Any] = dict(values)
        row["n_feasible"] = rep["distribution"]["n_feasible"]
        for _, f in SWEEP_NUMBERS:
            row[f] = o.get(f)
            row[f"{f}_ci"] = o.get(f"{f}_ci")
        row["disturbed_removed"] = removed
        row["disturbed_pairs"] = removed + sum(t["n"] for t in disturbed)
        rows.append(row)
    return rows


def sweep_cells(rows: list[dict[str, Any]], axes: list[str]) -> tuple[list[str], list[list[str]]]:
    """(header, body) of the sweep table as text cells."""
    header = [*(a.split(".")[-1] for a in axes), "n"]
    header += [label for label, _ in SWEEP_NUMBERS] + ["removed"]

    def cells(row: dict[str, Any]) -> list[str]:
        out = [str(row[a]) for a in axes] + [str(row["n_feasible"])]
        for _, f in SWEEP_NUMBERS:
            v, ci = row[f], row[f"{f}_ci"]
            out.append("-" if v is None else f"{v:.2f} {_ci(ci, 2)}")
        out.append(f"{row['disturbed_removed']} of {row['disturbed_pairs']}")
        return out

    return header, [cells(r) for r in rows]


def render_sweep(rows: list[dict[str, Any]], axes: list[str], fmt: str) -> str:
    """The sweep table in one of FORMATS but html (json: the rows as they are)."""
    if fmt == "json":
        return json.dumps({"points": rows}, indent=2) + "\n"
    header, body = sweep_cells(rows, axes)
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf)
        flat = [*axes, "n_feasible"]
        for _, f in SWEEP_NUMBERS:
            flat += [f, f"{f}_lo", f"{f}_hi"]
        w.writerow([*flat, "disturbed_removed", "disturbed_pairs"])
        for r in rows:
            line = [r[a] for a in axes] + [r["n_feasible"]]
            for _, f in SWEEP_NUMBERS:
                ci = r[f"{f}_ci"] or [None, None]
                line += [r[f], ci[0], ci[1]]
            w.writerow([*line, r["disturbed_removed"], r["disturbed_pairs"]])
        return buf.getvalue()
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(c) + " |" for c in body]
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        cols = "l" * len(axes) + "r" * (len(header) - len(axes))
        lines = [f"\\begin{{tabular}}{{{cols}}}", " & ".join(header) + r" \\ \hline"]
        lines += [" & ".join(c).replace("%", r"\%") + r" \\" for c in body]
        return "\n".join([*lines, r"\end{tabular}"]) + "\n"
    # Text: each interval on the row below its value, so the table fits 100 columns.
    k = len(axes) + 1
    folded: list[list[str]] = []
    for cs in body:
        values = [c.split(" [")[0] for c in cs[k:-1]]
        cis = ["[" + c.split(" [", 1)[1] if " [" in c else "" for c in cs[k:-1]]
        folded.append([*cs[:k], *values, cs[-1]])
        folded.append(["  95% CI", *[""] * (k - 1), *cis, ""])
    widths = [max(len(h), *(len(c[i]) for c in folded)) for i, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(cs, widths, strict=True)) for cs in folded]
    return "\n".join(line.rstrip() for line in lines) + "\n"


# ---------------------------------------------------------------- comparing two runs

COMPARED = ("saturated_pct", "nlp_saving_total_pct", "time_saving_total_pct",
            "cost_change_total_pct")  # fmt: skip


def per_sample(samples: pd.DataFrame, trajectories: pd.DataFrame) -> pd.DataFrame:
    """One row per feasible sample (nominal): class, and its pair's NLPs, seconds, cost.

    A pair that did not end ``ok`` on both sides counts zero, as in the overall figures.
    """
    feasible = samples[samples["status"] == "ok"].set_index("sample_id")
    w = paired(trajectories, "nominal", feasible.index.to_series()).reindex(feasible.index)
    ok = w["ok"].fillna(False).to_numpy(dtype=bool)
    df = pd.DataFrame(index=feasible.index)
    df["bound"] = feasible["bound"].astype(str)
    df["sat"] = df["bound"].map(all_saturated).astype(float)
    df["ok"] = ok
    for col in ("n_nlp_classic", "n_nlp_reuse", "time_classic", "time_reuse",
                "cost_classic", "cost_reuse"):  # fmt: skip
        df[col] = np.where(ok, w[col].to_numpy(dtype=float), 0.0)
    df["x0"] = feasible["x0"]
    return df


def _sample_stats(df: pd.DataFrame, idx: NDArray[np.intp], keys: tuple[str, ...]) -> dict[str, Any]:
    """The compared numbers on resampled rows ``idx`` (shape (B, n)): arrays of shape (B,)."""
    col = {c: df[c].to_numpy(dtype=float)[idx] for c in
           ("sat", "n_nlp_classic", "n_nlp_reuse", "time_classic", "time_reuse",
            "cost_classic", "cost_reuse")}  # fmt: skip
    out: dict[str, Any] = {
        "saturated_pct": 100.0 * col["sat"].mean(axis=1),
        "nlp_saving_total_pct": -_change(col["n_nlp_reuse"].sum(1), col["n_nlp_classic"].sum(1)),
        "time_saving_total_pct": -_change(col["time_reuse"].sum(1), col["time_classic"].sum(1)),
        "cost_change_total_pct": _change(col["cost_reuse"].sum(1), col["cost_classic"].sum(1)),
    }
    bound = df["bound"].to_numpy()[idx]
    ok = df["ok"].to_numpy()[idx]
    for key in keys:
        member = (bound == key) & ok
        c = (col["n_nlp_classic"] * member).sum(1)
        r = (col["n_nlp_reuse"] * member).sum(1)
        out[f"{key}.nlp_saving_pct"] = -_change(r, c)
        jc = (col["cost_classic"] * member).sum(1)
        jr = (col["cost_reuse"] * member).sum(1)
        out[f"{key}.cost_change_pct"] = _change(jr, jc)
    return out


def compare(a: pd.DataFrame, b: pd.DataFrame) -> dict[str, Any]:
    """Every compared number of run B minus run A, with a 95 % interval and a verdict.

    Paired when the runs share samples (same sample ids with the same initial states:
    the same seed): the bootstrap resamples the common samples, both runs together, so
    the common randomness cancels. Otherwise the runs are resampled independently.
    """
    common = a.index.intersection(b.index)
    same_x0 = bool(len(common)) and all(
        np.array_equal(np.asarray(a.at[i, "x0"]), np.asarray(b.at[i, "x0"])) for i in common
    )
    classes = tuple(sorted(set(a["bound"]) & set(b["bound"]) - {"none"}))
    classes = tuple(k for k in classes if all_saturated(k))
    if same_x0:
        a, b = a.loc[common], b.loc[common]
        n = len(common)
        both = _bootstrap(
            n,
            4,
            lambda idx: {
                **{f"a:{k}": v for k, v in _sample_stats(a, idx, classes).items()},
                **{f"b:{k}": v for k, v in _sample_stats(b, idx, classes).items()},
            },
        )
        boot_a = {k[2:]: v for k, v in both.items() if k.startswith("a:")}
        boot_b = {k[2:]: v for k, v in both.items() if k.startswith("b:")}
    else:
        boot_a = _bootstrap(len(a), 5, lambda idx: _sample_stats(a, idx, classes))
        boot_b = _bootstrap(len(b), 6, lambda idx: _sample_stats(b, idx, classes))
    point_a = _sample_stats(a, np.arange(len(a))[None, :], classes)
    point_b = _sample_stats(b, np.arange(len(b))[None, :], classes)
    rows = []
    for key in point_a:
        va, vb = float(point_a[key][0]), float(point_b[key][0])
        ci = _interval(np.asarray(boot_b[key] - boot_a[key], dtype=float))
        finite = math.isfinite(va) and math.isfinite(vb)
        differs = ci is not None and finite and not ci[0] <= 0.0 <= ci[1]
        rows.append({
            "number": key,
            "a": va if math.isfinite(va) else None,
            "b": vb if math.isfinite(vb) else None,
            "difference": vb - va if finite else None,
            "difference_ci": ci,
            "verdict": "differs" if differs else "does not differ",
        })  # fmt: skip
    return {"paired": same_x0, "n_common": len(common) if same_x0 else 0,
            "n_a": len(a), "n_b": len(b), "numbers": rows}  # fmt: skip


def render_compare(result: dict[str, Any], names: tuple[str, str], fmt: str) -> str:
    """The comparison in text, markdown, csv or json."""
    if fmt == "json":
        return json.dumps({**result, "runs": list(names)}, indent=2) + "\n"
    how = (
        f"paired over {result['n_common']} common samples (same seed and initial states)"
        if result["paired"]
        else f"unpaired ({result['n_a']} and {result['n_b']} samples: no common samples)"
    )
    header = ["number", "A", "B", "B - A", "95% CI", "verdict"]
    body = [
        [r["number"], _fmt(r["a"], 3), _fmt(r["b"], 3), _fmt(r["difference"], 3),
         _ci(r["difference_ci"], 3), r["verdict"]]
        for r in result["numbers"]
    ]  # fmt: skip
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["number", "a", "b", "difference", "ci_lo", "ci_hi", "verdict"])
        for r in result["numbers"]:
            ci = r["difference_ci"] or [None, None]
            w.writerow([r["number"], r["a"], r["b"], r["difference"], ci[0], ci[1], r["verdict"]])
        return buf.getvalue()
    title = f"A = {names[0]}, B = {names[1]}: {how}; % figures over all feasible samples, nominal"
    if fmt == "markdown":
        lines = [title, "", "| " + " | ".join(header) + " |", "|---|---:|---:|---:|---:|---|"]
        lines += ["| " + " | ".join(c) + " |" for c in body]
        return "\n".join(lines) + "\n"
    widths = [max(len(h), *(len(c[i]) for c in body)) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = (v.rjust(w) for v, w in zip(cells[1:], widths[1:], strict=True))
        return "  ".join([first, *rest]).rstrip()

    lines = textwrap.wrap(title, TEXT_WIDTH)
    lines += [line(header), *(line(c) for c in body)]
    return "\n".join(lines) + "\n"
