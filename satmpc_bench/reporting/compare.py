"""Two runs compared number by number, paired where they share their samples."""

from __future__ import annotations

import csv
import io
import json
import math
import textwrap
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from satmpc_bench.reporting.report import (
    bootstrap_stats,
    class_labels,
    paired,
    percentile_interval,
    relative_change,
    saturated,
)
from satmpc_bench.reporting.sections import TEXT_WIDTH, format_ci, format_value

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
    df["label"] = class_labels(feasible)  # the class's label: what tables are keyed by
    df["sat"] = feasible["bound"].map(saturated).astype(float)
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
        "nlp_saving_total_pct": -relative_change(
            col["n_nlp_reuse"].sum(1), col["n_nlp_classic"].sum(1)
        ),
        "time_saving_total_pct": -relative_change(
            col["time_reuse"].sum(1), col["time_classic"].sum(1)
        ),
        "cost_change_total_pct": relative_change(
            col["cost_reuse"].sum(1), col["cost_classic"].sum(1)
        ),
    }
    bound = df["label"].to_numpy()[idx]
    ok = df["ok"].to_numpy()[idx]
    for key in keys:
        member = (bound == key) & ok
        c = (col["n_nlp_classic"] * member).sum(1)
        r = (col["n_nlp_reuse"] * member).sum(1)
        out[f"{key}.nlp_saving_pct"] = -relative_change(r, c)
        jc = (col["cost_classic"] * member).sum(1)
        jr = (col["cost_reuse"] * member).sum(1)
        out[f"{key}.cost_change_pct"] = relative_change(jr, jc)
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
    in_both = set(a.loc[a["sat"] > 0, "label"]) & set(b.loc[b["sat"] > 0, "label"])
    classes = tuple(sorted(in_both))
    if same_x0:
        a, b = a.loc[common], b.loc[common]
        n = len(common)
        both = bootstrap_stats(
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
        boot_a = bootstrap_stats(len(a), 5, lambda idx: _sample_stats(a, idx, classes))
        boot_b = bootstrap_stats(len(b), 6, lambda idx: _sample_stats(b, idx, classes))
    point_a = _sample_stats(a, np.arange(len(a))[None, :], classes)
    point_b = _sample_stats(b, np.arange(len(b))[None, :], classes)
    rows = []
    for key in point_a:
        va, vb = float(point_a[key][0]), float(point_b[key][0])
        ci = percentile_interval(np.asarray(boot_b[key] - boot_a[key], dtype=float))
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
        [r["number"], format_value(r["a"], 3), format_value(r["b"], 3),
         format_value(r["difference"], 3), format_ci(r["difference_ci"], 3), r["verdict"]]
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
