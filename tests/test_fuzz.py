"""Fuzzed boundaries: generated YAML and values into every config field, and generated
run directories into report and check. The only outcomes are success or one line
``error: ...`` with exit code 2: never a traceback, a hang (each example has a deadline)
or a write outside ``--out``.
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from satmpc_bench.config.reading import read_yaml
from satmpc_bench.interface.cli import app
from tests.helpers import CONFIGS

runner = CliRunner()
PAPER: dict[str, Any] = read_yaml(CONFIGS / "paper.yaml")


def _paths(d: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every key path of the paper's config (the fields a user can set)."""
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    return out


FIELDS = _paths(PAPER)
# What YAML can hold, including what it should not: booleans for numbers, inf and NaN,
# huge and negative numbers, wrong shapes, strings where numbers go.
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 2, 12, 1e-12, 1e300, -1e300, 10**9]),
    st.text(max_size=8),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _set(d: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    cur: Any = d
    for key in path[:-1]:
        if not isinstance(cur.get(key), dict):
            cur[key] = {}
        cur = cur[key]
    cur[path[-1]] = value


@contextmanager
def _no_hang(seconds: float) -> Iterator[None]:
    """A hang fails the example (SIGALRM), rather than the whole suite waiting."""

    def fire(signum: int, frame: Any) -> None:
        raise TimeoutError(f"no answer within {seconds} s: a hang")

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _invoke(args: list[str], seconds: float = 60) -> Any:
    with _no_hang(seconds):
        return runner.invoke(app, args, catch_exceptions=False)


def _one_line_or_ok(result: Any) -> None:
    """Exit 0, or exit 2 with one ``error:`` line per problem (nothing else printed)."""
    assert "Traceback" not in result.output, result.output[-2000:]
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(
        result.exception
    )
    if result.exit_code != 0:
        assert result.exit_code == 2, result.output
        lines = result.output.strip().splitlines()
        assert lines and all(line.startswith("error: ") for line in lines), result.output
        assert len(set(lines)) == len(lines), result.output  # each problem once


def _snapshot(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@settings(max_examples=50, deadline=20_000, suppress_health_check=[HealthCheck.too_slow,
          HealthCheck.function_scoped_fixture])  # fmt: skip
@given(changes=st.lists(st.tuples(st.sampled_from(FIELDS), values), min_size=1, max_size=3))
def test_validate_on_generated_values_in_every_field(
    tmp_path: Path, changes: list[tuple[tuple[str, ...], Any]]
) -> None:
    data = copy.deepcopy(PAPER)
    for path, value in changes:
        _set(data, path, value)
    file = tmp_path / "fuzz.yaml"
    try:
        file.write_text(yaml.safe_dump(data, allow_unicode=True))
    except (yaml.YAMLError, UnicodeEncodeError):
        return  # not a YAML document: nothing to feed
    _one_line_or_ok(_invoke(["validate", str(file)], 20))


def test_a_control_character_in_a_key_stays_on_one_line(tmp_path: Path) -> None:
    """Found by the fuzz test above: a key holding \x1e (str.splitlines breaks there)."""
    data = copy.deepcopy(PAPER)
    data["system"] = {"\x1e": None, "bad\nkey": 1}
    file = tmp_path / "fuzz.yaml"
    file.write_text(yaml.safe_dump(data))
    r = _invoke(["validate", str(file)], 20)
    _one_line_or_ok(r)
    assert r.exit_code == 2 and "\\x1e" in r.output


@settings(max_examples=60, deadline=10_000, suppress_health_check=[HealthCheck.too_slow,
          HealthCheck.function_scoped_fixture])  # fmt: skip
@given(text=st.one_of(
    st.text(max_size=200),
    st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
    st.sampled_from(["", "- 1\n- 2\n", "{", "a: [1, 2", "name: x\nhorizon: 12\n", "~\n",
                     "sweep: {axes: {horizon: [1, 2]}}\n", "!!python/object:os.system ls\n"]),
))  # fmt: skip
def test_validate_on_generated_documents(tmp_path: Path, text: str) -> None:
    file = tmp_path / "doc.yaml"
    file.write_text(text, encoding="utf-8", errors="surrogateescape")
    _one_line_or_ok(_invoke(["validate", str(file)], 20))


# A run of one sample on the baseline (IPOPT only: no solver to compile per example),
# with generated values in the fields a small run is quick in.
QUICK = {
    ("horizon",): st.integers(-2, 14) | st.booleans(),
    ("sampling", "seed"): st.integers(-5, 2**40) | st.floats(),
    ("sampling", "max_draws"): st.integers(-1, 50),
    ("disturbance", "bound"): st.lists(st.floats(-0.1, 0.1) | st.booleans(), max_size=3),
    ("saturation", "tol"): st.floats(allow_nan=True, allow_infinity=True),
    ("closed_loop", "max_steps"): st.integers(-1, 30),
    ("closed_loop", "max_reuse"): st.integers(-2, 5) | st.none(),
    ("cost", "alpha"): st.floats(-1, 1) | st.sampled_from([math.inf, math.nan]),
    ("constraints", "u_max"): st.lists(st.floats(-1, 1), min_size=0, max_size=2),
}


@pytest.mark.slow  # ~5 s of one-sample runs: make test-slow
@pytest.mark.parametrize("jobs", [1])
@settings(max_examples=8, deadline=60_000, suppress_health_check=[HealthCheck.too_slow,
          HealthCheck.function_scoped_fixture])  # fmt: skip
@given(data=st.data())
def test_run_one_sample_on_generated_values(tmp_path: Path, jobs: int, data: Any) -> None:
    config = copy.deepcopy(PAPER)
    config["solver"] = {"preset": "baseline"}
    path = data.draw(st.sampled_from(sorted(QUICK)))
    _set(config, path, data.draw(QUICK[path]))
    work = Path(tempfile.mkdtemp(dir=tmp_path, prefix="w"))
    file = work / "c.yaml"
    file.write_text(yaml.safe_dump(config))
    before = _snapshot(work)
    out = work / "out"
    r = _invoke(["run", str(file), "--samples", "1", "--jobs", str(jobs), "--out", str(out),
                 "--quiet"], 120)  # fmt: skip
    _one_line_or_ok(r)
    written = _snapshot(work) - before
    assert all(p == "out" or p.startswith("out/") for p in written), written


parquet_bytes = st.sampled_from([b"", b"PAR1", b"PAR1\x00\x00PAR1", b"not parquet"])
manifests = st.one_of(
    st.just(None),
    st.text(max_size=40),
    st.dictionaries(
        st.sampled_from(["schema_version", "complete", "config", "sha256", "rows"]),
        values,
        max_size=5,
    ).map(json.dumps),
    st.sampled_from(
        [
            json.dumps({"schema_version": 2, "complete": True}),
            json.dumps({"schema_version": 2, "complete": True, "config": {}}),
            json.dumps({"schema_version": 2, "complete": True, "sha256": {"samples": "0"}}),
        ]
    ),
)


@settings(max_examples=60, deadline=20_000, suppress_health_check=[HealthCheck.too_slow,
          HealthCheck.function_scoped_fixture])  # fmt: skip
@given(
    manifest=manifests,
    tables=st.dictionaries(
        st.sampled_from(["samples", "trajectories", "steps"]), parquet_bytes, max_size=3
    ),
    real=st.sets(st.sampled_from(["samples", "trajectories", "steps", "manifest"])),
    command=st.sampled_from(["report", "check-paper", "check-self"]),
)
def test_report_and_check_on_generated_directories(
    tmp_path: Path, smoke_run: Path, manifest: str | None, tables: dict[str, bytes],
    real: set[str], command: str,
) -> None:  # fmt: skip
    d = Path(tempfile.mkdtemp(dir=tmp_path, prefix="run"))
    for name in ("samples", "trajectories", "steps"):
        if name in real:
            (d / f"{name}.parquet").write_bytes((smoke_run / f"{name}.parquet").read_bytes())
        elif name in tables:
            (d / f"{name}.parquet").write_bytes(tables[name])
    if "manifest" in real:
        (d / "manifest.json").write_text((smoke_run / "manifest.json").read_text())
    elif manifest is not None:
        (d / "manifest.json").write_text(manifest)
    before = _snapshot(tmp_path)
    args = {
        "report": ["report", str(d)],
        "check-paper": ["check", str(d), "--against", "paper"],
        "check-self": ["check", str(d), "--against", str(d)],
    }[command]
    r = _invoke(args, 60)
    if r.exit_code == 1 and command.startswith("check"):
        assert "regression" in r.output  # a verdict, not a failure of the tool
    else:
        _one_line_or_ok(r)
    assert _snapshot(tmp_path) == before  # report and check write nothing
    assert os.listdir(d) is not None
