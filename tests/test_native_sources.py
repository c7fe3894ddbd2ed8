"""The hand-written C programs compile without warnings under -Wall -Wextra -Wconversion.

Each program is compiled as the tool compiles it: CasADi's generated code for the paper's
problem, then the problem's defines and the ``.c`` file. Warnings in CasADi's part are
CasADi's; every line after it is ours and must be clean.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from satmpc_bench.config.problem import problem_of
from satmpc_bench.config.reading import load_config
from satmpc_bench.feasibility import quick_sqp
from satmpc_bench.native.cache import compiler, daqp_available, generated_code, include_flags
from satmpc_bench.simulation import compiled_loop as compiled_loop_module
from satmpc_bench.simulation.compiled_loop import CompiledLoop
from satmpc_bench.solvers import riccati
from tests.helpers import CONFIGS

pytestmark = pytest.mark.native

WARNING = re.compile(r"^[^:]+:(\d+):\d+: warning: (.*)$", re.M)


def _warnings_in_our_part(tmp_path: Path, name: str, functions: list, extra: str) -> list[str]:
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler")
    code = generated_code(name, functions, max_source=10**9)
    assert code is not None
    ours_from = code.count(b"\n") + 2  # the line after the separating newline
    source = tmp_path / f"{name}.c"
    source.write_bytes(code + b"\n" + extra.encode())
    warnings = ["-Wall", "-Wextra", "-Wconversion"]
    proc = subprocess.run(
        [cc, *warnings, "-fsyntax-only", *include_flags(code), str(source)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = source.read_text().splitlines()
    assert "static" in lines[ours_from - 1] or lines[ours_from - 1].startswith("#define")
    return [
        f"line {m.group(1)}: {m.group(2)}"
        for m in WARNING.finditer(proc.stderr)
        if int(m.group(1)) >= ours_from
    ]


def test_quick_sqp_c_compiles_without_warnings(tmp_path: Path) -> None:
    if not daqp_available():
        pytest.skip("CasADi without DAQP")
    problem = problem_of(load_config(CONFIGS / "paper.yaml"))
    got = quick_sqp.program(problem, 20, 1e-8, 1e-8)
    assert got is not None
    functions, extra = got
    assert _warnings_in_our_part(tmp_path, "satmpc_quick", functions, extra) == []


def test_compiled_loop_c_compiles_without_warnings(tmp_path: Path) -> None:
    problem = problem_of(load_config(CONFIGS / "paper.yaml"))
    functions, extra = CompiledLoop.program(problem)
    assert _warnings_in_our_part(tmp_path, "satmpc_loop", functions, extra) == []


def test_riccati_sqp_c_compiles_without_warnings(tmp_path: Path) -> None:
    problem = problem_of(load_config(CONFIGS / "paper.yaml"))
    for gauss_newton in (False, True):  # both programs riccati.py writes
        functions, extra = riccati.program(problem, 1e-8, 50, gauss_newton=gauss_newton)
        assert _warnings_in_our_part(tmp_path, "satmpc_riccati", functions, extra) == []


def test_a_warning_in_our_part_is_seen(tmp_path: Path) -> None:
    # The check above means something only if it sees a warning where there is one.
    problem = problem_of(load_config(CONFIGS / "paper.yaml"))
    functions, extra = CompiledLoop.program(problem)
    bad = extra + "\nstatic int satmpc_unused(int a) { int b; return a; }\n"
    found = _warnings_in_our_part(tmp_path, "satmpc_loop", functions, bad)
    assert any("unused" in w for w in found)
    narrowing = extra + "\nstatic int satmpc_narrow(double a) { int b = a; return b; }\n"
    found = _warnings_in_our_part(tmp_path, "satmpc_loop", functions, narrowing)
    assert any("conversion" in w for w in found)  # -Wconversion is on


def test_every_ctypes_binding_declares_its_argument_types() -> None:
    """ctypes without ``argtypes`` converts a Python int to a C int: a pointer or a size
    above 2**31 is cut silently. Every binding that sets a result type sets the arguments'."""
    from satmpc_bench.feasibility import quick_sqp as quick_module
    from satmpc_bench.simulation import compiled_loop

    for module in (quick_module, compiled_loop, riccati):
        text = Path(str(module.__file__)).read_text()
        assert text.count(".restype") == text.count(".argtypes") > 0, module.__name__


def test_the_quick_tests_return_codes_are_one_table() -> None:
    """quick_sqp.c's enum names every code by the QS_* value that quick_sqp.py writes from
    QuickCode: the two languages cannot disagree on what a code means."""
    c_source = (Path(str(quick_sqp.__file__)).parent / "quick_sqp.c").read_text()
    named = dict(re.findall(r"QUICK_(\w+) = QS_(\w+)", c_source))
    assert named == {code.name: code.name for code in quick_sqp.QuickCode}
    problem = problem_of(load_config(CONFIGS / "paper.yaml"))
    got = quick_sqp.program(problem, 20, 1e-8, 1e-8)
    assert got is not None
    for code in quick_sqp.QuickCode:
        assert f"#define QS_{code.name} {code.value}\n" in got[1]


def test_the_c_programs_return_named_codes() -> None:
    """No bare ``return -N;`` in the hand-written C: every failure has a name (the Riccati
    SQP's ``enum rq_code``, the quick test's ``enum satmpc_quick_code`` from QuickCode,
    the closed loop's DONE / FALLBACK from compiled_loop.py), and an enum's names have
    distinct values."""
    sources = {
        name: (Path(str(module.__file__)).parent / name).read_text()
        for module, name in (
            (riccati, "riccati_sqp.c"),
            (quick_sqp, "quick_sqp.c"),
            (compiled_loop_module, "compiled_loop.c"),
        )
    }
    for name, text in sources.items():
        assert re.findall(r"return -\d+;", text) == [], name
    enum = re.search(r"enum rq_code \{(.*?)\};", sources["riccati_sqp.c"], re.S)
    assert enum is not None
    values = [int(v) for v in re.findall(r"= (-?\d+)", enum.group(1))]
    assert len(values) >= 8 and len(set(values)) == len(values)
