"""The compiled solver path: same answers as the library solver, and every way it can
be unavailable ends in the library solver with one line on stderr, never an error."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from satmpc_bench.core.problem import Problem, cold_guess
from satmpc_bench.native import cache as compiled
from satmpc_bench.simulation.closed_loop import closed_loop
from satmpc_bench.solvers import buffered
from satmpc_bench.solvers.buffered import BufferedSqp
from satmpc_bench.solvers.nlp import build_nlp
from satmpc_bench.solvers.sqp import SqpSolver
from tests.helpers import STATES

pytestmark = pytest.mark.native  # needs a C compiler: skipped without one


@pytest.fixture(autouse=True)
def _fresh_notes() -> None:
    compiled._NOTED.clear()  # each test sees its own one-line notes


def compile_calls(monkeypatch: pytest.MonkeyPatch, cache: Path) -> list[list[str]]:
    """A fresh compile cache, and the compiler command lines run from now on."""
    monkeypatch.setenv(compiled.CACHE_ENV, str(cache))
    calls: list[list[str]] = []
    run = compiled.subprocess.run

    def spy(cmd: list[str], **kwargs: object) -> object:
        calls.append(cmd)
        return run(cmd, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr(compiled.subprocess, "run", spy)
    return calls


def test_compiled_equals_library_on_cold_and_warm_solves(problem: Problem) -> None:
    lib, gen = SqpSolver(problem), SqpSolver(problem, compiled=True)
    assert gen.compiled and not lib.compiled
    for x0 in STATES:
        x = np.array(x0)
        a, b = lib.solve(x), gen.solve(x)
        assert a.success and b.success, (a.status, b.status)
        # The same algorithm on the same data: measured bit-identical; 1e-12 leaves room
        # for a compiler's reassociation, far below any tolerance of the study.
        np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-12)  # type: ignore[arg-type]
        assert b.iterations == -1 and a.iterations > 0  # no statistics in generated code
        ta = closed_loop(problem, lib, x, "classic", first=a, warm_start=True)
        tb = closed_loop(problem, gen, x, "classic", first=b, warm_start=True)
        assert ta.status == tb.status == "ok"
        assert (ta.n_nlp, ta.n_steps) == (tb.n_nlp, tb.n_steps)
        np.testing.assert_allclose(tb.u, ta.u, rtol=0, atol=1e-12)


def test_a_failed_solve_is_reported_as_failed(problem: Problem) -> None:
    # One iteration cannot converge from a cold start: the fused convergence test says so.
    lib, gen = SqpSolver(problem, max_iter=1), SqpSolver(problem, max_iter=1, compiled=True)
    assert gen.compiled
    x = np.array(STATES[0])
    assert not lib.solve(x).success
    sol = gen.solve(x)
    assert not sol.success and sol.status == "not_converged"


def test_compiled_once_then_loaded_from_the_cache(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    SqpSolver(problem, compiled=True)
    files = sorted(tmp_path.glob("*.so"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    assert SqpSolver(problem, compiled=True).compiled
    assert sorted(tmp_path.glob("*.so")) == files and files[0].stat().st_mtime_ns == stamp


def test_a_passed_self_check_is_remembered_per_library_and_problem(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The second process on a machine trusts the first one's self-check of the same
    library for the same problem; another problem (options) checks again."""
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    first = SqpSolver(problem, compiled=True)
    assert first.compiled
    markers = sorted(p.name for p in tmp_path.glob("*.checked-*"))
    assert len(markers) == 1 and markers[0].startswith(first.generated[0].name)  # type: ignore[index]

    def no_check(*args: object) -> bool:
        raise AssertionError("the self-check ran again")

    monkeypatch.setattr(BufferedSqp, "_agrees", no_check)
    again = SqpSolver(problem, compiled=True)
    assert again.compiled
    np.testing.assert_array_equal(again.solve(np.array(STATES[0])).u,
                                  first.solve(np.array(STATES[0])).u)  # fmt: skip
    with pytest.raises(AssertionError, match="ran again"):
        SqpSolver(problem, tol=1e-9, compiled=True)  # other options: checked anew


def test_no_compiler_means_the_library_solver_and_one_note(
    problem: Problem,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler")
    a, b = SqpSolver(problem, compiled=True), SqpSolver(problem, compiled=True)
    assert not a.compiled and not b.compiled
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "satmpc-bench: no C compiler found (set CC, or install gcc); "
        "CasADi's library solver is used instead"
    ]
    x = np.array(STATES[1])
    assert a.solve(x).success


def test_a_compiler_error_means_the_library_solver(
    problem: Problem,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: error: broken toolchain' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(fake))
    assert not SqpSolver(problem, compiled=True).compiled
    err = capsys.readouterr().err
    assert "compiling the generated solver failed (cc: error: broken toolchain)" in err
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half-written is left


def test_a_short_run_compiles_at_o0_and_gets_the_same_numbers_bit_for_bit(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """quick_builds: a few samples wait for -O0, not -O3; the iterates are the same bits
    (no fast-math, no contraction). A long run compiles -O3 and never takes the -O0
    library; a short run takes an -O3 library wherever the cache has one."""
    calls = compile_calls(monkeypatch, tmp_path / "cache")
    with compiled.quick_builds(True):
        quick = SqpSolver(problem, compiled=True)
    assert quick.compiled and len(calls) == 1 and "-O0" in calls[0]
    full = SqpSolver(problem, compiled=True)  # outside the block: a long run's build
    assert full.compiled and len(calls) == 2 and "-O3" in calls[1]
    for x0 in STATES:
        a, b = full.solve(np.array(x0)), quick.solve(np.array(x0))
        assert a.success and b.success, (a.status, b.status)
        np.testing.assert_array_equal(b.w, a.w)
        ta = closed_loop(problem, full, np.array(x0), "reuse", first=a, warm_start=True)
        tb = closed_loop(problem, quick, np.array(x0), "reuse", first=b, warm_start=True)
        assert ta.status == tb.status == "ok"
        np.testing.assert_array_equal(tb.u, ta.u)
        np.testing.assert_array_equal(tb.x, ta.x)
    with compiled.quick_builds(True):  # the -O3 library is in the cache now: taken
        again = SqpSolver(problem, compiled=True)
    assert again.compiled and len(calls) == 2
    assert again.generated is not None and again.generated == full.generated


def test_large_sources_are_not_compiled(
    problem: Problem, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(compiled, "MAX_SOURCE", 1000)
    monkeypatch.setattr(compiled.load_with_path, "__defaults__", (1000, None))
    assert not SqpSolver(problem, compiled=True).compiled
    assert capsys.readouterr().err == ""  # the designed path for large problems: no note


def test_a_large_source_compiles_at_o1_only_where_the_run_asks(
    problem: Problem,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The paper's solver stands in for a 4-state one: everything above 1000 bytes is large.
    monkeypatch.setattr(compiled, "SMALL_SOURCE", 1000)
    calls = compile_calls(monkeypatch, tmp_path / "cache")
    with compiled.large_sources(False):  # a short run: not worth its compile
        assert not SqpSolver(problem, compiled=True).compiled
    assert calls == [] and not list((tmp_path / "cache").glob("*.so"))
    assert capsys.readouterr().err == ""  # a choice, not a problem: no note
    with compiled.large_sources(True):
        gen = SqpSolver(problem, compiled=True)
    assert gen.compiled and len(calls) == 1
    assert "-O1" in calls[0] and "-O3" not in calls[0] and "-ffp-contract=off" in calls[0]
    said = capsys.readouterr().err.splitlines()  # a long wait is named, in one line
    assert len(said) == 1 and said[0].startswith("satmpc-bench: compiling ocp_sqp_kkt (")
    assert "MB of generated C" in said[0] and said[0].endswith("once per machine and model)")
    with compiled.large_sources(False):  # in the cache now: a short run uses it too
        again = SqpSolver(problem, compiled=True)
    assert again.compiled and len(calls) == 1
    lib = SqpSolver(problem)
    for x0 in STATES:
        a, b = lib.solve(np.array(x0)), again.solve(np.array(x0))
        assert a.success and b.success
        # -O1 against the library: the same algorithm and arithmetic (no contraction).
        np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-12)  # type: ignore[arg-type]


def test_a_compiled_solve_that_stalls_at_a_kkt_point_is_accepted_as_the_library_accepts_it(
    problem: Problem,
) -> None:
    """The library accepts a stalled iterate whose dual residual is small relative to the
    objective's gradient (BufferedSqp._converged_to_precision); generated code reports
    no stall, so such an iterate is handed to the library solver to confirm."""
    # The paper's OCP with weights 100 times larger: gradients above 1, as the pendulum's.
    big = dataclasses.replace(
        problem, Q=problem.Q * 1e2, R=problem.R * 1e2, P=problem.P * 1e2, alpha=problem.alpha * 1e2
    )
    opts = {"hessian_approximation": "exact", "tol_pr": 1e-10, "tol_du": 1e-10,
            "min_step_size": 1e-20}  # fmt: skip
    sqp = BufferedSqp(big, "ocp_sqp", compiled=True, **opts)
    assert sqp.compiled and sqp.stall_check is sqp
    # Scaling the objective (and the terminal constraint x'Px <= alpha with it) keeps
    # the minimiser and scales the multipliers but the terminal one's: the paper's
    # solution is the scaled problem's.
    x0 = np.array(STATES[0])
    own = BufferedSqp(problem, "ocp_sqp", **opts)
    w, ok, *_ = own(cold_guess(problem, x0), x0)
    assert ok
    lam_w, lam_g, g = own.lam_w * 1e2, own.lam_g * 1e2, own.g * 1.0
    lam_g[-1], g[-1] = own.lam_g[-1], own.g[-1] * 1e2
    kkt = np.array([0.0, 1.0])  # as the compiled test left it: the absolute dual test failed
    # A dual residual of 1e-9 on one input: fails the absolute test (1e-10), passes
    # the scaled one (1e-10 |grad f|, |grad f| > 10): the library, warm there, accepts it.
    moved = lam_w.copy()
    moved[0] += 1e-9
    assert sqp.confirms_stall(w, g, moved, lam_g, kkt, x0)
    np.testing.assert_allclose(sqp.w, w, rtol=0, atol=1e-9)  # the library's answer: w
    # Too far from stationarity for the scaled test: refused without a solve.
    moved[0] = lam_w[0] + 1e-3
    assert not sqp.confirms_stall(w, g, moved, lam_g, kkt, x0)
    # A primal violation, or a non-finite iterate, is never accepted.
    assert not sqp.confirms_stall(w, g, lam_w, lam_g, np.array([1e-6, 0.0]), x0)
    bad = w.copy()
    bad[0] = np.nan
    assert not sqp.confirms_stall(bad, g, lam_w, lam_g, kkt, x0)
    # The library solver itself has no one to ask.
    assert BufferedSqp(big, "ocp_sqp", **opts).stall_check is None


def test_a_disagreeing_compiled_solver_is_not_used(
    problem: Problem, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The generated solver of another problem (a smaller terminal set) stands in for a
    # code generator that got this one wrong: the self-check must refuse it.
    other = dataclasses.replace(problem, alpha=problem.alpha / 4)
    wrong = BufferedSqp(
        other,
        "ocp_sqp",
        compiled=True,
        hessian_approximation="exact",
        tol_pr=1e-10,
        tol_du=1e-10,
        min_step_size=1e-20,
    )
    assert wrong.compiled
    real = compiled.load_with_path

    def load_other(function: object, *args: object, **kwargs: object) -> object:
        fn = wrong._with_kkt(*build_nlp(other))
        return real(fn)

    monkeypatch.setattr(buffered, "compiled_solver", load_other)
    solver = SqpSolver(problem, compiled=True)
    assert not solver.compiled
    assert "disagrees with the library solver" in capsys.readouterr().err
    assert solver.solve(np.array(STATES[0])).success


def test_a_damaged_cache_file_is_compiled_anew(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    SqpSolver(problem, compiled=True)
    (so,) = tmp_path.glob("*.so")
    damaged = tmp_path / "damaged"
    damaged.write_bytes(b"not a shared library")
    damaged.replace(so)  # a new file (inode): this process may still map the old one
    assert SqpSolver(problem, compiled=True).compiled
    assert so.stat().st_size > 1000  # replaced by a real library


def test_an_unwritable_cache_means_the_library_solver(
    problem: Problem,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    monkeypatch.setenv(compiled.CACHE_ENV, str(blocker / "cache"))
    assert not SqpSolver(problem, compiled=True).compiled
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the compiled solver is unavailable" in err[0]


def test_a_cached_library_is_found_without_generating_its_code_again(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The index file (named after the functions' serialisation) points to the library, so
    # a worker's start skips generating megabytes of C only to hash them.
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    SqpSolver(problem, compiled=True)
    (index,) = tmp_path.glob("*.index")
    (so,) = tmp_path.glob("*.so")
    assert index.read_text().split()[0] == so.name

    def no_codegen(*args: object, **kwargs: object) -> bytes:
        raise AssertionError("generated the code of a library the index points to")

    with monkeypatch.context() as m:
        m.setattr(compiled, "generated_code", no_codegen)
        assert SqpSolver(problem, compiled=True).compiled
    # Without the index (or its library) the code decides, as before.
    index.unlink()
    assert SqpSolver(problem, compiled=True).compiled
    assert [p.name for p in tmp_path.glob("*.so")] == [so.name] and index.exists()


def test_ipopt_with_compiled_functions_takes_the_library_ipopts_iterates(
    problem: Problem,
) -> None:
    from satmpc_bench.solvers.ipopt import IpoptSolver

    lib, fast = IpoptSolver(problem), IpoptSolver(problem, compiled=True)
    assert fast.compiled and not lib.compiled
    for x0 in STATES:
        x = np.array(x0)
        a, b = lib.solve(x), fast.solve(x)
        assert a.success and b.success, (a.status, b.status)
        # Bit for bit: the same IEEE operations in the same order (measured so on the
        # cart-pendulum too); iterations are IPOPT's own count, the same.
        assert np.array_equal(a.w, b.w)  # type: ignore[arg-type]
        assert (a.status, a.iterations) == (b.status, b.iterations)
        warm_a, warm_b = lib.solve(x, a), fast.solve(x, a)
        assert np.array_equal(warm_a.w, warm_b.w)  # type: ignore[arg-type]


def test_the_index_tells_solvers_of_other_options_apart(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The multiple-shooting SQP is indexed by what it is built from (NLP, bounds, options,
    # code), not by its own serialisation: another option must be another library.
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    assert SqpSolver(problem, compiled=True).compiled
    assert SqpSolver(problem, compiled=True, max_iter=7).compiled
    assert len(list(tmp_path.glob("*.index"))) == 2
    assert len(list(tmp_path.glob("*.so"))) == 2


def test_a_stall_is_confirmed_by_the_compiled_solver_as_by_the_library() -> None:
    """BufferedSqp.confirms_stall: where it runs compiled, its generated code goes on from
    the stalled point first and the library solver is not asked where that converges;
    the verdict and the answer are the library-only solver's. Checked on the
    cart-pendulum (objective gradient ~1e3, so the scaled dual test differs from the
    absolute one) at a converged solution whose multipliers are moved by hand."""
    from satmpc_bench.config.problem import problem_of, resolve_terminal
    from satmpc_bench.config.reading import load_config
    from satmpc_bench.solvers.ipopt import IpoptSolver
    from tests.helpers import CONFIGS

    pb = problem_of(resolve_terminal(load_config(CONFIGS / "systems/cart_pendulum.yaml"))[0])
    opts = {"hessian_approximation": "exact", "tol_pr": 1e-10, "tol_du": 1e-10,
            "max_iter": 50, "min_step_size": 1e-20}  # fmt: skip
    lib = BufferedSqp(pb, "ocp_sqp", **opts)
    with compiled.large_sources(True):
        gen = BufferedSqp(pb, "ocp_sqp", compiled=True, **opts)
    assert gen.compiled and not lib.compiled
    asked: list[int] = []
    library_trigger = gen._library_trigger

    def counted() -> None:
        asked.append(1)
        library_trigger()

    gen._library_trigger = counted
    x0 = np.array([0.25, -0.12, 0.1, 0.1])
    ref = IpoptSolver(pb).solve(x0)
    assert ref.success and ref.w is not None
    _, ok, _, _, _ = lib(ref.w, x0)
    assert ok
    w, g, lam_w, lam_g = lib.w.copy(), lib.g.copy(), lib.lam_w.copy(), lib.lam_g.copy()
    assert lib._converged_to_precision() and lib._scaled_test is not None
    grad = float(np.asarray(lib._scaled_test(w, x0, g, lam_w, lam_g)).ravel()[2])
    assert grad > 1e3
    kkt = np.array([0.0, 1.0])  # (the C test's values: primal passed, dual failed)
    for shift, verdict in ((1e-8, True), (3e-10 * grad, False)):
        moved = lam_w.copy()
        moved[0] += shift  # 1e-8: fails the absolute test, passes the scaled one
        answers = []
        for solver in (lib, gen):
            got = solver.confirms_stall(w, g, moved, lam_g, kkt, x0)
            answers.append((got, solver.w.copy(), solver.lam_w.copy()))
        assert answers[0][0] is answers[1][0] is verdict
        if verdict:  # the same answer: the library's iterate
            np.testing.assert_allclose(answers[1][1], answers[0][1], rtol=0, atol=1e-10)
            np.testing.assert_allclose(answers[1][2], answers[0][2], rtol=1e-8, atol=1e-8)
    assert asked == []  # the compiled solver answered both, without the library's ~1 ms/iteration


def test_compiling_ahead_skips_what_another_process_compiles_and_waits_otherwise(
    problem: Problem, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """compile_ahead (a second worker's throwaway warm-up build): a library whose lock
    another process holds is skipped, the library solver standing in, and nothing is
    compiled; without another holder it compiles as any build does; outside the block a
    build waits for the lock (a worker's own solvers are always the compiled ones)."""
    import fcntl

    calls = compile_calls(monkeypatch, tmp_path / "cache")
    flock, modes = fcntl.flock, []

    def busy(fd: object, op: int) -> None:  # every lock held elsewhere, for non-blocking asks
        modes.append(op)
        if op & fcntl.LOCK_NB:
            raise BlockingIOError
        flock(fd, op)  # type: ignore[arg-type]

    monkeypatch.setattr(compiled.fcntl, "flock", busy)
    with compiled.compile_ahead():
        skipped = SqpSolver(problem, compiled=True)
    assert not skipped.compiled and calls == [] and modes and all(m & fcntl.LOCK_NB for m in modes)
    monkeypatch.setattr(compiled.fcntl, "flock", flock)
    with compiled.compile_ahead():
        ahead = SqpSolver(problem, compiled=True)  # nobody holds it: compiled here
    assert ahead.compiled and len(calls) == 1
    modes.clear()
    monkeypatch.setattr(compiled.fcntl, "flock", busy)
    again = SqpSolver(problem, compiled=True)  # in the cache now: loaded, no compile
    assert again.compiled and len(calls) == 1
    # A compile-ahead build whose first library is in the cache stops at once: nothing to
    # compile ahead on a warm cache.
    with pytest.raises(compiled.NothingToCompileAheadError), compiled.compile_ahead():
        SqpSolver(problem, compiled=True)
