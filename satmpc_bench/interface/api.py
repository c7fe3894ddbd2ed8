"""The library functions behind each CLI command: glue between config, runner, results, report."""

from __future__ import annotations

import json
import shlex
import signal
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from satmpc_bench.config import packaged
from satmpc_bench.config.bases import with_bases
from satmpc_bench.config.reading import apply_overrides, parse_config, read_yaml
from satmpc_bench.config.sweeps import expand
from satmpc_bench.core.errors import ConfigError, UserError, WriteError
from satmpc_bench.execution.bench import bench as bench_config
from satmpc_bench.execution.bench import summary as bench_summary
from satmpc_bench.execution.runner import run_experiment
from satmpc_bench.execution.sweep import run_sweep
from satmpc_bench.interface.configs import (  # re-exported: the notebook API is this module
    problem_lines,
)
from satmpc_bench.reporting.render import render
from satmpc_bench.reporting.report import REPORT_COLUMNS, build_report
from satmpc_bench.reporting.sweep import render_sweep, sweep_rows
from satmpc_bench.storage.runs import (
    Run,
    has_steps,
    newest_run,
    read_run,
    recorded_config,
    write_json,
)
from satmpc_bench.storage.sweeps import is_sweep, read_sweep

DEFAULT_RESULTS = Path("results")


def bench(
    config: Path,
    *,
    samples: int | None = None,
    jobs: int | None = None,
    json_file: Path | None = None,
    keep: Path | None = None,
    repeats: int = 1,
    progress: bool = True,
) -> str:
    """Run ``config`` with its own settings and with the baseline (IPOPT for every NLP,
    cold starts, plain rejection sampling) on the same samples; the figures, the ratio and
    the agreement as text, and as JSON in ``json_file`` when given. ``repeats``: runs of
    the config's own setup, whose median wall counts (see ``compare_setups``)."""
    config = packaged.resolve(config)
    exp = apply_overrides(parse_config(read_yaml(config), config), samples=samples, jobs=jobs)
    if json_file is not None:  # refused before two runs are spent, not after
        try:
            json_file.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise UserError(f"{json_file}: cannot write: {err.strerror or err}") from None
    try:
        result = bench_config(exp, progress=progress, keep=keep, repeats=repeats)
    except ConfigError as err:  # found while preparing the run (terminal ingredients)
        raise err.within(config) from None
    text = bench_summary(result)
    if json_file is not None:
        write_json(json_file, result)
        text += f"\nwrote {json_file}"
    return text


def run(
    config: Path | None,
    *,
    out: Path | None = None,
    samples: int | None = None,
    seed: int | None = None,
    jobs: int | None = None,
    force: bool = False,
    resume: bool = False,
    progress: bool = True,
    backend: str | None = None,
    scheduler: str | None = None,
    yes: bool = False,
) -> Path:
    """Run an experiment into a new run directory (or finish one) and return its path.

    A config with a ``sweep:`` block runs every point (see :mod:`satmpc_bench.execution.sweep`).

    With ``resume`` the config is optional: the run directory recorded its resolved
    config (CLI overrides included), and that is what is finished. A config given anyway
    must agree with it, except for the execution settings (jobs, backend, scheduler).
    SIGTERM is handled like Ctrl-C: the chunks already written stay, and the caller gets
    :class:`InterruptedRunError` with the command that finishes the run.
    """
    if scheduler is not None and backend is None:
        backend = "dask"
    if force and resume:
        raise UserError("--force and --resume exclude each other")
    if resume and out is None:
        raise UserError("--resume needs --out DIR (the interrupted run)")
    source: Path
    overrides = {"samples": samples, "seed": seed, "jobs": jobs, "backend": backend,
                 "scheduler": scheduler}  # fmt: skip
    if config is not None:
        config = packaged.resolve(config)
        data, source = read_yaml(config), config
        if isinstance(data, dict) and "sweep" in data:
            sweep, points = expand(data, config, yes=yes, **overrides)
            out = out or _default_out(f"{config.stem}-sweep")
            with _interruptible(out, resume_command(out, config)):
                run_sweep(sweep, points, out, source=config, force=force, resume=resume,
                          yes=yes, progress=progress, command=sys.argv)  # fmt: skip
            return out
        base = parse_config(data, source)
    elif resume and out is not None:
        data, source = recorded_config(out)
        base = parse_config(data, source)
    else:
        raise UserError("run needs a CONFIG file (or --out DIR --resume to finish a run)")
    exp = apply_overrides(base, **overrides)
    out = out or _default_out(exp.name)
    try:
        with _interruptible(out, resume_command(out)):
            run_experiment(exp, out, force=force, resume=resume, progress=progress,
                           command=sys.argv)  # fmt: skip
    except ConfigError as err:  # found while preparing the run (terminal ingredients)
        raise err.within(source) from None
    return out


def _default_out(name: str) -> Path:
    """results/<name>-<UTC time>: a new directory for every run."""
    return DEFAULT_RESULTS / f"{name}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"


@contextmanager
def _interruptible(out: Path, command: str) -> Iterator[None]:
    """SIGTERM handled like Ctrl-C; either becomes InterruptedRunError naming ``command``."""
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    except KeyboardInterrupt:
        raise InterruptedRunError(out, command) from None
    except WriteError as err:  # a full disk: say how to finish once there is room
        raise WriteError(f"{err}; when it can be written again, finish with: {command}") from None
    finally:
        signal.signal(signal.SIGTERM, previous)


def resume_command(out: Path, config: Path | None = None) -> str:
    """The shell command that finishes (or retries the failed chunks of) the run in ``out``.

    A run needs only its directory; a sweep also needs its config (it holds the axes).
    """
    head = "satmpc-bench run " + (f"{shlex.quote(str(config))} " if config else "")
    return f"{head}--out {shlex.quote(str(out))} --resume"


class InterruptedRunError(Exception):
    """A run stopped by SIGINT or SIGTERM; its finished chunks are on disk."""

    def __init__(self, out: Path, command: str) -> None:
        super().__init__(
            f"interrupted: the finished chunks are saved in {out}; finish with: {command}"
        )


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_path(run_dir: Path | None) -> Path:
    """The run directory a command reads: the one given, else the newest under results/."""
    return run_dir if run_dir is not None else newest_run(DEFAULT_RESULTS)


def report(run_dir: Path | None = None, fmt: str = "text") -> str:
    """Render the report of a run or sweep directory (default: the newest run)."""
    path = run_path(run_dir)
    if is_sweep(path):
        return sweep_report(path, fmt)
    if fmt == "html":
        return _html_run(read_run(path))  # (its figures read the states too)
    return _render(read_run(path, columns=REPORT_COLUMNS), fmt)


def _pngs(make: Any) -> dict[str, bytes]:
    """Figures drawn into a temporary folder by ``make(folder)``, as PNG bytes by name."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        files = make(Path(tmp))
        return {f.stem: f.read_bytes() for f in files if f.suffix == ".png"}


def _html_run(r: Run) -> str:
    from satmpc_bench.reporting.html import run_page
    from satmpc_bench.reporting.model import Report
    from satmpc_bench.reporting.plots import run_figures
    from satmpc_bench.storage.figures import save_figures

    rep = build_report(r.samples, r.trajectories, _meta(r))
    try:
        figures = _pngs(lambda d: save_figures(run_figures(r), d))
    except UserError:  # e.g. no sample with ok trajectories: the page has no figures
        figures = {}
    return run_page(Report.from_json(rep), figures, r.manifest)


def _sweep_rows(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    manifest = read_sweep(path)
    points = []
    for p in manifest["points"]:
        r = read_run(path / "points" / p["slug"])
        meta = {"config": r.manifest["config"]}
        points.append((p["values"], build_report(r.samples, r.trajectories, meta)))
    return manifest, sweep_rows(points)


def sweep_report(path: Path, fmt: str = "text") -> str:
    """One tidy table: swept values x key numbers with 95 % intervals, point by point."""
    manifest, rows = _sweep_rows(path)
    if fmt == "html":
        from satmpc_bench.reporting.html import sweep_page
        from satmpc_bench.reporting.plots import sweep_figure
        from satmpc_bench.reporting.sweep import sweep_cells
        from satmpc_bench.storage.figures import save_figures

        header, body = sweep_cells(rows, list(manifest["axes"]))
        axes = list(manifest["axes"])
        figures = _pngs(lambda d: save_figures({"sweep": sweep_figure(rows, axes)}, d))
        return sweep_page(header, body, figures, manifest, f"satmpc-bench sweep: {path}")
    return render_sweep(rows, list(manifest["axes"]), fmt)


def _meta(r: Run) -> dict[str, Any]:
    return {
        "path": str(r.path),
        "config": r.manifest.get("config", {}),
        "wall_seconds": r.manifest.get("wall_seconds"),
        "git_commit": r.manifest.get("git_commit"),
        "versions": r.manifest.get("versions"),
    }


def _render(r: Run, fmt: str) -> str:
    return render(build_report(r.samples, r.trajectories, _meta(r)), fmt)


def compare(run_a: Path, run_b: Path, fmt: str = "text") -> str:
    """Run B minus run A for every compared number, paired when they share samples."""
    from satmpc_bench.reporting.compare import compare as compare_frames
    from satmpc_bench.reporting.compare import per_sample, render_compare

    runs = []
    for path in (run_a, run_b):
        if is_sweep(path):
            raise UserError(f"{path}: a sweep directory: compare two of its points/<slug> runs")
        runs.append(read_run(path))
    systems = [(r.manifest.get("config") or {}).get("system", {}).get("name") for r in runs]
    if systems[0] != systems[1]:
        raise UserError(
            f"compare: {run_a} is system {systems[0]!r}, {run_b} is {systems[1]!r}: "
            "numbers of different systems are not comparable"
        )
    frames = [per_sample(r.samples, r.trajectories) for r in runs]
    result = compare_frames(frames[0], frames[1])
    return render_compare(result, (str(run_a), str(run_b)), fmt)


@dataclass(frozen=True)
class CheckOutcome:
    """What ``check`` prints, the JUnit XML when asked for, and the exit code (0 / 1)."""

    text: str
    junit: str
    code: int


def check(
    run_dir: Path,
    against: str,
    *,
    rtol: float | None = None,
    alpha: float | None = None,
    tols: Mapping[str, float] | None = None,
    checks: Path | None = None,
    fmt: str = "text",
) -> CheckOutcome:
    """Check a run's table numbers against a reference run, a report JSON or the paper."""
    from satmpc_bench.reporting import check as ck

    settings = read_checks(checks) if checks is not None else {}
    rtol = rtol if rtol is not None else float(settings.get("rtol", ck.DEFAULT_RTOL))
    alpha = alpha if alpha is not None else float(settings.get("alpha", ck.DEFAULT_ALPHA))
    if not 0.0 < alpha < 1.0:
        raise UserError(f"--alpha: {alpha:g} is not between 0 and 1")
    if not rtol >= 0.0:
        raise UserError(f"--rtol: {rtol:g} is not a tolerance >= 0")
    tolerances = {**settings.get("tolerances", {}), **(tols or {})}
    run = _checked_run(run_dir)
    rep = build_report(run.samples, run.trajectories, _meta(run))
    numbers = ck.report_numbers(rep)
    for key, value in tolerances.items():
        where = (
            f"{checks}: tolerances" if checks is not None and key not in (tols or {}) else "--tol"
        )
        if ck.is_timing(key):
            raise UserError(f"{where}: {key}: timings are never checked (not a table number)")
        if key not in numbers:
            raise UserError(f"{where}: {key}: not a number of this run (see check's output)")
        if not value >= 0.0:
            raise UserError(f"{where}: {key}: {value:g} is not a tolerance >= 0")
    if against == "paper":
        if rep.get("paper") is None:
            raise UserError(f"{run_dir}: not the paper's system: --against paper does not apply")
        n = int(rep["distribution"]["n_feasible"])
        result = ck.against_paper(numbers, ck.report_intervals(rep), n, alpha, tolerances)
    else:
        ref_path = Path(against)
        same, ref_numbers, ref_rep = _reference(ref_path, run)
        if same:
            result = ck.exact(numbers, ref_numbers, rtol, tolerances)
        elif ref_rep is not None:
            result = ck.from_intervals(numbers, ck.report_intervals(rep), ref_numbers,
                                       ck.report_intervals(ref_rep), alpha, tolerances)  # fmt: skip
        else:
            ref_run = read_run(ref_path)
            a = ck.sample_sums(ref_run.samples, ref_run.trajectories)
            b = ck.sample_sums(run.samples, run.trajectories)
            if a.keys != b.keys:
                raise UserError(
                    f"check: {run_dir} has tables {list(b.keys)}, {ref_path} {list(a.keys)}: "
                    "not the same experiment's numbers"
                )
            result = ck.permutation(b, a, alpha, tolerances)
    if fmt == "json":
        text = json.dumps(ck.to_json(result), indent=2) + "\n"
    else:
        text = ck.render_text(result, markdown=fmt == "markdown")
    return CheckOutcome(text, ck.to_junit(result), 1 if result.failed else 0)


def write_text(path: Path, text: str) -> None:
    """A report file the user asked for (``--junit``), or a one-line reason it cannot be."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise UserError(f"{path}: cannot write: {err.strerror or err}") from None


def _checked_run(path: Path) -> Run:
    if is_sweep(path):
        raise UserError(f"{path}: a sweep directory: check one of its points/<slug> runs")
    return read_run(path)


def _resolved(config: Any) -> Any:
    """A recorded config as the current code resolves it (defaults filled in), less the
    execution settings: what decides whether two runs must give the same numbers."""
    from satmpc_bench.config.models import Experiment
    from satmpc_bench.storage.runs import results_config

    try:
        data = Experiment.model_validate(config).model_dump(mode="json")
    except Exception:  # an older or foreign config: compared as recorded
        data = config
    return results_config(data)


def _reference(path: Path, run: Run) -> tuple[bool, dict[str, float | None], dict[str, Any] | None]:
    """(same resolved config as the run, the reference's numbers, its report when the
    reference is a report JSON rather than a run directory)."""
    from satmpc_bench.reporting.check import report_numbers

    mine = _resolved(run.manifest.get("config"))
    system = ((run.manifest.get("config") or {}).get("system") or {}).get("name")
    if path.is_dir():
        ref = _checked_run(path)
        theirs = ref.manifest.get("config")
        other = (theirs or {}).get("system", {}).get("name")
        if other != system:
            raise UserError(
                f"check: {path} is system {other!r}, the run is {system!r}: "
                "numbers of different systems are not comparable"
            )
        if _resolved(theirs) != mine:  # statistical: the samples are what is compared
            return False, {}, None
        ref_rep = build_report(ref.samples, ref.trajectories, _meta(ref))
        return True, report_numbers(ref_rep), None
    if not path.is_file():
        raise UserError(f"--against: {path}: no such run directory or report file (or 'paper')")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"--against: {path}: not a report JSON: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("distribution"), dict):
        raise UserError(f"--against: {path}: not a report JSON (satmpc-bench report --format json)")
    theirs = (doc.get("run") or {}).get("config")
    return (theirs is not None and _resolved(theirs) == mine), report_numbers(doc), doc


def read_checks(path: Path) -> dict[str, Any]:
    """A checks file: ``tolerances: {number: value}``, optionally ``alpha`` and ``rtol``."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a checks file is a mapping (tolerances, alpha, rtol)")
    unknown = set(data) - {"tolerances", "alpha", "rtol"}
    if unknown:
        raise ConfigError(f"{path}: {sorted(unknown)[0]}: unknown key (tolerances, alpha, rtol)")
    for key in ("alpha", "rtol"):
        if key in data and not _is_number(data[key]):
            raise ConfigError(f"{path}: {key}: {data[key]!r} is not a number")
    tolerances = data.get("tolerances") or {}
    if not isinstance(tolerances, dict):
        raise ConfigError(f"{path}: tolerances: a mapping of number name to tolerance")
    for key, value in tolerances.items():
        if not _is_number(value):
            raise ConfigError(f"{path}: tolerances.{key}: {value!r} is not a number")
    return {**data, "tolerances": {str(k): float(v) for k, v in tolerances.items()}}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def plot(
    run_dir: Path | None, out: Path, sample: int | None = None, states: str | None = None
) -> list[Path]:
    """Write the paper's figures for a run directory (default: the newest).

    ``states`` is "x1,x3" (names or 1-based numbers): the pair Fig. 1 and 3 show.
    """
    from satmpc_bench.storage.figures import save_figures

    path = run_path(run_dir)
    if is_sweep(path):
        from satmpc_bench.reporting.plots import sweep_figure

        manifest, rows = _sweep_rows(path)
        return save_figures({"sweep": sweep_figure(rows, list(manifest["axes"]))}, out)
    from satmpc_bench.reporting.plots import run_figures

    pair = None if states is None else [s.strip() for s in states.split(",")]
    return save_figures(run_figures(read_run(path), sample, pair), out)


def plot_note(run_dir: Path | None) -> str | None:
    """What ``plot`` could not draw for this run directory, and how to get it."""
    path = run_path(run_dir)
    if is_sweep(path) or has_steps(path):
        return None
    return (
        f"note: {path} keeps no per-step table (steps.parquet), so Fig. 2 and 3 are not "
        "drawn; run the study again to get it (the library systems' runs: make systems)"
    )


def finished(run_dir: Path) -> str:
    """What ``run`` prints at the end: the report, then what was done and where it is."""
    if is_sweep(run_dir):
        return sweep_report(run_dir) + (
            f"sweep: {run_dir} (each point is a run under {run_dir}/points; "
            f"report: satmpc-bench report {run_dir})"
        )
    r = read_run(run_dir, columns=REPORT_COLUMNS)  # (the summary's columns are in it)
    return _render(r, "text") + _summary(r)


def _summary(r: Run) -> str:
    run_dir = r.path
    s, t = r.samples, r.trajectories
    sample_st = ", ".join(f"{k} {v}" for k, v in s["status"].value_counts().sort_index().items())
    traj_st = ", ".join(f"{k} {v}" for k, v in t["status"].value_counts().sort_index().items())
    wall = r.manifest.get("wall_seconds")
    wall_s = f"{wall:.1f} s" if isinstance(wall, int | float) else "?"
    failed = int((s["status"] == "worker_failed").sum())
    more = ""
    if failed:
        more += f"\n{failed} samples lost with their workers; retry them with: "
        more += resume_command(run_dir)
    solvers = r.manifest.get("solvers") or {}
    if solvers:
        more += "\nsolvers: " + ", ".join(
            f"{kind.replace('_', ' ')} {' / '.join(names)}" for kind, names in solvers.items()
        )
    more += "".join("\n" + line for line in problem_lines(r.manifest.get("problem") or {}))
    return (
        f"{len(s)} samples ({sample_st}) from {int(s['n_draws'].sum())} draws; "
        f"{len(t)} trajectories ({traj_st}); wall {wall_s}\n"
        f"results: {run_dir} (report: satmpc-bench report {run_dir}; "
        f"figures: satmpc-bench plot {run_dir} --out {run_dir}/figures){more}"
    )


# ---------------------------------------------------------------- for notebooks


@dataclass(frozen=True)
class RunResult(Run):
    """A finished run directory, opened: its tables as DataFrames, its report, figures."""

    def report(self) -> dict[str, Any]:
        """The report as a dict: the JSON format (a contract), numbers and intervals."""
        data: dict[str, Any] = json.loads(report(self.path, "json"))
        return data

    def tables(self) -> dict[str, pd.DataFrame]:
        """Each report table as a DataFrame: rows are its numbers, ``*_ci`` as two columns."""
        rep = self.report()
        parts = {"distribution": rep["distribution"], "overall": rep["overall"], **rep["tables"]}
        return {name: _frame(values) for name, values in parts.items()}

    def figures(
        self, out: Path | str, states: str | None = None, sample: int | None = None
    ) -> list[Path]:
        """Write Fig. 1-3 (PNG and PDF) into ``out``; ``states`` e.g. "x1,x3"."""
        return plot(self.path, Path(out), sample, states)


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep directory, opened: its points as runs, its tidy table, its figure."""

    path: Path
    manifest: dict[str, Any]

    def points(self) -> dict[str, RunResult]:
        """Every point by its slug, as an opened run."""
        return {
            p["slug"]: _open_run(self.path / "points" / p["slug"]) for p in self.manifest["points"]
        }

    def table(self) -> pd.DataFrame:
        """One row per point: swept values, key numbers, their intervals (lo/hi columns)."""
        _, rows = _sweep_rows(self.path)
        return pd.DataFrame([_flat(r) for r in rows])

    def figures(self, out: Path | str) -> list[Path]:
        """Saving and cost change against the swept parameter (PNG and PDF)."""
        return plot(self.path, Path(out))


def _flat(values: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in values.items():
        if k.endswith("_ci"):
            lo, hi = v if v is not None else (None, None)
            out[f"{k[:-3]}_lo"], out[f"{k[:-3]}_hi"] = lo, hi
        elif not isinstance(v, dict):
            out[k] = v
    return out


def _frame(values: dict[str, Any]) -> pd.DataFrame:
    flat = _flat(values)
    return pd.DataFrame({"value": pd.Series(flat, dtype=object)})


def _open_run(path: Path) -> RunResult:
    r = read_run(path)
    return RunResult(r.path, r.manifest, r.samples, r.trajectories)  # steps() from Run


def open_results(path: Path | str) -> RunResult | SweepResult:
    """Open a run or sweep directory (same errors as ``satmpc-bench report``)."""
    p = Path(path)
    if is_sweep(p):
        return SweepResult(p, read_sweep(p))
    return _open_run(p)


def read_config(config: str | Path) -> dict[str, Any]:
    """A config file (or a packaged config's name) as the dict it stands for, its
    ``base`` merged in: the data to change in a notebook before :func:`run_study`."""
    path = packaged.resolve(Path(config))
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping of settings")
    return data


def run_study(
    config: Path | str | Mapping[str, Any],
    out: Path | str | None = None,
    *,
    samples: int | None = None,
    seed: int | None = None,
    jobs: int | None = None,
    force: bool = False,
    progress: bool = False,
) -> RunResult | SweepResult:
    """Run a config (a YAML path, or the same data as a dict) or a sweep, and open it.

    The same validation and errors as the CLI (:class:`~satmpc_bench.core.errors.UserError`
    with a one-line message); a dict is reported as ``<dict>`` in errors.
    """
    if not isinstance(config, Mapping):
        path = run(Path(config), out=None if out is None else Path(out), samples=samples,
                   seed=seed, jobs=jobs, force=force, progress=progress)  # fmt: skip
        return open_results(path)
    source = Path("<dict>")
    # A base a dict names is a packaged config or a path from the working folder.
    data = with_bases(dict(config), source, read_yaml)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    target = (
        Path(out) if out is not None else DEFAULT_RESULTS / f"{data.get('name', 'run')}-{stamp}"
    )
    if "sweep" in data:
        sweep, points = expand(data, source, samples=samples, seed=seed, jobs=jobs)
        run_sweep(sweep, points, target, source=source, force=force, progress=progress)
    else:
        exp = apply_overrides(parse_config(data, source), samples=samples, seed=seed, jobs=jobs)
        try:
            run_experiment(exp, target, force=force, progress=progress)
        except ConfigError as err:
            raise err.within(source) from None
    return open_results(target)
