"""Regenerate tests/data/smoke-report.json from a fresh smoke run (``make golden``), or
(``--configs``) tests/data/packaged-configs.json, what every packaged config resolves to.

Only do this when a change is *meant* to move the smoke numbers or a packaged config;
say why in the commit.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from satmpc_bench.config.reading import load_config, read_yaml
from satmpc_bench.config.sweeps import expand
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.reporting.report import build_report
from satmpc_bench.storage.runs import read_run

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "smoke-report.json"
CONFIGS_GOLDEN = ROOT / "tests" / "data" / "packaged-configs.json"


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


def packaged_resolutions() -> dict[str, object]:
    """Every packaged config, by name, as the validated config it resolves to (a sweep: its
    block and every point's config)."""
    root = ROOT / "satmpc_bench" / "configs"
    out: dict[str, object] = {}
    for path in sorted(root.rglob("*.yaml")):
        name = path.relative_to(root).as_posix().removesuffix(".yaml")
        data = read_yaml(path)
        if isinstance(data, dict) and "sweep" in data:
            sweep, points = expand(data, path)
            out[name] = {
                "sweep": sweep.model_dump(mode="json"),
                "points": {p.slug: p.exp.model_dump(mode="json") for p in points},
            }
        else:
            out[name] = load_config(path).model_dump(mode="json")
    # Through JSON: the file's form (tuples as lists), as the test reads it back.
    resolved: dict[str, object] = json.loads(json.dumps(out))
    return resolved


def main() -> None:
    if "--configs" in sys.argv[1:]:
        text = json.dumps(packaged_resolutions(), indent=1, sort_keys=True) + "\n"
        CONFIGS_GOLDEN.write_text(text)
        print(f"wrote {CONFIGS_GOLDEN}")
        return
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "smoke"
        run_experiment(load_config(ROOT / "configs" / "smoke.yaml"), out, progress=False)
        GOLDEN.write_text(json.dumps(smoke_numbers(out), indent=2, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
