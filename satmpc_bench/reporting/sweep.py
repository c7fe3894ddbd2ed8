"""A sweep's numbers, one row per point, and their table."""

from __future__ import annotations

import csv
import io
import json
from typing import Any

from satmpc_bench.reporting.sections import format_ci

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
            out.append("-" if v is None else f"{v:.2f} {format_ci(ci, 2)}")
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
