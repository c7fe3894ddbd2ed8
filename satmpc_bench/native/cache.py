"""CasADi solvers as generated C, compiled once per machine into a cache folder.

CasADi's library ``sqpmethod`` times every function call it makes with ``std::clock``,
a system call of a few microseconds here, a dozen times per iteration: on this OCP that
is a sixth of a closed-loop solve. The same solver generated as C
(``Function.generate``) has no timers and fixed sparsity, and returns bit-identical
iterates (measured: every closed-loop solve of 300 paper samples, largest difference
0.0). It is compiled with the machine's C compiler (``$CC``, else ``gcc`` or ``cc``)
once, into ``$SATMPC_BENCH_CACHE`` (default ``~/.cache/satmpc-bench``) under the hash
of its source, flags and CasADi version, and loaded with ``casadi.external``.

Where no compiler is found or compiling fails, :func:`load_with_path` returns ``None`` and says
so once per process on stderr: the caller keeps the library solver (same results,
slower), never an error.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from contextvars import ContextVar
from pathlib import Path

import casadi as ca

CACHE_ENV = "SATMPC_BENCH_CACHE"
# Generated code keeps one static memory block per thread that evaluates it at once;
# compiled without this, a second memory slot (a second buffer, a second thread) crashes.
MAX_THREADS = 64
# Bytes of generated C: up to SMALL_SOURCE it is compiled with -O3; larger sources (the
# 4-state systems' solvers, 1.2-2.7 MB at N = 20) with -O1, and only where the run asks
# for it (see large_sources) or the library is in the cache already; nothing above
# MAX_SOURCE. -O1 compiles large sources in well under half of -O3's time for most of
# its speed, with bit-identical iterates (docs/performance-log.md, "SMALL_SOURCE").
SMALL_SOURCE = 500_000
MAX_SOURCE = 8_000_000
# -ffp-contract=off: no fused multiply-adds (GCC contracts by default where the target
# has them, e.g. aarch64), so the C loop's arithmetic is the Python loop's everywhere.
FLAGS = (
    "-O3", "-fPIC", "-shared", "-pthread", "-ffp-contract=off",
    f"-DCASADI_MAX_NUM_THREADS={MAX_THREADS}",
)  # fmt: skip
LARGE_FLAGS = ("-O1", *FLAGS[1:])
# A short run's flags (see quick_builds): no optimisation. A quarter of -O3's compile,
# slower solves, which a few samples never notice, and every column of a run's tables
# the same, bit for bit (no fast-math, no contraction: IEEE arithmetic in the source's
# order at any level; tests/test_compiled.py checks it). Measurements:
# docs/performance-log.md, "QUICK_FLAGS".
QUICK_FLAGS = ("-O0", *FLAGS[1:])
# ``SATMPC_BENCH_SANITIZE=1`` (``make test-sanitize``): every library is compiled with
# AddressSanitizer and UndefinedBehaviorSanitizer, stopping at the first error, into the
# cache under keys of their own. The interpreter must load the sanitizers' runtimes first
# (LD_PRELOAD; the make target does it): a memory error in the hand-written C would not
# crash a normal build, it would change numbers.
SANITIZE_ENV = "SATMPC_BENCH_SANITIZE"
SANITIZE_FLAGS = (
    "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g",
)  # fmt: skip


def _sanitized(flags: tuple[str, ...]) -> tuple[str, ...]:
    """``flags`` with the sanitizers where SANITIZE_ENV asks for them (and -O1 for -O3:
    the sanitizers' own advice, and a third of the compile)."""
    if os.environ.get(SANITIZE_ENV) != "1":
        return flags
    first = ("-O1",) if flags[:1] == ("-O3",) else flags[:1]
    return (*first, *flags[1:], *SANITIZE_FLAGS)


# May a source above SMALL_SOURCE be compiled now? Set by large_sources() around the
# building of a worker's solvers (a context variable: per thread, as workers build).
_LARGE: ContextVar[bool] = ContextVar("satmpc_bench_large_sources", default=True)


@contextlib.contextmanager
def large_sources(allowed: bool) -> Iterator[None]:
    """Within this block, compile sources above SMALL_SOURCE only if ``allowed`` (else
    such a solver is loaded from the cache when it is there, and is the library solver
    when not): such a compile pays only in a run that is long enough (see
    execution.worker.LARGE_COMPILE_MIN_SAMPLES)."""
    token = _LARGE.set(allowed)
    try:
        yield
    finally:
        _LARGE.reset(token)


# Compile what is missing with QUICK_FLAGS? Set by quick_builds() around a short run's
# builds; a library compiled with the full flags is used wherever the cache has it.
_QUICK: ContextVar[bool] = ContextVar("satmpc_bench_quick_builds", default=False)


@contextlib.contextmanager
def quick_builds(quick: bool) -> Iterator[None]:
    """Within this block with ``quick``, a library missing from the cache is compiled
    without optimisation (QUICK_FLAGS, a quarter of -O3's compile time, the same numbers):
    a run of a few samples waits seconds for an -O3 compile that its solves never pay back.
    A fully optimised library already in the cache is preferred; a long run (``quick``
    False) compiles its own, fully optimised, and never uses a quick one."""
    token = _QUICK.set(quick)
    try:
        yield
    finally:
        _QUICK.reset(token)


@contextlib.contextmanager
def build_rules(rules: tuple[bool, bool]) -> Iterator[None]:
    """Both rules of a run's builds at once: (large_sources, quick_builds)."""
    with large_sources(rules[0]), quick_builds(rules[1]):
        yield


def current_build_rules() -> tuple[bool, bool]:
    """This thread's (large_sources, quick_builds) rules: for a solver built later (when
    first needed), outside the worker's build, under the same rules."""
    return _LARGE.get(), _QUICK.get()


# Set by compile_ahead(): a build that skips, rather than waits for, a library another
# process is compiling now (see execution.worker.warm_up). Its value records whether the
# build has met a library missing from the cache yet.
_AHEAD: ContextVar[dict[str, bool] | None] = ContextVar("satmpc_bench_compile_ahead", default=None)


class NothingToCompileAheadError(Exception):
    """A compile-ahead build met a cached library before any missing one: the problem's
    solvers are compiled already, the throwaway build would only cost time."""


@contextlib.contextmanager
def compile_ahead() -> Iterator[None]:
    """Within this block, a library that another process is compiling is skipped (the
    library solver stands in) instead of waited for: a throwaway build in a second worker
    then compiles the libraries the first has not reached, in parallel with it. A build
    outside the block waits as usual, so what a worker solves with is the same. Where the
    first library the build meets is in the cache, it stops at once
    (:class:`NothingToCompileAheadError`): a warm cache pays nothing for it."""
    token = _AHEAD.set({"met_missing": False})
    try:
        yield
    finally:
        _AHEAD.reset(token)


def large_sources_allowed() -> bool:
    """Whether this thread may compile sources above SMALL_SOURCE now (see large_sources):
    for a solver built later, outside the block, under the same rule."""
    return _LARGE.get()


def flags_for(code: bytes, quick: bool = False) -> tuple[str, ...]:
    """The compiler flags for this much generated C (see SMALL_SOURCE), or a short run's
    (``quick``: see quick_builds)."""
    if quick:
        return _sanitized(QUICK_FLAGS)
    return _sanitized(FLAGS if len(code) <= SMALL_SOURCE else LARGE_FLAGS)


CASADI_VERSION = str(getattr(ca, "__version__", "unknown"))
_NOTED: set[str] = set()
_SOURCE_BYTES: dict[Path, int] = {}  # per library built or loaded here: its C's size
_LOCK = threading.Lock()


def cache_dir() -> Path:
    """Where compiled solvers live: ``$SATMPC_BENCH_CACHE``, else the user's cache."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "satmpc-bench"


def compiler() -> str | None:
    """The C compiler to use: ``$CC`` (which must exist), else gcc, else cc."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def say(line: str) -> None:
    """One line on stderr in one write: the workers and the driver share the terminal,
    and print's text and newline, written apart, interleave between processes (seen: two
    notes on one line, then an empty one)."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def note(reason: str) -> None:
    """One line on stderr per reason and process: the fast path is off, not broken."""
    with _LOCK:
        if reason in _NOTED:
            return
        _NOTED.add(reason)
    say(f"satmpc-bench: {reason}; CasADi's library solver is used instead")


def _daqp_paths() -> tuple[Path, Path]:
    """DAQP's headers and static library, as CasADi's wheel ships them."""
    root = Path(ca.__file__).parent
    return root / "include", root / "libdaqpstat.a"


def daqp_available() -> bool:
    """Can generated code that calls DAQP (CasADi's ``daqp`` QP solver) be compiled here?"""
    include, lib = _daqp_paths()
    return (include / "daqp" / "api.h").is_file() and lib.is_file()


def _link_flags(code: bytes) -> tuple[str, ...]:
    """What the generated code needs beyond libm: DAQP where it calls it."""
    if b"#include <daqp/" not in code:
        return ()
    include, lib = _daqp_paths()
    return (f"-I{include}", str(lib))


def _compile(
    cc: str, source: Path, target: Path, flags: Sequence[str], link: Sequence[str]
) -> str | None:
    """Compile ``source`` into ``target`` atomically; the compiler's first error line."""
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        # The compiler without the interpreter's preloads (make test-sanitize preloads
        # the sanitizers' runtimes, whose allocator slows gcc itself down).
        env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
        proc = subprocess.run(
            [cc, *flags, str(source), "-o", tmp, *link, "-lm"],
            capture_output=True,
            text=True,
            check=False,
            env=env,
        )
        if proc.returncode != 0:
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            errors = [line for line in lines if "error" in line] or lines
            return errors[0][:200] if errors else f"exit code {proc.returncode}"
        os.replace(tmp, target)  # readers see no file or a whole one
        return None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


SECONDS_PER_MB = {QUICK_FLAGS[0]: 2.3, LARGE_FLAGS[0]: 6.0, FLAGS[0]: 8.0}


def _ensure(
    cc: str,
    src: Path,
    target: Path,
    lock_file: Path,
    flags: Sequence[str],
    link: Sequence[str],
    replace: bool = False,
) -> bool:
    """``target`` compiled from ``src`` with ``flags`` and ``link`` (anew with ``replace``),
    by one process at a time; False, with a note, when the compiler fails."""
    with open(lock_file, "w") as lock:
        try:  # released when the file closes
            fcntl.flock(lock, fcntl.LOCK_EX | (fcntl.LOCK_NB if _AHEAD.get() is not None else 0))
        except BlockingIOError:
            return False  # compile_ahead: another process compiles it now (no note)
        if replace:
            target.unlink(missing_ok=True)
        if target.exists():
            return True
        size = src.stat().st_size
        # A wait the user should not sit through silently: say what it is and how long
        # (SECONDS_PER_MB, by flag level: docs/performance-log.md, "SECONDS_PER_MB").
        seconds = SECONDS_PER_MB.get(flags[0], 8) * size / 1e6
        if seconds >= 0.5:
            say(
                f"satmpc-bench: compiling {target.name.split('-')[0]} ({size / 1e6:.2f} MB of "
                f"generated C, {Path(cc).name} {flags[0]}, about {max(seconds, 1):.0f} s; once "
                "per machine and model)"
            )
        error = _compile(cc, src, target, flags, link)
    if error is not None:
        note(f"compiling the generated solver failed ({error})")
        return False
    return True


def library(
    name: str,
    functions: Sequence[ca.Function],
    extra: str = "",
    max_source: int = MAX_SOURCE,
    replace: bool = False,
    identity: bytes | None = None,
) -> Path | None:
    """The shared library of ``functions`` as generated C, plus ``extra`` C source
    appended to it, from the cache (compiled if missing, anew with ``replace``); None
    where it cannot be had (with a note) or the source is too large (silently).

    ``identity``: bytes that determine ``functions`` (what CasADi derives them from),
    cheaper to have than their serialisation, for the cache's index (see CODEGEN_OPTIONS)."""
    cc = compiler()
    if cc is None:
        note("no C compiler found (set CC, or install gcc)")
        return None
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    quick = _QUICK.get()
    full_index = None if replace else _index_file(folder, name, functions, extra, cc, identity)
    full_index, quick_index = _tiers(full_index)  # a fully optimised library first
    for index in (full_index, quick_index):
        known = _indexed(index, max_source)
        if known is not None:
            return known
    ahead = _AHEAD.get()
    if ahead is not None:
        ahead["met_missing"] = True
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / f"{name}.c"
        code = generated_code(name, functions, max_source)
        if code is None:  # a choice, not a problem: no note
            return None
        if extra:
            code += b"\n" + extra.encode()
        src.write_bytes(code)
        # DAQP's paths are the venv's, not part of the key: its headers and library come
        # with CasADi, whose version is (a fresh clone's venv reuses the machine's cache).
        link = _link_flags(code)
        full = _target(folder, name, code, flags_for(code), link, cc)
        flags = flags_for(code, quick and not full.exists())
        target = _target(folder, name, code, flags, link, cc)
        if len(code) > SMALL_SOURCE and not _LARGE.get() and not target.exists():
            return None  # not worth its compile in this run: the library solver (no note)
        lock_file = target.with_suffix(".lock")
        if not _ensure(cc, src, target, lock_file, flags, link, replace=replace):
            return None
        _SOURCE_BYTES[target] = len(code)
        index = full_index if target == full else quick_index  # the tier compiled
        if index is not None:
            _write_index(index, target, len(code))
        return target


def _target(
    folder: Path, name: str, code: bytes, flags: Sequence[str], link: Sequence[str], cc: str
) -> Path:
    """The library file of ``code`` compiled with ``flags``: named after the hash of all
    that determines its machine code."""
    key_flags = " ".join((*flags, "daqp" if link else "")).encode()
    parts = [code, key_flags, CASADI_VERSION.encode(), Path(cc).name.encode()]
    key = hashlib.sha256(b"\0".join(parts)).hexdigest()[:24]
    return folder / f"{name}-{key}.so"


# The generated code is a function of the CasADi functions it is generated from (their
# serialisation: graph, options, nested solvers), the code generator's options and
# CasADi's version. Generating it only to hash it was a good part of each worker's start
# on a 4-state system (1.2 MB of C for one solver); serialising the same functions takes
# a third of that (docs/performance-log.md, "the cache's index"). So an index file,
# named after that hash, points to the library the code was compiled into; the library
# itself stays named after the code's hash, and a missing index or library falls back to
# generating the code.
CODEGEN_OPTIONS = {"with_header": False, "thread_safe": True}


def _index_file(
    folder: Path,
    name: str,
    functions: Sequence[ca.Function],
    extra: str,
    cc: str,
    identity: bytes | None = None,
) -> Path | None:
    """The index file of these functions' fully optimised library."""
    try:
        parts = [identity] if identity is not None else [f.serialize().encode() for f in functions]
    except RuntimeError:  # a function CasADi cannot serialise: no index, the code decides
        return None
    meta = repr(
        (name, sorted(CODEGEN_OPTIONS.items()), FLAGS, LARGE_FLAGS, CASADI_VERSION, Path(cc).name)
    ) + " ".join(_sanitized(()))
    key = hashlib.sha256(b"\0".join([*parts, extra.encode(), meta.encode()])).hexdigest()
    return folder / f"{name}-{key[:24]}.index"


def _quick_index(full: Path) -> Path:
    """The index of the same functions' QUICK_FLAGS library, beside the full one (named
    from it and the quick flags: the functions are serialised once per lookup)."""
    tag = hashlib.sha256(repr(QUICK_FLAGS).encode()).hexdigest()[:8]
    return full.with_name(f"{full.stem}-quick{tag}.index")


def _tiers(full: Path | None) -> tuple[Path | None, Path | None]:
    """(the full index, the quick one where this thread builds quick, else None)."""
    return full, (_quick_index(full) if full is not None and _QUICK.get() else None)


def indexed(name: str, identity: bytes, extra: str = "") -> Path | None:
    """The library :func:`library` would return for functions of this ``identity``, where
    this machine's cache has it already (else None): a caller that finds it needs not
    build the functions at all."""
    cc = compiler()
    if cc is None:
        return None
    for index in _tiers(_index_file(cache_dir(), name, (), extra, cc, identity)):
        known = _indexed(index, MAX_SOURCE)
        if known is not None:
            return known
    return None


def _indexed(index: Path | None, max_source: int) -> Path | None:
    """The library an index file points to, where both exist and the code it was
    compiled from is no larger than ``max_source``."""
    if index is None:
        return None
    try:
        target_name, size_text = index.read_text().split()
        size = int(size_text)
    except (OSError, ValueError):
        return None
    target = index.with_name(target_name)
    if size > max_source or not target.exists():
        return None
    ahead = _AHEAD.get()
    if ahead is not None and not ahead["met_missing"]:
        raise NothingToCompileAheadError
    _SOURCE_BYTES[target] = size
    return target


def _write_index(index: Path, target: Path, size: int) -> None:
    """Best effort (a read-only cache only means generating the code next time)."""
    with contextlib.suppress(OSError):
        fd, tmp = tempfile.mkstemp(suffix=".index", dir=index.parent)
        with os.fdopen(fd, "w") as out:
            out.write(f"{target.name} {size}\n")
        os.replace(tmp, index)


def generated_code(
    name: str, functions: Sequence[ca.Function], max_source: int = MAX_SOURCE
) -> bytes | None:
    """CasADi's C for ``functions`` in one file, or None where it exceeds ``max_source``."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / f"{name}.c"
        # thread_safe: the generated code checks out a memory slot at every call of a
        # nested function (each QP of an SQP); unguarded, two threads (a Dask worker's)
        # can take the same slot (seen: DAQP's workspace, a segfault).
        try:
            gen = ca.CodeGenerator(src.name, CODEGEN_OPTIONS)
        except RuntimeError:  # a CasADi without the option: generated code unguarded
            gen = ca.CodeGenerator(src.name, {"with_header": False})
        for function in functions:
            gen.add(function)
        gen.generate(f"{tmp}{os.sep}")  # a folder prefix; the file name must be plain C
        code = src.read_bytes()
    return code if len(code) <= max_source else None


def source_bytes(target: Path) -> int | None:
    """How large the generated C of a library this process built or loaded was."""
    return _SOURCE_BYTES.get(target)


def include_flags(code: bytes) -> tuple[str, ...]:
    """The compiler's include flags for this code (DAQP's headers where it calls DAQP)."""
    return tuple(f for f in _link_flags(code) if f.startswith("-I"))


def fingerprint(*parts: bytes | str) -> str:
    """A short digest of what a self-check compares against (the problem and options)."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode() if isinstance(part, str) else part)
        h.update(b"\0")
    return h.hexdigest()[:16]


def _marker(target: Path, key: str) -> Path:
    return target.with_name(f"{target.name}.checked-{key}")


def checked(target: Path, key: str) -> bool:
    """Did a self-check already pass for this compiled library against the solver that
    ``key`` fingerprints? The library's name carries the hash of its source, flags and
    CasADi version, and the check compares it with that CasADi's deterministic library
    solver at fixed states, so a pass holds for every later process on the machine."""
    return _marker(target, key).exists()


def mark_checked(target: Path, key: str) -> None:
    """Record a passed self-check beside the library (best effort: a read-only cache
    only means checking again next time)."""
    with contextlib.suppress(OSError):
        _marker(target, key).touch()


def passes_self_check(target: Path, key: str, check: Callable[[], bool]) -> bool:
    """Has the compiled code in ``target`` passed its self-check ``key`` on this machine
    before, or does ``check()`` pass now (then remembered)? Compiled code is used only
    where it agrees with CasADi's library solver; the check costs a few solves, so a
    machine runs it once per library file and problem."""
    if checked(target, key):
        return True
    if not check():
        return False
    mark_checked(target, key)
    return True


def checked_oracles(
    name: str,
    identity: bytes,
    key: str,
    plain: Callable[[], ca.Function],
    oracles: Sequence[str],
    with_library: Callable[[Path], ca.Function | None],
    same: Callable[[ca.Function, ca.Function], bool],
) -> tuple[ca.Function, bool]:
    """A solver with its ``oracles`` (functions CasADi builds for it, by name) as compiled
    C, and whether they are: (``with_library(path)``, True) where this machine's cache has
    them under ``identity`` and their self-check ``key`` passed before, or where they can be
    compiled now (large sources allowed in this run) and ``same(plain, fast)`` holds; else
    (``plain()``, False). The library solver is built only where it is needed: as the
    source of the functions, or as what the self-check compares with."""
    known = indexed(name, identity)
    if known is not None and checked(known, key):
        fast = with_library(known)
        if fast is not None:
            return fast, True
    solver = plain()
    if not large_sources_allowed():
        # A short run (large_sources): compiling (longest for van de Vusse's derivatives)
        # would not pay for itself in the solves it has.
        return solver, False
    path = library(name, [solver.get_function(f) for f in oracles], identity=identity)
    fast = None if path is None else with_library(path)
    if fast is None or path is None:
        return solver, False
    if passes_self_check(path, key, lambda: same(solver, fast)):
        return fast, True
    return solver, False


def load_with_path(
    function: ca.Function, max_source: int = MAX_SOURCE, identity: bytes | None = None
) -> tuple[ca.Function, Path] | None:
    """``function`` as compiled generated C (from the cache, compiled if missing) and the
    shared library it lives in, or None.

    Processes on one machine share the cache: a lock file makes one of them compile
    while the others wait for it, then load the same file. A source larger than
    ``max_source`` bytes is not compiled, nor one above SMALL_SOURCE outside
    :func:`large_sources` (silently: the library solver is the designed answer there).
    Whether a compiled solver is used at all is its self-check's decision
    (BufferedSqp._agrees), per machine and problem.
    """
    name = function.name()
    try:
        target = library(name, [function], max_source=max_source, identity=identity)
        if target is None:
            return None
        try:
            return ca.external(name, str(target)), target
        except RuntimeError:
            # A damaged file in the cache (a disk full, a killed copy): compile anew.
            target = library(
                name, [function], max_source=max_source, replace=True, identity=identity
            )
            return None if target is None else (ca.external(name, str(target)), target)
    except (OSError, RuntimeError) as err:  # an unwritable cache, a broken library file
        note(f"the compiled solver is unavailable ({type(err).__name__}: {err})")
        return None
