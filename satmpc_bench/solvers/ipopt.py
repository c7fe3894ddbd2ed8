"""IPOPT on the multiple-shooting NLP: the reference every faster solver is checked against."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import (
    Problem,
    Solution,
    cold_guess,
    guess_vector,
    split_w,
)
from satmpc_bench.native.cache import (
    checked_oracles,
    fingerprint,
)
from satmpc_bench.solvers.nlp import build_nlp, check_states

# The functions an interior point solver evaluates (IPOPT's, FATROP's), as CasADi builds
# them for it; handed back compiled through the solver's function cache (the ``cache``
# option, which the interface reads before it creates any of them).
ORACLE = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
Probe = dict[str, FloatArray]


def ipopt_nlpsol(
    name: str, nlp: dict[str, ca.SX], options: dict[str, Any], probes: list[Probe] | None
) -> tuple[ca.Function, bool]:
    """IPOPT on ``nlp``, and whether the functions it evaluates run as compiled C.

    With ``probes`` (argument sets of solves: x0, p and bounds), CasADi's own objective,
    constraint, gradient, constraint Jacobian and Lagrangian Hessian functions for this
    NLP are generated as C (once per machine, :mod:`satmpc_bench.native.cache`) and
    handed back to IPOPT: the same algorithm on the same arithmetic (IEEE operations in
    the same order, the same libm), so the same iterates, without CasADi's virtual
    machine. Measured on the cart-pendulum's OCP (cold solves, bit-identical): about 40 %
    less time per solve with all five compiled (docs/performance-log.md,
    "ipopt_nlpsol"). Used only where, on this machine, every probe gives the library
    solver's outputs and statistics bit for bit (checked once per library file and
    problem); else the library solver. Compiled only where
    the run may compile large sources (runs of >= 500 samples, or ``compiled: always``,
    as for the 4-state solvers); found in the cache in any run.
    """
    if probes is None:
        return ca.nlpsol(name, "ipopt", nlp, options), False
    identity = oracle_identity("ipopt oracle", nlp)
    return compiled_nlpsol(name, f"{name}_oracle", "ipopt", nlp, options, probes, identity)


def oracle_identity(kind: str, nlp: dict[str, ca.SX], extra: str = "") -> str:
    """What the ORACLE functions CasADi builds for ``nlp`` are a function of, for the
    cache's index (with its version, which the cache's key holds): the NLP's
    serialisation identifies them at a fraction of the cost of theirs, and without
    building them."""
    oracle = ca.Function("fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    return "\0".join([kind, *ORACLE, oracle.serialize(), *([extra] if extra else [])])


def compiled_nlpsol(
    name: str,
    library_name: str,
    plugin: str,
    nlp: dict[str, ca.SX],
    options: dict[str, Any],
    probes: list[Probe],
    identity: str,
) -> tuple[ca.Function, bool]:
    """The interior point solver ``plugin`` (IPOPT, FATROP) on ``nlp`` with its ORACLE
    functions as compiled C from the library ``library_name``, and True, where they give
    the library functions' solves bit for bit at ``probes``; else the plain solver and
    False (:func:`satmpc_bench.native.cache.checked_oracles`)."""
    key = fingerprint(
        repr(sorted((k, str(v)) for k, v in options.items())),
        *(np.ascontiguousarray(v).tobytes() for probe in probes for v in probe.values()),
    )

    def with_library(path: Path) -> ca.Function | None:
        try:
            cache = {f: ca.external(f, str(path)) for f in ORACLE}
        except RuntimeError:  # a broken library file: the library solver
            return None
        return ca.nlpsol(name, plugin, nlp, {**options, "cache": cache})

    return checked_oracles(
        library_name,
        identity.encode(),
        key,
        lambda: ca.nlpsol(name, plugin, nlp, options),
        ORACLE,
        with_library,
        lambda plain, fast: same_solves(plain, fast, probes),
    )


def same_solves(a: ca.Function, b: ca.Function, probes: list[Probe]) -> bool:
    """Do the two solvers return the same outputs and statistics, bit for bit?"""
    for probe in probes:
        outs: list[tuple[str, int | None, list[bytes] | None]] = []
        for solver in (a, b):
            try:
                res = solver(**probe)
            except RuntimeError as err:
                outs.append((str(err), None, None))
                continue
            stats = solver.stats()
            arrays = [np.asarray(res[k]).tobytes() for k in sorted(res)]
            outs.append((str(stats["return_status"]), int(stats["iter_count"]), arrays))
        if outs[0] != outs[1]:
            return False
    return True


class IpoptSolver:
    """IPOPT on the multiple-shooting NLP, cold-started unless a guess is given.

    IPOPT is the reference: converged to ``tol`` (1e-10 by default) its active bounds
    sit within ~1e-8 of the bound, so a 1e-6 saturation test classifies them reliably.
    ``compiled``: the functions it evaluates as compiled C where they give the same iterates
    (:func:`ipopt_nlpsol`; the fast setup's, not the baseline's).
    """

    def __init__(
        self, problem: Problem, tol: float = 1e-10, max_iter: int = 3000, compiled: bool = False
    ) -> None:
        self.problem = problem
        self.name = "ipopt"
        nlp, self._bounds = build_nlp(problem)
        opts: dict[str, Any] = {
            "print_time": False,
            "show_eval_warnings": False,  # NaN outside the domain: a failed solve
            "error_on_fail": False,
            "ipopt": {
                "tol": tol,
                "max_iter": max_iter,
                "print_level": 0,
                "sb": "yes",
            },
        }
        probes = None
        if compiled:
            probes = [
                {"x0": cold_guess(problem, x0), "p": x0, **self._bounds}
                for x0 in check_states(problem)
            ]
        self._solver, self.compiled = ipopt_nlpsol("ocp", nlp, opts, probes)

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        w0 = cold_guess(self.problem, x0) if guess is None else guess_vector(guess)
        t0 = time.perf_counter()
        try:
            res = self._solver(x0=w0, p=x0, **self._bounds)
            stats = self._solver.stats()
            ok = bool(stats["success"])
            status = str(stats["return_status"])
            iters = int(stats.get("iter_count", -1))
            w = np.asarray(res["x"], dtype=float).ravel()
        except RuntimeError as err:  # CasADi raises on evaluation errors
            seconds = time.perf_counter() - t0
            nan_u = np.full((self.problem.horizon, self.problem.m), np.nan)
            nan_x = np.full((self.problem.horizon + 1, self.problem.n), np.nan)
            msg = str(err).splitlines()[0][:200] if str(err) else type(err).__name__
            return Solution(nan_u, nan_x, False, f"exception: {msg}", -1, seconds, self.name)
        seconds = time.perf_counter() - t0
        if ok and not np.all(np.isfinite(w)):
            ok, status = False, "nan"
        u, x = split_w(self.problem, w, x0)
        return Solution(u, x, ok, status, iters, seconds, self.name, w=w)
