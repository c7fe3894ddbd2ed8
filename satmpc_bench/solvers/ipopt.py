"""IPOPT on the multiple-shooting NLP: the reference every faster solver is checked against."""

from __future__ import annotations

import time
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
from satmpc_bench.solvers.nlp import build_nlp


class IpoptSolver:
    """IPOPT on the multiple-shooting NLP, cold-started unless a guess is given.

    IPOPT is the reference: converged to ``tol`` (1e-10 by default) its active bounds
    sit within ~1e-8 of the bound, so a 1e-6 saturation test classifies them reliably.
    """

    def __init__(self, problem: Problem, tol: float = 1e-10, max_iter: int = 3000) -> None:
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
        self._solver = ca.nlpsol("ocp", "ipopt", nlp, opts)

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
