"""``make calibrate``: how often ``satmpc-bench check`` cries wolf, and what it catches.

The same code and config at 20 seeds (1500 samples each, the paper's experiment): each
run is checked against 5 other seeds' runs as references (100 checks); a false alarm is
a check that fails although nothing changed. Then three real changes at the reference
seed (``closed_loop.max_reuse: 2``, ``saturation.tol: 1e-2``, a horizon of 10), each
checked against the unchanged run at the same seed and at 4 other seeds. And the
coverage of the report's own 95 % intervals: how many of the 20 runs' intervals hold the
across-seed mean of each number. Writes results/calibration/check.json.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import apply_overrides, load_config
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.interface import api
from satmpc_bench.reporting.check import report_intervals, report_numbers
from satmpc_bench.reporting.report import build_report
from satmpc_bench.storage.runs import read_run

CHANGES: dict[str, dict[str, Any]] = {
    "max_reuse=2": {"closed_loop": {"max_reuse": 2}},
    "saturation.tol=1e-2": {"saturation": {"tol": 1e-2}},
    "horizon=10": {"horizon": 10},
}


def _merge(base: dict[str, Any], change: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in change.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) else value
    return out


def _run(exp: Experiment, out: Path) -> Path:
    if not (out / "manifest.json").is_file():
        run_experiment(exp, out, progress=False, force=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=1500)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--references", type=int, default=5)
    parser.add_argument("--runs", type=Path, default=Path("build/calibration"))
    parser.add_argument("--out", type=Path, default=Path("results/calibration/check.json"))
    args = parser.parse_args()
    t0 = time.perf_counter()
    base = load_config(Path("configs/paper.yaml"))
    seed0 = base.sampling.seed
    seeds = [seed0 + k for k in range(args.seeds)]
    runs = {}
    for s in seeds:
        exp = apply_overrides(base, samples=args.samples, seed=s)
        runs[s] = _run(exp, args.runs / f"seed-{s}")
    # False alarms: every run against `references` other seeds.
    alarms: list[dict[str, Any]] = []
    checks = 0
    for i, s in enumerate(seeds):
        for j in range(1, args.references + 1):
            ref = seeds[(i + j) % len(seeds)]
            outcome = api.check(runs[s], str(runs[ref]), fmt="json")
            doc = json.loads(outcome.text)
            checks += 1
            if outcome.code != 0:
                alarms.append({"run": s, "reference": ref,
                               "numbers": [r["number"] for r in doc["numbers"]
                                           if r["verdict"] == "regression"]})  # fmt: skip
    # Real changes at the reference seed, against the same seed and 4 others.
    caught: dict[str, Any] = {}
    for name, change in CHANGES.items():
        data = _merge(apply_overrides(base, samples=args.samples, seed=seed0).model_dump(), change)
        changed = _run(Experiment.model_validate(data), args.runs / f"change-{name}")
        rows = []
        for ref in seeds[:5]:
            outcome = api.check(changed, str(runs[ref]), fmt="json")
            doc = json.loads(outcome.text)
            moved = [r["number"] for r in doc["numbers"] if r["verdict"] == "regression"]
            rows.append({"reference_seed": ref, "mode": doc["mode"], "caught": outcome.code == 1,
                         "regressions": len(moved), "numbers": moved})  # fmt: skip
        caught[name] = rows
    # Coverage of the report's 95 % intervals across seeds.
    values: dict[str, list[float]] = {}
    intervals: dict[str, list[tuple[float, float]]] = {}
    for s in seeds:
        r = read_run(runs[s])
        rep = build_report(r.samples, r.trajectories, {"config": r.manifest["config"]})
        nums, cis = report_numbers(rep), report_intervals(rep)
        for key, ci in cis.items():
            v = nums.get(key)
            if v is not None:
                values.setdefault(key, []).append(v)
                intervals.setdefault(key, []).append(ci)
    coverage = {}
    for key, vs in values.items():
        if len(vs) < len(seeds):
            continue
        mean = float(np.mean(vs))
        held = sum(lo <= mean <= hi for lo, hi in intervals[key])
        coverage[key] = {"mean": mean, "held": held, "of": len(vs)}
    result = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "samples": args.samples,
        "seeds": seeds,
        "checks": checks,
        "false_alarms": len(alarms),
        "alarms": alarms,
        "changes": caught,
        "coverage": coverage,
        "coverage_total": {
            "held": sum(c["held"] for c in coverage.values()),
            "of": sum(c["of"] for c in coverage.values()),
        },
        "seconds": time.perf_counter() - t0,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"false alarms: {len(alarms)} of {checks} checks (alpha 0.01 per check)")
    for name, rows in caught.items():
        print(f"{name}: caught {sum(r['caught'] for r in rows)} of {len(rows)} "
              f"({', '.join(str(r['regressions']) for r in rows)} numbers moved)")  # fmt: skip
    tot = result["coverage_total"]
    print(f"report intervals: {tot['held']} of {tot['of']} hold the across-seed mean")
    worst = sorted(coverage.items(), key=lambda kv: kv[1]["held"])[:6]
    for key, c in worst:
        print(f"  {key}: {c['held']} of {c['of']}")
    print(f"wrote {args.out} ({result['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
