"""A short study of every library system on sanitized native code (tests/native/sanitize.sh).

Each system runs 6 samples in this process (a worker's crash would become a
``worker_failed`` row, here it is the run's), with what a short run compiles: every
hand-written C program, and CasADi's generated solvers below the large-source limit
(the 4-state systems' large ones, CasADi's own code, are left to the library solver). Exit 1
where a sample's worker failed (a sanitizer stops the process at its first report;
the reports themselves are checked by the script).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import load_config
from satmpc_bench.execution.runner import run_experiment
from tests.helpers import CONFIGS

SAMPLES = 6


def study(path: Path) -> Experiment:
    """The system's packaged study, shortened, in process."""
    data = load_config(path).model_dump()
    data["sampling"]["n_samples"] = SAMPLES
    data["parallel"]["jobs"] = 1
    return Experiment.model_validate(data)


def main(out: Path) -> int:
    bad = 0
    for path in sorted((CONFIGS / "systems").glob("*.yaml")):
        run = out / path.stem
        run_experiment(study(path), run, force=True, progress=False)
        samples = pd.read_parquet(run / "samples.parquet")
        broken = samples[samples["status"] == "worker_failed"]
        counts = dict(samples["status"].value_counts())
        print(f"{path.stem}: {len(samples)} samples, statuses {counts}", flush=True)
        if len(broken):
            print(f"{path.stem}: broken rows {broken['sample_id'].tolist()}", file=sys.stderr)
            bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
