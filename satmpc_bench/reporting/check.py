"""A regression gate on table numbers: a run against a reference run, report or the paper.

Three modes, one verdict per number, pure functions on DataFrames and report dicts:

- **exact**, when run and reference have the same resolved config (seed included, the
  execution settings aside): the same code must give every table number again, so any
  move beyond ``rtol`` (relative, default 1e-9) is a change of behaviour;
- **statistical**, otherwise: each number is a ratio of sums over samples, so a
  permutation test on the samples (sign flips within pairs when both runs hold the
  same initial states, relabelling of the pooled samples otherwise) gives an exact
  p-value under "the same distribution", however heavy-tailed the per-sample costs
  are; Holm's step-down method holds the family-wise error over all numbers at
  ``alpha``. A reference given only as a report (no samples) gets a z-test from the
  two reports' intervals instead, which is approximate;
- **paper**: the paper's values with the uncertainty they carry (the rounding of the
  printed digits, and of the means a printed percentage was computed from, and the
  sampling error of the paper's own 5000 samples, taken as ours scaled to its n).

Timings are never checked: they move with the machine's load, which no test over
samples can see. Counts (``n``, removed pairs, draws) are checked in exact mode only.
"""

from __future__ import annotations

import math
import statistics
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from statistics import NormalDist
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from satmpc_bench.reporting.paper import PAPER
from satmpc_bench.reporting.report import (
    TABLE_FIELDS,
    class_labels,
    classes,
    is_null,
    paired,
    saturated,
    table_keys,
)

Mode = Literal["exact", "permutation", "report", "paper"]
Verdict = Literal["ok", "within tolerance", "regression", "known", "not tested"]

DEFAULT_RTOL = 1e-9
DEFAULT_ALPHA = 0.01
# Resamples of the permutation test. With m numbers Holm's smallest threshold is
# alpha / m (0.01 / 30 ~ 3e-4): the smallest attainable p-value, 1 / (P + 1), must be
# well below it for a real change to be caught at all.
PERMUTATIONS = 20_000
PERMUTATION_SEED = 20190612
PERMUTATION_BATCH = 500
Z95 = 1.959963984540054

# Numbers that are counts of a run's samples: equal in exact mode, not tested otherwise
# (their shares are).
COUNTS = ("n", "n_removed", "n_feasible", "n_draws", "draws_per_sample")
OVERALL = ("nlp_saving_pct", "nlp_saving_total_pct", "saturated_pct", "cost_change_total_pct",
           "disturbed_nlp_saving_pct")  # fmt: skip

# Where this tool and the paper are known to disagree, and where that is documented. The
# gate reports them as such (they do not fail it); any other disagreement does.
KNOWN_PAPER_DISAGREEMENTS = {
    "tables.lower/nominal.cost_change_pct": "lower-bound cost penalty 3.2 % vs the paper's "
    "2.4 %, unexplained (docs/findings.md, Comparison with the paper)",
    "tables.lower/disturbed.cost_change_pct": "the same in the disturbed study (docs/findings.md)",
}


@dataclass(frozen=True)
class Row:
    """One checked number."""

    number: str
    reference: float | None
    run: float | None
    difference: float | None = None
    interval: tuple[float, float] | None = None  # 95 % for the difference (or the band)
    p_value: float | None = None
    adjusted: float | None = None  # Holm
    tolerance: float | None = None
    verdict: Verdict = "ok"
    reason: str = ""
    # The smallest move this test would flag with 80 % power at Holm's strictest level
    # (alpha / m): what "no regression" can vouch for at these sample sizes.
    detectable: float | None = None


@dataclass(frozen=True)
class Result:
    """Every number's row, and how they were checked."""

    mode: Mode
    rows: list[Row]
    how: str
    alpha: float
    rtol: float
    notes: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[Row]:
        return [r for r in self.rows if r.verdict == "regression"]


# ---------------------------------------------------------------- numbers of a report


def report_numbers(rep: Mapping[str, Any]) -> dict[str, float | None]:
    """The table numbers of a report (its JSON form): no timings, no intervals."""
    out: dict[str, float | None] = {}
    dist = rep.get("distribution") or {}
    for key, value in dist.items():
        if key.endswith("_ci") or not (key.endswith("_pct") or key in COUNTS):
            continue
        out[f"distribution.{key}"] = _number(value)
    for key, t in (rep.get("tables") or {}).items():
        for f in TABLE_FIELDS:
            out[f"tables.{key}.{f}"] = _number(t.get(f))
    for f in OVERALL:
        if rep.get("overall") and f in rep["overall"]:
            out[f"overall.{f}"] = _number(rep["overall"][f])
    return out


def report_intervals(rep: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """The 95 % intervals a report gives its numbers, by the names of report_numbers."""
    out: dict[str, tuple[float, float]] = {}

    def put(name: str, ci: Any) -> None:
        if isinstance(ci, list | tuple) and len(ci) == 2 and all(_finite(v) for v in ci):
            out[name] = (float(ci[0]), float(ci[1]))

    for key, value in (rep.get("distribution") or {}).items():
        if key.endswith("_pct_ci"):
            put(f"distribution.{key[:-3]}", value)
    for key, t in (rep.get("tables") or {}).items():
        for f in TABLE_FIELDS:
            put(f"tables.{key}.{f}", t.get(f"{f}_ci"))
    for f in OVERALL:
        put(f"overall.{f}", (rep.get("overall") or {}).get(f"{f}_ci"))
    return out


def _number(value: Any) -> float | None:
    return float(value) if _finite(value) else None


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def is_timing(name: str) -> bool:
    """A timing, never a verdict (kept out of the numbers above; for --tol keys)."""
    return "time" in name or "seconds" in name


# ---------------------------------------------------------------- exact mode


def exact(
    run: Mapping[str, float | None],
    ref: Mapping[str, float | None],
    rtol: float = DEFAULT_RTOL,
    tols: Mapping[str, float] | None = None,
) -> Result:
    """Every number again, within ``rtol`` relative (or its declared tolerance)."""
    rows = []
    for name in sorted(set(run) | set(ref)):
        a, b = ref.get(name), run.get(name)
        tol = (tols or {}).get(name)
        if a is None or b is None:
            same = a is None and b is None
            rows.append(Row(name, a, b, verdict="ok" if same else "regression",
                            reason="" if same else "defined in one run only"))  # fmt: skip
            continue
        d = b - a
        limit = rtol * max(abs(a), abs(b))
        if abs(d) <= limit:
            verdict: Verdict = "ok"
            reason = ""
        elif tol is not None and abs(d) <= tol:
            verdict, reason = "within tolerance", f"|{d:.3g}| <= declared {tol:g}"
        else:
            verdict = "regression"
            reason = f"moved by {d:+.6g} ({_relative(d, a)}), beyond rtol {rtol:g}"
        rows.append(Row(name, a, b, d, tolerance=tol, verdict=verdict, reason=reason))
    how = "exact: same resolved config and seed, so every number must come out again"
    return Result("exact", rows, how, DEFAULT_ALPHA, rtol)


def _relative(d: float, a: float) -> str:
    return "relative " + (f"{d / a:+.3g}" if a != 0 else "inf")


# ---------------------------------------------------------------- per-sample sums


@dataclass(frozen=True)
class SampleSums:
    """Per-sample columns whose sums give every table number (``numbers``).

    One row per sample (every sample row of the run, feasible or not: the feasible share
    counts the draws of all); the tests resample these rows.
    """

    ids: NDArray[np.int64]
    x0: list[Any]
    columns: dict[str, NDArray[np.float64]]
    keys: tuple[str, ...]  # table keys
    bounds: tuple[str, ...]
    one_input: bool

    def matrix(self, names: Sequence[str]) -> NDArray[np.float64]:
        return np.stack([self.columns[n] for n in names], axis=1)


def sample_sums(samples: pd.DataFrame, trajectories: pd.DataFrame) -> SampleSums:
    """The per-sample columns of a run (see :func:`numbers_from_sums`)."""
    s = samples.sort_values("sample_id").reset_index(drop=True)
    ids = s["sample_id"].to_numpy(dtype=np.int64)
    feas = (s["status"] == "ok").to_numpy()
    bound = class_labels(s).to_numpy()
    sat = [feasible and saturated(b) for b, feasible in zip(s["bound"], feas, strict=True)]
    pair = trajectories[trajectories["controller"].isin(["classic", "reuse"])]
    cols: dict[str, NDArray[np.float64]] = {
        "feas": feas.astype(float),
        "draws": s["n_draws"].to_numpy(dtype=float),
        "sat": np.array(sat, dtype=float),
    }
    bounds = classes(samples)
    for b in bounds:
        cols[f"in:{b}"] = (feas & (bound == b)).astype(float)
    keys = table_keys(samples)
    for scenario in ("nominal", "disturbed"):
        w = paired(pair, scenario, None).reindex(ids)
        ok = w["ok"].fillna(False).to_numpy(dtype=bool) & feas
        vals = {
            c: np.where(ok, w[c].to_numpy(dtype=float), 0.0)
            for c in ("cost_classic", "cost_reuse", "n_nlp_classic", "n_nlp_reuse")
        }
        has = w["status_classic"].notna().to_numpy() & feas
        for b in bounds:
            key = f"{b}/{scenario}"
            if key not in keys:
                continue
            member = bound == b
            cols[f"ok:{key}"] = (ok & member).astype(float)
            cols[f"removed:{key}"] = (has & member & ~ok).astype(float)
            for c, v in vals.items():
                cols[f"{c}:{key}"] = np.where(member, v, 0.0)
        cols[f"nc:{scenario}"] = vals["n_nlp_classic"]
        cols[f"nr:{scenario}"] = vals["n_nlp_reuse"]
        cols[f"jc:{scenario}"] = vals["cost_classic"]
        cols[f"jr:{scenario}"] = vals["cost_reuse"]
    one_input = not any("," in b for b in bounds)
    return SampleSums(ids, s["x0"].tolist(), cols, keys, bounds, one_input)


def _pct(num: NDArray[np.float64], den: NDArray[np.float64]) -> NDArray[np.float64]:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.where(den != 0, 100.0 * num / den, np.nan), dtype=float)


def numbers_from_sums(
    sums: Mapping[str, NDArray[np.float64]], keys: Sequence[str], bounds: Sequence[str],
    one_input: bool,
) -> dict[str, NDArray[np.float64]]:  # fmt: skip
    """Every tested number from column sums (each of shape (B,)): the report's formulas,
    written as ratios of sums (tested against :func:`build_report`'s values)."""
    s = sums
    out: dict[str, NDArray[np.float64]] = {}
    for b in bounds:
        out[f"distribution.{b}_pct"] = _pct(s[f"in:{b}"], s["feas"])
    if one_input:
        other = s["feas"] - sum(s[f"in:{b}"] for b in bounds)
        out["distribution.other_pct"] = _pct(other, s["feas"])
    out["distribution.feasible_share_pct"] = _pct(s["feas"], s["draws"])
    for key in keys:
        ok = s[f"ok:{key}"]
        cc, cr = s[f"cost_classic:{key}"], s[f"cost_reuse:{key}"]
        nc, nr = s[f"n_nlp_classic:{key}"], s[f"n_nlp_reuse:{key}"]
        with np.errstate(divide="ignore", invalid="ignore"):
            out[f"tables.{key}.cost_classic"] = np.where(ok > 0, cc / ok, np.nan)
            out[f"tables.{key}.cost_reuse"] = np.where(ok > 0, cr / ok, np.nan)
            out[f"tables.{key}.nlp_classic"] = np.where(ok > 0, nc / ok, np.nan)
            out[f"tables.{key}.nlp_reuse"] = np.where(ok > 0, nr / ok, np.nan)
        out[f"tables.{key}.cost_change_pct"] = _pct(cr - cc, cc)
        out[f"tables.{key}.nlp_saving_pct"] = _pct(nc - nr, nc)
    weighted = np.zeros_like(s["feas"])
    for b in bounds:
        key = f"{b}/nominal"
        if key in keys:
            share = _pct(s[f"in:{b}"], s["feas"])
            saving = _pct(s[f"n_nlp_classic:{key}"] - s[f"n_nlp_reuse:{key}"],
                          s[f"n_nlp_classic:{key}"])  # fmt: skip
            weighted = weighted + np.where(share > 0, share / 100.0 * saving, 0.0)
    out["overall.nlp_saving_pct"] = weighted
    out["overall.nlp_saving_total_pct"] = _pct(s["nc:nominal"] - s["nr:nominal"], s["nc:nominal"])
    out["overall.saturated_pct"] = _pct(s["sat"], s["feas"])
    out["overall.cost_change_total_pct"] = _pct(s["jr:nominal"] - s["jc:nominal"], s["jc:nominal"])
    out["overall.disturbed_nlp_saving_pct"] = _pct(
        s["nc:disturbed"] - s["nr:disturbed"], s["nc:disturbed"]
    )
    return out


def _point(data: SampleSums) -> dict[str, float | None]:
    sums = {k: np.array([v.sum()]) for k, v in data.columns.items()}
    nums = numbers_from_sums(sums, data.keys, data.bounds, data.one_input)
    return {k: _number(float(v[0])) for k, v in nums.items()}


def statistical_numbers(samples: pd.DataFrame, trajectories: pd.DataFrame) -> list[str]:
    """The names of the numbers a statistical check of this run tests (the exact check's
    less the counts, which only an exact check compares)."""
    return sorted(_point(sample_sums(samples, trajectories)))


def same_samples(a: SampleSums, b: SampleSums) -> bool:
    """Do both runs hold the same samples with the same initial states (same seed)?"""
    if len(a.ids) != len(b.ids) or not np.array_equal(a.ids, b.ids):
        return False
    for x, y in zip(a.x0, b.x0, strict=True):
        if is_null(x) != is_null(y):
            return False
        if not is_null(x) and not np.array_equal(np.asarray(x), np.asarray(y)):
            return False
    return True


# ---------------------------------------------------------------- permutation tests


def permutation(
    run: SampleSums,
    ref: SampleSums,
    alpha: float = DEFAULT_ALPHA,
    tols: Mapping[str, float] | None = None,
    permutations: int = PERMUTATIONS,
) -> Result:
    """Each number of ``run`` against ``ref`` by a permutation test, Holm over all."""
    if run.keys != ref.keys or run.bounds != ref.bounds:
        raise ValueError("the runs have different tables")  # callers check first
    names = sorted(set(run.columns) & set(ref.columns))
    is_paired = same_samples(run, ref)
    a, b = ref.matrix(names), run.matrix(names)
    rng = np.random.default_rng(PERMUTATION_SEED)

    def nums(m: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        columns = dict(zip(names, m.T, strict=True))
        return numbers_from_sums(columns, run.keys, run.bounds, run.one_input)

    observed = {k: v[0] for k, v in
                _diff(nums(b.sum(0)[None, :]), nums(a.sum(0)[None, :])).items()}  # fmt: skip
    null: dict[str, list[NDArray[np.float64]]] = {k: [] for k in observed}
    pooled = np.concatenate([a, b])
    for start in range(0, permutations, PERMUTATION_BATCH):
        k = min(PERMUTATION_BATCH, permutations - start)
        if is_paired:
            flip = rng.random((k, len(a))) < 0.5  # True: sample i's rows trade places
            delta = b - a
            sum_a = a.sum(0) + flip @ delta
            sum_b = b.sum(0) - flip @ delta
        else:
            keys = rng.random((k, len(pooled)))
            in_a = np.argsort(keys, axis=1) < len(a)  # a random relabelling of the pool
            sum_a = in_a.astype(float) @ pooled
            sum_b = pooled.sum(0) - sum_a
        for name, d in _diff(nums(sum_b), nums(sum_a)).items():
            null[name].append(d)
    point_a, point_b = _point(ref), _point(run)
    rows = []
    for name in sorted(observed):
        d_obs = observed[name]
        d_null = np.concatenate(null[name])
        d_null = d_null[np.isfinite(d_null)]
        a_v, b_v = point_a.get(name), point_b.get(name)
        if not math.isfinite(d_obs) or d_null.size == 0:
            rows.append(Row(name, a_v, b_v, verdict="not tested",
                            reason="undefined in a run or in its resamples"))  # fmt: skip
            continue
        extreme = np.abs(d_null) >= abs(d_obs) * (1 - 1e-12)
        p = float((1 + extreme.sum()) / (1 + d_null.size))
        sd = float(d_null.std())
        rows.append(Row(name, a_v, b_v, d_obs, (d_obs - Z95 * sd, d_obs + Z95 * sd), p,
                        tolerance=(tols or {}).get(name)))  # fmt: skip
    how = (
        f"permutation test over {len(a)} common samples (same initial states: sign flips "
        "within pairs)"
        if is_paired
        else f"permutation test over {len(a)} + {len(b)} samples (relabelling the pool)"
    )
    how += f", {permutations} resamples; Holm over all numbers at alpha {alpha:g}"
    return Result("permutation", _holm(rows, alpha), how, alpha, DEFAULT_RTOL)


def _diff(
    b: dict[str, NDArray[np.float64]], a: dict[str, NDArray[np.float64]]
) -> dict[str, NDArray[np.float64]]:
    return {k: b[k] - a[k] for k in b}


POWER = 0.8
# Above this median share of their reference values (a typical number could halve, or
# grow by half, unseen), the smallest detectable moves make
# "no regression" a weak statement: the check says so.
WEAK_POWER_SHARE = 0.5


def detectable_move(interval: tuple[float, float], alpha: float, m: int) -> float:
    """The smallest |difference| a two-sided test at level ``alpha / m`` detects with
    probability POWER, for a difference whose 95 % interval is ``interval`` (a normal
    approximation of the test statistic's spread)."""
    sd = (interval[1] - interval[0]) / (2 * Z95)
    normal = NormalDist()
    return (normal.inv_cdf(1 - alpha / (2 * max(m, 1))) + normal.inv_cdf(POWER)) * sd


def power_note(result: Result) -> str | None:
    """One line on what the check can see at these sample sizes, a warning where little."""
    shares = [
        r.detectable / abs(r.reference)
        for r in result.rows
        if r.detectable is not None and r.reference not in (None, 0.0)
    ]
    if not shares:
        return None
    median = statistics.median(shares)
    text = (
        f"power: at these sample sizes a number must move by about {100 * median:.3g} % of "
        f"its value (the median over {len(shares)} numbers; column 'detectable') to be "
        f"caught with {POWER:.0%} probability"
    )
    if median > WEAK_POWER_SHARE:
        return (
            f"warning: little power: {text.removeprefix('power: ')}; a pass says little. "
            "Run more samples, or check against a reference at the same seed (exact or paired)"
        )
    return text


def _holm(rows: list[Row], alpha: float) -> list[Row]:
    """Holm's adjusted p-values over the tested rows, and their verdicts."""
    tested = [i for i, r in enumerate(rows) if r.p_value is not None]
    order = sorted(tested, key=lambda i: rows[i].p_value or 0.0)
    m = len(order)
    rows = [
        replace(r, detectable=detectable_move(r.interval, alpha, m))
        if r.interval is not None and r.p_value is not None
        else r
        for r in rows
    ]
    adjusted: dict[int, float] = {}
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * (rows[i].p_value or 0.0)))
        adjusted[i] = running
    out = []
    for i, r in enumerate(rows):
        if i not in adjusted:
            out.append(r)
            continue
        adj = adjusted[i]
        d = r.difference or 0.0
        if adj >= alpha:
            verdict: Verdict = "ok"
            reason = ""
        elif r.tolerance is not None and abs(d) <= r.tolerance:
            verdict, reason = "within tolerance", f"moved, |{d:.3g}| <= declared {r.tolerance:g}"
        else:
            verdict = "regression"
            reason = f"moved by {d:+.4g}, Holm-adjusted p = {adj:.2g} < {alpha:g}"
        out.append(replace(r, adjusted=adj, verdict=verdict, reason=reason))
    return out


# ---------------------------------------------------------------- against a report only


def from_intervals(
    run: Mapping[str, float | None],
    run_ci: Mapping[str, tuple[float, float]],
    ref: Mapping[str, float | None],
    ref_ci: Mapping[str, tuple[float, float]],
    alpha: float = DEFAULT_ALPHA,
    tols: Mapping[str, float] | None = None,
) -> Result:
    """A z-test per number from both reports' 95 % intervals (standard error = width /
    3.92), where the reference is a report without its samples."""
    rows = []
    for name in sorted(set(run) & set(ref)):
        a, b = ref[name], run[name]
        if a is None or b is None or name not in run_ci or name not in ref_ci:
            rows.append(Row(name, a, b, verdict="not tested", reason="no interval"))
            continue
        se = math.hypot(_se(run_ci[name]), _se(ref_ci[name]))
        d = b - a
        p = _two_sided(d / se) if se > 0 else (1.0 if d == 0 else 0.0)
        rows.append(Row(name, a, b, d, (d - Z95 * se, d + Z95 * se), p,
                        tolerance=(tols or {}).get(name)))  # fmt: skip
    how = (
        "z-test per number from both reports' 95 % intervals (the reference has no "
        f"samples: approximate; a run directory as reference is exact); Holm at alpha {alpha:g}"
    )
    return Result("report", _holm(rows, alpha), how, alpha, DEFAULT_RTOL)


def _se(ci: tuple[float, float]) -> float:
    return (ci[1] - ci[0]) / (2 * Z95)


def _two_sided(z: float) -> float:
    return math.erfc(abs(z) / math.sqrt(2.0))


# ---------------------------------------------------------------- against the paper


def _decimals(value: float) -> int:
    """The digits the paper prints: 0.4407 -> 4, 12.5 -> 1."""
    text = repr(float(value))
    return len(text.split(".")[1].rstrip("0")) if "." in text and "e" not in text else 0


def _half(value: float) -> float:
    return 0.5 * 10.0 ** (-_decimals(value))


def paper_bands(paper: Mapping[str, Any] = PAPER) -> dict[str, tuple[float, float, float]]:
    """Per paper number: (printed value, low, high), the band its rounding allows. A
    percentage computed from two printed means also gets every value those means allow
    (the paper's 0.295 % from 0.4407 and 0.442 could be anything in 0.18..0.41 %)."""
    out: dict[str, tuple[float, float, float]] = {}
    for key, value in paper["distribution"].items():
        if key.endswith("_pct") and value is not None:
            out[f"distribution.{key}"] = (value, value - _half(value), value + _half(value))
    for key, t in paper["tables"].items():
        for f in ("cost_classic", "cost_reuse", "nlp_classic", "nlp_reuse"):
            v = t[f]
            out[f"tables.{key}.{f}"] = (v, v - _half(v), v + _half(v))
        derived = (("cost_change_pct", ("cost_reuse", "cost_classic"), 1.0),
                   ("nlp_saving_pct", ("nlp_reuse", "nlp_classic"), -1.0))  # fmt: skip
        for f, (new, old), sign in derived:
            v = t[f]
            lo, hi = v - _half(v), v + _half(v)
            n, o = t[new], t[old]
            for dn in (-_half(n), _half(n)):
                for do in (-_half(o), _half(o)):
                    pct = sign * 100.0 * ((n + dn) - (o + do)) / (o + do)
                    lo, hi = min(lo, pct), max(hi, pct)
            out[f"tables.{key}.{f}"] = (v, lo, hi)
    v = paper["overall"]["nlp_saving_pct"]
    out["overall.nlp_saving_pct"] = (v, v - _half(v), v + _half(v))
    return out


def against_paper(
    run: Mapping[str, float | None],
    run_ci: Mapping[str, tuple[float, float]],
    n_run: int,
    alpha: float = DEFAULT_ALPHA,
    tols: Mapping[str, float] | None = None,
    paper: Mapping[str, Any] = PAPER,
) -> Result:
    """Each of the paper's numbers against the run: the distance from the run's value to
    the paper's rounding band, over the standard error of the difference of two
    estimates (ours from our interval; the paper's, from its 5000 samples, ours scaled
    by sqrt(n_ours / 5000)); Holm over all, known disagreements reported as such."""
    n_paper = int(paper["distribution"]["n_feasible"])
    rows = []
    for name, (value, lo, hi) in sorted(paper_bands(paper).items()):
        ours = run.get(name)
        if ours is None or name not in run_ci:
            rows.append(Row(name, value, ours, verdict="not tested", reason="no interval"))
            continue
        se_ours = _se(run_ci[name])
        se = se_ours * math.sqrt(1.0 + n_run / n_paper)
        gap = lo - ours if ours < lo else (ours - hi if ours > hi else 0.0)
        p = _two_sided(gap / se) if se > 0 else (1.0 if gap == 0 else 0.0)
        band = (ours - value - Z95 * se, ours - value + Z95 * se)
        rows.append(Row(name, value, ours, ours - value, band, p,
                        tolerance=(tols or {}).get(name)))  # fmt: skip
    checked = _holm(rows, alpha)
    out = []
    for r in checked:
        known = KNOWN_PAPER_DISAGREEMENTS.get(r.number)
        if known is not None:  # reported as what it is, significant or not; never a failure
            significant = r.verdict == "regression"
            how = (f"significant here (Holm p = {r.adjusted:.2g})" if significant else
                   f"within the paper's rounding and sampling error here (Holm p = "
                   f"{r.adjusted:.2g})")  # fmt: skip
            r = replace(r, verdict="known", reason=f"{known}; {how}")
        out.append(r)
    how = (
        "against the paper's published values: distance to the band their rounding allows, "
        f"over the error of two {n_run} / {n_paper}-sample estimates; Holm at alpha {alpha:g}"
    )
    return Result("paper", out, how, alpha, DEFAULT_RTOL)


# ---------------------------------------------------------------- output


HEADER = ("number", "reference", "run", "difference", "95% interval", "p (Holm)", "detectable",
          "verdict")  # fmt: skip


def _cells(r: Row) -> list[str]:
    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.6g}"

    interval = "-" if r.interval is None else f"[{r.interval[0]:.3g}, {r.interval[1]:.3g}]"
    p = "-" if r.adjusted is None else f"{r.adjusted:.2g}"
    seen = "-" if r.detectable is None else f"{r.detectable:.3g}"
    verdict = r.verdict.upper() if r.verdict == "regression" else r.verdict
    return [r.number, num(r.reference), num(r.run), num(r.difference), interval, p, seen, verdict]


def summary_line(result: Result) -> str:
    bad = result.failed
    known = sum(r.verdict == "known" for r in result.rows)
    tested = sum(r.verdict != "not tested" for r in result.rows)
    head = f"{len(bad)} regression(s)" if bad else "no regression"
    extra = f", {known} known disagreement(s)" if known else ""
    return f"check: {head} in {tested} numbers checked{extra} ({result.mode})"


def render_text(result: Result, markdown: bool = False) -> str:
    body = [_cells(r) for r in result.rows]
    lines: list[str] = []
    if markdown:
        lines += [f"**{summary_line(result)}**", "", result.how, ""]
        lines += ["| " + " | ".join(HEADER) + " |", "|---|---:|---:|---:|---:|---:|---:|---|"]
        lines += ["| " + " | ".join(c) + " |" for c in body]
    else:
        widths = [max(len(h), *(len(c[i]) for c in body)) if body else len(h)
                  for i, h in enumerate(HEADER)]  # fmt: skip
        lines += [result.how, ""]

        def line(cells: Sequence[str]) -> str:
            first = cells[0].ljust(widths[0])
            rest = (v.rjust(w) for v, w in zip(cells[1:], widths[1:], strict=True))
            return "  ".join([first, *rest]).rstrip()

        lines += [line(HEADER), *(line(c) for c in body), "", summary_line(result)]
    reasons = [f"- {r.number}: {r.reason}" for r in result.rows
               if r.verdict in ("regression", "known", "within tolerance")]  # fmt: skip
    if reasons:
        lines += ["", *reasons]
    lines += [f"note: {n}" for n in result.notes]
    power = power_note(result)
    if power is not None:
        lines.append(power if power.startswith("warning") else f"note: {power}")
    return "\n".join(lines) + "\n"


def to_json(result: Result) -> dict[str, Any]:
    return {
        "mode": result.mode,
        "how": result.how,
        "alpha": result.alpha,
        "rtol": result.rtol,
        "passed": not result.failed,
        "summary": summary_line(result),
        "notes": result.notes,
        "power": power_note(result),
        "numbers": [
            {
                "number": r.number, "reference": r.reference, "run": r.run,
                "difference": r.difference,
                "interval": None if r.interval is None else list(r.interval),
                "p_value": r.p_value, "p_holm": r.adjusted, "tolerance": r.tolerance,
                "detectable": r.detectable, "verdict": r.verdict, "reason": r.reason,
            }
            for r in result.rows
        ],
    }  # fmt: skip


def to_junit(result: Result, suite: str = "satmpc-bench check") -> str:
    """JUnit XML: one test case per number; a regression is a failure with its reason,
    a number not tested is skipped."""
    root = ET.Element("testsuite", name=suite, tests=str(len(result.rows)),
                      failures=str(len(result.failed)),
                      skipped=str(sum(r.verdict == "not tested" for r in result.rows)))  # fmt: skip
    for r in result.rows:
        case = ET.SubElement(root, "testcase", classname=f"check.{result.mode}", name=r.number)
        if r.verdict == "regression":
            ET.SubElement(case, "failure", message=r.reason, type="regression").text = " | ".join(
                _cells(r)
            )
        elif r.verdict == "not tested":
            ET.SubElement(case, "skipped", message=r.reason)
        elif r.reason:
            ET.SubElement(case, "system-out").text = f"{r.verdict}: {r.reason}"
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
