"""One self-contained HTML page for a run or a sweep: tables, figures, config, facts.

No network: the figures are embedded as base64 PNG, the styles are inline, there is no
script. The page is built from already-computed pieces (report sections, PNG bytes),
so this module does no I/O.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from typing import Any

from satmpc_bench.reporting.model import Report
from satmpc_bench.reporting.sections import Row, RowKind, report_notes, sections

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 64em;
       color: #222; padding: 0 1em; }
h1 { font-size: 1.4em; } h2 { font-size: 1.1em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0 1em; }
th, td { padding: .2em .7em; border-bottom: 1px solid #ddd; text-align: right; }
th:first-child, td:first-child { text-align: left; }
tr.ci td { color: #777; font-size: .9em; }
figure { display: inline-block; margin: .5em 1em .5em 0; }
figure img { max-width: 30em; border: 1px solid #eee; }
pre { background: #f6f6f6; padding: .8em; overflow-x: auto; font-size: .85em; }
.note { color: #555; }
table.summary td { text-align: left; }
"""


def _table(columns: Sequence[str], rows: Sequence[Row]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in ("", *columns))
    body = []
    for row in rows:
        cls = ' class="ci"' if row.kind is RowKind.INTERVAL else ""
        cells = "".join(f"<td>{html.escape(v)}</td>" for v in row.values)
        body.append(f"<tr{cls}><td>{html.escape(row.label)}</td>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _figures(figures: Mapping[str, bytes]) -> str:
    out = []
    for name, png in figures.items():
        data = base64.b64encode(png).decode("ascii")
        out.append(
            f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(name)}</figcaption></figure>"
        )
    return "".join(out)


def _page(title: str, parts: Sequence[str]) -> str:
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>{''.join(parts)}</body></html>\n"
    )


def _facts(manifest: Mapping[str, Any]) -> str:
    keep = ("schema_version", "git_commit", "started_at", "wall_seconds", "versions", "host",
            "problem", "phases")  # fmt: skip
    facts = {k: manifest[k] for k in keep if k in manifest}
    config = manifest.get("config", {})
    return (
        "<h2>Config</h2><pre>" + html.escape(json.dumps(config, indent=2)) + "</pre>"
        "<h2>Manifest facts</h2><pre>" + html.escape(json.dumps(facts, indent=2)) + "</pre>"
    )


def config_summary(manifest: Mapping[str, Any]) -> list[tuple[str, str]]:
    """What was run, in a reader's words: the lines the page opens with (the full config
    is at its end)."""
    config = manifest.get("config") or {}
    if not config:
        return []
    system = config.get("system") or {}
    states, inputs = system.get("states"), system.get("inputs")
    problem = manifest.get("problem") or {}
    sizes = f" ({len(states)} states, {len(inputs)} inputs)" if states and inputs else ""
    sampling = config.get("sampling") or {}
    dist = config.get("disturbance") or {}
    controllers = [c.get("name") or c.get("policy") for c in config.get("controllers") or []]
    terminal = (problem.get("terminal") or {}).get("method", "given")
    rows = [
        ("system", f"{system.get('name', '?')}{sizes}"),
        ("horizon", f"N = {config.get('horizon', '?')}"),
        ("samples", f"{sampling.get('n_samples', '?')} (seed {sampling.get('seed', '?')})"),
        ("terminal set", "computed (auto)" if terminal == "auto" else "given"),
        ("disturbance", f"bound {dist.get('bound')}" if dist.get("enabled") else "none"),
        ("controllers", ", ".join(["classic", *(controllers or ["reuse"])])),
    ]
    setup = manifest.get("setup")
    if setup:
        rows.append(("solvers", str(setup)))
    return rows


def run_page(rep: Report, figures: Mapping[str, bytes], manifest: Mapping[str, Any]) -> str:
    """The page of one run: what was run, every report table (paper values beside ours),
    figures, the config and the manifest's facts."""
    summary = config_summary(manifest)
    parts = []
    if summary:
        items = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in summary
        )
        parts.append(f'<h2>Run</h2><table class="summary"><tbody>{items}</tbody></table>')
    for s in sections(rep):
        parts.append(f"<h2>{html.escape(s.title)}</h2>{_table(s.columns, s.rows)}")
    notes = report_notes(rep)
    if notes:
        parts.append("".join(f'<p class="note">{html.escape(n)}</p>' for n in notes))
    parts.append("<h2>Figures</h2>" + _figures(figures))
    parts.append(_facts(manifest))
    return _page(f"satmpc-bench report: {rep.run.path if rep.run else ''}", parts)


def sweep_page(
    header: Sequence[str],
    rows: Sequence[Sequence[str]],
    figures: Mapping[str, bytes],
    manifest: Mapping[str, Any],
    title: str,
) -> str:
    """The page of a sweep: the tidy table, the sweep figure, the axes and points."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    parts = [
        f"<h2>Points</h2><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>",
        "<h2>Figures</h2>" + _figures(figures),
        "<h2>Sweep</h2><pre>" + html.escape(json.dumps(dict(manifest), indent=2)) + "</pre>",
    ]
    return _page(title, parts)
