"""The Dask backend: LocalCluster, an external scheduler, and a worker lost mid-run."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from satmpc_bench.config.reading import apply_overrides
from satmpc_bench.execution.runner import FAULT_ENV, run_experiment
from satmpc_bench.interface.cli import app
from satmpc_bench.storage.runs import read_run
from tests.helpers import CONFIGS, ROOT, assert_same_results

pytest.importorskip("distributed")
pytestmark = pytest.mark.dask

DASK = str(Path(sys.executable).parent / "dask")


def test_local_cluster_equals_loky(smoke_run: Path, smoke_exp: Any, tmp_path: Path) -> None:
    out = tmp_path / "dask"
    run_experiment(apply_overrides(smoke_exp, backend="dask", jobs=2), out, progress=False)
    assert_same_results(out, smoke_run)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _spawn(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    # Own session, so the whole process group (nanny and worker) can be killed.
    return subprocess.Popen(
        [DASK, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True, cwd=ROOT, env={**os.environ, **(env or {})},
    )  # fmt: skip


def _wait_for_workers(address: str, n: int) -> None:
    from distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(n, timeout=60)


@contextmanager
def _cluster(
    workers: int, threads: int, env: dict[str, str] | None = None
) -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    """A scheduler and ``workers`` worker processes on loopback, as separate processes."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_spawn("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                    env=env)]  # fmt: skip
    time.sleep(1.0)
    for _ in range(workers):
        procs.append(_spawn("worker", address, "--nthreads", str(threads), "--nworkers", "1",
                            "--no-dashboard", "--host", "127.0.0.1", env=env))  # fmt: skip
    try:
        _wait_for_workers(address, workers)
        yield address, procs
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)


@pytest.fixture()
def cluster() -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    """Two single-threaded workers."""
    with _cluster(2, 1) as c:
        yield c


def _run_cli(out: Path, address: str, *more: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "satmpc_bench", "run", str(CONFIGS / "smoke.yaml"), "--out",
         str(out), "--scheduler", address, "--quiet", *more],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_two_thread_worker_equals_loky(smoke_run: Path, tmp_path: Path) -> None:
    """A worker with two threads runs two chunks at once, each with its own solvers."""
    with _cluster(1, 2) as (address, _):
        out = tmp_path / "threads"
        p = _run_cli(out, address)
        _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert_same_results(out, smoke_run)


@pytest.mark.slow  # 14-20 s; the loky backend's kill-and-retry tests stay in make test
def test_killed_worker_becomes_failed_rows_and_resume_retries(
    smoke_run: Path, tmp_path: Path
) -> None:
    """A chunk that kills every worker it runs on: KilledWorker -> worker_failed rows."""
    # The scheduler gives up on a task after 1 + allowed-failures dead workers.
    env = {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1", FAULT_ENV: "7"}
    out = tmp_path / "killed-always"
    with _cluster(2, 1, env=env) as (address, _):
        p = _run_cli(out, address)
        stdout, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        s = read_run(out).samples.set_index("sample_id")
        failed = s[s["status"] == "worker_failed"]
        # Sample 7's chunk (chunk_size 5) for sure; a chunk that shared a dying worker
        # with it may have been given up too (Dask counts it as suspicious as well).
        assert {5, 6, 7, 8, 9} <= set(failed.index)
        assert failed["detail"].str.contains("workers died running it").all()
        assert "retry them with: satmpc-bench run --out" in stdout
    # The cluster is gone with its fault; the printed command retries on loky.
    r = subprocess.run(
        [sys.executable, "-m", "satmpc_bench", "run", "--out", str(out), "--resume",
         "--backend", "loky", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert_same_results(out, smoke_run)


def test_external_scheduler_equals_loky(
    smoke_run: Path, tmp_path: Path, cluster: tuple[str, list[Any]]
) -> None:
    address, _ = cluster
    out = tmp_path / "external"
    p = _run_cli(out, address)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert_same_results(out, smoke_run)


def test_worker_killed_mid_run_loses_nothing(
    smoke_run: Path, tmp_path: Path, cluster: tuple[str, list[Any]]
) -> None:
    address, procs = cluster
    out = tmp_path / "killed"
    p = _run_cli(out, address)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if list((out / "chunks").glob("steps-*.parquet")):
            break
        time.sleep(0.05)
    assert p.poll() is None, "the run finished before a worker could be killed"
    victim = procs[1]
    os.killpg(victim.pid, signal.SIGKILL)  # the worker and its nanny: gone for good
    victim.wait(timeout=30)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert_same_results(out, smoke_run)


def test_an_unreachable_scheduler_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Nothing listens at the address: one line naming it and the reason, exit 2."""
    from satmpc_bench.execution.backends import DaskExecutor

    monkeypatch.setattr(DaskExecutor, "CONNECT_TIMEOUT", "1s")  # not the 10 s of a real run
    r = CliRunner().invoke(app, ["run", str(CONFIGS / "smoke.yaml"), "--samples", "2",
                                 "--backend", "dask", "--scheduler", "tcp://127.0.0.1:9",
                                 "--out", str(tmp_path / "o"), "--quiet"])  # fmt: skip
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and "Traceback" not in line
    assert line.startswith("error: parallel.scheduler: cannot reach tcp://127.0.0.1:9")
