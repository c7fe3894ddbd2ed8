"""Command-line interface: parse, call one library function, map user errors to exit 2."""

from __future__ import annotations

import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer.core import TyperGroup

from satmpc_bench import __version__
from satmpc_bench.core.errors import UserError
from satmpc_bench.reporting.formats import FORMATS

if TYPE_CHECKING:
    from satmpc_bench.interface import api
else:

    class _Library:
        """The library behind the commands, imported when a command runs: ``--help``,
        ``--version`` and a mistyped option answer without loading CasADi, pandas and
        the solvers (most of a second)."""

        def __getattr__(self, name: str) -> Any:
            from satmpc_bench.interface import api as module

            return getattr(module, name)

    api = _Library()

# Click's base class of usage errors, wherever this Typer takes Click from (newer ones
# carry their own copy of it).
_CLICK_ERROR: type[Any] = next(
    c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"
)


class _Group(TyperGroup):
    """The command group with the one error format for every mistake on the command line.

    Click reports a bad option value (``--samples abc``) in a usage block of three lines;
    this tool's users get every error as one ``error:`` line and exit code 2, whether the
    command line or the config is wrong.
    """

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        try:
            code = super().main(
                args=args, prog_name=prog_name, complete_var=complete_var,
                standalone_mode=False, windows_expand_args=windows_expand_args, **extra,
            )  # fmt: skip
        except _CLICK_ERROR as err:
            if type(err).__name__ == "NoArgsIsHelpError":  # the bare command: its help
                typer.echo(err.format_message())
            else:
                ctx = getattr(err, "ctx", None)
                where = f"{ctx.command_path}: " if ctx is not None else ""
                typer.echo(f"error: {where}{one_line(err.format_message())}", err=True)
            code = err.exit_code
        except typer.Abort:
            typer.echo("aborted", err=True)
            code = 1
        if not standalone_mode:
            return code
        sys.exit(code if isinstance(code, int) else 0)


app = typer.Typer(
    name="satmpc-bench",
    help="Reproducible Monte-Carlo benchmark of saturation-reuse NMPC.",
    cls=_Group,
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: paragraphs wrap at words, no boxes or colour
)


def one_line(text: str) -> str:
    """``text`` as one printable line: a config key or a value may hold a line break or a
    control character (str.splitlines breaks at \x1c-\x1e too), which is shown escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _fail(err: UserError) -> typer.Exit:
    for line in err.lines or (str(err),):
        typer.echo(f"error: {one_line(line)}", err=True)
    return typer.Exit(code=2)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"satmpc-bench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """Reproducible Monte-Carlo benchmark of saturation-reuse NMPC."""


@app.command()
def run(
    config: Annotated[
        Path | None,
        typer.Argument(
            help="Experiment YAML, or a packaged config's name (paper, smoke, systems/cstr, ...);"
            " not needed to --resume."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default: results/<name>-<time>).")
    ] = None,
    samples: Annotated[int | None, typer.Option(help="Override sampling.n_samples.")] = None,
    seed: Annotated[int | None, typer.Option(help="Override sampling.seed.")] = None,
    jobs: Annotated[
        int | None, typer.Option(help="Override parallel.jobs (-1: all cores).")
    ] = None,
    backend: Annotated[
        str | None, typer.Option(help="Override parallel.backend: loky or dask.")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(help="Dask scheduler address, e.g. tcp://127.0.0.1:8786 (implies dask)."),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing run directory.")
    ] = False,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume", help="Finish an interrupted run in --out, or retry its failed chunks."
        ),
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
    yes: Annotated[
        bool, typer.Option("--yes", help="Run a sweep with more points than its sweep.max_points.")
    ] = False,
) -> None:
    """Run an experiment: sample feasible states, simulate classic and reuse NMPC.

    A config with a sweep: block runs every point into DIR/points/<slug>/.

    Example: satmpc-bench run configs/smoke.yaml --out results/smoke --jobs 2

    On a Dask cluster: satmpc-bench run configs/paper.yaml --scheduler tcp://HOST:8786

    Interrupted (Ctrl-C, SIGTERM)? The finished chunks are kept; the run directory
    recorded its config, so it is finished with: satmpc-bench run --out results/smoke --resume
    """
    try:
        path = api.run(
            config,
            out=out,
            samples=samples,
            seed=seed,
            jobs=jobs,
            force=force,
            resume=resume,
            progress=not quiet,
            backend=backend,
            scheduler=scheduler,
            yes=yes,
        )
        typer.echo(api.finished(path))
    except UserError as err:
        raise _fail(err) from None
    except api.InterruptedRunError as err:
        typer.echo(f"{err}", err=True)
        raise typer.Exit(code=130) from None


@app.command()
def report(
    run_dir: Annotated[
        Path | None, typer.Argument(help="Run directory (default: newest under results/).")
    ] = None,
    format: Annotated[
        str, typer.Option("--format", "-f", help=f"One of {', '.join(FORMATS)}.")
    ] = "text",
) -> None:
    """Print the paper's tables for a run, next to the paper's own numbers.

    Example: satmpc-bench report results/paper --format markdown
    """
    if format not in FORMATS:
        typer.echo(f"error: --format: {format!r} is not one of {', '.join(FORMATS)}", err=True)
        raise typer.Exit(code=2)
    try:
        typer.echo(api.report(run_dir, format), nl=False)
    except UserError as err:
        raise _fail(err) from None


@app.command()
def plot(
    run_dir: Annotated[
        Path | None, typer.Argument(help="Run directory (default: newest under results/).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Where to write the figures.")] = Path("figures"),
    sample: Annotated[
        int | None, typer.Option(help="Sample for Fig. 2 (default: a long lower-bound run).")
    ] = None,
    states: Annotated[
        str | None,
        typer.Option(help="Two states for Fig. 1 and 3, e.g. x1,x3 or 1,3 (default: first two)."),
    ] = None,
) -> None:
    """Draw the paper's figures (feasible set, one trajectory, trajectories) as PNG and PDF.

    Example: satmpc-bench plot results/paper --out results/paper/figures
    """
    try:
        files = api.plot(run_dir, out, sample, states)
        note = api.plot_note(run_dir)
    except UserError as err:
        raise _fail(err) from None
    for f in files:
        typer.echo(str(f))
    if note is not None:
        typer.echo(note, err=True)


@app.command()
def compare(
    run_a: Annotated[Path, typer.Argument(help="Run directory A.")],
    run_b: Annotated[Path, typer.Argument(help="Run directory B.")],
    format: Annotated[
        str, typer.Option("--format", "-f", help="One of text, markdown, csv, json.")
    ] = "text",
) -> None:
    """Difference of every key number between two runs (B - A), with intervals and a verdict.

    Paired (bootstrap over the common samples) when the runs share samples, as two
    points of a sweep do. Example: satmpc-bench compare results/a results/b
    """
    if format not in ("text", "markdown", "csv", "json"):
        typer.echo(f"error: --format: {format!r} is not one of text, markdown, csv, json", err=True)
        raise typer.Exit(code=2)
    try:
        typer.echo(api.compare(run_a, run_b, format), nl=False)
    except UserError as err:
        raise _fail(err) from None


@app.command()
def check(
    run_dir: Annotated[Path, typer.Argument(help="The run directory to check.")],
    against: Annotated[
        str,
        typer.Option("--against", help="A reference run directory, a report JSON, or 'paper'."),
    ],
    rtol: Annotated[
        float | None, typer.Option(help="Exact mode: relative tolerance (default 1e-9).")
    ] = None,
    alpha: Annotated[
        float | None,
        typer.Option(help="Statistical modes: family-wise error over all numbers (default 0.01)."),
    ] = None,
    tol: Annotated[
        list[str] | None,
        typer.Option("--tol", help="KEY=VALUE: a move of at most VALUE in KEY is fine."),
    ] = None,
    checks: Annotated[
        Path | None,
        typer.Option(help="YAML with tolerances: {KEY: VALUE}, and alpha, rtol."),
    ] = None,
    format: Annotated[
        str, typer.Option("--format", "-f", help="One of text, markdown, json.")
    ] = "text",
    junit: Annotated[
        Path | None, typer.Option(help="Also write JUnit XML here (one case per number).")
    ] = None,
) -> None:
    """Gate a run's table numbers: exit 0 when they hold, 1 on a regression, 2 on bad input.

    The same resolved config and seed as the reference: every number must come out again
    (exact). Otherwise a permutation test per number, Holm over all (statistical); against
    a report JSON, a z-test from both reports' intervals. Timings are never checked.
    Example: satmpc-bench check results/new --against results/paper
    """
    if format not in ("text", "markdown", "json"):
        typer.echo(f"error: --format: {format!r} is not one of text, markdown, json", err=True)
        raise typer.Exit(code=2)
    tols: dict[str, float] = {}
    for item in tol or []:
        key, sep, value = item.partition("=")
        try:
            tols[key.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not key.strip():
            typer.echo(f"error: --tol: {item!r} is not KEY=VALUE with a number", err=True)
            raise typer.Exit(code=2) from None
    try:
        outcome = api.check(run_dir, against, rtol=rtol, alpha=alpha, tols=tols,
                            checks=checks, fmt=format)  # fmt: skip
        if junit is not None:
            api.write_text(junit, outcome.junit)
    except UserError as err:
        raise _fail(err) from None
    typer.echo(outcome.text, nl=False)
    raise typer.Exit(code=outcome.code)


@app.command()
def bench(
    config: Annotated[Path, typer.Argument(help="Experiment YAML, or a packaged config's name.")],
    samples: Annotated[int | None, typer.Option(help="Override sampling.n_samples.")] = None,
    jobs: Annotated[int | None, typer.Option(help="Override parallel.jobs.")] = None,
    json_file: Annotated[
        Path | None, typer.Option("--json", help="Also write the figures as JSON here.")
    ] = None,
    keep: Annotated[
        Path | None,
        typer.Option(help="Keep both run directories here (DIR/fast, DIR/baseline)."),
    ] = None,
    repeats: Annotated[
        int,
        typer.Option(
            min=1,
            help="Run the config's own setup this many times (once before the baseline, "
            "the rest after) and use the median wall: short runs catch one moment of a "
            "noisy machine.",
        ),
    ] = 1,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Time a config against its baseline (IPOPT for every NLP) on the same samples.

    Both runs happen one after the other on this machine; the ratio of their walls and
    how far their answers agree (decisions, classes, trajectories) are printed.

    Example: satmpc-bench bench my-reactor.yaml --samples 200 --json bench.json
    """
    try:
        typer.echo(api.bench(config, samples=samples, jobs=jobs, json_file=json_file,
                             keep=keep, repeats=repeats, progress=not quiet))  # fmt: skip
    except UserError as err:
        raise _fail(err) from None


@app.command()
def validate(
    config: Annotated[
        Path | None, typer.Argument(help="Experiment YAML, or a packaged config's name.")
    ] = None,
    list_: Annotated[
        bool, typer.Option("--list", help="List the packaged configs' names.")
    ] = False,
) -> None:
    """Check a config without running it, or list the configs shipped with the tool.

    Example: satmpc-bench validate configs/paper.yaml; satmpc-bench validate --list
    """
    from satmpc_bench.interface import configs  # not the runner: validate answers at once

    try:
        if list_ or config is None:
            typer.echo(configs.packaged_configs())
        else:
            typer.echo(configs.validate(config))
    except UserError as err:
        raise _fail(err) from None


@app.command()
def init(
    name: Annotated[str, typer.Argument(help="A packaged config's name, e.g. paper.")],
    path: Annotated[
        Path | None, typer.Argument(help="Where to write it (default ./NAME.yaml).")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing file.")] = False,
) -> None:
    """Write a packaged config out to edit (names: satmpc-bench validate --list).

    Example: satmpc-bench init systems/cstr my-reactor.yaml
    """
    try:
        from satmpc_bench.interface import configs

        typer.echo(configs.init(name, path, force=force))
    except UserError as err:
        raise _fail(err) from None


def _warning_line(
    message: Warning | str, category: type[Warning], filename: str, lineno: int,
    file: Any = None, line: str | None = None,
) -> None:  # fmt: skip
    """A warning a library raises reaches the user as one line saying what, never as the
    library's source line and path."""
    text = one_line(str(message).strip().splitlines()[0] if str(message).strip() else "")
    typer.echo(f"warning: {category.__name__}: {text}", err=True)


def main() -> None:
    """Console-script entry point."""
    warnings.showwarning = _warning_line
    app()
