"""The paper's tables from result DataFrames, next to the paper's own numbers; pure.

Percentages follow the paper's tables: the cost change is
(mean reuse cost - mean classic cost) / mean classic cost and the NLP saving is
(mean classic NLPs - mean reuse NLPs) / mean classic NLPs, both over the samples of one
class whose classic *and* reuse trajectories ended ``ok`` (pairs stay pairs).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import NDArray

from satmpc_bench.core.policies import all_saturated, class_label
from satmpc_bench.reporting.paper import PAPER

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


def _split(key: str) -> tuple[str, str]:
    bound, scenario = key.split("/")
    return bound, scenario


def classes(samples: pd.DataFrame) -> tuple[str, ...]:
    """The saturation classes that get a table.

    One input: lower and upper (always, as in the paper). Several inputs: every tuple
    of bounds of u(0) (``upper,none``, ...) that has samples, except all-unsaturated.
    """
    ok = [b for b in samples.loc[samples["status"] == "ok", "bound"] if has_class(b)]
    if not several_inputs(ok):
        return BOUNDS
    return tuple(sorted({class_label(b) for b in ok if set(b) != {"none"}}))


def class_labels(samples: pd.DataFrame) -> pd.Series:
    """Each sample's class as its label (:func:`~satmpc_bench.core.policies.class_label`
    of its ``bound`` list: "lower", "upper,none"); "" where it has none (no first NLP)."""
    return samples["bound"].map(lambda b: class_label(b) if has_class(b) else "")


def is_null(cell: Any) -> bool:
    """A null cell of a list column: None, NaN, or pd.NA (as a column read as Arrow
    gives it)."""
    return cell is None or cell is pd.NA or (isinstance(cell, float) and math.isnan(cell))


def has_class(bounds: Any) -> bool:
    """Does a ``bound`` cell hold a class (not null)?"""
    return not is_null(bounds)


def several_inputs(bounds: Iterable[Any]) -> bool:
    """Do these ``bound`` cells hold classes of several inputs (the tables then are one
    per class present, not the paper's lower and upper)?"""
    return any(has_class(b) and len(b) > 1 for b in bounds)


def saturated(bounds: Any) -> bool:
    """A ``bound`` cell's class has every input at a bound (False where it has none)."""
    return has_class(bounds) and all_saturated(bounds)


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
    label = class_labels(ok)
    if several_inputs(ok["bound"]):
        shares = {b: (label == b).to_numpy(dtype=float) for b in sorted(set(label))}
        out |= {f"{b}_pct": _pct(float(v.sum()), n) for b, v in shares.items()}
        if n:
            boot = bootstrap_stats(
                n, 1, lambda idx: {b: 100.0 * v[idx].mean(axis=1) for b, v in shares.items()}
            )
            out |= {f"{b}_pct_ci": percentile_interval(boot[b]) for b in shares}
    else:
        is_lower = (label == "lower").to_numpy(dtype=float)
        is_upper = (label == "upper").to_numpy(dtype=float)
        out |= {
            "lower_pct": _pct(float(is_lower.sum()), n),
            "upper_pct": _pct(float(is_upper.sum()), n),
            "other_pct": _pct(float(n - is_lower.sum() - is_upper.sum()), n),
        }
        if n == 0:
            out |= {"lower_pct_ci": None, "upper_pct_ci": None, "other_pct_ci": None}
        else:
            boot = bootstrap_stats(
                n,
                1,
                lambda idx: {
                    "lo": 100.0 * is_lower[idx].mean(axis=1),
                    "up": 100.0 * is_upper[idx].mean(axis=1),
                },
            )
            lo, up = boot["lo"], boot["up"]
            out |= {
                "lower_pct_ci": percentile_interval(lo),
                "upper_pct_ci": percentile_interval(up),
                "other_pct_ci": percentile_interval(100.0 - lo - up),
            }
    return out | {
        "n_feasible": n,
        "n_draws": draws,
        "draws_per_sample": draws / len(samples) if len(samples) else None,
        "feasible_share_pct": _pct(float(n), draws),
        "feasible_share_pct_ci": _wilson(n, draws),
    }


def _flat(column: pd.Series) -> pa.Array:
    """A list column's values, all rows' in row order, as one Arrow array (nulls
    skipped): no Python object per value (200,000 samples: 560,000 decisions) where the
    column is Arrow's, else (a frame made by hand, an older run) cell by cell."""
    if isinstance(column.dtype, pd.ArrowDtype):
        flat = pc.list_flatten(pa.array(column))
        return flat.combine_chunks() if isinstance(flat, pa.ChunkedArray) else flat
    return pa.array([v for cell in column if isinstance(cell, list | np.ndarray) for v in cell])


def decision_routes(samples: pd.DataFrame) -> dict[str, Any] | None:
    """Every feasibility decision of the run by its route (which test decided: count,
    share, median and total seconds), and the median over all of them: where a model's
    sampling time goes. None for a run that did not record routes (schema version < 4)."""
    if "decision_routes" not in samples:
        return None
    both = samples["decision_routes"].notna() & samples["decision_seconds"].notna()
    rows = samples if bool(both.all()) else samples.loc[both]
    routes = _flat(rows["decision_routes"])
    seconds = _flat(rows["decision_seconds"])
    if len(routes) != len(seconds) or not len(routes):
        return None
    times = np.asarray(seconds.to_numpy(zero_copy_only=False), dtype=float)
    # The routes as codes into their (few) names, and the times sorted by route once:
    # each route's figures from its slice, without a string object per decision.
    encoded = pc.dictionary_encode(routes.cast(pa.string()))
    names = [str(v) for v in encoded.dictionary.to_pylist()]
    codes = np.asarray(encoded.indices.to_numpy(zero_copy_only=False))
    order = np.argsort(codes, kind="stable")
    by_route = times[order]
    edges = np.searchsorted(codes[order], np.arange(len(names) + 1))
    slices = {name: by_route[edges[i] : edges[i + 1]] for i, name in enumerate(names)}
    # Most decisions first; ties in name order.
    ranked = sorted(slices, key=lambda name: (-len(slices[name]), name))
    total = len(times)
    return {
        "n": total,
        "median_ms": 1e3 * float(np.median(times)),
        "total_seconds": float(times.sum()),
        "routes": {name: _route_figures(slices[name], total) for name in ranked},
    }


def _route_figures(seconds: NDArray[np.float64], total: int) -> dict[str, Any]:
    """One route's line: its decisions' count, share of ``total``, median, p95, sum."""
    return {
        "n": len(seconds),
        "share_pct": 100.0 * len(seconds) / total,
        "median_ms": 1e3 * float(np.median(seconds)),
        "p95_ms": 1e3 * float(np.quantile(seconds, 0.95)),
        "total_seconds": float(seconds.sum()),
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
# grow with B x n (20,000 samples: 320 MB per index array at once; a batch of 1,000,000
# values and the statistics of it, about 50 MB). The generator's stream
# does not depend on the batching as long as every batch draws an even number of values
# (numpy draws bounded 32-bit integers in pairs), so the intervals are the same as from
# one (B, n) draw: tested.
BATCH_VALUES = 1_000_000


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


def bootstrap_stats(n: int, salt: int, stat: Stat) -> dict[str, NDArray[np.float64]]:
    """``stat`` of every resample, computed batch by batch: arrays of shape (B,)."""
    parts: dict[str, list[NDArray[np.float64]]] = {}
    for idx in resample_batches(n, salt):
        for key, value in stat(idx).items():
            parts.setdefault(key, []).append(np.asarray(value, dtype=float))
    return {key: np.concatenate(v) for key, v in parts.items()}


def percentile_interval(values: NDArray[np.float64]) -> list[float] | None:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    a = (1.0 - LEVEL) / 2.0
    lo, hi = np.quantile(v, [a, 1.0 - a])
    return [float(lo), float(hi)]


def relative_change(new: NDArray[np.float64], old: NDArray[np.float64]) -> NDArray[np.float64]:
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
        "cost_change_pct": relative_change(m["cost_reuse"], m["cost_classic"]),
        "nlp_classic": m["n_nlp_classic"],
        "nlp_reuse": m["n_nlp_reuse"],
        "nlp_saving_pct": -relative_change(m["n_nlp_reuse"], m["n_nlp_classic"]),
        "time_classic_s": t_c,
        "time_reuse_s": t_r,
        "time_mean_classic_ms": 1e3 * m["time_classic"],
        "time_mean_reuse_ms": 1e3 * m["time_reuse"],
        "time_saving_pct": -relative_change(t_r, t_c),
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
    ids = samples.loc[(samples["status"] == "ok") & (class_labels(samples) == bound), "sample_id"]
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

    boot = bootstrap_stats(len(ok), sum(map(ord, salt)), stat)
    out: dict[str, Any] = {}
    for f in fields:
        value = float(point[f])
        out[f] = value if math.isfinite(value) else None
        if f in ci_fields:
            out[f"{f}_ci"] = percentile_interval(np.asarray(boot[f], dtype=float))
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
    sat = feasible["bound"].map(saturated).to_numpy(dtype=float)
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
        bd = bootstrap_stats(
            len(wd), 7, lambda i: {"d": -relative_change(rd[i].sum(axis=1), cd[i].sum(axis=1))}
        )
        out["disturbed_nlp_saving_pct_ci"] = percentile_interval(bd["d"])
    if len(feasible) == 0:
        return out
    boot = bootstrap_stats(
        len(feasible),
        3,
        lambda i: {
            "sat": 100.0 * sat[i].mean(axis=1),
            "time": -relative_change(tr[i].sum(axis=1), tc[i].sum(axis=1)),
            "cost": relative_change(jr[i].sum(axis=1), jc[i].sum(axis=1)),
        },
    )
    out["saturated_pct_ci"] = percentile_interval(boot["sat"])
    out["time_saving_total_pct_ci"] = percentile_interval(boot["time"])
    out["cost_change_total_pct_ci"] = percentile_interval(boot["cost"])
    # Bootstrap over all feasible samples: shares and savings move together.
    label = class_labels(feasible)
    members = [(label == b).to_numpy() for b in bounds]

    def savings(idx: NDArray[np.intp]) -> dict[str, Any]:
        cb, rb = c[idx], r[idx]
        acc = np.zeros(len(idx))
        for member_of in members:
            member = member_of[idx]
            share = 100.0 * member.mean(axis=1)
            saving = -relative_change((rb * member).sum(axis=1), (cb * member).sum(axis=1))
            acc += np.where(share > 0, share / 100.0 * np.nan_to_num(saving), 0.0)
        return {"total": -relative_change(rb.sum(axis=1), cb.sum(axis=1)), "weighted": acc}

    sv = bootstrap_stats(len(feasible), 2, savings)
    out["nlp_saving_total_pct_ci"] = percentile_interval(sv["total"])
    out["nlp_saving_pct_ci"] = percentile_interval(sv["weighted"]) if weighted is not None else None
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


#: The columns :func:`build_report` reads, per table: a report reads only these
#: (``storage.runs.read_run(path, columns=REPORT_COLUMNS)``). tests/test_report.py
#: checks that a report of them equals one of every column.
REPORT_COLUMNS: dict[str, tuple[str, ...]] = {
    "samples": ("sample_id", "status", "bound", "n_draws", "decision_routes",
                "decision_seconds"),
    "trajectories": ("sample_id", "controller", "scenario", "status", "n_nlp", "cost",
                     "solve_seconds", "n_fallback", "u_gap_max", "u_gap_mean"),
}  # fmt: skip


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
        "decisions": decision_routes(samples),
        "run": meta or {},
    }
    if set(controllers) - {"classic", "reuse"}:
        rep["policies"] = policy_comparison(samples, trajectories, controllers)
    rep["flags"] = flags(rep)
    rep["few_samples"] = few_sample_blocks(rep)
    return rep


# Below this many samples a bootstrap interval is a rough guide, not a 95 % interval (its
# coverage falls short): every format says so where it shows one.
FEW_SAMPLES = 30


def is_few(n: int | None) -> bool:
    """Do ``n`` samples (None: not a sample count) make an interval a rough guide?"""
    return n is not None and n < FEW_SAMPLES


def few_sample_blocks(rep: dict[str, Any]) -> list[str]:
    """The report's blocks whose intervals rest on fewer than FEW_SAMPLES samples
    ("distribution", "tables.<key>", "policies.<scenario>.<name>"; a block without
    samples has no interval to mark)."""

    def few(n: int) -> bool:
        return n > 0 and is_few(n)

    out = []
    if few(rep["distribution"]["n_feasible"]):
        out.append("distribution")
    out += [f"tables.{k}" for k, t in rep["tables"].items() if few(t["n"])]
    for scenario, rows in (rep.get("policies") or {}).items():
        if scenario != "order":
            out += [f"policies.{scenario}.{name}" for name, r in rows.items() if few(r["n"])]
    return out
