"""Installed as users install it: a wheel built from this checkout, in a fresh virtual
environment, run from a folder outside the checkout.

The venv sees this environment's third-party packages through a ``.pth`` line (a fresh
download of CasADi and friends would take minutes); the ``.pth`` files of that folder are
not processed, so the checkout's editable install stays invisible and only the wheel
provides ``satmpc_bench``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from tests.helpers import ROOT


def _run(*args: str | Path, cwd: Path, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(
        [str(a) for a in args], cwd=cwd, capture_output=True, text=True, env=env, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The venv's bin folder, with the wheel installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    # This environment has the build backend (dev extras): no isolated build environment.
    _run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "-w", tmp / "dist", ROOT, cwd=tmp)  # fmt: skip
    wheels = list((tmp / "dist").glob("satmpc_bench-*.whl"))
    assert len(wheels) == 1
    venv = tmp / "venv"
    _run(sys.executable, "-m", "venv", "--without-pip", venv, cwd=tmp)
    bin_dir = venv / "bin"
    site = _run(bin_dir / "python", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))",
                cwd=tmp).strip()  # fmt: skip
    Path(site, "outer-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    # This environment's pip installs into the venv (the venv needs no pip of its own).
    _run(sys.executable, "-m", "pip", "--python", bin_dir / "python", "install", "-q",
         "--no-deps", wheels[0], cwd=tmp)  # fmt: skip
    return bin_dir


def test_the_installed_package_is_the_wheel(installed: Path, tmp_path: Path) -> None:
    where = _run(installed / "python", "-c", "import satmpc_bench; print(satmpc_bench.__file__)",
                 cwd=tmp_path)  # fmt: skip
    assert not Path(where.strip()).is_relative_to(ROOT)
    assert "site-packages" in where


def test_packaged_configs_are_listed_and_written_out(installed: Path, tmp_path: Path) -> None:
    names = _run(installed / "satmpc-bench", "validate", "--list", cwd=tmp_path).split()
    assert {"paper", "paper-baseline", "smoke", "systems/cstr", "sweeps/horizon"} <= set(names)
    out = _run(installed / "satmpc-bench", "init", "paper", cwd=tmp_path)
    assert "paper.yaml" in out
    shipped = (ROOT / "configs" / "paper.yaml").read_text()
    assert (tmp_path / "paper.yaml").read_text() == shipped


def test_the_smoke_config_runs_by_name_outside_the_checkout(
    installed: Path, tmp_path: Path
) -> None:
    # The compiled-solver cache is the suite's (conftest): the wheel's own C sources give
    # the same cache keys as the checkout's, so nothing is compiled twice.
    _run(installed / "satmpc-bench", "run", "smoke", "--out", "run", "--quiet", cwd=tmp_path)
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["complete"] is True
    report = _run(installed / "satmpc-bench", "report", "run", "--format", "json", cwd=tmp_path)
    rep = json.loads(report)
    assert rep["distribution"]["n_feasible"] == manifest["config"]["sampling"]["n_samples"]
