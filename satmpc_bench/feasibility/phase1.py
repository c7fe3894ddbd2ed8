"""The minimum-violation (phase-1) problem: the verdict "infeasible" rests on it, as
IPOPT's own does. Solved by a compiled SQP (up to 3 states) or FATROP first, IPOPT where
they are unsure."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, Literal

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem, join_w
from satmpc_bench.feasibility import stagewise
from satmpc_bench.feasibility.quick import rollout
from satmpc_bench.feasibility.stagewise import StagewisePhase1, phase1_slacks
from satmpc_bench.native.cache import (
    CASADI_VERSION,
    build_rules,
    current_build_rules,
    fingerprint,
)
from satmpc_bench.solvers.buffered import BufferedSqp
from satmpc_bench.solvers.ipopt import ipopt_nlpsol
from satmpc_bench.solvers.nlp import BUILD_LOCK, build_nlp, check_states
from satmpc_bench.storage.memo import remembered

# The phase-1 problem's compiled SQP: its verdict counts only when it converges to a
# violation this many times the threshold (else IPOPT solves it, as before), within this
# many iterations.
PHASE1_SQP_CLEAR = 10.0
# A phase-1 violation above the threshold but below this is not a verdict by itself: the
# reference on the OCP decides, as in the baseline. The cart-pendulum's sample 1007
# (2000-sample run, seed 0): its first draw's violation is 3.1e-3 from both of IPOPT's
# starts, yet IPOPT on the OCP converges from its cold start; the baseline accepted it,
# the fast path rejected it. On the edge of F a local minimum of the violation can be
# small and wrong; far from F (0.04-3 on the 4-state systems' infeasible draws) it is not.
PHASE1_CONFIRM_BELOW = 1e-2
PHASE1_SQP_MAX_ITER = 30
# Its Hessian: the terminal constraint's curvature (where its multiplier is positive)
# plus this multiple of the identity. The objective sum(s) is linear, so without it each
# QP is an LP, which qrqp solves ten times slower; 0.1 was the fastest of the values
# tried, converged at 59 of 60 states near F, every verdict IPOPT's (measurements:
# docs/performance-log.md, "PHASE1_SQP_REGULARIZATION"). The term shapes the steps, not
# the KKT conditions a converged point meets.
PHASE1_SQP_REGULARIZATION = 0.1
# ... and only up to this many states. On 2- and 3-state systems it settles most
# infeasible states in 7-25 iterations (the oscillator and 3-state benchmarks, library
# solver: 57 of 60 and 60 of 60); on the 4-state systems it settled none: 0 of 20 on the
# quadruple tank and 0 of 22 on the cart-pendulum, 12-13 % of a worker's time spent for
# nothing, besides compiling its 1.3 MB of C (docs/performance-log.md,
# "PHASE1_SQP_MAX_STATES"). (Its convex Hessian leaves out the dynamics' curvature, which
# RK4 through 4 nonlinear states makes matter: the steps are poor, convergence linear.)
PHASE1_SQP_MAX_STATES = 3
# Beyond that, FATROP (feasibility.stagewise), where at this many seeded states of the box
# it finds IPOPT's local minima from both of IPOPT's starts (Phase1._fatrop_trusted).
FATROP_TRUST_STATES = 40
# Where that check fails, FATROP's "infeasible" still counts where it converged to a
# violation above this from both starts; below it IPOPT's two starts confirm, as before.
# Where the check fails, FATROP's local minima differ from IPOPT's, but only near the edge
# of F: the cart-pendulum's wrong "infeasible" verdicts seen were 0.068 (sample 228, both
# starts), 0.051 (sample 603's first draw, cold start), 0.053 and 0.018 (two of 3813
# uncertified states of 10,000 random draws, two seeds, each asked of both solvers from
# both starts), while from the cold start FATROP ends in IPOPT's minimum to 1e-13
# (median) and the infeasible draws' violations spread over 0.05-400 (median 1.6). Above
# 0.5 (seven times the largest miss) from both starts: 754 of those states, no miss, IPOPT
# finding a violation above PHASE1_CONFIRM_BELOW at every one; IPOPT's two starts had
# been ~15 % of the cart-pendulum study's time (docs/performance-log.md,
# "FATROP_SURE_ABOVE"). The bench checks every draw's verdict against the baseline's.
FATROP_SURE_ABOVE = 0.5


def _phase1_hessian(prob: dict[str, ca.SX]) -> ca.Function:
    w, p, g = prob["x"], prob["p"], prob["g"]
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", g.shape[0])
    h = ca.fmax(lam_g[-1], 0) * ca.hessian(g[-1], w)[0]
    h += PHASE1_SQP_REGULARIZATION * ca.SX.eye(w.shape[0])
    return ca.Function(
        "nlp_hess_l", [w, p, lam_f, lam_g], [h], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
    )


class Phase1:
    """The minimum-violation problem: how far must X and T be relaxed for x0?

    min sum(s) over inputs in U, predicted states with the dynamics, slacks s >= 0, such
    that x_min - s_k <= x(k) <= x_max + s_k (k = 1..N) and x(N)'P x(N) - alpha <= s_T.
    Its optimum is 0 exactly when the OCP is feasible; IPOPT converges on it from any
    start (it is always feasible), fast even where the OCP solve would wander in its
    restoration phase. A local optimum above ``infeasible_above`` is taken as
    infeasibility, as IPOPT's own verdict is a local minimum of the violation.
    """

    def __init__(
        self,
        problem: Problem,
        infeasible_above: float = 1e-4,
        ipopt: dict[str, Any] | None = None,
        compiled: bool = False,
        compiled_ipopt: bool = False,
        first: Literal["sqp", "fatrop", "ipopt"] = "ipopt",
    ) -> None:
        self.problem = problem
        self.infeasible_above = infeasible_above
        n, N = problem.n, problem.horizon
        nlp, bounds = build_nlp(problem)
        w, p, g = nlp["x"], nlp["p"], nlp["g"]
        s = ca.SX.sym("s", n * N + 1)
        m = problem.m
        states = ca.vertcat(*[w[int(i)] for i in problem.layout.x_index()])
        x_lo = np.tile(problem.x_min, N)
        x_hi = np.tile(problem.x_max, N)
        box = ca.vertcat(states + s[:-1], states - s[:-1])
        terminal = g[-1] - s[-1]
        dyn = g[:-1]
        self._lbg = np.r_[np.zeros(n * N), x_lo, -np.inf * np.ones(n * N), -np.inf]
        self._ubg = np.r_[np.zeros(n * N), np.inf * np.ones(n * N), x_hi, problem.alpha]
        # Inputs keep their box; states are free (their box is in g, relaxed).
        self._lbx = np.r_[
            np.where(np.isfinite(bounds["lbx"]), bounds["lbx"], -np.inf), np.zeros(n * N + 1)
        ]
        self._ubx = np.r_[bounds["ubx"], np.inf * np.ones(n * N + 1)]
        u_mask = np.tile(np.r_[np.ones(m, bool), np.zeros(n, bool)], N)
        self._lbx[: len(u_mask)][~u_mask] = -np.inf
        self._ubx[: len(u_mask)][~u_mask] = np.inf
        prob = {"x": ca.vertcat(w, s), "p": p, "f": ca.sum1(s), "g": ca.vertcat(dyn, box, terminal)}
        opts: dict[str, Any] = {
            "print_time": False,
            "show_eval_warnings": False,  # NaN outside the domain: a failed solve
            "error_on_fail": False,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-9, "max_iter": 200, **(ipopt or {})},
        }
        self._ipopt_options = opts
        self._u0 = np.zeros((N, m))
        probes = None  # (IPOPT's derivatives as C: see ipopt_nlpsol)
        if compiled_ipopt:
            bounds = {"lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg, "ubg": self._ubg}
            probes = [
                {"x0": self._cold_start(x0), "p": x0, **bounds} for x0 in check_states(problem)
            ]
        # Built when first needed: van de Vusse's draws are all certified, and its phase-1
        # derivatives are 2 MB of C (a long compile, once per machine). The build keeps
        # the rules of the worker's build (native.cache.build_rules).
        rules = self._rules = current_build_rules()

        def build() -> ca.Function:
            with BUILD_LOCK, build_rules(rules):
                return ipopt_nlpsol("phase1", prob, opts, probes)[0]

        self._build_ipopt = build
        self._ipopt: ca.Function | None = None
        self._last: tuple[bytes, float, FloatArray | None] | None = None
        # The same problem by a convex-Hessian SQP in generated C, tried first: where it
        # converges to a violation well above the threshold, that is the verdict (IPOPT
        # would take many times longer to say the same); anything else goes to IPOPT.
        # Built when first asked, as IPOPT is: most draws of a small model never get here
        # (the quick test certifies or the outer bound rules them out), and its compile
        # is a good part of a first try's wait.
        self._sqp: BufferedSqp | None = None
        # ``first``: what is tried before IPOPT, as the solver plan says
        # (execution.plan: "sqp" up to PHASE1_SQP_MAX_STATES states where a C compiler is
        # there, "fatrop" beyond where CasADi has it). The manifest's label says what a
        # run would use, built or not; built and failed, it says IPOPT.
        self._sqp_planned = first == "sqp"
        self._sqp_built = False
        self._phase1_prob = prob
        # The same problem by FATROP in stage order (feasibility.stagewise), built when
        # first asked, as IPOPT is.
        self._fatrop: StagewisePhase1 | None = None
        self._use_fatrop = first == "fatrop"
        # The plan (w) of the last state whose violation was within the threshold, from
        # the solve that found it: a feasible start for the OCP (feasible_plan).
        self._plan: tuple[bytes, FloatArray] | None = None
        self._compiled = compiled
        self._trusted: bool | None = None
        self._stagewise = (
            prob,
            {"lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg, "ubg": self._ubg},
        )

    def phase1_sqp(self) -> BufferedSqp | None:
        """The phase-1 SQP in generated C, built on the first call (None where it is not
        planned or does not compile: the library SQP is no faster than IPOPT here)."""
        if not self._sqp_built:
            self._sqp_built = True
            if self._sqp_planned:
                bounds = {"lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg, "ubg": self._ubg}
                prob = self._phase1_prob
                with BUILD_LOCK, build_rules(self._rules):
                    sqp = BufferedSqp(
                        self.problem, "phase1_sqp", compiled=True, nlp_bounds=(prob, bounds),
                        start=self._cold_start, hess_lag=_phase1_hessian(prob),
                        max_iter=PHASE1_SQP_MAX_ITER, tol_pr=1e-8, tol_du=1e-8,
                    )  # fmt: skip
                self._sqp = sqp if sqp.compiled else None
        return self._sqp

    @property
    def first(self) -> Literal["sqp", "fatrop", "ipopt"]:
        """What :meth:`violation` tries before IPOPT (for the realised solver plan):
        where the SQP is not built yet, as planned; built and failed, IPOPT."""
        if self._sqp is not None or (self._sqp_planned and not self._sqp_built):
            return "sqp"
        return "fatrop" if self._use_fatrop else "ipopt"

    def _cold_start(self, x0: FloatArray) -> FloatArray:
        """IPOPT's cold start for the OCP with the slacks that make it feasible."""
        return self._start(np.tile(x0, (self.problem.horizon + 1, 1)))

    def _start(self, xs: FloatArray) -> FloatArray:
        """The phase-1 start (w, slacks) of zero inputs and the states ``xs``, with the
        slacks that make them feasible."""
        start: FloatArray = np.r_[join_w(self._u0, xs), self._slacks(xs)]
        return start

    def _rollout_guess(self, x0: FloatArray) -> FloatArray:
        """The states of zero inputs from x0 (IPOPT's second start), non-finite ones
        replaced by x0: a start guess only, it must stay in the model's domain."""
        xs = rollout(self.problem, x0, self._u0)
        guess: FloatArray = np.where(np.isfinite(xs), xs, x0)
        return guess

    def _slacks(self, xs: FloatArray) -> FloatArray:
        return phase1_slacks(self.problem, xs)  # (a start guess: inf is fine)

    def _solve(self, x0: FloatArray, xs: FloatArray) -> tuple[float, FloatArray]:
        """IPOPT's phase-1 solve from the start of zero inputs and the states ``xs``."""
        pb = self.problem
        if self._ipopt is None:
            self._ipopt = self._build_ipopt()
        res = self._ipopt(x0=self._start(xs), p=x0, lbx=self._lbx, ubx=self._ubx,
                           lbg=self._lbg, ubg=self._ubg)  # fmt: skip
        value = float(res["f"])
        w = np.asarray(res["x"], dtype=float).ravel()[: pb.horizon * pb.layout.block]
        return (value if np.isfinite(value) else float("inf")), w

    def prepare(self) -> None:
        """Do now what the first decision would do once per machine (FATROP's build and
        trust check, a second or two): a bench's untimed warm-up calls this, so that its timed
        runs measure the setup's speed, not the machine's first contact with a problem."""
        if self._use_fatrop:
            self._fatrop_trusted()

    def violation(self, x0: FloatArray) -> float:
        """The smallest total violation found for x0 (0 when feasible).

        Two starts: IPOPT's own cold start for the OCP (zero inputs, every state at x0),
        so that the local minimum found is the one IPOPT's verdict rests on; and, if
        that one leaves a violation, the rollout of zero inputs. The smaller counts.
        Where the compiled SQP (``compiled=True``, up to 3 states) converges from the
        first start to a violation PHASE1_SQP_CLEAR times the threshold, or within the
        threshold (a feasible plan, kept for :meth:`feasible_plan`: the caller then asks
        the OCP, which the verdict rests on), that value is the answer and IPOPT is not
        asked.

        Beyond 3 states FATROP (:mod:`satmpc_bench.feasibility.stagewise`) solves it first,
        from the same two starts. A violation within the threshold from either sends the
        caller to the reference on the OCP, whose failure is then retried
        (feasibility.rescue, with IPOPT's own phase-1 solve): the baseline's own
        computation, so that verdict is the baseline's whatever FATROP's minima. Where
        its trust check passed, converged violations PHASE1_SQP_CLEAR times the
        threshold from both are the verdict "infeasible"; where it failed, converged
        violations above FATROP_SURE_ABOVE from both; anything else: IPOPT from both
        starts, as before. This is the decider's question only; the retries ask
        :meth:`solve_at`.
        """
        key = np.asarray(x0, dtype=float).tobytes()
        if self._use_fatrop:
            value, clear, w = self._fatrop_violation(x0, self._fatrop_trusted())
            if value <= self.infeasible_above:
                self._plan = (key, w)
            if value <= self.infeasible_above or clear:
                return value
            best, w2, _ = self.solve_at(x0)
        else:
            got = self._sqp_solve(x0)
            if got is not None and self._clear(got):
                return got[0]
            if got is not None and got[0] <= self.infeasible_above:
                # Converged within the threshold: a feasible plan. The caller asks the
                # OCP, which the verdict rests on (its SQP from this plan, else the
                # reference as in the baseline); IPOPT's phase-1 solve would only say
                # the same. On the Haldane chemostat's feasible uncertified draws the SQP
                # converged to 0 at each, in a fraction of IPOPT's time
                # (docs/performance-log.md, "phase1+first").
                self._plan = (key, got[1])
                return got[0]
            best, w2, _ = self.solve_at(x0, sqp=False)
        if best <= self.infeasible_above and w2 is not None:
            self._plan = (key, w2)
        return best

    def feasible_plan(self, x0: FloatArray) -> FloatArray | None:
        """The plan w (inputs and states, the OCP's layout) the last :meth:`violation` call
        at this state found within the threshold, else None: a start from which the OCP's
        SQP may converge where its cold start did not."""
        key = np.asarray(x0, dtype=float).tobytes()
        if self._plan is None or self._plan[0] != key:
            return None
        return self._plan[1].copy()

    def _fatrop_trusted(self) -> bool:
        """Does FATROP find IPOPT's local minimum from each of IPOPT's two starts, at
        FATROP_TRUST_STATES seeded states of the box (the same verdict; where infeasible,
        the same value to 1e-6 relative)? Checked once per machine and problem (storage.
        memo). The violation may have several local minima (the cart-pendulum's, from the
        rollout start: 5 of 16 infeasible states ended in another one than IPOPT's), and
        there FATROP's "infeasible" is not always IPOPT's: the check fails, and IPOPT
        confirms it below FATROP_SURE_ABOVE (FATROP's "feasible" still sends the state to
        the reference)."""
        if self._trusted is None:
            with BUILD_LOCK, build_rules(self._rules):
                fatrop = StagewisePhase1(self.problem, *self._stagewise)
                fatrop.build(compiled=self._compiled)
            self._fatrop = fatrop
            self._trusted = self._check_fatrop()
        return self._trusted

    def _check_fatrop(self) -> bool:
        assert self._fatrop is not None
        fatrop, pb = self._fatrop, self.problem
        code = b"".join(
            Path(str(m.__file__)).read_bytes() for m in (stagewise, sys.modules[__name__])
        )
        versions = f"{CASADI_VERSION} {np.__version__}"
        key = fingerprint(fatrop.identity, repr(self._ipopt_options), code, versions)

        def compute() -> dict[str, Any]:
            rng = np.random.default_rng(0)
            for _ in range(FATROP_TRUST_STATES):
                x0 = pb.box_min + (pb.box_max - pb.box_min) * rng.random(pb.n)
                for guess in (np.tile(x0, (pb.horizon + 1, 1)), self._rollout_guess(x0)):
                    ipopt, _ = self._solve(x0, guess)
                    value, _, ok = fatrop.solve(x0, self._start(guess))
                    same = (value <= self.infeasible_above) == (ipopt <= self.infeasible_above)
                    if not (ok and same) or (
                        ipopt > self.infeasible_above
                        and abs(value - ipopt) > 1e-6 * max(1.0, ipopt)
                    ):
                        return {"trusted": False}
            return {"trusted": True}

        return bool(remembered("phase1-fatrop", key, compute)[0]["trusted"])

    def _fatrop_violation(self, x0: FloatArray, trusted: bool) -> tuple[float, bool, FloatArray]:
        """FATROP from IPOPT's two starts: (the smaller violation, clear: converged from
        both to a violation above the level, PHASE1_SQP_CLEAR times the threshold where
        ``trusted``, else FATROP_SURE_ABOVE). The second start runs where the first leaves
        a violation, and where not ``trusted`` only where the first is clear (else IPOPT
        confirms from both starts anyway: FATROP's second start would only add its
        time). (From the cold start alone, 2 of the ~770 phase-1 states of the
        cart-pendulum's 2000 samples were called infeasible where the rollout start
        finds them feasible, as IPOPT's second start does, and the OCP then converges:
        the baseline's verdict. Sample 603's first draw: FATROP's cold start ends at
        0.051, IPOPT's at 0; FATROP's rollout start finds 0.)"""
        assert self._fatrop is not None  # (built by _fatrop_trusted)
        threshold = self.infeasible_above
        level = PHASE1_SQP_CLEAR * threshold if trusted else FATROP_SURE_ABOVE
        value, w, ok = self._fatrop.solve(x0, self._cold_start(x0))
        if value <= threshold or not (trusted or (ok and value > level)):
            return value, False, w
        other, w2, ok2 = self._fatrop.solve(x0, self._start(self._rollout_guess(x0)))
        clear = ok and ok2 and value > level and other > level
        return (other, clear, w2) if other < value else (value, clear, w)

    def _sqp_solve(self, x0: FloatArray) -> tuple[float, FloatArray] | None:
        """The compiled SQP's converged (violation, w) from the cold start, else None (not
        built or not converged). A violation PHASE1_SQP_CLEAR times the threshold is a
        verdict, remembered as :meth:`solve_at`'s."""
        sqp = self.phase1_sqp()
        if sqp is None:
            return None
        pb = self.problem
        w_all, ok, _, _, _ = sqp(self._cold_start(x0), x0)
        nw = pb.horizon * pb.layout.block
        value = float(np.sum(w_all[nw:])) if ok else math.nan
        if not ok or not math.isfinite(value):
            return None
        if value > PHASE1_SQP_CLEAR * self.infeasible_above:
            key = np.asarray(x0, dtype=float).tobytes()
            self._last = (key, value, w_all[:nw].copy())
        return value, w_all[:nw].copy()

    def _clear(self, got: tuple[float, FloatArray] | None) -> bool:
        return got is not None and got[0] > PHASE1_SQP_CLEAR * self.infeasible_above

    def solve_at(self, x0: FloatArray, sqp: bool = True) -> tuple[float, FloatArray | None, float]:
        """(violation, the decision vector w of the better start, seconds), remembered for
        the last state asked: the feasibility decision and the retries of
        :mod:`satmpc_bench.feasibility.rescue` ask for the same state one after the other.
        ``sqp``: try the compiled SQP first (the caller has not)."""
        key = np.asarray(x0, dtype=float).tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1], self._last[2], 0.0
        t0 = time.perf_counter()
        pb = self.problem
        got = self._sqp_solve(x0) if sqp else None
        if got is not None and self._clear(got):
            return got[0], got[1], time.perf_counter() - t0
        best, w = self._solve(x0, np.tile(x0, (pb.horizon + 1, 1)))
        if best > self.infeasible_above:
            other, w2 = self._solve(x0, self._rollout_guess(x0))
            if other < best:
                best, w = other, w2
        good = w if np.all(np.isfinite(w)) else None
        self._last = (key, best, good)
        return best, good, time.perf_counter() - t0
