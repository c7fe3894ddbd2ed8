"""The typed report the renderers take, read from the report document (JSON)."""

from __future__ import annotations

import json

import pytest

from satmpc_bench.reporting.model import PAIR_TABLE_NUMBERS, Estimate, Report
from satmpc_bench.reporting.render import render
from satmpc_bench.reporting.report import build_report
from satmpc_bench.reporting.sections import RowKind, fold_paper, sections
from satmpc_bench.storage.runs import read_run
from tests.helpers import ROOT

FIXTURE = ROOT / "tests" / "data" / "fixture-run"


@pytest.fixture(scope="module")
def doc() -> dict:  # type: ignore[type-arg]
    """The report document of the checked-in fixture run, through JSON as users get it."""
    r = read_run(FIXTURE)
    return json.loads(render(build_report(r.samples, r.trajectories, r.manifest), "json"))


def test_estimate_excludes_outside_its_interval_only() -> None:
    e = Estimate(1.0, (0.5, 1.5))
    assert not e.excludes(0.5) and not e.excludes(1.5) and not e.excludes(1.0)
    assert e.excludes(0.49) and e.excludes(1.51)
    assert not Estimate(1.0).excludes(7.0)  # no interval: nothing is outside it
    assert not e.excludes(None)


def test_every_number_of_the_document_is_in_the_model(doc: dict) -> None:  # type: ignore[type-arg]
    rep = Report.from_json(doc)
    d = doc["distribution"]
    assert rep.distribution.n_feasible == d["n_feasible"] > 0
    assert rep.distribution.shares["lower"] == Estimate(d["lower_pct"], tuple(d["lower_pct_ci"]))
    assert list(rep.tables) == list(doc["tables"])
    for key, table in doc["tables"].items():
        got = rep.tables[key]
        assert (got.n, got.n_removed) == (table["n"], table["n_removed"])
        for f in PAIR_TABLE_NUMBERS:
            assert got.numbers[f].value == table[f]
            assert got.numbers[f].ci == (
                None if table[f"{f}_ci"] is None else tuple(table[f"{f}_ci"])
            )
    assert rep.overall is not None
    assert rep.overall["nlp_saving_total_pct"].value == doc["overall"]["nlp_saving_total_pct"]
    assert rep.paper is not None and rep.paper.disturbed_removed == (7, 2034)
    assert rep.flags == doc["flags"]
    assert rep.sample_statuses == doc["statuses"]["samples"]


def test_rows_say_what_they_hold(doc: dict) -> None:  # type: ignore[type-arg]
    rep = Report.from_json(doc)
    rows = [r for s in sections(rep) for r in s.rows]
    intervals = [r for r in rows if r.kind is RowKind.INTERVAL]
    assert intervals and all(r.label.strip().startswith("95% CI") for r in intervals)
    assert all(r.kind is RowKind.VALUE for r in rows if not r.label.strip().startswith("95% CI"))
    folded = [r for s in sections(rep) for r in fold_paper(s).rows]
    paper_rows = [r for r in folded if r.kind is RowKind.PAPER]
    # each of Tables 2-5 with pairs has the paper's cost and NLP numbers on rows of their
    # own (a class without pairs has no table: a disturbance off, a class never seen)
    shown = [t for t in rep.tables.values() if t.n or t.n_removed]
    assert 0 < len(shown) < len(rep.tables)  # this fixture has an empty class
    assert len(paper_rows) == 2 * len(shown)
