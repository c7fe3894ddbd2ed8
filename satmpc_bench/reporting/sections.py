"""The report as sections of labelled rows: what every renderer lays out."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

from satmpc_bench.reporting.model import Estimate, Report
from satmpc_bench.reporting.paper import PAPER_NOTES
from satmpc_bench.reporting.report import (
    FEW_SAMPLES,
    POLICY_FIELDS,
    SCENARIOS,
    is_few,
    table_title,
)


class RowKind(Enum):
    """What a row holds, so that renderers style and fold rows without reading labels."""

    VALUE = "value"  # numbers (ours, and the paper's beside them)
    INTERVAL = "interval"  # the 95 % intervals of the row above
    PAPER = "paper"  # the paper's numbers of the rows above, on a row of their own


@dataclass(frozen=True)
class Row:
    """One row as text (``values``, one per column) and, on value rows, as numbers
    (``cells``: an Estimate per column, None where the column holds no number), so that
    a machine-readable format writes numbers, not the text of numbers."""

    label: str
    values: tuple[str, ...]
    kind: RowKind = RowKind.VALUE
    cells: tuple[Estimate | None, ...] = ()
    n: int | None = None  # the samples behind the row's intervals


FEW_NOTE = (
    f"n < {FEW_SAMPLES}: an interval from fewer than {FEW_SAMPLES} samples is a rough guide; "
    "the bootstrap's coverage falls short of 95 % there"
)


def interval_label(n: int | None) -> str:
    """The label of an interval row (or column): marked where the samples are few."""
    return _INTERVAL_LABEL + (f" (n < {FEW_SAMPLES})" if is_few(n) else "")


def _paper_cell(value: float | int | None) -> Estimate | None:
    return None if value is None else Estimate(value)


@dataclass(frozen=True)
class Section:
    title: str
    columns: tuple[str, ...]
    rows: tuple[Row, ...]


def format_value(v: Any, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def format_ci(v: tuple[float, float] | list[float] | None, digits: int) -> str:
    return "-" if v is None else f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]"


def _paper(ours: Estimate, theirs: float | int | None, digits: int) -> str:
    """The paper's value, starred when it lies outside our 95 % interval."""
    text = format_value(theirs, digits)
    if theirs is not None and ours.excludes(float(theirs)):
        text += "*"
    return text


_INTERVAL_LABEL = "  95% CI"


def sections(rep: Report) -> list[Section]:
    """The report as titled tables of rows, shared by every text format.

    Every number has its 95 % bootstrap interval on the row below ("95% CI"); a paper
    value outside our interval is starred. Paper columns only for the paper's system.
    """
    paper = rep.paper
    d = rep.distribution
    pd_ = paper.distribution if paper else {}
    theirs = ("paper",) if paper else ()
    shares = [(f"{c} %" if "," in c else f"{c} bound %", c) for c in d.shares]
    shares = [("other %", c) if c == "other" else (lab, c) for lab, c in shares]

    def paper_of(field: str, ours: Estimate, digits: int) -> tuple[str, ...]:
        return (_paper(ours, pd_.get(field), digits),) if paper else ()

    def paper_cells(field: str | None) -> tuple[Estimate | None, ...]:
        return (_paper_cell(pd_.get(field) if field else None),) if paper else ()

    n_f = d.n_feasible
    dist_rows: list[Row] = [
        Row(
            label,
            (format_value(e.value, 2), format_ci(e.ci, 2), *paper_of(f"{c}_pct", e, 2)),
            cells=(e, None, *paper_cells(f"{c}_pct")),
            n=n_f,
        )
        for label, c in shares
        for e in (d.shares[c],)
    ]
    no_ci = Estimate(None)
    dist_rows += [
        Row(
            "feasible samples",
            (format_value(d.n_feasible, 0), "", *paper_of("n_feasible", no_ci, 0)),
            cells=(Estimate(d.n_feasible), None, *paper_cells("n_feasible")),
        ),
        Row(
            "draws",
            (format_value(d.n_draws, 0), "", *paper_of("n_draws", no_ci, 0)),
            cells=(Estimate(d.n_draws), None, *paper_cells("n_draws")),
        ),
        Row(
            "draws per sample",
            (format_value(d.draws_per_sample, 2), "", *(("",) if paper else ())),
            cells=(Estimate(d.draws_per_sample), None, *paper_cells(None)),
        ),
        Row(
            "feasible share of box %",
            (
                format_value(d.feasible_share_pct.value, 2),
                format_ci(d.feasible_share_pct.ci, 2),
                *(("",) if paper else ()),
            ),
            cells=(d.feasible_share_pct, None, *paper_cells(None)),
        ),
    ]
    out = [
        Section(
            "Table 1: u(0) over the feasible samples (% of feasible samples)",
            ("ours", interval_label(n_f).strip(), *theirs),
            tuple(dist_rows),
        )
    ]
    triples = (
        ("cost (change %)", ("cost_classic", "cost_reuse", "cost_change_pct"), True),
        ("NLPs (saving %)", ("nlp_classic", "nlp_reuse", "nlp_saving_pct"), True),
        ("solver time s (saved %)", ("time_classic_s", "time_reuse_s", "time_saving_pct"), False),
        ("time per NLP ms", ("time_per_nlp_classic_ms", "time_per_nlp_reuse_ms", None), False),
    )
    for key, t in rep.tables.items():
        if t.n == 0 and t.n_removed == 0:
            continue  # no pair of this class and scenario (a disturbance off): no table
        p = paper.tables[key] if paper else {}
        title = f"{table_title(key)} (n = {t.n}, removed {t.n_removed})"
        rows: list[Row] = []
        for label, fields, in_paper in triples:
            ours = tuple(format_value(t.numbers[f].value, 4) if f else "" for f in fields)
            extra = tuple(
                _paper(t.numbers[f], p.get(f), 4) if in_paper and f else "" for f in fields
            )
            cells = tuple(t.numbers[f] if f else None for f in fields)
            paper_cells_ = tuple(_paper_cell(p.get(f)) if in_paper and f else None for f in fields)
            rows.append(
                Row(
                    label,
                    ours + (extra if paper else ()),
                    cells=cells + (paper_cells_ if paper else ()),
                    n=t.n,
                )
            )
            cis = tuple(format_ci(t.numbers[f].ci, 4) if f else "" for f in fields)
            rows.append(
                Row(interval_label(t.n), cis + (("", "", "") if paper else ()), RowKind.INTERVAL)
            )
        columns: tuple[str, ...] = ("classic", "reuse", "%")
        if paper:
            columns += ("paper classic", "paper reuse", "paper %")
        out.append(Section(title, columns, tuple(rows)))
    o = rep.overall
    po = paper.overall if paper else {}
    disturbed = [k for k in rep.tables if k.endswith("disturbed")]
    disturbed_data = bool(paper) or any(
        rep.tables[k].n or rep.tables[k].n_removed for k in disturbed
    )
    if o is not None:
        out.append(
            Section(
                "Over all feasible samples, nominal (%)",
                ("ours", interval_label(n_f).strip(), *theirs),
                tuple(
                    Row(
                        label,
                        (
                            format_value(o[f].value, 2),
                            format_ci(o[f].ci, 2),
                            *((_paper(o[f], po.get(f), 2),) if paper else ()),
                        ),
                        cells=(o[f], None, *((_paper_cell(po.get(f)),) if paper else ())),
                        n=n_f,
                    )
                    for label, f in (
                        ("nlp_saving_pct (share-weighted)", "nlp_saving_pct"),
                        ("nlp_saving_total_pct (plain ratio)", "nlp_saving_total_pct"),
                        ("saturated_pct (all inputs at a bound)", "saturated_pct"),
                        ("time_saving_total_pct (solver time)", "time_saving_total_pct"),
                        ("cost_change_total_pct", "cost_change_total_pct"),
                        ("disturbed_nlp_saving_pct (disturbed pairs)", "disturbed_nlp_saving_pct"),
                    )
                    if disturbed_data or f != "disturbed_nlp_saving_pct"
                ),
            )
        )
    out += policy_sections(rep)
    rows = []
    for group, counts in sorted(rep.trajectory_statuses.items()):
        for st, c in sorted(counts.items()):
            rows.append(Row(f"{group} {st}", (str(c),), cells=(Estimate(c),)))
    for st, c in sorted(rep.sample_statuses.items()):
        rows.append(Row(f"samples {st}", (str(c),), cells=(Estimate(c),)))
    if disturbed_data:
        removed = sum(rep.tables[k].n_removed for k in disturbed)
        size = removed + sum(rep.tables[k].n for k in disturbed)
        text = f"{removed} of {size}"
        if paper:
            p_removed, p_of = paper.disturbed_removed
            text += f" (paper: {p_removed} of {p_of})"
        rows.append(Row("disturbed saturated samples removed", (text,)))
    out.append(
        Section(
            "Statuses (non-ok trajectories are left out of the class tables)",
            ("count",),
            tuple(rows),
        )
    )
    if rep.decisions is not None:
        out.append(decision_section(rep))
    return out


def decision_section(rep: Report) -> Section:
    """The feasibility decisions by route (timings: this machine's, like solver times)."""
    d = rep.decisions
    assert d is not None
    rows = [
        Row(
            route,
            (
                str(r.n),
                f"{r.share_pct:.1f}",
                f"{r.median_ms:.3f}",
                f"{r.p95_ms:.3f}",
                f"{r.total_seconds:.3f}",
            ),
            cells=(
                Estimate(r.n),
                Estimate(r.share_pct),
                Estimate(r.median_ms),
                Estimate(r.p95_ms),
                Estimate(r.total_seconds),
            ),
        )
        for route, r in d.routes.items()
    ]
    rows.append(
        Row(
            "all decisions",
            (str(d.n), "100.0", f"{d.median_ms:.3f}", "", f"{d.total_seconds:.3f}"),
            cells=(
                Estimate(d.n),
                Estimate(100.0),
                Estimate(d.median_ms),
                None,
                Estimate(d.total_seconds),
            ),
        )
    )
    return Section(
        "Feasibility decisions by route (which test decided each draw; times on this machine)",
        ("count", "share %", "median (ms)", "p95 (ms)", "total (s)"),
        tuple(rows),
    )


def policy_sections(rep: Report) -> list[Section]:
    """One table per scenario: every policy against classic NMPC on the same samples."""
    pol = rep.policies
    if not pol:
        return []
    out = []
    for scenario in SCENARIOS:
        rows_of = pol.by_scenario.get(scenario)
        if not rows_of:
            continue
        rows: list[Row] = []
        for name in pol.order:
            r = rows_of[name]
            rows.append(Row(name, (
                *(format_value(r.numbers[f].value, 2) for f in POLICY_FIELDS),
                format_value(r.nlp_reuse, 2), str(r.n), str(r.n_removed), str(r.n_fallback),
            ), cells=(
                *(r.numbers[f] for f in POLICY_FIELDS), Estimate(r.nlp_reuse), Estimate(r.n),
                Estimate(r.n_removed), Estimate(r.n_fallback),
            ), n=r.n))  # fmt: skip
            cis = tuple(format_ci(r.numbers[f].ci, 2) for f in POLICY_FIELDS)
            rows.append(Row(interval_label(r.n), (*cis, "", "", "", ""), RowKind.INTERVAL))
        classic = next(iter(rows_of.values()))
        out.append(
            Section(
                f"Policies against classic NMPC, {scenario} (paired; classic "
                f"{format_value(classic.nlp_classic, 2)} NLPs per trajectory)",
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
        Row(
            f"{name} {scenario}",
            (format_value(r.u_gap_mean, 5), format_value(r.u_gap_max, 5)),
            cells=(Estimate(r.u_gap_mean), Estimate(r.u_gap_max)),
        )
        for scenario in SCENARIOS
        for name, r in (pol.by_scenario.get(scenario) or {}).items()
        if r.u_gap_max is not None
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


def report_notes(rep: Report) -> list[str]:
    few = [FEW_NOTE] if rep.few_samples else []
    if rep.paper is None:
        return few
    star = (
        "* paper value outside our 95 % bootstrap interval: " + ", ".join(rep.flags)
        if rep.flags
        else "every paper value lies inside our 95 % bootstrap interval"
    )
    return [star, *PAPER_NOTES, *few]


def report_header(rep: Report) -> str:
    run = rep.run
    if run is None:
        return "satmpc-bench report"
    wall_s = f", wall {run.wall_seconds:.1f} s" if run.wall_seconds is not None else ""
    seed = run.seed if run.seed is not None else "?"
    return f"satmpc-bench report: {run.path} (config {run.name!r}, seed {seed}{wall_s})"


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
    rows: list[Row] = []
    waiting: tuple[str, ...] | None = None
    for row in s.rows:
        if waiting is not None and row.kind is RowKind.VALUE:
            rows.append(Row("  paper", waiting, RowKind.PAPER))
            waiting = None
        rows.append(Row(row.label, row.values[:n], row.kind))
        if any(str(v) for v in row.values[n:]):
            waiting = row.values[n:]
    if waiting is not None:
        rows.append(Row("  paper", waiting, RowKind.PAPER))
    return Section(s.title, ours, tuple(rows))
