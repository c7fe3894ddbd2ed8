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
from tests.helpers import CONFIGS, ROOT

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


# The three hand-written programs: (package folder, name, its #defines and arrays as the
# tool writes them for the paper's problem).
def _programs() -> list[tuple[str, str, str]]:
    problem = problem_of(load_config(CONFIGS / "paper.yaml"))
    out = [
        ("solvers", "riccati_sqp", riccati.program(problem, 1e-8, 50)[1]),
        ("simulation", "compiled_loop", CompiledLoop.program(problem)[1]),
    ]
    got = quick_sqp.program(problem, 20, 1e-8, 1e-8)
    if got is not None:
        out.append(("feasibility", "quick_sqp", got[1]))
    return out


PACKAGE = ROOT / "satmpc_bench"
REQUIRED = re.compile(r"^#ifndef (\w+)\n#error", re.M)
KIND = re.compile(r'^#error "\w+\.c needs (\w+), (a double|an integer) \(', re.M)
ARRAY_DOC = re.compile(r"^ \*   array ([\w ]+?) (\w+): ", re.M)
WRITTEN = re.compile(r"^#define (\w+)", re.M)
WRITTEN_ARRAY = re.compile(r"^static const ([\w ]+?) (\w+)\[\]", re.M)


def _header(folder: str, name: str) -> str:
    return (PACKAGE / folder / f"{name}.h").read_text()


@pytest.mark.parametrize("index", [0, 1, 2])
def test_the_macros_and_arrays_the_tool_writes_are_what_the_header_asks_for(index: int) -> None:
    """Each program's header lists the macros (#ifndef / #error) and constant arrays it
    needs; the Python that writes them before it writes exactly those (the compiled
    loop's index macros come from compiled_loop.py's tables, checked below)."""
    programs = _programs()
    if index >= len(programs):
        pytest.skip("CasADi without DAQP: no quick test program")
    folder, name, source = programs[index]
    header = _header(folder, name)
    written_part = source.split(f"/* {name}.h:")[0]  # the defines, before the header
    written = set(WRITTEN.findall(written_part))
    if name == "compiled_loop":
        written = {m for m in written if not re.match(r"[IDP]_", m)}
    assert written == set(REQUIRED.findall(header))
    assert sorted(WRITTEN_ARRAY.findall(written_part)) == sorted(ARRAY_DOC.findall(header))
    assert f'#include "{name}.h"' not in source  # the header is in the source, inlined


def test_the_compiled_loops_index_names_are_its_tables() -> None:
    """Every I_, D_ and P_ name compiled_loop.c uses is a name of INTS, DOUBLES or
    POINTERS (the one place the buffers' layout is listed)."""
    text = (PACKAGE / "simulation" / "compiled_loop.c").read_text()
    ints = set(re.findall(r"\bIV\((\w+)\)", text)) | set(re.findall(r"\bI_(\w+)", text))
    doubles = set(re.findall(r"\bD_(\w+)", text))
    pointers = set(re.findall(r"\bPTR\([^,]+, (\w+)\)", text)) | set(re.findall(r"\bP_(\w+)", text))
    ints, pointers = ints - {"name"}, pointers - {"name"}  # (the macros' own parameter)
    assert ints and doubles and pointers
    assert ints <= set(compiled_loop_module.INTS)
    assert doubles <= set(compiled_loop_module.DOUBLES)
    assert pointers <= set(compiled_loop_module.POINTERS)


@pytest.mark.parametrize(
    ("folder", "name"),
    [("solvers", "riccati_sqp"), ("feasibility", "quick_sqp"), ("simulation", "compiled_loop")],
)
def test_each_c_program_compiles_on_its_own(tmp_path: Path, folder: str, name: str) -> None:
    """With nothing but what its header asks for (a placeholder for each macro and array,
    CasADi's two types), the .c file compiles, warning-free under -Wall -Wextra
    -Wconversion -Werror: its header's list is complete, and no array it lists is unused."""
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler")
    header = _header(folder, name)
    lines = ["typedef long long casadi_int;", "typedef double casadi_real;",
             "#define CASADI_SYMBOL_EXPORT"]  # fmt: skip
    kinds = dict(KIND.findall(header))
    assert set(kinds) == set(REQUIRED.findall(header))  # each says what it is
    lines += [f"#define {m} {'0.5' if k == 'a double' else '2'}" for m, k in kinds.items()]
    lines += [f"static const {t} {a}[] = {{0}};" for t, a in ARRAY_DOC.findall(header)]
    if name == "compiled_loop":
        for prefix, names in (("I", compiled_loop_module.INTS),
                              ("D", compiled_loop_module.DOUBLES),
                              ("P", compiled_loop_module.POINTERS)):  # fmt: skip
            lines += [f"#define {prefix}_{k} {i}" for i, k in enumerate(names)]
    config = tmp_path / "config.h"
    config.write_text("\n".join(lines) + "\n")
    source = PACKAGE / folder / f"{name}.c"
    flags = ["-Wall", "-Wextra", "-Wconversion", "-Werror"]
    proc = subprocess.run(
        [cc, *flags, "-c", "-include", str(config), f"-I{source.parent}", str(source),
         "-o", str(tmp_path / f"{name}.o")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    # And the check means something: without one macro the header asks for, it fails.
    first = REQUIRED.findall(header)[0]
    config.write_text(re.sub(rf"^#define {first} .*\n", "", config.read_text(), flags=re.M))
    proc = subprocess.run(
        [cc, *flags, "-fsyntax-only", "-include", str(config), f"-I{source.parent}", str(source)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode != 0 and f"needs {first}" in proc.stderr
