"""The report as sections of labelled rows: what every renderer lays out."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from satmpc_bench.reporting.paper import PAPER_NOTES
from satmpc_bench.reporting.report import POLICY_FIELDS, SCENARIOS, table_title


@dataclass(frozen=True)
class Section:
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, tuple[Any, ...]], ...]


def format_value(v: Any, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def format_ci(v: list[float] | None, digits: int) -> str:
    return "-" if v is None else f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]"


def _paper(ours: dict[str, Any], theirs: dict[str, Any], field: str, digits: int) -> str:
    """The paper's value, starred when it lies outside our 95 % interval."""
    value, ci = theirs.get(field), ours.get(f"{field}_ci")
    text = format_value(value, digits)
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
        (label, (format_value(d[f], 2), format_ci(d.get(f"{f}_ci"), 2), *paper_of(f, 2)))
        for label, f in shares
    ]
    dist_rows += [
        ("feasible samples", (format_value(d["n_feasible"], 0), "", *paper_of("n_feasible", 0))),
        ("draws", (format_value(d["n_draws"], 0), "", *paper_of("n_draws", 0))),
        (
            "draws per sample",
            (format_value(d.get("draws_per_sample"), 2), "", *(("",) if paper else ())),
        ),
        (
            "feasible share of box %",
            (
                format_value(d.get("feasible_share_pct"), 2),
                format_ci(d.get("feasible_share_pct_ci"), 2),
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
            ours = tuple(format_value(t[f], 4) if f else "" for f in fields)
            extra = tuple(_paper(t, p, f, 4) if in_paper and f else "" for f in fields)
            rows.append((label, ours + (extra if paper else ())))
            cis = tuple(format_ci(t[f"{f}_ci"], 4) if f else "" for f in fields)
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
                            format_value(o[f], 2),
                            format_ci(o[f"{f}_ci"], 2),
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
                *(format_value(r[f], 2) for f in POLICY_FIELDS),
                format_value(r["nlp_reuse"], 2), str(r["n"]), str(r["n_removed"]),
                str(r["n_fallback"]),
            )))  # fmt: skip
            rows.append(("  95% CI", (*(format_ci(r[f"{f}_ci"], 2) for f in POLICY_FIELDS),
                                      "", "", "", "")))  # fmt: skip
        classic = next(iter(rows_of.values()))
        out.append(
            Section(
                f"Policies against classic NMPC, {scenario} (paired; classic "
                f"{format_value(classic['nlp_classic'], 2)} NLPs per trajectory)",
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
        (f"{name} {scenario}", (format_value(r["u_gap_mean"], 5), format_value(r["u_gap_max"], 5)))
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


def report_header(rep: dict[str, Any]) -> str:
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


def fold_paper(s: Section) -> Section:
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
