"""Per-solve bench of the closed-loop solvers: ``python -m benchmarks.solves``.

For each system (and horizon), closed loops from seeded random states of the sampling
box, warm-started as the tool warm-starts them (the previous plan and multipliers
shifted): at every step the multiple-shooting SQP (compiled C where it compiles, else
CasADi's library) and the stage-wise Riccati SQP solve the same NLP from the same
start, timed one after the other; the loop follows the multiple-shooting answer. Prints
the median and mean time per solve of each, how often each converged, and the largest
difference of their answers where both did. Measures solvers, not the study (``make
bench`` does that).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.config.reading import load_config
from satmpc_bench.core.problem import Problem, cold_guess
from satmpc_bench.native.cache import large_sources
from satmpc_bench.solvers.buffered import BufferedSqp
from satmpc_bench.solvers.riccati import build as build_riccati

CONFIGS = Path(__file__).resolve().parents[1] / "satmpc_bench" / "configs"


def _problem(system: str, horizon: int | None) -> Problem:
    path = CONFIGS / ("paper.yaml" if system == "paper" else f"systems/{system}.yaml")
    exp = resolve_terminal(load_config(path))[0]
    if horizon is not None:
        exp = exp.model_copy(update={"horizon": horizon})
    return problem_of(exp)


def measure(system: str, horizon: int | None, loops: int, steps: int) -> dict[str, Any]:
    """The figures of one system and horizon (see the module docstring)."""
    problem = _problem(system, horizon)
    with large_sources(True):
        ms = BufferedSqp(problem, "ocp_sqp", compiled=True, hessian_approximation="exact",
                         tol_pr=1e-10, tol_du=1e-10, max_iter=50, min_step_size=1e-20)  # fmt: skip
    rq = build_riccati(problem, ms, 1e-10, 50)
    if rq is None:
        raise SystemExit(f"{system}: the Riccati solver could not be built")
    rng = np.random.default_rng(0)
    lo, hi, layout = problem.box_min, problem.box_max, problem.layout
    t_ms: list[float] = []
    t_rq: list[float] = []
    ok_ms = ok_rq = 0
    diff = 0.0
    for _ in range(loops):
        x = lo + (hi - lo) * rng.random(problem.n)
        w, ok, *_ = ms(cold_guess(problem, x), x)
        if not ok:
            continue
        lw, lg = ms.lam_w.copy(), ms.lam_g.copy()
        for _ in range(steps):
            x = problem.step(x, w[: problem.m])
            w0 = layout.shift(w, problem.step)
            lw0, lg0 = layout.shift_duals(lw, lg)
            t0 = time.perf_counter()
            w_m, good_m, *_ = ms(w0, x, lw0, lg0)
            t1 = time.perf_counter()
            w_r, good_r, *_ = rq(w0, x, lw0, lg0)
            t2 = time.perf_counter()
            t_ms.append(t1 - t0)
            t_rq.append(t2 - t1)
            ok_ms += int(good_m)
            ok_rq += int(good_r)
            if good_m and good_r:
                diff = max(diff, float(np.abs(w_m - w_r).max()))
            if not good_m:
                break
            w, lw, lg = w_m, ms.lam_w.copy(), ms.lam_g.copy()
    n = len(t_ms)
    return {
        "system": system,
        "horizon": problem.horizon,
        "solves": n,
        "multiple_shooting": "compiled C" if ms.compiled else "CasADi library",
        "median_ms_multiple_shooting": 1e3 * float(np.median(t_ms)),
        "median_ms_riccati": 1e3 * float(np.median(t_rq)),
        "mean_ms_multiple_shooting": 1e3 * float(np.mean(t_ms)),
        "mean_ms_riccati": 1e3 * float(np.mean(t_rq)),
        "converged_multiple_shooting": ok_ms,
        "converged_riccati": ok_rq,
        "max_w_difference": diff,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", default="paper,quadruple_tank,van_de_vusse,cart_pendulum")
    parser.add_argument("--horizons", default="", help="e.g. 12,48 (default: each config's)")
    parser.add_argument("--loops", type=int, default=30)
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    horizons: list[int | None] = [int(h) for h in args.horizons.split(",") if h] or [None]
    rows = []
    for system in args.systems.split(","):
        for horizon in horizons:
            row = measure(system, horizon, args.loops, args.steps)
            rows.append(row)
            print(
                f"{system:16s} N={row['horizon']:3d} solves {row['solves']:4d}  "
                f"median {row['median_ms_riccati']:.3f} ms (Riccati) against "
                f"{row['median_ms_multiple_shooting']:.3f} ms ({row['multiple_shooting']}), "
                f"mean {row['mean_ms_riccati']:.3f} / {row['mean_ms_multiple_shooting']:.3f}; "
                f"converged {row['converged_riccati']} / {row['converged_multiple_shooting']}; "
                f"max |w difference| {row['max_w_difference']:.1e}",
                flush=True,
            )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
