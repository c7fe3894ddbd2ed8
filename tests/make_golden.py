"""Regenerate tests/data/smoke-report.json from a fresh smoke run (``make golden``).

Only do this when a change is *meant* to move the smoke numbers; say why in the commit.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from satmpc_bench.config.models import load_config
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.reporting.report import build_report
from satmpc_bench.storage.runs import read_run

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "smoke-report.json"


def smoke_numbers(run_dir: Path) -> dict[str, object]:
    """The guarded part of the report: everything but run metadata and the paper."""
    r = read_run(run_dir)
    rep = build_report(r.samples, r.trajectories)
    out = {k: rep[k] for k in ("distribution", "tables", "overall", "statuses")}
    # Wall-clock timings differ from run to run: not part of the guarded numbers.
    out["tables"] = {
        key: {f: v for f, v in t.items() if not f.startswith("time_")}
        for key, t in rep["tables"].items()
    }
    out["overall"] = {f: v for f, v in rep["overall"].items() if not f.startswith("time_")}
    return out


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "smoke"
        run_experiment(load_config(ROOT / "configs" / "smoke.yaml"), out, progress=False)
        GOLDEN.write_text(json.dumps(smoke_numbers(out), indent=2, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
