"""The Dask backend: LocalCluster, an external scheduler, and a worker lost mid-run."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from satmpc_bench.config import apply_overrides
from satmpc_bench.runner import run_experiment

from .conftest import CONFIGS, ROOT
from .test_robustness import assert_same_results

pytest.importorskip("distributed")

DASK = str(Path(sys.executable).parent / "dask")


def test_local_cluster_equals_loky(smoke_run: Path, smoke_exp: Any, tmp_path: Path) -> None:
    out = tmp_path / "dask"
    run_experiment(apply_overrides(smoke_exp, backend="dask", jobs=2), out, progress=False)
    assert_same_results(out, smoke_run)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    # Own session, so the whole process group (nanny and worker) can be killed.
    return subprocess.Popen(
        [DASK, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True, cwd=ROOT,
    )  # fmt: skip


def _wait_for_workers(address: str, n: int) -> None:
    from distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(n, timeout=60)


@pytest.fixture()
def cluster() -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    """A scheduler and two single-process workers on loopback, as separate processes."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_spawn("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard")]
    time.sleep(1.0)
    for _ in range(2):
        procs.append(_spawn("worker", address, "--nthreads", "1", "--nworkers", "1",
                            "--no-dashboard", "--host", "127.0.0.1"))  # fmt: skip
    try:
        _wait_for_workers(address, 2)
        yield address, procs
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)


def _run_cli(out: Path, address: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "satmpc_bench", "run", str(CONFIGS / "smoke.yaml"), "--out",
         str(out), "--scheduler", address, "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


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
