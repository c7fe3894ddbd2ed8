"""A report rendered as text, markdown, LaTeX, CSV, JSON or HTML.

JSON is the report document itself (a contract); every other format is laid out from
its typed form (:class:`~satmpc_bench.reporting.model.Report`), read once.
"""

from __future__ import annotations

import csv
import io
import json
import textwrap
from collections.abc import Callable
from typing import Any

from satmpc_bench.reporting.html import run_page
from satmpc_bench.reporting.model import Report
from satmpc_bench.reporting.report import is_few
from satmpc_bench.reporting.sections import (
    TEXT_WIDTH,
    RowKind,
    fold_paper,
    report_header,
    report_notes,
    sections,
)


def render_text(rep: Report) -> str:
    head = report_header(rep)
    if len(head) > TEXT_WIDTH and " (config " in head:
        where, _, what = head.partition(" (config ")
        head = f"{where}\n  (config {what}"
    lines = [head, ""]
    for s in map(fold_paper, sections(rep)):
        width = max(len(r.label) for r in s.rows)
        colw = [max(len(c), *(len(r.values[i]) for r in s.rows)) for i, c in enumerate(s.columns)]
        lines.append(s.title)
        lines.append(
            "  "
            + " " * width
            + "  "
            + "  ".join(c.rjust(w) for c, w in zip(s.columns, colw, strict=True))
        )
        for row in s.rows:
            lines.append(
                (
                    "  "
                    + row.label.ljust(width)
                    + "  "
                    + "  ".join(v.rjust(w) for v, w in zip(row.values, colw, strict=True))
                ).rstrip()
            )
        lines.append("")
    for note in report_notes(rep):
        lines += textwrap.wrap(
            f"Note: {note}", TEXT_WIDTH, subsequent_indent="  ", break_on_hyphens=False
        )
    return "\n".join(lines) + "\n"


def render_markdown(rep: Report) -> str:
    lines = [f"# {report_header(rep)}", ""]
    for s in sections(rep):
        lines += [
            f"## {s.title}",
            "",
            "| | " + " | ".join(s.columns) + " |",
            "|---|" + "---:|" * len(s.columns),
        ]
        lines += [f"| {row.label} | " + " | ".join(row.values) + " |" for row in s.rows]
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


def render_latex(rep: Report) -> str:
    lines = [f"% {report_header(rep)}"]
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
            _tex(row.label) + " & " + " & ".join(_tex(v) for v in row.values) + r" \\"
            for row in s.rows
        ]
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def render_csv(rep: Report) -> str:
    """One line per number: its value and 95 % interval as numbers (empty where there
    is none), and the samples behind the interval (``few_samples``: fewer than 30, the
    interval a rough guide)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "row", "column", "value", "lower", "upper", "n", "few_samples"])
    for s in sections(rep):
        for row in s.rows:
            if row.kind is not RowKind.VALUE:
                continue  # intervals are the lower and upper columns of their value
            if not row.cells:  # a row of text (a count "R of N"): as printed
                for col, text in zip(s.columns, row.values, strict=True):
                    if text:
                        w.writerow([s.title, row.label, col, text, "", "", "", "false"])
                continue
            for col, cell in zip(s.columns, row.cells, strict=True):
                if cell is None:
                    continue
                lo, hi = cell.ci if cell.ci is not None else ("", "")
                few = is_few(row.n) and cell.ci is not None
                value = "" if cell.value is None else cell.value
                w.writerow([s.title, row.label, col, value, lo, hi,
                            "" if row.n is None else row.n, str(few).lower()])  # fmt: skip
    return buf.getvalue()


def render_json(rep: dict[str, Any]) -> str:
    return json.dumps(rep, indent=2, sort_keys=False) + "\n"


def render_html(rep: Report) -> str:
    """The self-contained page without figures (``satmpc-bench report`` adds them)."""
    return run_page(rep, {}, {})


LAYOUTS: dict[str, Callable[[Report], str]] = {
    "text": render_text,
    "markdown": render_markdown,
    "latex": render_latex,
    "csv": render_csv,
    "html": render_html,
}


def render(rep: dict[str, Any], fmt: str) -> str:
    """Render the report document ``rep`` in one of FORMATS."""
    if fmt == "json":
        return render_json(rep)
    return LAYOUTS[fmt](Report.from_json(rep))
