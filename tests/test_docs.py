"""Every code example in the README and the docs, checked against the code.

- ``python`` blocks run as written, each in a fresh namespace, in a temporary folder with
  the repository's ``configs/`` beside them.
- ``yaml`` blocks are config fragments: every key they use must be a field of the config
  model at that place (free mappings such as ``params`` excepted).
- ``toml`` blocks parse.
- ``sh`` blocks: every ``satmpc-bench`` command parses against the CLI (the command
  exists, its options exist), every ``make`` target exists; the README's quick start
  is run for real (``make test-slow``).
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import tomllib
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel
from typer.testing import CliRunner

from satmpc_bench.config.bases import BASE_KEY, with_bases
from satmpc_bench.config.models import Experiment
from satmpc_bench.interface.cli import app
from tests.helpers import ROOT

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)


def _blocks(lang: str) -> list[tuple[str, str]]:
    out = []
    for page in PAGES:
        for i, m in enumerate(FENCE.finditer(page.read_text())):
            if m.group(1) == lang:
                out.append((f"{page.name}#{i}", m.group(2)))
    return out


def _ids(blocks: list[tuple[str, str]]) -> list[str]:
    return [b[0] for b in blocks]


PYTHON, YAML, TOML, SH = (_blocks(k) for k in ("python", "yaml", "toml", "sh"))
# Run with stronger assertions on what it leaves behind by tests/test_api.py.
NOTEBOOK_EXAMPLE = "getting-started.md#1"


def test_the_docs_have_examples_of_every_kind() -> None:
    assert len(PYTHON) >= 3 and len(YAML) >= 3 and len(TOML) >= 2 and len(SH) >= 4


@pytest.mark.parametrize(("where", "code"), PYTHON, ids=_ids(PYTHON))
def test_python_example_runs(
    where: str, code: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if where == NOTEBOOK_EXAMPLE:
        assert "run_study(" in code  # the example test_api.py runs
        return
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, where, "exec"), {"__name__": "docs_example"})


def _model_of(annotation: Any) -> type[BaseModel] | None:
    stack = [annotation]
    while stack:
        tp = stack.pop()
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            return tp
        stack.extend(typing.get_args(tp))
    return None


def _unknown_keys(data: Any, model: type[BaseModel], where: str) -> list[str]:
    bad: list[str] = []
    if isinstance(data, list):
        for item in data:
            bad += _unknown_keys(item, model, where)
        return bad
    if not isinstance(data, dict):
        return bad
    for key, value in data.items():
        if key == "sweep" and model is Experiment:
            continue  # a sweep block: its axes name dotted paths, checked by `validate`
        field = model.model_fields.get(key)
        if field is None:
            # a controller's options sit beside its `policy` key
            if model.__name__ == "ControllerConfig":
                continue
            bad.append(f"{where}.{key}")
            continue
        sub = _model_of(field.annotation)
        if sub is not None:
            bad += _unknown_keys(value, sub, f"{where}.{key}")
    return bad


# YAML blocks that are not experiment configs say so in their first line, by the file
# they are: CI workflows and check's checks file (docs/ci.md). They must parse.
NOT_CONFIGS = ("# .github/workflows/", "# .gitlab-ci.yml", "# ci/checks.yaml")


@pytest.mark.parametrize(("where", "text"), YAML, ids=_ids(YAML))
def test_yaml_example_uses_only_config_keys(where: str, text: str) -> None:
    data = yaml.safe_load(text)
    assert isinstance(data, dict)
    if text.startswith(NOT_CONFIGS):
        return
    if BASE_KEY in data:  # a config from a base: merged, it must be a whole valid config
        from satmpc_bench.config.reading import parse_config, read_yaml

        merged = with_bases(data, ROOT / "docs" / "example.yaml", read_yaml)
        assert isinstance(parse_config(merged, Path(where)), Experiment)
        return
    assert _unknown_keys(data, Experiment, "config") == []


def test_a_checks_file_example_is_what_check_reads(tmp_path: Path) -> None:
    """The checks file in docs/ci.md is read by check as written."""
    from satmpc_bench.interface.api import read_checks

    blocks = [t for _, t in YAML if t.startswith("# ci/checks.yaml")]
    assert blocks
    path = tmp_path / "checks.yaml"
    path.write_text(blocks[0])
    assert read_checks(path)["tolerances"]


def test_the_yaml_check_sees_a_stale_key() -> None:
    stale = {"closed_loop": {"max_resue": 3}, "solver": {"sqp": {"compiled": "auto"}}}
    assert _unknown_keys(stale, Experiment, "config") == ["config.closed_loop.max_resue"]


@pytest.mark.parametrize(("where", "text"), TOML, ids=_ids(TOML))
def test_toml_example_parses(where: str, text: str) -> None:
    assert tomllib.loads(text)


def _commands(text: str) -> list[list[str]]:
    out = []
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        if words:
            out.append(words)
    return out


def _parse_cli(args: list[str]) -> None:
    """Parse a command line as the CLI would, without running it: ``--help`` is eager,
    so the command and its options are checked and nothing runs."""
    r = CliRunner().invoke(app, [*args, "--help"])
    assert r.exit_code == 0, (args, r.output[-500:])


def _make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"^([a-z][\w-]*):", text, re.M))


@pytest.mark.parametrize(("where", "text"), SH, ids=_ids(SH))
def test_shell_example_matches_the_cli_and_makefile(where: str, text: str) -> None:
    targets = _make_targets()
    for words in _commands(text):
        if words[0] == "satmpc-bench":
            _parse_cli(words[1:])
        elif words[:3] == ["python", "-m", "satmpc_bench"]:
            _parse_cli(words[3:])
        elif words[0] == "make":
            goals = [w for w in words[1:] if "=" not in w]
            assert set(goals) <= targets, (where, goals)


def test_the_cli_check_sees_a_wrong_option() -> None:
    with pytest.raises(AssertionError):
        _parse_cli(["run", "paper", "--sampels", "3"])
    with pytest.raises(AssertionError):
        _parse_cli(["nonesuch"])


@pytest.mark.slow  # the paper's full study, a report and its figures: ~15 s
def test_the_readme_quick_start_runs(tmp_path: Path) -> None:
    text = (ROOT / "README.md").read_text().split("## Quick start", 1)[1]
    block = FENCE.search(text)
    assert block is not None and block.group(1) == "sh"
    exe = Path(sys.executable).with_name("satmpc-bench")
    ran = []
    for words in _commands(block.group(2)):
        if words[0] != "satmpc-bench":
            continue  # the install line: this environment has the package
        proc = subprocess.run(
            [str(exe), *words[1:]], cwd=tmp_path, capture_output=True, text=True, check=False
        )
        assert proc.returncode == 0, (words, proc.stderr[-1500:])
        ran.append(words[1])
        if words[1] == "run":
            # `plot results/paper` in the quick start names the run it made
            runs = sorted((tmp_path / "results").glob("paper-*"))
            assert len(runs) == 1
            runs[0].rename(tmp_path / "results" / "paper")
    assert ran == ["run", "report", "plot", "init", "validate"]
    assert (tmp_path / "figures" / "fig1-feasible-set.png").is_file()
    assert (tmp_path / "my-reactor.yaml").read_text() == (
        ROOT / "configs" / "systems" / "cstr.yaml"
    ).read_text()


FIRST_ANSWER = "## Your own model, a first answer"


def _first_answer() -> tuple[str, list[list[str]]]:
    """The getting-started page's own-model config and the commands that run it."""
    text = (ROOT / "docs" / "getting-started.md").read_text().split(FIRST_ANSWER, 1)[1]
    blocks = FENCE.findall(text)
    assert blocks[0][0] == "yaml" and blocks[1][0] == "sh"
    return blocks[0][1], _commands(blocks[1][1])


def _run_first_answer(tmp_path: Path, samples: int | None) -> list[str]:
    """Save the page's config as the page says and run its commands, in that folder;
    ``samples`` (when given) is appended to ``run`` as --samples: ``make test``'s short
    version of the same commands. Returns the output of each command."""
    config, commands = _first_answer()
    assert len(config.strip().splitlines()) <= 25  # the page's promise: at most 25 lines
    (tmp_path / "pendulum.yaml").write_text(config)
    exe = Path(sys.executable).with_name("satmpc-bench")
    outputs = []
    for words in commands:
        assert words[0] == "satmpc-bench"
        extra = ["--samples", str(samples), "--quiet"] if words[1] == "run" and samples else []
        proc = subprocess.run(
            [str(exe), *words[1:], *extra], cwd=tmp_path, capture_output=True, text=True,
            check=False,
        )  # fmt: skip
        assert proc.returncode == 0, (words, proc.stderr[-1500:])
        assert "Warning" not in proc.stderr, proc.stderr[-1500:]  # no raw warning
        outputs.append(proc.stdout)
    return outputs


def test_the_first_answer_config_runs_as_printed_on_a_few_samples(tmp_path: Path) -> None:
    """The page's 25-line config of the user's own model: validate says what it computed,
    run finishes every sample, plot draws the figures."""
    validated, ran, plotted = _run_first_answer(tmp_path, samples=4)
    assert validated.startswith("pendulum.yaml: ok (pendulum: 200 samples, N = 15)")
    assert "terminal set computed" in validated
    from satmpc_bench.storage.runs import read_run

    run = read_run(tmp_path / "results" / "pendulum")
    assert len(run.samples) == 4 and set(run.samples["status"]) == {"ok"}
    assert run.manifest["config"]["name"] == "pendulum"
    assert run.manifest["config"]["disturbance"]["enabled"] is False
    assert "Table 1" in ran and "disturbed" not in ran.split("Over all")[0]
    assert (tmp_path / "results" / "pendulum" / "figures" / "fig1-feasible-set.png").is_file()
    assert any(line.endswith("fig1-feasible-set.png") for line in plotted.splitlines())


@pytest.mark.slow  # 200 samples of a model nobody tuned for
def test_the_first_answer_config_runs_as_printed(tmp_path: Path) -> None:
    _, ran, _ = _run_first_answer(tmp_path, samples=None)
    from satmpc_bench.storage.runs import read_run

    run = read_run(tmp_path / "results" / "pendulum")
    assert len(run.samples) == 200 and (run.samples["status"] == "ok").all()
    assert "200 samples (ok 200)" in ran


def _facts_module() -> Any:
    """docs/facts.py (the repository's root is on the tests' path: ``docs`` imports as a
    namespace package; mkdocs loads it by path, see docs/hooks.py)."""
    from docs import facts

    return facts


@pytest.mark.slow  # ~10 s (every run's report); `make docs` (strict, in CI) fails on it too
def test_every_fact_a_page_names_is_in_the_committed_results() -> None:
    """Every ``{{ fact:... }}`` of the docs renders (the strict build would fail on one
    that does not); the page then states what the committed file holds."""
    facts = _facts_module()
    named = 0
    for page in sorted((ROOT / "docs").glob("*.md")):
        text = page.read_text()
        rendered = facts.render_page(text)
        named += len(facts.PLACEHOLDER.findall(text))
        assert "{{ fact:" not in rendered, page.name
    assert named >= 100  # the findings' tables and walls, at least


def test_the_readme_states_the_committed_figures() -> None:
    """The README cannot be rendered at build time (it is read on the forge): its figures
    are compared with the committed files here, as the docs page prints them."""
    facts = _facts_module()
    text = (ROOT / "README.md").read_text()
    bench = "bench.bench-5000."
    claims = [
        f"runs in {facts.render(bench + 'setups.fast.wall_seconds')} s on 2 cores",
        f"against\n{facts.render(bench + 'setups.baseline.wall_seconds', '.1f')} s",
        f"same numbers, {facts.render(bench + 'speedup', '.1f')}x",
        f"took {facts.render('paper.manifest.wall_seconds', '.1f')} s",
    ]
    for claim in claims:
        assert claim in text, claim
    row = {
        "lower, nominal: NLP saving %": "paper.tables.lower/nominal.nlp_saving_pct",
        "lower, nominal: cost change %": "paper.tables.lower/nominal.cost_change_pct",
        "upper, nominal: NLP saving %": "paper.tables.upper/nominal.nlp_saving_pct",
        "upper, nominal: cost change %": "paper.tables.upper/nominal.cost_change_pct",
        "lower, disturbed: NLP saving %": "paper.tables.lower/disturbed.nlp_saving_pct",
        "upper, disturbed: NLP saving %": "paper.tables.upper/disturbed.nlp_saving_pct",
        "overall saving, paper's definition %": "paper.overall.nlp_saving_pct",
    }
    for label, key in row.items():
        line = next(x for x in text.splitlines() if x.startswith(f"| {label} |"))
        ours, ci = (c.strip() for c in line.strip("|").split("|")[1:3])
        assert (ours, ci) == (facts.render(key), facts.render(key + ".ci")), label
    shares = next(x for x in text.splitlines() if x.startswith("| u(0) at lower / upper"))
    d = "paper.distribution."
    assert (
        f"| {facts.render(d + 'lower_pct')} / {facts.render(d + 'upper_pct')} | "
        f"{facts.render(d + 'lower_pct.ci')} / {facts.render(d + 'upper_pct.ci')} |"
    ) in shares
    n = facts.render("paper.distribution.n_feasible", "d")
    draws = facts.render("paper.distribution.n_draws")
    assert f"({n} feasible samples from {draws} draws" in text


def test_the_solver_time_claim_of_the_findings_is_what_the_data_say() -> None:
    """findings.md says reuse saves less solver time than NLPs, and why: the reuse NLPs
    cost more each. Both parts are checked on the committed reference run."""
    facts = _facts_module()
    known = facts._group(facts.ROOT, "paper")
    for cls in ("lower", "upper"):
        t = f"paper.tables.{cls}/nominal."
        assert known[t + "time_saving_pct"] < known[t + "nlp_saving_pct"]
        assert known[t + "time_per_nlp_reuse_ms"] > known[t + "time_per_nlp_classic_ms"]
    assert (
        known["paper.overall.time_saving_total_pct"] < known["paper.overall.nlp_saving_total_pct"]
    )


def test_the_results_page_lists_every_column_of_every_table() -> None:
    """docs/results.md has a row for every column of the schema, in its table, with the
    schema's type (and no row for a column that does not exist)."""
    from satmpc_bench.storage.schema import COLUMNS

    text = (ROOT / "docs" / "results.md").read_text()
    types = {"string": "string", "int64": "int64", "float64": "double", "bool": "bool",
             "list<float64>": "list<double>", "list<int64>": "list<int64>",
             "list<string>": "list<string>"}  # fmt: skip
    for table, columns in COLUMNS.items():
        part = text.split(f"`{table}.parquet`, one row per", 1)[1].split("\n\n", 2)[1]
        rows = [line.split("|")[1:3] for line in part.splitlines()[2:]]
        documented = {name.strip().strip("`"): kind.strip() for name, kind in rows}
        assert documented == {name: types[kind] for name, kind in columns}, table


def test_the_first_run_bench_times_the_page_config() -> None:
    config, _ = _first_answer()
    bench = (ROOT / "benchmarks" / "configs" / "pendulum.yaml").read_text()
    assert "\n".join(line for line in bench.splitlines() if not line.startswith("#")) + "\n" == (
        config
    )


def _documented_commands() -> list[tuple[str, list[str]]]:
    """Every ``satmpc-bench`` command of the README's and the docs' shell blocks."""
    out = []
    for page in PAGES:
        for m in FENCE.finditer(page.read_text()):
            if m.group(1) == "sh":
                out += [(page.name, w) for w in _commands(m.group(2)) if w[0] == "satmpc-bench"]
    return out


@pytest.mark.slow  # ~10 s: reports and figures of the committed runs
def test_every_documented_command_runs_on_a_fresh_clones_results(tmp_path: Path) -> None:
    """The commands that read committed results or packaged configs run as printed in a
    folder holding exactly what git tracks under results/ (a fresh clone's): report,
    plot, init, validate. (`run` and `bench` are the first-answer and quick-start tests'
    and the benches'; commands on placeholders such as RUN_A are templates.)"""
    tracked = subprocess.run(
        ["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    for rel in tracked:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes((ROOT / rel).read_bytes())
    exe = Path(sys.executable).with_name("satmpc-bench")
    ran = []
    for page, words in _documented_commands():
        if words[1] in ("run", "bench") or any(w.isupper() for w in words[2:]):
            continue
        paths = [w for w in words[2:] if "/" in w and not w.startswith("-")]
        sources = [p for p in paths if not p.endswith(("figures", "-figures"))]
        if any(not (tmp_path / p).exists() and p.startswith("results/") for p in sources):
            continue  # made by a run on the same page (results/pendulum): the run's test
        yaml_file = words[2] if words[1] == "validate" and words[2:] else ""
        if yaml_file.endswith(".yaml") and not (tmp_path / yaml_file).exists():
            continue  # the user's own file of the page
        proc = subprocess.run([str(exe), *words[1:]], cwd=tmp_path, capture_output=True,
                              text=True, check=False)  # fmt: skip
        assert proc.returncode == 0, (page, words, proc.stderr[-800:])
        assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr
        ran.append(" ".join(words[1:3]))
    assert len(ran) >= 8, ran
    assert "plot results/systems/quadruple_tank" in ran
