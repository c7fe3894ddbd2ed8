"""``make bench``: the fast setup against the IPOPT baseline, same samples, same process tree.

Both setups run the same experiment (configs/paper.yaml vs configs/paper-baseline.yaml,
``--samples`` of them; with ``--system NAME`` configs/systems/NAME.yaml against the same
config with IPOPT for every NLP, cold starts and plain rejection sampling), one after
the other in this process tree, and the figures are ratios measured in the same run
(the machines are noisy). Writes results/bench/*.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from satmpc_bench.config.models import Experiment, apply_overrides, load_config
from satmpc_bench.config.problem import resolve_terminal
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.execution.worker import Worker
from satmpc_bench.reporting.report import build_report
from satmpc_bench.storage.runs import read_run


def _pss_bytes(pid: int) -> int:
    # Proportional set size: shared library pages split among the processes using them,
    # so a tree of processes that all import casadi is not counted several times over.
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Pss:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _tree_pss_bytes(root: int) -> int:
    """Memory (PSS) of a process and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    total, stack = 0, [root]
    while stack:
        pid = stack.pop()
        total += _pss_bytes(pid)
        stack.extend(children.get(pid, []))
    return total


class PeakMemory:
    """Polls the memory (PSS) of this process tree in a thread; ``peak`` in bytes."""

    def __init__(self, interval: float = 0.1, root: int | None = None) -> None:
        self.peak = 0
        self.root = os.getpid() if root is None else root
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, args=(interval,), daemon=True)

    def _poll(self, interval: float) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, _tree_pss_bytes(self.root))
            self._stop.wait(interval)

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _figures(run_dir: Path, wall: float, peak: int) -> dict[str, Any]:
    r = read_run(run_dir)
    s, t = r.samples, r.trajectories
    solved = t[~t["copied"]]
    n_solves = int(solved["n_nlp"].sum()) + int(s["n_draws"].sum())
    per_traj = solved["solve_seconds"] / solved["n_nlp"].where(solved["n_nlp"] > 0)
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
        "fallbacks": int(solved["n_fallback"].sum()),
    }


def agreement_of(fast: Path, base: Path) -> dict[str, Any]:
    a, b = read_run(fast), read_run(base)
    sa, sb = a.samples.set_index("sample_id"), b.samples.set_index("sample_id")
    same_x0 = bool(all(np.array_equal(x, y) for x, y in zip(sa["x0"], sb["x0"], strict=True)))
    # A sample's draws were decided alike exactly when it took as many draws to the same x0.
    same_draws = [
        bool(np.array_equal(x, y)) and da == db
        for x, y, da, db in zip(sa["x0"], sb["x0"], sa["n_draws"], sb["n_draws"], strict=True)
    ]
    same_class = float(((sa["bound"] == sb["bound"]) & (sa["sat_run"] == sb["sat_run"])).mean())
    keys = ["sample_id", "controller", "scenario"]
    m = pd.merge(a.trajectories, b.trajectories, on=keys, suffixes=("_f", "_b"), how="outer")
    cost_ok = np.isclose(m["cost_f"], m["cost_b"], rtol=1e-6, atol=1e-12)
    same = (m["status_f"] == m["status_b"]) & (m["n_nlp_f"] == m["n_nlp_b"]) & cost_ok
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
    return {
        "same_samples": same_x0,
        "samples_with_all_decisions_agreeing_share": float(np.mean(same_draws)),
        "draws": [int(sa["n_draws"].sum()), int(sb["n_draws"].sum())],
        "same_class_share": same_class,
        "trajectories_agreeing_share": float(same.mean()),
        "trajectories_compared": len(m),
        "max_table_difference_pp": pp,
    }


def baseline_of(exp: Experiment) -> Experiment:
    """The same experiment with IPOPT for every NLP, cold starts, plain rejection sampling."""
    data = exp.model_dump(mode="json")
    data["solver"] = {
        **data["solver"],
        "feasibility": {**data["solver"]["feasibility"], "method": "ipopt", "grid": 0},
        "first": "ipopt",
        "closed_loop": "ipopt",
        "warm_start": False,
    }
    return Experiment.model_validate(data)


def _horizons(args: argparse.Namespace) -> dict[str, Any]:
    """The fast setup on the paper's system at several horizons: how the cost grows."""
    rows: dict[str, Any] = {}
    base = load_config(args.configs / "paper.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.horizons:
            data = apply_overrides(base, samples=args.samples, jobs=args.jobs).model_dump()
            exp = Experiment.model_validate({**data, "horizon": n, "name": f"paper-N{n}"})
            out = Path(tmp) / f"N{n}"
            # Compile this horizon's solvers first (once per machine, cached): the study's
            # time below is a run on a machine that has them, the compile time its own row.
            t0 = time.perf_counter()
            Worker(resolve_terminal(exp)[0])
            compile_seconds = time.perf_counter() - t0
            with PeakMemory() as mem:
                t0 = time.perf_counter()
                manifest = run_experiment(exp, out, progress=True)
                wall = time.perf_counter() - t0
            rows[str(n)] = {
                **_figures(out, wall, mem.peak),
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
    ap.add_argument("--system", help="a library system: configs/systems/SYSTEM.yaml")
    ap.add_argument(
        "--horizons", type=_ints, help="e.g. 6,12,24,48: the fast setup at each horizon N"
    )
    ap.add_argument("--memory", type=_ints, help="e.g. 20000,100000: peak memory of run and report")
    args = ap.parse_args(argv)
    if args.horizons or args.memory:
        kind = "horizons" if args.horizons else "memory"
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
    elif args.system:
        file = f"systems/{args.system}.yaml"
        setups = [("fast", file, "loky"), ("baseline", f"{file}#baseline", "loky")]
    else:
        setups = [("fast", "paper.yaml", "loky"), ("baseline", "paper-baseline.yaml", "loky")]
    a_name, b_name = setups[0][0], setups[1][0]
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        dirs = {}
        for name, file, backend in setups:
            name_of, _, variant = file.partition("#")
            base = load_config(args.configs / name_of)
            exp = apply_overrides(
                baseline_of(base) if variant == "baseline" else base,
                samples=args.samples,
                jobs=args.jobs,
                backend=backend,
            )
            dirs[name] = Path(tmp) / name
            with PeakMemory() as mem:
                t0 = time.perf_counter()
                run_experiment(exp, dirs[name], progress=True)
                wall = time.perf_counter() - t0
            figures[name] = _figures(dirs[name], wall, mem.peak)
        agreement = agreement_of(dirs[a_name], dirs[b_name])
    out = {
        "samples": args.samples,
        "jobs": args.jobs,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "setups": figures,
        "speedup": figures[b_name]["wall_seconds"] / figures[a_name]["wall_seconds"],
        "agreement": agreement,
    }
    kind = "dask" if args.dask else f"bench-{args.system}" if args.system else "bench"
    path = _write(args, kind, out)
    print(f"{'':32s}{a_name:>14s}{b_name:>14s}")
    for c in figures[a_name]:
        print(f"{c:32s}{figures[a_name][c]:14.3f}{figures[b_name][c]:14.3f}")
    print(f"ratio ({b_name} wall / {a_name} wall): {out['speedup']:.2f}x")
    for k, v in agreement.items():
        print(f"{k}: {v}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
