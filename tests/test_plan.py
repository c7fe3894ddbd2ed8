"""The solver plan: a pure function of the config and the machine's capabilities.

Checked three ways: the plan's fields for machines that lack one capability or another
(no compiler, no DAQP, no FATROP, the baseline, switches off); the labels rendered
from the plan against the labels the committed reference runs' workers recorded (built
on a machine with every capability, before the plan existed); and a worker's realised
plan against what it built.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import load_config
from satmpc_bench.execution.plan import (
    Capabilities,
    Fallback,
    Method,
    Role,
    RolePlan,
    label_of,
    merged_record,
    plan_solvers,
    resolve_solver,
)
from tests.helpers import CONFIGS, ROOT

EVERYTHING = {"compiler": True, "daqp": True, "fatrop": True}


def _exp(config: Path, **sqp: str) -> Experiment:
    exp = resolve_solver(load_config(config))[0]
    if sqp:
        data = exp.model_dump(mode="json")
        data["solver"]["sqp"].update(sqp)
        exp = Experiment.model_validate(data)
    return exp


def _caps(exp: Experiment, **have: bool) -> Capabilities:
    # this machine's sizes, with the capabilities the test says
    found = Capabilities.detect(exp)
    return replace(found, **{**EVERYTHING, **have})


def _methods(config: Path, **have: bool) -> dict[str, tuple[str, bool]]:
    exp = _exp(config)
    plan = plan_solvers(exp, _caps(exp, **have))
    return {r.value: (p.method.value, p.compiled) for r, p in plan.roles.items()}


REFERENCE_RUNS = ["paper", "systems/chen_allgower", "systems/cstr", "systems/quadruple_tank",
                  "systems/van_de_vusse", "systems/cart_pendulum", "policies/paper",
                  "policies/cstr", "policies/quadruple_tank"]  # fmt: skip


@pytest.mark.parametrize("name", REFERENCE_RUNS)
def test_the_plans_labels_are_what_the_reference_runs_workers_recorded(name: str) -> None:
    """On a machine with every capability the plan is what the committed runs' workers
    built (their manifests' ``solvers``, written before the plan existed): every role,
    the same label. A role the plan names and the run did not record fails, as does one
    the run recorded and the plan lacks."""
    manifest = json.loads((ROOT / "results" / name / "manifest.json").read_text())
    exp = _exp(CONFIGS / f"{name}.yaml")
    plan = plan_solvers(exp, _caps(exp))
    recorded = {role: labels[0] for role, labels in manifest["solvers"].items()}
    assert all(len(labels) == 1 for labels in manifest["solvers"].values())
    assert plan.labels() == recorded


def test_the_fast_setup_on_the_papers_system() -> None:
    plan = _methods(CONFIGS / "paper.yaml")
    assert plan == {
        "reference": ("ipopt", True),
        "feasibility": ("quick_condensed", True),
        "phase1": ("phase1_sqp", True),
        "first": ("sqp_stagewise", True),
        "closed_loop": ("sqp_stagewise", True),
    }


def test_without_a_lattice_the_first_nlps_sqp_tries_before_the_phase1_problem() -> None:
    """A state the quick test does not certify: the first NLP's SQP from the cold start
    (the ``first`` fallback), then the phase-1 problem; with a lattice (the paper's
    config) not, and not where the first NLP is IPOPT's (``first: ipopt``)."""
    for name, chain in [
        ("smoke/chen_allgower", (Fallback.FIRST, Fallback.PHASE1, Fallback.REFERENCE)),
        ("paper", (Fallback.PHASE1, Fallback.REFERENCE)),
        ("systems/cart_pendulum", (Fallback.PHASE1, Fallback.REFERENCE)),
    ]:
        exp = _exp(CONFIGS / f"{name}.yaml")
        assert plan_solvers(exp, _caps(exp))[Role.FEASIBILITY].fallback == chain, name


def test_without_a_compiler_everything_is_casadis_library_code() -> None:
    plan = _methods(CONFIGS / "paper.yaml", compiler=False)
    assert plan == {
        "reference": ("ipopt", True),  # (planned: IpoptSolver finds no compiler and says so)
        "feasibility": ("sqp", False),
        "phase1": ("ipopt", False),
        "first": ("sqp", False),
        "closed_loop": ("sqp", False),
    }
    exp = _exp(CONFIGS / "paper.yaml")
    no_cc = plan_solvers(exp, _caps(exp, compiler=False))
    assert not no_cc.compiled_loop
    assert no_cc[Role.CLOSED_LOOP].candidates == (Method.SQP,)


def test_without_daqp_the_quick_test_is_the_multiple_shooting_sqp() -> None:
    exp = _exp(CONFIGS / "paper.yaml")
    plan = plan_solvers(exp, _caps(exp, daqp=False))
    assert plan[Role.FEASIBILITY].candidates == (Method.SQP,)
    assert plan[Role.FEASIBILITY].compiled


def test_four_states_plan_stage_wise_tests_and_fatrop_where_casadi_has_it() -> None:
    config = CONFIGS / "systems" / "quadruple_tank.yaml"
    exp = _exp(config)
    plan = plan_solvers(exp, _caps(exp))
    q = plan[Role.FEASIBILITY]
    # (beyond DAQP's size: no condensed quick test)
    assert q.candidates == (Method.QUICK_STAGEWISE, Method.SQP)
    assert q.fallback == (Fallback.FIRST, Fallback.PHASE1, Fallback.REFERENCE)
    assert plan[Role.PHASE1].method is Method.PHASE1_FATROP
    assert plan_solvers(exp, _caps(exp, fatrop=False))[Role.PHASE1].method is Method.IPOPT


def test_the_baseline_is_ipopt_everywhere() -> None:
    exp = _exp(CONFIGS / "paper-baseline.yaml")
    plan = plan_solvers(exp, _caps(exp))
    assert {r.value: p.method.value for r, p in plan.roles.items()} == {
        "reference": "ipopt", "feasibility": "reference", "phase1": "ipopt",
        "first": "reference", "closed_loop": "reference",
    }  # fmt: skip
    assert not any(p.compiled for p in plan.roles.values())
    assert not plan.compiled_loop and not plan.warm_start
    assert set(plan.labels().values()) == {"ipopt"}


def test_switches_off_remove_their_candidates() -> None:
    config = CONFIGS / "paper.yaml"
    for sqp, expected in (
        ({"riccati": "off"}, (Method.SQP_CONDENSED, Method.SQP)),
        ({"riccati": "off", "condensed": "off"}, (Method.SQP,)),
        ({"compiled": "off"}, (Method.SQP,)),
    ):
        exp = _exp(config, **sqp)
        plan = plan_solvers(exp, _caps(exp))
        assert plan[Role.CLOSED_LOOP].candidates == expected, sqp
        if sqp.get("riccati") == "off":
            assert Fallback.MULTIPLE_SHOOTING not in plan[Role.CLOSED_LOOP].fallback
    off = plan_solvers(_exp(config, compiled="off"), _caps(_exp(config)))
    assert not any(p.compiled for p in off.roles.values())


def test_a_candidate_that_does_not_build_is_recorded_as_passed_over() -> None:
    exp = _exp(CONFIGS / "paper.yaml")
    plan = plan_solvers(exp, _caps(exp))
    got = plan.realised(Role.CLOSED_LOOP, Method.SQP_CONDENSED, True)[Role.CLOSED_LOOP]
    assert got.method is Method.SQP_CONDENSED
    assert got.passed_over == (Method.SQP_STAGEWISE,)
    assert "sqp_stagewise did not build" in got.reason
    # multiple shooting is behind the stage-wise solver only
    assert got.fallback == (Fallback.RESTART, Fallback.REFERENCE, Fallback.RETRIES)
    assert RolePlan.from_record(got.record()) == got


def test_every_method_has_a_label_and_the_workers_plans_merge() -> None:
    for method in Method:
        for role in Role:
            for compiled in (False, True):
                assert label_of(role, method, compiled)
    a = {"first": {"method": "sqp", "compiled": True}}
    b = {"first": {"method": "sqp", "compiled": False}}
    assert merged_record([a, a, b]) == {"first": [a["first"], b["first"]]}


def test_a_worker_records_what_it_built() -> None:
    """The realised plan says what the worker's objects are (not what was hoped for)."""
    from satmpc_bench.native.cache import compiler
    from tests.helpers import worker_for

    worker = worker_for(CONFIGS / "paper.yaml")
    plan = worker.plan
    cl = plan[Role.CLOSED_LOOP]
    solver = worker.closed_loop_solver.fast  # type: ignore[attr-defined]
    assert cl.compiled == solver.compiled
    assert (cl.method is Method.SQP_STAGEWISE) == solver.is_riccati
    assert plan.compiled_loop == (worker.fast_loop is not None)
    assert plan[Role.REFERENCE].compiled == worker.reference.compiled  # type: ignore[attr-defined]
    if compiler() is not None:
        assert cl.method is Method.SQP_STAGEWISE and plan.compiled_loop
    assert worker.solvers == plan.labels()
