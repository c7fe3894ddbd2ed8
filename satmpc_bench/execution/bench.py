"""A config against its baseline: the same experiment run twice on the same samples, once
with its own solver settings and once with IPOPT for every NLP from cold starts and
plain rejection sampling; the ratio of the walls and how far the answers agree.

Both runs happen one after the other in this process tree, so the ratio is measured on
one machine state (2-core machines are noisy: a ratio from two sessions means little).
"""

from __future__ import annotations

import math
import shutil
import statistics
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from satmpc_bench.config.models import BASELINE_FEASIBILITY_FIXES, BASELINE_FIXES, Experiment
from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.core.problem import Problem
from satmpc_bench.execution.memory import PeakMemory
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.execution.worker import Worker
from satmpc_bench.feasibility.quick import violation
from satmpc_bench.reporting.report import build_report, class_labels
from satmpc_bench.solvers.nlp import BUILD_LOCK
from satmpc_bench.storage.runs import read_run


def baseline_of(exp: Experiment) -> Experiment:
    """The same experiment under ``solver: {preset: baseline}`` (IPOPT for every NLP, cold
    starts, plain rejection sampling): the preset is the one definition of the baseline."""
    data = exp.model_dump(mode="json")
    solver = {k: v for k, v in data["solver"].items() if k not in BASELINE_FIXES}
    solver["feasibility"] = {
        k: v for k, v in solver["feasibility"].items() if k not in BASELINE_FEASIBILITY_FIXES
    }
    data["solver"] = {**solver, "preset": "baseline"}
    return Experiment.model_validate(data)


def run_figures(run_dir: Path, wall: float, peak: int) -> dict[str, Any]:
    """What one setup's run cost: wall, memory, solves and the median solve of each kind."""
    r = read_run(run_dir)
    s, t = r.samples, r.trajectories
    solved = t[~t["copied"]]
    n_solves = int(solved["n_nlp"].sum()) + int(s["n_draws"].sum())
    per_traj = solved["solve_seconds"] / solved["n_nlp"].where(solved["n_nlp"] > 0)
    # The same without the first NLP (a trajectory's solver time counts it; it is a cold
    # solve, by IPOPT on some configs, and can outweigh the warm ones it is averaged with).
    first = solved["sample_id"].map(s.set_index("sample_id")["first_seconds"])
    warm = solved["n_nlp"] > 1
    per_warm = (solved["solve_seconds"] - first)[warm] / (solved["n_nlp"][warm] - 1)
    return {
        "wall_seconds": wall,
        "peak_memory_mb": peak / 2**20,
        "solves": n_solves,
        "solves_per_second": n_solves / wall,
        "samples_per_second": len(s) / wall,
        "feasibility_decisions": int(s["n_draws"].sum()),
        "median_decision_ms": 1e3 * float((s["decide_seconds"] / s["n_draws"]).median()),
        "median_first_solve_ms": 1e3 * float(s["first_seconds"].median()),
        "median_closed_loop_solve_ms": 1e3 * float(per_traj.median()),
        "median_warm_solve_ms": 1e3 * float(per_warm.median()) if warm.any() else math.nan,
        "fallbacks": int(solved["n_fallback"].sum()),
        # NLPs answered only by a retry from another start (feasibility.rescue): what the
        # retry rule costs and finds, in either setup.
        "retried_first_nlps": int(s["first_retried_from"].notna().sum()),
        "retried_closed_loop_nlps": int(solved["retried_nlps"].map(_count).sum()),
    }


def _count(values: Any) -> int:
    """Entries of a list cell (0 for null)."""
    missing = values is None or (isinstance(values, float) and math.isnan(values))
    return 0 if missing else len(values)


def agreement_of(fast: Path, base: Path) -> dict[str, Any]:
    """How far two runs of one experiment agree: samples, decisions, classes, trajectories
    (status, NLP count, cost within 1e-6 relative) and the table numbers."""
    a, b = read_run(fast), read_run(base)
    sa, sb = a.samples.set_index("sample_id"), b.samples.set_index("sample_id")
    same_x0 = bool(all(np.array_equal(x, y) for x, y in zip(sa["x0"], sb["x0"], strict=True)))
    # A sample's draws were decided alike exactly when it took as many draws to the same x0.
    same_draws = [
        bool(np.array_equal(x, y)) and da == db
        for x, y, da, db in zip(sa["x0"], sb["x0"], sa["n_draws"], sb["n_draws"], strict=True)
    ]
    class_ok = (class_labels(sa) == class_labels(sb)) & (sa["sat_run"] == sb["sat_run"])
    same_class = float(class_ok.mean())
    keys = ["sample_id", "controller", "scenario"]
    m = pd.merge(a.trajectories, b.trajectories, on=keys, suffixes=("_f", "_b"), how="outer")
    cost_ok = np.isclose(m["cost_f"], m["cost_b"], rtol=1e-6, atol=1e-12)
    same_status = m["status_f"] == m["status_b"]
    same_nlp = m["n_nlp_f"] == m["n_nlp_b"]
    same = same_status & same_nlp & cost_ok
    ra, rb = build_report(a.samples, a.trajectories), build_report(b.samples, b.trajectories)
    pp = 0.0
    for key in sorted(set(ra["tables"]) | set(rb["tables"])):
        if key not in ra["tables"] or key not in rb["tables"]:
            pp = float("inf")  # a class in one run only
            continue
        for f in ("cost_change_pct", "nlp_saving_pct"):
            x, y = ra["tables"][key][f], rb["tables"][key][f]
            if x is not None and y is not None:
                pp = max(pp, abs(x - y))
    for f in ra["distribution"]:
        x, y = ra["distribution"][f], rb["distribution"].get(f)
        if f.endswith("_pct") and isinstance(x, float) and isinstance(y, float):
            pp = max(pp, abs(x - y))

    def where(mask: Any) -> list[str]:
        rows = m[~mask]
        return [f"{r.sample_id}/{r.controller}/{r.scenario}" for r in rows.itertuples()]

    # Every disagreement by kind, with the samples: a finding to explain, not noise.
    disagreements = {
        "decision": [int(i) for i, ok in zip(sa.index, same_draws, strict=True) if not ok],
        "class": [int(i) for i in sa.index[~class_ok.to_numpy()]],
        "trajectory_status": where(same_status),
        "nlp_count": where(same_nlp | ~same_status),
        "cost": where(cost_ok | ~same_status | ~same_nlp),
    }
    pairs = differing_pairs(m[~same.to_numpy()])
    if pairs:
        exp = Experiment.model_validate(a.manifest["config"])
        pb = problem_of(resolve_terminal(exp)[0])
        firsts = {int(p["trajectory"].split("/")[0]) for p in pairs}
        compared = {
            i: first_nlp_comparison(pb, sa.loc[i, "x0"], sa.loc[i, "u_pred"], sb.loc[i, "u_pred"])
            for i in sorted(firsts)
        }
        for p in pairs:
            p["first_nlp"] = compared[int(p["trajectory"].split("/")[0])]
    return {
        "disagreements": disagreements,
        "differing_pairs": pairs,
        "same_samples": same_x0,
        "samples_with_all_decisions_agreeing_share": float(np.mean(same_draws)),
        "draws": [int(sa["n_draws"].sum()), int(sb["n_draws"].sum())],
        "same_class_share": same_class,
        "trajectories_agreeing_share": float(same.mean()),
        "trajectories_compared": len(m),
        "max_table_difference_pp": pp,
    }


# Costs closer than this (relative) count as the same optimum reached to another
# tolerance; farther apart, with the same statuses, as another optimum (or another path).
SAME_OPTIMUM_RTOL = 1e-4


def differing_pairs(m: pd.DataFrame) -> list[dict[str, Any]]:
    """Every trajectory whose fast and baseline answers differ (``m``: the merged rows,
    suffixes _f and _b), with both statuses, NLP counts and costs, the cost difference
    (fast over baseline, %) and its category by outcome: ``solver failure`` (the
    statuses differ: one setup's solver stopped the loop), ``tolerance`` (costs within
    SAME_OPTIMUM_RTOL), ``another optimum`` (both ended alike at costs farther apart:
    a different local optimum or path somewhere along the loop; which one is the NLP's
    better optimum is not checked here)."""
    out = []
    rows: list[dict[Any, Any]] = m.to_dict("records")
    for r in rows:
        cf, cb = float(r["cost_f"]), float(r["cost_b"])
        diff = 100.0 * (cf - cb) / abs(cb) if np.isfinite(cf) and np.isfinite(cb) and cb else None
        if r["status_f"] != r["status_b"]:
            kind = "solver failure"
        elif np.isclose(cf, cb, rtol=SAME_OPTIMUM_RTOL, atol=1e-12):
            kind = "tolerance"
        else:
            kind = "another optimum"
        out.append({
            "trajectory": f"{r['sample_id']}/{r['controller']}/{r['scenario']}",
            "category": kind,
            "status": [str(r["status_f"]), str(r["status_b"])],
            "n_nlp": [int(r["n_nlp_f"]), int(r["n_nlp_b"])],
            "cost": [cf, cb],
            "cost_difference_pct": diff,
        })  # fmt: skip
    return out


# A first NLP's plan counts as feasible when its inputs, rolled out, meet every
# constraint to this (the quick test's certificate tolerance is 1e-8; the stored inputs
# carry the solvers' own tolerances).
FEASIBLE_ROLLOUT = 1e-6


def first_nlp_comparison(pb: Problem, x0: Any, u_fast: Any, u_base: Any) -> dict[str, Any] | None:
    """The two setups' first NLPs at one sample, as plans of the same OCP: each plan's
    objective (its inputs rolled out from x0: sum x'Qx + u'Ru over the horizon plus
    x(N)'Px(N)) and its largest constraint violation, and which is the better optimum
    (``fast``, ``baseline``, ``same`` where the inputs agree to 1e-6, ``unknown`` where a
    plan's rollout misses the constraints by more than FEASIBLE_ROLLOUT). None where a
    setup has no first NLP. A pair whose first NLPs are the same diverged later in the
    closed loop."""
    if not isinstance(u_fast, list | np.ndarray) or not isinstance(u_base, list | np.ndarray):
        return None
    x = np.asarray(x0, dtype=float)
    plans = [np.asarray(u, dtype=float).reshape(pb.horizon, pb.m) for u in (u_fast, u_base)]
    objective, worst = [], []
    with np.errstate(all="ignore"):  # (a rollout that leaves the model's domain: inf)
        for u in plans:
            xs = pb.rollout(x, u)
            objective.append(pb.objective(xs, u))
            worst.append(float(violation(pb, xs)))
    if float(np.max(np.abs(plans[0] - plans[1]))) <= 1e-6:
        better = "same"
    elif not all(v <= FEASIBLE_ROLLOUT for v in worst):
        # An unstable model amplifies the stored inputs' rounding along the open-loop
        # rollout: the plans cannot be compared so.
        better = "unknown"
    else:
        better = "fast" if objective[0] < objective[1] else "baseline"

    def finite(values: list[float]) -> list[float | None]:  # (JSON has no inf, NaN)
        return [v if math.isfinite(v) else None for v in values]

    return {"objective": finite(objective), "violation": finite(worst), "better": better}


def prepare_machine(exp: Experiment) -> Worker:
    """Build ``exp``'s solvers in this process (compiled once per machine where missing)
    and run the once-per-machine checks its first decisions would run (Worker.prepare):
    a 2-sample warm-up run may not reach them, and the timed runs should not pay them."""
    with BUILD_LOCK:
        worker = Worker(resolve_terminal(exp)[0])
    worker.prepare()
    return worker


def warm_up_config(exp: Experiment) -> Experiment:
    """``exp`` with 2 samples, its solvers compiled whatever their size (see above)."""
    sqp = exp.solver.sqp
    compiled = "always" if sqp.compiled == "auto" else sqp.compiled
    solver = exp.solver.model_copy(update={"sqp": sqp.model_copy(update={"compiled": compiled})})
    sampling = exp.sampling.model_copy(update={"n_samples": min(2, exp.sampling.n_samples)})
    return exp.model_copy(update={"sampling": sampling, "solver": solver})


def compare_setups(
    setups: list[tuple[str, Experiment]],
    progress: bool = True,
    keep: Path | None = None,
    repeats: int = 1,
) -> dict[str, Any]:
    """Run each (name, experiment) in turn into a temporary folder (``keep``: this one,
    kept, to look into the disagreements); the first two are compared: ``speedup`` is
    the second's wall over the first's.

    ``repeats`` > 1 runs the first setup that many times in all, once before the others
    and the rest after them, and takes the median wall: the shared machines here drift by
    1.5-2x within hours, a short run catches one moment of that and a long baseline
    averages over it; runs on both sides of it meet the baseline's conditions. Every
    wall is kept (``wall_seconds_runs``); the answers compared are the first run's."""
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="satmpc-bench-") as tmp:
        # Untimed, a run of 2 samples per setup first: solvers a new problem needs are
        # compiled once per machine (seconds; up to a minute for a 4-state system, which
        # this short run compiles too: "always"), a fixed cost the timed runs should
        # not measure as the setup's speed. The timed runs then load them from the cache.
        for name, exp in setups:
            small = warm_up_config(exp)
            run_experiment(small, Path(tmp) / f"warm-{name}", progress=False)
            prepare_machine(small)  # (checks a 2-sample run may not reach)
        dirs = {}
        peaks: dict[str, int] = {}
        walls: dict[str, float] = {}
        for name, exp in setups:
            dirs[name] = (keep if keep is not None else Path(tmp)) / name
            with PeakMemory() as mem:
                t0 = time.perf_counter()
                run_experiment(exp, dirs[name], progress=progress, force=keep is not None)
                wall = time.perf_counter() - t0
            walls[name], peaks[name] = wall, mem.peak
        first, exp = setups[0]
        runs = [walls[first]]
        for k in range(1, repeats):
            again = Path(tmp) / f"{first}-again-{k}"
            t0 = time.perf_counter()
            run_experiment(exp, again, progress=progress)
            runs.append(time.perf_counter() - t0)
            shutil.rmtree(again)
        walls[first] = statistics.median(runs)
        for name, _ in setups:
            figures[name] = run_figures(dirs[name], walls[name], peaks[name])
        (a, _), (b, _) = setups[0], setups[1]
        agreement = agreement_of(dirs[a], dirs[b])
    return {
        "samples": setups[0][1].sampling.n_samples,
        "jobs": setups[0][1].parallel.jobs,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "setups": figures,
        "speedup": figures[b]["wall_seconds"] / figures[a]["wall_seconds"],
        # every wall of the first setup: the first run before the others, the rest after
        "wall_seconds_runs": {a: runs},
        "agreement": agreement,
    }


def bench(
    exp: Experiment, progress: bool = True, keep: Path | None = None, repeats: int = 1
) -> dict[str, Any]:
    """``exp`` with its own settings ("fast") against its baseline, on the same samples."""
    setups = [("fast", exp), ("baseline", baseline_of(exp))]
    return compare_setups(setups, progress=progress, keep=keep, repeats=repeats)


def summary(result: dict[str, Any]) -> str:
    """The bench's figures side by side, the ratio and the agreement, as text."""
    names = list(result["setups"])
    a, b = names[0], names[1]
    fa, fb = result["setups"][a], result["setups"][b]
    lines = [f"{'':32s}{a:>14s}{b:>14s}"]
    lines += [f"{c:32s}{fa[c]:14.3f}{fb[c]:14.3f}" for c in fa]
    runs = result.get("wall_seconds_runs", {}).get(a, [])
    if len(runs) > 1:
        shown = ", ".join(f"{w:.2f}" for w in runs)
        lines.append(f"{a} walls (first before {b}, the rest after): {shown} s; median used")
    lines.append(f"ratio ({b} wall / {a} wall): {result['speedup']:.2f}x")
    for k, v in result["agreement"].items():
        if k not in ("disagreements", "differing_pairs"):
            lines.append(f"{k}: {v}")
    for kind, where in result["agreement"].get("disagreements", {}).items():
        shown = ", ".join(map(str, where[:10])) + (" ..." if len(where) > 10 else "")
        lines.append(f"disagreements, {kind}: {len(where)}" + (f" ({shown})" if where else ""))
    pairs = result["agreement"].get("differing_pairs", [])
    if pairs:
        lines.append("differing trajectories (fast, baseline):")
    for p in pairs[:20]:
        diff = p["cost_difference_pct"]
        first = p.get("first_nlp")
        where = ""
        if first is not None and first["better"] == "same":
            where = "; the same first NLP: they part later in the loop"
        elif first is not None and first["better"] == "unknown":
            where = "; the first NLPs differ (their rollouts cannot be compared)"
        elif first is not None:
            jf, jb = first["objective"]
            where = f"; first NLP objective {jf:.6g}, {jb:.6g}: the {first['better']}'s is better"
        lines.append(
            f"  {p['trajectory']}: {p['category']}; status {p['status'][0]}, {p['status'][1]};"
            f" NLPs {p['n_nlp'][0]}, {p['n_nlp'][1]}; cost {p['cost'][0]:.6g}, {p['cost'][1]:.6g}"
            + (f" ({diff:+.3g} %)" if diff is not None else "")
            + where
        )
    if len(pairs) > 20:
        lines.append(f"  ... {len(pairs) - 20} more (--json has them all)")
    return "\n".join(lines)
