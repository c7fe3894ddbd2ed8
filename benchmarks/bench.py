"""``make bench``: the fast setup against the IPOPT baseline, same samples, same process tree.

Both setups run the same experiment (configs/paper.yaml vs configs/paper-baseline.yaml,
``--samples`` of them), one after the other in this process tree, and the figures are
ratios measured in the same run (the machines are noisy); also the horizons, memory and
Dask benches. Any other config: ``satmpc-bench bench CONFIG`` (``make bench SYSTEM=NAME``).
Writes results/bench/*.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.problem import resolve_terminal
from satmpc_bench.config.reading import apply_overrides, load_config
from satmpc_bench.execution.bench import (
    compare_setups,
    run_figures,
    summary,
    warm_up_config,
)
from satmpc_bench.execution.memory import PeakMemory
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.execution.worker import Worker


def _horizons(args: argparse.Namespace) -> dict[str, Any]:
    """The fast setup at several horizons, on the paper's system or a library system
    (``--system``): how the cost of a closed-loop solve grows with N."""
    rows: dict[str, Any] = {}
    file = f"systems/{args.system}.yaml" if args.system else "paper.yaml"
    base = load_config(args.configs / file)
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.horizons:
            data = apply_overrides(base, samples=args.samples, jobs=args.jobs).model_dump()
            exp = Experiment.model_validate({**data, "horizon": n, "name": f"{base.name}-N{n}"})
            out = Path(tmp) / f"N{n}"
            # Compile this horizon's solvers first (once per machine, cached; the large
            # ones too, as the bench's warm-up does): the study's time below is a run on a
            # machine that has them, the compile time its own row.
            t0 = time.perf_counter()
            Worker(resolve_terminal(warm_up_config(exp))[0])
            compile_seconds = time.perf_counter() - t0
            with PeakMemory() as mem:
                t0 = time.perf_counter()
                manifest = run_experiment(exp, out, progress=True)
                wall = time.perf_counter() - t0
            rows[str(n)] = {
                **run_figures(out, wall, mem.peak),
                "lattice_seconds": manifest["phases"].get("grid_seconds"),
                "build_and_compile_seconds": compile_seconds,
            }
    return rows


def _memory(args: argparse.Namespace) -> dict[str, Any]:
    """Peak memory (PSS) of a run and of its report at each size: flat, not growing.

    The run's figure is this process and its workers; the report's is a separate
    ``satmpc-bench report`` process, as a user would run it.
    """
    rows: dict[str, Any] = {}
    base = load_config(args.configs / "paper.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.memory:
            exp = apply_overrides(base, samples=n, jobs=args.jobs)
            out = Path(tmp) / f"S{n}"
            with PeakMemory() as run_mem:
                t0 = time.perf_counter()
                run_experiment(exp, out, progress=True)
                run_wall = time.perf_counter() - t0
            # The report as a user runs it: its own process (this one still has the
            # run's idle workers around it), measured from start to exit.
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "satmpc_bench", "report", str(out), "--format", "json"]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
            with PeakMemory(interval=0.05, root=proc.pid) as report_mem:
                if proc.wait() != 0:
                    raise RuntimeError(f"report of {out} failed")
            report_wall = time.perf_counter() - t0
            rows[str(n)] = {
                "run_wall_seconds": run_wall,
                "run_peak_memory_mb": run_mem.peak / 2**20,
                "report_seconds": report_wall,
                "report_peak_memory_mb": report_mem.peak / 2**20,
            }
            print(f"{n} samples: {rows[str(n)]}")
    return rows


def _timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def _first_run(args: argparse.Namespace) -> dict[str, Any]:
    """A new user's first minutes, at the command line as they meet them: --help,
    --version and validate; then ``run`` of ``args.samples`` samples on an empty compile
    cache (a temporary SATMPC_BENCH_CACHE: nothing compiled, no terminal set remembered)
    and ``args.repeats`` times again with the cache that run left (the median counts)."""
    import os
    import statistics

    exe = str(Path(sys.executable).with_name("satmpc-bench"))
    config = str(args.first_run)
    with tempfile.TemporaryDirectory(prefix="satmpc-first-run-") as tmp:
        env = {**os.environ, "SATMPC_BENCH_CACHE": str(Path(tmp) / "cache")}
        run = [exe, "run", config, "--samples", str(args.samples), "--jobs", str(args.jobs),
               "--out", str(Path(tmp) / "run"), "--force", "--quiet"]  # fmt: skip
        out: dict[str, Any] = {
            "help_seconds": _timed([exe, "--help"], env),
            "version_seconds": _timed([exe, "--version"], env),
            "cold_seconds": _timed(run, env),  # compiles and remembers what the run needs
            "validate_seconds": _timed([exe, "validate", config], env),
        }
        warm = [_timed(run, env) for _ in range(args.repeats)]
    out["warm_seconds"] = statistics.median(warm)
    out["warm_seconds_runs"] = warm
    out["cold_over_warm"] = out["cold_seconds"] / out["warm_seconds"]
    return out


def _write(args: argparse.Namespace, kind: str, out: dict[str, Any]) -> Path:
    args.out.mkdir(parents=True, exist_ok=True)
    size = max(args.memory) if kind == "memory" else args.samples
    # One file per kind and size, replaced by the next run (its date is inside): the
    # docs cite these; history lives in git.
    path = Path(args.out) / f"{kind}-{size}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    return path


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=300, help="samples per setup (5000: full)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--configs", type=Path, default=Path("configs"))
    ap.add_argument("--out", type=Path, default=Path("results/bench"))
    ap.add_argument(
        "--dask", action="store_true", help="compare loky with a 2-worker Dask LocalCluster"
    )
    ap.add_argument(
        "--horizons", type=_ints, help="e.g. 6,12,24,48: the fast setup at each horizon N"
    )
    ap.add_argument("--memory", type=_ints, help="e.g. 20000,100000: peak memory of run and report")
    ap.add_argument("--system", help="--horizons on this library system (configs/systems/)")
    ap.add_argument(
        "--first-run", type=Path, help="a config: a new model's first runs (empty cache, then warm)"
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="runs of the first setup, one before the second and the rest after (median)",
    )
    args = ap.parse_args(argv)
    if args.first_run:
        row = _first_run(args)
        kind = f"first-run-{args.first_run.stem}"
        when = {"date": datetime.now(UTC).isoformat(timespec="seconds")}
        path = _write(args, kind, {"config": str(args.first_run), "samples": args.samples,
                                   "jobs": args.jobs, **when, **row})  # fmt: skip
        print(json.dumps({k: v for k, v in row.items() if k != "warm_seconds_runs"}, indent=1))
        print(f"wrote {path}")
        return
    if args.horizons or args.memory:
        kind = "horizons" if args.horizons else "memory"
        if args.horizons and args.system:
            kind = f"horizons-{args.system}"
        rows = _horizons(args) if args.horizons else _memory(args)
        extra = {"samples": args.memory or args.samples, "jobs": args.jobs}
        when = {"date": datetime.now(UTC).isoformat(timespec="seconds")}
        path = _write(args, kind, {**extra, **when, kind: rows})
        for key, row in rows.items():
            print(key, json.dumps({k: round(v, 4) for k, v in row.items()}))
        print(f"wrote {path}")
        return
    # (name, config file, backend): the fast setup against the baseline, or the fast
    # setup on loky against the same on Dask.
    if args.dask:
        setups = [("loky", "paper.yaml", "loky"), ("dask", "paper.yaml", "dask")]
    else:
        setups = [("fast", "paper.yaml", "loky"), ("baseline", "paper-baseline.yaml", "loky")]
    exps = [
        (
            name,
            apply_overrides(
                load_config(args.configs / file),
                samples=args.samples,
                jobs=args.jobs,
                backend=backend,
            ),
        )
        for name, file, backend in setups
    ]
    out = compare_setups(exps, repeats=args.repeats)
    kind = "dask" if args.dask else "bench"
    path = _write(args, kind, out)
    print(summary(out))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
