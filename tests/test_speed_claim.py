"""The central claim of the fast setup, on 40 samples of the paper's study: the fast
solvers (compiled SQP, lattice, warm starts) change nothing but the time.

The full-size check is ``make bench BENCH_SAMPLES=5000`` (speed lives in the bench);
this guards the identity in every ``make test``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from satmpc_bench.config.models import Experiment
from satmpc_bench.execution.bench import agreement_of, baseline_of, differing_pairs, summary
from satmpc_bench.execution.plan import label_of_record
from satmpc_bench.execution.runner import run_chunk, run_experiment
from satmpc_bench.native.cache import compiler
from satmpc_bench.storage.runs import RunWriter, new_meta, read_run


@pytest.fixture(scope="module")
def baseline_run(tmp_path_factory: pytest.TempPathFactory, smoke_exp: Experiment) -> Path:
    out = tmp_path_factory.mktemp("runs") / "baseline"
    run_experiment(baseline_of(smoke_exp), out, progress=False)
    return out


def test_fast_setup_equals_the_ipopt_baseline(smoke_run: Path, baseline_run: Path) -> None:
    fast, base = read_run(smoke_run), read_run(baseline_run)
    assert fast.manifest["config"]["solver"]["sqp"]["compiled"] == "auto"
    assert base.manifest["config"]["solver"]["closed_loop"] == "ipopt"
    # The manifest says which solver answered each kind of NLP in the workers: the plan
    # as data (role -> the plans the workers realised), its labels rendered from it.
    plan = {role: [(e["method"], e["compiled"]) for e in entries]
            for role, entries in fast.manifest["plan"].items()}  # fmt: skip
    cc = compiler() is not None
    # (on a machine without a C compiler: the same SQP as CasADi's library code)
    stagewise = [("sqp_stagewise", True)] if cc else [("sqp", False)]
    quick = [("quick_condensed", True)] if cc else [("sqp", False)]
    # IPOPT's functions are compiled only in long runs, and found in the cache in any:
    # this short run has them where an earlier one of the session compiled them.
    reference = plan.pop("reference")
    assert reference in ([("ipopt", True)], [("ipopt", False)])
    if not cc:
        assert reference == [("ipopt", False)]
    phase1 = [("phase1_sqp", True)] if cc else [("ipopt", False)]
    assert plan == {"feasibility": quick, "first": stagewise,
                    "closed_loop": stagewise, "phase1": phase1}  # fmt: skip
    assert fast.manifest["solvers"] == {
        role: [label_of_record(role, e) for e in entries]
        for role, entries in fast.manifest["plan"].items()
    }
    # The baseline is CasADi's plain IPOPT everywhere, its derivatives included.
    base_plan = {role: [(e["method"], e["compiled"]) for e in entries]
                 for role, entries in base.manifest["plan"].items()}  # fmt: skip
    assert base_plan == {"reference": [("ipopt", False)], "phase1": [("ipopt", False)],
                         **{k: [("reference", False)]
                            for k in ("feasibility", "first", "closed_loop")}}  # fmt: skip
    assert base.manifest["solvers"] == {k: ["ipopt"] for k in ("reference", "feasibility",
                                                               "first", "closed_loop",
                                                               "phase1")}  # fmt: skip
    agree = agreement_of(smoke_run, baseline_run)
    assert agree["same_samples"]  # the same initial states ...
    assert agree["samples_with_all_decisions_agreeing_share"] == 1.0  # ... after the same draws
    assert agree["same_class_share"] == 1.0
    assert agree["trajectories_compared"] == len(fast.trajectories) == len(base.trajectories)
    keys = ["sample_id", "controller", "scenario"]
    m = fast.trajectories.merge(base.trajectories, on=keys, suffixes=("_f", "_b"))
    assert (m["status_f"] == m["status_b"]).all()
    assert (m["n_nlp_f"] == m["n_nlp_b"]).all()
    np.testing.assert_allclose(m["cost_f"], m["cost_b"], rtol=1e-6, atol=1e-12)
    assert agree["trajectories_agreeing_share"] == 1.0
    # And it was the fast path that ran: compiled solves keep no iteration count (the
    # column is null there), the library SQP counts its real iterations.
    solved = fast.trajectories[~fast.trajectories["copied"] & (fast.trajectories["n_nlp"] > 0)]
    if compiler() is not None:
        assert solved["iterations"].isna().mean() > 0.9
    else:
        assert (solved["iterations"] > 0).all()
    assert not (fast.trajectories["iterations"] < 0).any()  # never a -1 standing for "unknown"
    assert not (fast.samples["first_iterations"] < 0).any()


def test_chunks_finished_out_of_order_give_sorted_tables(
    smoke_exp: Experiment, tmp_path: Path
) -> None:
    """Tables are assembled chunk by chunk (memory flat in the study's size): chunks
    that arrive in any order still give the sorted tables of one whole run."""
    data = smoke_exp.model_dump(mode="json")
    chunks = {0: [0, 1], 1: [2, 3], 2: [4, 5]}
    results = {n: run_chunk(data, c) for n, c in chunks.items()}
    writer = RunWriter(tmp_path / "run", new_meta(data, []))
    for n in (2, 0, 1):
        r = results[n]
        writer.write_chunk(
            n, {"samples": r.samples, "trajectories": r.trajectories, "steps": r.steps}
        )
    writer.finalize(writer.meta)
    run = read_run(tmp_path / "run")
    assert run.samples["sample_id"].tolist() == list(range(6))
    t = run.trajectories
    expected = t.sort_values(["sample_id", "scenario", "controller"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(t.reset_index(drop=True), expected)
    whole = pd.concat([results[n].samples for n in range(3)], ignore_index=True)
    assert [tuple(x) for x in run.samples["x0"]] == [tuple(x) for x in whole["x0"]]


def test_arrow_tables_equal_the_dataframe_path(smoke_exp: Experiment) -> None:
    """The driver converts a worker's rows to Arrow directly: the same tables (values,
    nulls, types) as through the DataFrames the API returns."""
    from satmpc_bench.execution.runner import arrow_tables, tables
    from satmpc_bench.execution.worker import chunk_rows
    from satmpc_bench.storage.runs import to_table
    from satmpc_bench.storage.schema import TABLES

    rows = chunk_rows(smoke_exp.model_dump(mode="json"), None, list(range(8)), None)
    (frames,), (direct,) = tables(rows), arrow_tables(rows)
    assert direct.plan == frames.plan and frames.plan
    for name in TABLES:
        expected = to_table(name, getattr(frames, name), None)
        assert expected.num_rows > 0
        assert direct.tables[name].equals(expected), name


def test_every_differing_pair_gets_its_category_and_cost_difference() -> None:
    """The bench names each trajectory whose answers differ, by outcome: a status that
    differs is a solver's failure, costs within 1e-4 relative a tolerance, farther apart
    another optimum; the cost difference is given also where the NLP counts differ."""
    m = pd.DataFrame({
        "sample_id": [3, 4, 5], "controller": ["classic", "reuse", "classic"],
        "scenario": ["nominal"] * 3,
        "status_f": ["ok", "ok", "ok"], "status_b": ["ok", "ok", "infeasible"],
        "n_nlp_f": [14, 12, 14], "n_nlp_b": [16, 12, 10],
        "cost_f": [53.9, 2.0000001, 20.0], "cost_b": [49.4, 2.0, 13.8],
    })  # fmt: skip
    got = differing_pairs(m)
    assert [p["category"] for p in got] == ["another optimum", "tolerance", "solver failure"]
    assert got[0]["cost_difference_pct"] == pytest.approx(100 * 4.5 / 49.4)
    assert got[0]["n_nlp"] == [14, 16] and got[2]["status"] == ["ok", "infeasible"]
    fig = {"wall_seconds": 1.0}
    text = summary({"setups": {"fast": fig, "baseline": fig}, "speedup": 1.0,
                    "agreement": {"differing_pairs": got}})  # fmt: skip
    assert "3/classic/nominal: another optimum; status ok, ok; NLPs 14, 16" in text
    assert "(+9.11 %)" in text


def test_the_first_nlps_of_a_differing_pair_are_compared_as_plans() -> None:
    """Two plans of the paper's OCP at one state: the one with the lower objective
    (its rollout's sum x'Qx + u'Ru plus x(N)'Px(N), computed here independently of the
    tool's function) is the better optimum; the same inputs are ``same``; a plan whose
    rollout misses the constraints makes the comparison ``unknown``."""
    from satmpc_bench.config.problem import problem_of, resolve_terminal
    from satmpc_bench.config.reading import load_config
    from satmpc_bench.execution.bench import first_nlp_comparison
    from tests.helpers import CONFIGS

    pb = problem_of(resolve_terminal(load_config(CONFIGS / "paper.yaml"))[0])
    x0 = np.array([0.1, -0.1])
    good = np.zeros(pb.horizon)  # u = 0 from a state near the origin: feasible
    worse = np.full(pb.horizon, 0.01)

    def objective(u: np.ndarray) -> float:
        xs = [x0]
        for k in range(pb.horizon):
            xs.append(pb.step(xs[-1], u[k : k + 1]))
        stage = sum(x @ pb.Q @ x + pb.R[0, 0] * u[k] ** 2 for k, x in enumerate(xs[:-1]))
        return float(stage + xs[-1] @ pb.P @ xs[-1])

    got = first_nlp_comparison(pb, x0, worse, good)
    assert got is not None and got["better"] == "baseline"
    assert got["objective"] == pytest.approx([objective(worse), objective(good)], rel=1e-12)
    assert first_nlp_comparison(pb, x0, good, good + 1e-9)["better"] == "same"  # type: ignore[index]
    far = np.full(pb.horizon, 2.0)  # the upper bound all along: leaves X
    assert first_nlp_comparison(pb, x0, far, good)["better"] == "unknown"  # type: ignore[index]
    assert first_nlp_comparison(pb, x0, None, good) is None
