"""Nothing lost, nothing silent: bad input, bad results, interruption, crashes, determinism."""

from __future__ import annotations

import fcntl
import json
import os
import re
import select
import shlex
import shutil
import signal
import subprocess
import sys
import termios
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import apply_overrides
from satmpc_bench.execution.runner import FAULT_ENV, run_chunk, run_experiment
from satmpc_bench.interface.cli import app
from satmpc_bench.storage.runs import SCHEMA_VERSION
from tests.helpers import (
    BAD,
    CONFIGS,
    ROOT,
    TIMING,
    assert_same_results,
    base_config,
    set_dotted,
    tables_without_timings,
)

runner = CliRunner()
# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(("field", "value", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_config_via_cli(tmp_path: Path, field: str, value: Any, message: str) -> None:
    data = base_config()
    set_dotted(data, field, value)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    r = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert "Traceback" not in r.output
    assert all(line.startswith(f"error: {path}: ") for line in lines), r.output
    assert any(re.search(message, line) for line in lines), r.output
    assert not (tmp_path / "out").exists()  # refused before anything started


def test_missing_config_via_cli(tmp_path: Path) -> None:
    r = runner.invoke(app, ["validate", str(tmp_path / "nope.yaml")])
    assert r.exit_code == 2
    assert r.output.strip() == f"error: {tmp_path / 'nope.yaml'}: file not found"


def test_malformed_yaml_via_cli(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\nhorizon: [12\n")
    r = runner.invoke(app, ["run", str(p)])
    assert r.exit_code == 2
    assert r.output.startswith(f"error: {p}: malformed YAML: line 3, column 1")


def test_bad_override_via_cli(tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["run", str(CONFIGS / "smoke.yaml"), "--jobs", "0", "--out", str(tmp_path / "o")]
    )
    assert r.exit_code == 2 and "jobs must be >= 1 or -1" in r.output


# ------------------------------------------------------------------ bad results


def _copy(run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(run, dst)
    return dst


def _report(path: Path) -> Any:
    return runner.invoke(app, ["report", str(path)])


def test_report_on_empty_dir(tmp_path: Path) -> None:
    r = _report(tmp_path)
    assert r.exit_code == 2 and "no manifest.json" in r.output


def test_report_on_partial_run(smoke_run: Path, tmp_path: Path) -> None:
    d = _copy(smoke_run, tmp_path)
    (d / "manifest.json").unlink()
    (d / "run.json").write_text("{}")
    r = _report(d)
    assert r.exit_code == 2 and "did not finish" in r.output
    # the command that finishes it, to paste as is (as the interrupted run printed it)
    assert r.output.strip().endswith(f"finish it with: satmpc-bench run --out {d} --resume")


def test_report_on_missing_table(smoke_run: Path, tmp_path: Path) -> None:
    d = _copy(smoke_run, tmp_path)
    (d / "trajectories.parquet").unlink()
    r = _report(d)
    assert r.exit_code == 2 and "trajectories.parquet: missing" in r.output


def test_report_on_corrupt_parquet(smoke_run: Path, tmp_path: Path) -> None:
    d = _copy(smoke_run, tmp_path)
    (d / "samples.parquet").write_bytes(b"not parquet at all")
    r = _report(d)
    # the manifest's checksum sees it first ...
    assert r.exit_code == 2 and "samples.parquet: damaged (its checksum differs" in r.output
    assert "Traceback" not in r.output
    # ... and a run written before checksums were recorded still gets one line
    manifest = json.loads((d / "manifest.json").read_text())
    del manifest["sha256"]
    (d / "manifest.json").write_text(json.dumps(manifest))
    r = _report(d)
    assert r.exit_code == 2 and "samples.parquet: not a readable Parquet file" in r.output
    assert "Traceback" not in r.output


def test_a_bit_flip_in_a_finished_table_is_caught(smoke_run: Path, tmp_path: Path) -> None:
    """A damaged file that is still valid Parquet (one flipped byte in a value) is not
    read into a report: its checksum differs from the manifest's."""
    d = _copy(smoke_run, tmp_path)
    data = bytearray((d / "trajectories.parquet").read_bytes())
    data[len(data) // 3] ^= 0x01
    (d / "trajectories.parquet").write_bytes(bytes(data))
    r = _report(d)
    assert r.exit_code == 2 and "trajectories.parquet: damaged" in r.output


def test_a_run_kept_without_its_steps_reports_and_a_damaged_steps_table_is_caught(
    smoke_run: Path, tmp_path: Path
) -> None:
    """The repository keeps the library systems' reference runs without steps.parquet
    (the largest table): report and check read only samples and trajectories and must
    work there; plot draws what needs no steps (Fig. 1) and says in one line why Fig. 2
    and 3 are not there; a damaged steps table is named in one line."""
    d = _copy(smoke_run, tmp_path)
    steps = d / "steps.parquet"
    data = bytearray(steps.read_bytes())
    steps.unlink()
    r = _report(d)
    assert r.exit_code == 0 and "Table" in r.output
    r = runner.invoke(app, ["plot", str(d), "--out", str(tmp_path / "fig")])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "fig1-feasible-set.pdf", "fig1-feasible-set.png"
    ]  # fmt: skip
    note = [line for line in r.output.splitlines() if line.startswith("note: ")]
    assert len(note) == 1 and "keeps no per-step table (steps.parquet)" in note[0]
    data[len(data) // 3] ^= 0x01  # still Parquet, other values
    steps.write_bytes(bytes(data))
    r = runner.invoke(app, ["plot", str(d), "--out", str(tmp_path / "fig")])
    assert r.exit_code == 2 and "steps.parquet: damaged" in r.output


def test_resume_recomputes_a_damaged_chunk_and_says_which(smoke_exp: Any, tmp_path: Path) -> None:
    """An interrupted run's chunks, one truncated and one with a flipped byte (still
    Parquet): --resume names both, computes them again, never reads them, and ends with
    the uninterrupted run's results."""
    from satmpc_bench.execution.runner import chunk_indices
    from satmpc_bench.storage.runs import RunWriter, new_meta

    data = apply_overrides(smoke_exp, samples=12, jobs=1).model_dump(mode="json")
    data["parallel"]["chunk_size"] = 4
    # No lattice or outer bound, which a run computes before its chunks and a chunk
    # computed here would lack (their routes give the same verdicts, not the same bits).
    data["solver"]["feasibility"].update(grid=0, outer="off")
    exp = Experiment.model_validate(data)
    ref = tmp_path / "ref"
    run_experiment(exp, ref, progress=False)
    # The interrupted run: its run.json and all three chunks, as a run leaves them.
    out = tmp_path / "run"
    writer = RunWriter(out, new_meta(data, ["test"]))
    for number, indices in enumerate(chunk_indices(12, 4)):
        result = run_chunk(data, indices)
        writer.write_chunk(number, {"samples": result.samples,
                                    "trajectories": result.trajectories,
                                    "steps": result.steps})  # fmt: skip
    writer.release()
    c0 = out / "chunks" / "trajectories-000000.parquet"
    c0.write_bytes(c0.read_bytes()[: c0.stat().st_size // 2])  # truncated
    c2 = out / "chunks" / "samples-000002.parquet"
    flipped = bytearray(c2.read_bytes())
    flipped[len(flipped) // 2] ^= 0x01
    c2.write_bytes(bytes(flipped))
    # Chunk 1 as an older version wrote it: rows in the order computed, not the final
    # one, and a record that does not say "sorted" (its checksums verify): it is used,
    # and sorted when the final tables are assembled.
    import hashlib

    import pyarrow.parquet as pq

    c1 = out / "chunks" / "steps-000001.parquet"
    table = pq.read_table(c1)
    pq.write_table(table.take(list(range(table.num_rows - 1, -1, -1))), c1, compression="none")
    record_file = out / "chunks" / "chunk-000001.json"
    record = json.loads(record_file.read_text())
    data_c1 = c1.read_bytes()
    record["tables"]["steps"].update(bytes=len(data_c1), sha256=hashlib.sha256(data_c1).hexdigest())
    del record["sorted"]
    record_file.write_text(json.dumps(record))
    r = runner.invoke(app, ["run", "--out", str(out), "--resume", "--quiet"])
    assert r.exit_code == 0, r.output
    assert "chunk 0: trajectories-000000.parquet has" in r.output
    assert "chunk 2: samples-000002.parquet's checksum differs" in r.output
    assert r.output.count("computed again") == 2  # not chunk 1
    assert_same_results(ref, out)


@pytest.mark.parametrize("text", ["{not json", "[1, 2]"])
def test_report_on_corrupt_manifest(smoke_run: Path, tmp_path: Path, text: str) -> None:
    d = _copy(smoke_run, tmp_path)
    (d / "manifest.json").write_text(text)
    r = _report(d)
    assert r.exit_code == 2 and "corrupt manifest" in r.output


def test_report_on_unknown_schema(smoke_run: Path, tmp_path: Path) -> None:
    d = _copy(smoke_run, tmp_path)
    m = json.loads((d / "manifest.json").read_text())
    m["schema_version"] = 99
    (d / "manifest.json").write_text(json.dumps(m))
    r = _report(d)
    assert r.exit_code == 2 and "schema_version 99 is not supported" in r.output


# ------------------------------------------------------------------ run directories


def test_resume_a_complete_run_refuses(smoke_run: Path, tmp_path: Path) -> None:
    d = _copy(smoke_run, tmp_path)
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", str(d), "--resume"])
    assert r.exit_code == 2 and "already complete" in r.output


def test_resume_with_another_config_refuses(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "run.json").write_text(
        json.dumps({"schema_version": SCHEMA_VERSION, "config": {"horizon": 11}})
    )
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--resume"])
    assert r.exit_code == 2 and "config." in r.output and "differs" in r.output


def test_resume_needs_out() -> None:
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--resume"])
    assert r.exit_code == 2 and "--resume needs --out" in r.output


# ------------------------------------------------------------------ determinism


def test_same_results_for_one_and_two_jobs(smoke_run: Path, smoke_exp: Any, tmp_path: Path) -> None:
    out = tmp_path / "jobs1"
    run_experiment(apply_overrides(smoke_exp, jobs=1), out, progress=False)
    assert_same_results(out, smoke_run)
    m = json.loads((out / "manifest.json").read_text())
    assert m["config"]["sampling"]["seed"] == smoke_exp.sampling.seed
    assert {"casadi", "numpy", "python"} <= set(m["versions"])


# ------------------------------------------------------------------ processes


def _default_sigint() -> None:
    # A shell without job control starts background commands with SIGINT ignored, and
    # Python then keeps ignoring it; a user's foreground run has the default handler.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "satmpc_bench", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
        preexec_fn=_default_sigint,
    )


# A run with CLI overrides, so that only the run directory knows its config.
# Large enough that a run is still going when the test interrupts it after two saved
# chunks: with the closed loop in C, 60 samples (12 chunks) could finish, and the
# default SIGTERM end the process, between the test seeing the 2nd chunk and its signal.
SAMPLES = 200
CHUNKS = SAMPLES // 5  # the smoke config's chunk_size
OVERRIDES = ("--samples", str(SAMPLES), "--seed", "11", "--jobs", "2")
SCRIPT = Path(sys.executable).parent / "satmpc-bench"


@pytest.fixture(scope="module")
def override_run(tmp_path_factory: pytest.TempPathFactory, smoke_exp: Any) -> Path:
    out = tmp_path_factory.mktemp("runs") / "overrides"
    exp = apply_overrides(smoke_exp, samples=SAMPLES, seed=11, jobs=2)
    run_experiment(exp, out, progress=False)
    return out


def _wait_for_chunks(out: Path, p: subprocess.Popen[Any], n: int) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if len(list((out / "chunks").glob("trajectories-*.parquet"))) >= n:
            return
        time.sleep(0.05)
    raise AssertionError("the run finished before it could be interrupted")


def _saved_chunks(out: Path) -> int:
    # A chunk counts as saved once all three of its tables and then its record are on
    # disk (an interrupt between the last table and the record leaves it to be computed
    # again, as RunWriter.write_chunk says: seen once in a full suite run).
    per_table = [
        {f.name.split("-")[1].split(".")[0] for f in (out / "chunks").glob(f"{t}-*.*")}
        for t in ("samples", "trajectories", "steps", "chunk")
    ]
    return len(set.intersection(*per_table))


def _finish_as_printed(message: str, out: Path, reference: Path, saved: int) -> None:
    """Run the printed command exactly as printed (from the same folder), then compare."""
    assert not (out / "manifest.json").exists()
    assert 1 <= saved < CHUNKS
    command = message.split("finish with: ", 1)[1].strip()
    argv = shlex.split(command)
    assert argv[0] == "satmpc-bench"
    r = subprocess.run([str(SCRIPT), *argv[1:], "--quiet"], cwd=ROOT, capture_output=True,
                       text=True, timeout=180)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "manifest.json").read_text())["chunks_resumed"] >= saved
    assert_same_results(out, reference)


def _in_terminal(argv: list[str]) -> tuple[subprocess.Popen[bytes], int]:
    """Start ``argv`` as a terminal's foreground job: own session, the pty as its tty."""
    master, slave = os.openpty()

    def child() -> None:
        os.setsid()
        fcntl.ioctl(slave, termios.TIOCSCTTY, 0)
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    p = subprocess.Popen(argv, cwd=ROOT, stdin=slave, stdout=slave, stderr=slave,
                         preexec_fn=child)  # fmt: skip
    os.close(slave)
    return p, master


def _read_all(master: int, p: subprocess.Popen[bytes], timeout: float) -> str:
    out = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: every process holding the terminal is gone
                break
            if not data:
                break
            out += data
        elif p.poll() is not None:
            break
    os.close(master)
    return out.decode(errors="replace")


@pytest.mark.slow  # (budget: SIGTERM, the same path, stays in make test)
def test_ctrl_c_in_a_terminal_then_printed_command(override_run: Path, tmp_path: Path) -> None:
    """Ctrl-C as a terminal sends it (SIGINT to the whole foreground group, workers too)."""
    out = tmp_path / "ctrl-c"
    p, master = _in_terminal([str(SCRIPT), "run", str(CONFIGS / "smoke.yaml"), "--out", str(out),
                              *OVERRIDES])  # fmt: skip
    try:
        _wait_for_chunks(out, p, 2)
        os.write(master, b"\x03")  # the terminal's interrupt character
        text = _read_all(master, p, 60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.wait(timeout=30) == 130, text
    # After the interrupt the user sees our one line: no warning, no traceback.
    after = text.rsplit("^C", 1)[-1].strip()
    assert after.startswith("interrupted: "), text
    assert len(after.splitlines()) == 1, after
    assert "Warning" not in text and "Traceback" not in text, text
    _finish_as_printed(after, out, override_run, _saved_chunks(out))


def test_sigterm_then_printed_command(override_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "sigterm"
    p = _cli("run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--quiet", *OVERRIDES)
    _wait_for_chunks(out, p, 2)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    # The tool's own one-line notes (a machine without a compiler) come at the start.
    lines = [line for line in err.strip().splitlines() if not line.startswith("satmpc-bench: ")]
    assert len(lines) == 1 and lines[0].startswith("interrupted: "), err
    _finish_as_printed(lines[0], out, override_run, _saved_chunks(out))


def test_resume_with_the_config_and_without_the_overrides_says_how(
    override_run: Path, tmp_path: Path
) -> None:
    """The old way (config, no overrides) is refused with the command that works."""
    out = tmp_path / "old-way"
    out.mkdir()
    m = json.loads((override_run / "manifest.json").read_text())
    (out / "run.json").write_text(json.dumps({**m, "complete": None}))
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--resume"])
    assert r.exit_code == 2
    assert "config.sampling.n_samples differs" in r.output
    assert f"satmpc-bench run --out {out} --resume" in r.output


def test_worker_killed_once_is_retried(smoke_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "crash-once"
    marker = tmp_path / "died"
    p = _cli(
        "run",
        str(CONFIGS / "smoke.yaml"),
        "--out",
        str(out),
        "--quiet",
        env={FAULT_ENV: f"7:{marker}"},
    )
    _, err = p.communicate(timeout=180)
    assert p.returncode == 0, err
    assert marker.exists()  # the worker really died
    assert_same_results(out, smoke_run)


def test_worker_killed_twice_records_the_chunk_as_failed(smoke_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "crash-always"
    p = _cli("run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--quiet", env={FAULT_ENV: "7"})
    stdout, err = p.communicate(timeout=180)
    assert p.returncode == 0, err
    got, want = tables_without_timings(out), tables_without_timings(smoke_run)
    s = got["samples"].set_index("sample_id")
    failed = s[s["status"] == "worker_failed"]
    assert list(failed.index) == [5, 6, 7, 8, 9]  # sample 7's chunk (chunk_size 5)
    assert failed["detail"].str.contains("worker died twice").all()
    # Every other chunk is intact, and the report counts the failures.
    keep = ~want["samples"]["sample_id"].between(5, 9)
    # (The failed rows' nulls turn the integer columns to float in pandas: compare values.)
    pd.testing.assert_frame_equal(
        got["samples"][keep].reset_index(drop=True),
        want["samples"][keep].reset_index(drop=True),
        check_dtype=False,
    )
    tk = ~want["trajectories"]["sample_id"].between(5, 9)
    pd.testing.assert_frame_equal(
        got["trajectories"].reset_index(drop=True), want["trajectories"][tk].reset_index(drop=True)
    )
    assert "samples worker_failed" in stdout


@pytest.mark.parametrize(
    "once", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["once", "always"]
)  # (budget: "always" under make test-slow)
def test_worker_killed_while_deciding_the_lattice(
    smoke_run: Path, tmp_path: Path, once: bool
) -> None:
    """A lattice row that kills its worker: retried; lost for good, it is just not trusted."""
    out = tmp_path / "grid-crash"
    marker = tmp_path / "died"
    spec = f"grid3:{marker}" if once else "grid3"
    p = _cli("run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--quiet",
             env={FAULT_ENV: spec})  # fmt: skip
    _, err = p.communicate(timeout=180)
    assert p.returncode == 0, err
    manifest = json.loads((out / "manifest.json").read_text())
    if once:
        assert marker.exists()
        assert "grid_failed_rows" not in manifest
    else:
        assert manifest["grid_failed_rows"] == [3]
    # Near an untrusted row the quick test (and IPOPT where unsure) decides: same verdicts,
    # and where the grid's screen ruled a draw out the quick test did (its route says so).
    assert_same_results(out, smoke_run, ignore=("decision_routes",))
    mine = pd.read_parquet(out / "samples.parquet", columns=["decision_routes"])
    ref = pd.read_parquet(smoke_run / "samples.parquet", columns=["decision_routes"])
    changed = 0
    for a, b in zip(mine["decision_routes"], ref["decision_routes"], strict=True):
        assert len(a) == len(b)
        for ra, rb in zip(a, b, strict=True):
            if ra != rb:
                assert (ra, rb) == ("quick test", "screen")
                changed += 1
    assert changed > 0 if not once else changed == 0


def test_two_threads_with_their_own_solvers_equal_one(smoke_exp: Any) -> None:
    """Chunks run concurrently in two threads of one process (as in a Dask worker)."""
    data = smoke_exp.model_dump(mode="json")
    chunks = [list(range(0, 10)), list(range(10, 20))]
    serial = [run_chunk(data, c) for c in chunks]
    with ThreadPoolExecutor(2) as pool:
        threaded = list(pool.map(lambda c: run_chunk(data, c), chunks))
    for a, b in zip(serial, threaded, strict=True):
        for name in ("samples", "trajectories", "steps"):
            fa, fb = getattr(a, name), getattr(b, name)
            keep = [c for c in fa.columns if c not in TIMING]
            pd.testing.assert_frame_equal(fa[keep], fb[keep], check_exact=True, obj=name)


# ------------------------------------------------------------------ one writer per run


def test_a_second_writer_is_refused_naming_the_holder(tmp_path: Path) -> None:
    """While a process holds a run directory's lock, another run there (even --force)
    is refused in one line that names the holder, and nothing in it is touched."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("the first run's files")
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import fcntl, json, os, sys, time\n"
         f"fd = os.open({str(out / '.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
         "fcntl.flock(fd, fcntl.LOCK_EX)\n"
         "os.write(fd, json.dumps({'pid': os.getpid(), 'host': 'elsewhere', "
         "'since': 'noon'}).encode())\n"
         "print('locked', flush=True)\n"
         "time.sleep(60)\n"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--force",
                                "--samples", "2", "--quiet"])  # fmt: skip
        assert r.exit_code == 2, r.output
        line = r.output.strip()
        assert "\n" not in line and "Traceback" not in line
        assert f"another run is writing here (process {holder.pid} on elsewhere" in line
        assert (out / "keep.txt").read_text() == "the first run's files"
    finally:
        holder.kill()
        holder.wait()
        if holder.stdout is not None:
            holder.stdout.close()


def test_a_stale_lock_is_taken_over_and_says_so(tmp_path: Path) -> None:
    """A lock file whose process is gone (SIGKILL, OOM) holds no flock: the next run
    takes it over, says whose it was, and leaves no lock behind when done."""
    out = tmp_path / "run"
    out.mkdir()
    (out / ".lock").write_text(json.dumps({"pid": 4_999_999, "host": "h", "since": "t"}))
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", str(out),
                            "--samples", "2", "--jobs", "1", "--quiet"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "took over the lock of process 4999999 on h" in r.output
    assert not (out / ".lock").exists()
    assert (out / "manifest.json").is_file()


def test_an_output_directory_that_cannot_be_made_is_one_line(tmp_path: Path) -> None:
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", "/proc/satmpc/x",
                            "--samples", "2", "--quiet"])  # fmt: skip
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and "Traceback" not in line
    assert line.startswith("error: /proc/satmpc/x: cannot create the output directory")


# ------------------------------------------------------------------ no orphans


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid:
                out.append(int(entry))
    return out


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_driver_killed_with_sigkill_leaves_no_process_behind(tmp_path: Path) -> None:
    """SIGKILL (the OOM killer, a CI timeout) gives the driver no chance to stop its
    workers: they notice it is gone and exit, and loky's resource trackers with them."""
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "satmpc_bench", "run", str(CONFIGS / "smoke.yaml"),
         "--samples", "4000", "--out", str(out), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # workers started and a chunk written
            if len(_children(p.pid)) >= 3 and any((out / "chunks").glob("chunk-*.json")):
                break
            time.sleep(0.2)
        kids = _children(p.pid)
        assert len(kids) >= 3, "the run did not start its workers"
    finally:
        p.kill()
        p.wait()
    deadline = time.monotonic() + 15  # "within a few seconds" (a bound, not a benchmark)
    while time.monotonic() < deadline and any(_running(k) for k in kids):
        time.sleep(0.2)
    alive = [k for k in kids if _running(k)]
    for k in alive:  # leave the machine clean whatever the outcome
        os.kill(k, signal.SIGKILL)
    assert alive == []
    # and what the run finished is kept: resume completes it
    assert any((out / "chunks").glob("chunk-*.json"))


# ------------------------------------------------------------------ environment failures


def test_a_full_disk_is_one_line_and_the_run_resumes_to_the_same_result(
    smoke_run: Path, tmp_path: Path
) -> None:
    """Writing chunk 3 fails with ENOSPC (the writer's fault hook, as a full disk
    does): one line naming the directory, the reason and the resume command, exit 2,
    the finished chunks kept; the resume (disk free again) equals an uninterrupted run."""
    from satmpc_bench.storage.runs import WRITE_FAULT_ENV

    out = tmp_path / "full"
    p = _cli("run", str(CONFIGS / "smoke.yaml"), "--out", str(out), "--quiet",
             env={WRITE_FAULT_ENV: "3"})  # fmt: skip
    _, err = p.communicate(timeout=180)
    assert p.returncode == 2, err
    # one error line (after the tool's own notes, e.g. "no C compiler found")
    lines = [line for line in err.strip().splitlines() if not line.startswith("satmpc-bench: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"error: {out}: cannot write chunk 3: No space left on device")
    assert f"finish with: satmpc-bench run --out {out} --resume" in lines[0]
    assert any((out / "chunks").glob("chunk-*.json"))  # kept
    assert not (out / ".lock").exists()  # and the directory is free again
    p = _cli("run", "--out", str(out), "--resume", "--quiet")
    _, err = p.communicate(timeout=180)
    assert p.returncode == 0, err
    assert_same_results(out, smoke_run)


def test_numerical_overflow_is_data_not_a_warning() -> None:
    """A diverging rollout (huge states) is a huge violation: no NumPy warning."""
    import warnings

    import numpy as np

    from satmpc_bench.config.problem import problem_of
    from satmpc_bench.config.reading import load_config
    from satmpc_bench.feasibility.quick import rollout, violation

    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for scale in (1e100, 1e155, 1e200, 1e307):
            xs = np.full((pb.horizon + 1, 2), scale)
            assert violation(pb, xs) >= scale  # a huge violation (inf once x'Px overflows)
        xs = rollout(pb, np.array([1e300, -1e300]), np.full((pb.horizon, 1), 0.5))
        assert violation(pb, xs) == float("inf")


def test_a_directory_that_cannot_be_written_is_one_line_and_untouched() -> None:
    """--force on a directory nothing can be written to (procfs, as a read-only mount
    is): refused at the lock, before anything in it would be removed."""
    r = runner.invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--out", "/proc/self",
                            "--force", "--samples", "2", "--quiet"])  # fmt: skip
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and "Traceback" not in line
    assert line.startswith("error: /proc/self: cannot write here")


def test_a_run_is_dirty_only_where_the_package_differs_from_its_commit(tmp_path: Path) -> None:
    """A manifest's git_commit says "-dirty" where the package's files differ from the
    commit, not where results written beside it do (`make systems` writes five runs into
    the tree in turn: every run after the first was marked dirty)."""
    from satmpc_bench.storage.runs import git_commit

    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "pkg").mkdir()
    (tmp_path / "results").mkdir()
    (tmp_path / "pkg" / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "run.json").write_text("{}\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    commit = git_commit(tmp_path / "pkg")
    assert len(commit) == 40
    (tmp_path / "results" / "run.json").write_text('{"a": 1}\n')
    assert git_commit(tmp_path / "pkg") == commit
    (tmp_path / "pkg" / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path / "pkg") == commit + "-dirty"
