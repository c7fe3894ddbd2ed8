"""Is a drawn initial state feasible? Every feasibility decision has its home here.

Rejection sampling asks this for every draw; the baseline asks IPOPT on the OCP. The
fast path decides with the same verdicts:

- **feasible** only with a certificate: a quick convex-Hessian SQP whose inputs, rolled
  out open loop, meet every constraint (:class:`SqpFeasibility`); the sample's first NLP
  is then solved from that certificate;
- **infeasible**, in any dimension, only when the minimum-violation (phase-1) problem,
  solved by IPOPT, leaves a violation no OCP solver could call feasible
  (:class:`Phase1`), which is what IPOPT's own infeasibility verdict rests on;
- **infeasible** without a solve where a proven outer bound of the feasible set
  (:mod:`satmpc_bench.feasibility.outer`, built once per run) rules the state out;
- with 2 states, a lattice decided once (:class:`FeasibilityGrid`) answers draws whose
  whole neighbourhood agrees; lattice points an interval bound on the reachable states
  rules out (:mod:`satmpc_bench.feasibility.reach`) are infeasible without a solve;
- where neither bounds the draws (beyond 3 states) and that interval bound rules out a
  good share of the sampling box (a small F in a large box: a user's model), each batch
  of draws is bounded first, and the draws it rules out are infeasible without a solve;
- anything unsure goes to IPOPT on the OCP (the reference).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import OCPSolver, Problem, Solution, join_w, split_w
from satmpc_bench.feasibility import reach as reach_module
from satmpc_bench.feasibility import stagewise
from satmpc_bench.feasibility.outer import OuterSet
from satmpc_bench.feasibility.quick_sqp import QuickCode
from satmpc_bench.feasibility.reach import ReachBound
from satmpc_bench.feasibility.stagewise import StagewisePhase1, phase1_slacks
from satmpc_bench.native.cache import (
    CASADI_VERSION,
    build_rules,
    current_build_rules,
    fingerprint,
    passes_self_check,
)
from satmpc_bench.solvers.buffered import BufferedSqp
from satmpc_bench.solvers.fallback import RescueFn, with_retries
from satmpc_bench.solvers.ipopt import ipopt_nlpsol
from satmpc_bench.solvers.nlp import BUILD_LOCK, build_nlp, check_states, map_function
from satmpc_bench.solvers.riccati import RiccatiSqp, build_convex
from satmpc_bench.storage.memo import remembered

# The interval bound screens draws where, at REACH_PROBE_STATES seeded states of the
# sampling box, it rules out at least this share (measured once per machine and problem).
# One call costs ~30-160 ms whatever the batch (Python over the model's instructions),
# against a phase-1 solve per infeasible draw (~5-15 ms on a 4-state system): it pays
# where most draws are far from F. Measured on a textbook 4-state model (two masses, a
# cubic spring; F ~0.5 % of its box): 48 % of the draws ruled out at 35 ms a batch;
# on the library's 4-state systems, whose F fills most of the box, none (so no screen).
REACH_SCREEN_SHARE = 0.25
REACH_PROBE_STATES = 256


def reach_screens(problem: Problem, bound: ReachBound | None = None) -> bool:
    """Does the interval bound on the reachable states (``bound``, built here if not
    given) rule out REACH_SCREEN_SHARE of the sampling box, at REACH_PROBE_STATES seeded
    states? (Once per machine and problem: storage.memo; ~30-160 ms to find out.)"""
    pb = problem
    arrays = (pb.x_min, pb.x_max, pb.u_min, pb.u_max, pb.box_min, pb.box_max, pb.P)
    key = fingerprint(
        map_function(pb).serialize(),
        repr((pb.horizon, float(pb.alpha), REACH_PROBE_STATES)),
        *(np.ascontiguousarray(a, dtype=float).tobytes() for a in arrays),
        Path(reach_module.__file__ or "").read_bytes(),
        f"{CASADI_VERSION} {np.__version__}",
    )

    def compute() -> dict[str, Any]:
        rng = np.random.default_rng(0)
        states = pb.box_min + (pb.box_max - pb.box_min) * rng.random((REACH_PROBE_STATES, pb.n))
        reach = bound if bound is not None else ReachBound(pb)
        return {"share": float(reach.infeasible(states).mean())}

    return float(remembered("reach-screen", key, compute)[0]["share"]) >= REACH_SCREEN_SHARE


def rollout(problem: Problem, x0: FloatArray, u: FloatArray) -> FloatArray:
    """States (N+1, n) from applying the inputs ``u`` (clipped to U) open loop at x0."""
    return problem.rollout(x0, u)


def violation(problem: Problem, xs: FloatArray) -> float:
    """Largest violation of x(1..N) in X and x(N) in T (<= 0 when all are met)."""
    big = float(np.abs(xs).max())  # NaN when any state is
    if not big < math.inf:
        return float("inf")
    # The quadratic form in a fixed order: the compiled quick test's, to the last bit.
    terminal = problem.terminal_form(xs[-1]) - problem.alpha
    box = max(float((problem.x_min - xs[1:]).max()), float((xs[1:] - problem.x_max).max()))
    return max(box, terminal if math.isfinite(terminal) else float("inf"))


Verdict = Literal["feasible", "infeasible", "unsure"]
# What a quick test computes before its verdict: the inputs clipped to U, their rollout,
# the SQP's iterations and the rollout's largest violation.
TestParts = tuple[FloatArray, FloatArray, int, float]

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
# QP is an LP, and qrqp took 46 ms per state on a 3-state system; with 0.1, 4.5 ms (0.01:
# 5.5 ms, 1e-4: 7.5 ms), converged at 59 of 60 states near F, every verdict IPOPT's.
# (DAQP, dense, was slower here: 21-34 ms.) The term shapes the steps, not the KKT
# conditions a converged point meets.
PHASE1_SQP_REGULARIZATION = 0.1
# ... and only up to this many states. On 2- and 3-state systems it settles most
# infeasible states in 7-25 iterations (the oscillator and 3-state benchmarks, library
# solver: 57 of 60 and 60 of 60); on the 4-state systems it settled none: 0 of 20 on the
# quadruple tank (30 iterations, 17 ms each, before IPOPT's 2 x 17 ms) and 0 of 22 on the
# cart-pendulum (14-135 ms each), 12-13 % of a worker's time spent for nothing, besides
# compiling its 1.3 MB of C. (Its convex Hessian leaves out the dynamics' curvature, which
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
# finding a violation above PHASE1_CONFIRM_BELOW at every one; IPOPT's two starts (~25 ms
# each) had been ~15 % of the cart-pendulum study's time. The bench checks every draw's
# verdict against the baseline's.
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


# The quick test's QPs: from far outside the feasible set their linearisations are
# infeasible and qrqp spends its iteration limit on them. 20 iterations instead of 200
# gave the same verdict at every one of the 3721 lattice points of the paper's system
# (and at 10) in 3.1 s instead of 4.1 s; the certificate, not the QP, decides "feasible".
QP_MAX_ITER = 20
# The quick test's QPs are strictly convex (see convex_hessian): DAQP, a dense dual
# active-set solver, solves small ones faster than qrqp's sparse QR (compiled: 3.04 ->
# 2.22 s over the 3721 lattice points of the paper's system, 36 variables) with the same
# verdict at every one of them. Dense, it grows with the cube of the QP's size where qrqp
# grows about linearly in N: the paper's lattice at N = 24 (72 variables) took as long
# with either (4.0 / 4.1 s), at N = 48 (144) 28.6 s against 11.7 s. So DAQP up to 48.
DAQP_OPTIONS: dict[str, Any] = {"qpsol": "daqp", "qpsol_options": {"error_on_fail": False}}
DAQP_MAX_VARIABLES = 48


class SqpFeasibility:
    """A quick feasibility test: convex-Hessian SQP, then a rollout as the certificate.

    "feasible" only when the inputs it finds, applied open loop, meet every constraint
    (within ``tol``, the order of IPOPT's own bound relaxation); the rollout then is a
    feasible primal to warm-start the first solve from. "unsure" when they miss by less
    than ``unsure_below``: states on the edge of F, where IPOPT's 1e-8 relaxation of the
    terminal set decides, so the caller should ask the reference. "infeasible" otherwise:
    measured against IPOPT it agreed on every state we tried (docs/performance.md), but it is
    a test, not a proof. It starts from the rollout of u = 0, not from x(k) = x0: from
    that guess the linearised terminal constraint can stall SQP near (-0.42, 0.17).
    """

    def __init__(
        self,
        problem: Problem,
        max_iter: int = 15,
        tol: float = 1e-8,
        unsure_below: float = 1e-3,
        compiled: bool = False,
        stage_wise: bool = False,
    ) -> None:
        self.problem = problem
        self.tol = tol
        self.unsure_below = unsure_below
        self._u0 = np.zeros((problem.horizon, problem.m))
        self.name = "sqp-feasibility"
        small = problem.horizon * problem.layout.block <= DAQP_MAX_VARIABLES
        self.qp_solver = "daqp" if small else "qrqp"  # (see DAQP_MAX_VARIABLES)
        options: dict[str, Any] = {
            "qp_max_iter": QP_MAX_ITER,
            "convex_hessian": True,
            "tol_pr": tol,
            "tol_du": 1e-6,
            "max_iter": max_iter,
            **(DAQP_OPTIONS if small else {}),
        }
        # The same SQP in C with condensed QPs (quick_sqp), where it builds and agrees
        # with the library solver (built for that check only, once per machine).
        self._c: Any = None
        self._whole = False
        self._sqp: BufferedSqp | None = None
        if compiled and small:
            from satmpc_bench.feasibility.quick_sqp import (
                build as build_quick,  # (its C: here only)
            )

            quick = build_quick(problem, max_iter, tol, 1e-6)
            if quick is not None and passes_self_check(
                quick.path,
                quick.check_key,
                lambda: quick.agrees(problem, BufferedSqp(problem, "ocp_feasibility", **options)),
            ):
                self._c = quick
                # The whole test in C where it is this one to the last bit (its model map
                # is CasADi's generated C, this one's is Python's arithmetic).
                self._whole = passes_self_check(
                    quick.path, quick.whole_check_key, lambda: self._whole_agrees(problem)
                )
        if self._c is None:
            self._sqp = BufferedSqp(problem, "ocp_feasibility", compiled=compiled, **options)
        # Where no condensed C is built (beyond DAQP's size: the 4-state systems), the same
        # convex-Hessian SQP with stage-wise QPs (solvers.riccati.build_convex), where the
        # caller confirms every verdict but "feasible" (``stage_wise``: a phase-1 problem
        # and no lattice), as a certificate is checked by its rollout whichever SQP found
        # it. Measured on 300 cart-pendulum draws (max_iter 15): 1.5 ms per test against
        # 4.7 ms, 181 certificates where the multiple-shooting SQP found 202 (the others
        # go to the phase-1 problem, ~5 ms each), no certificate the other one refutes.
        self._stagewise: RiccatiSqp | None = None
        if stage_wise and compiled and self._sqp is not None:
            self._stagewise = build_convex(problem, self._sqp, tol, 1e-6, max_iter)

    @property
    def compiled(self) -> bool:
        """Runs as compiled C (else CasADi's library solver)."""
        return self._c is not None or (self._sqp is not None and self._sqp.compiled)

    @property
    def condensed(self) -> bool:
        """Runs the C SQP with condensed QPs (:mod:`satmpc_bench.feasibility.quick_sqp`)."""
        return self._c is not None

    @property
    def stage_wise(self) -> bool:
        """Runs the convex-Hessian SQP with stage-wise QPs (:mod:`satmpc_bench.solvers.riccati`)."""
        return self._stagewise is not None

    def test(self, x0: FloatArray) -> tuple[Verdict, Solution | None, float]:
        """(verdict, the certificate's primal when feasible, seconds)."""
        t0 = time.perf_counter()
        if self._whole:
            code, *parts = self._c.test(x0)
            if code is QuickCode.OK:
                u, xs, iters, v = parts
                return self._verdict((u, xs, iters, v), t0)
            if code is QuickCode.INPUTS_NOT_FINITE:
                return "unsure", None, time.perf_counter() - t0
            # GUESS_NOT_FINITE (the model's errors are Python's to name) and EVAL_FAILED:
            # the same test in Python decides
        return self._verdict(self._python_parts(x0), t0)

    def _test(self, x0: FloatArray) -> tuple[Verdict, Solution | None, float]:
        """:meth:`test` with everything around the SQP in Python (the reference of the
        whole test in C)."""
        return self._verdict(self._python_parts(x0), time.perf_counter())

    def _python_parts(self, x0: FloatArray) -> TestParts | None:
        """(inputs clipped to U, their rollout, SQP iterations, largest violation), or None
        where the SQP's inputs are not finite."""
        w0 = join_w(self._u0, rollout(self.problem, x0, self._u0))
        if self._c is not None:
            w, iters = self._c(w0, x0)
        elif self._stagewise is not None:
            w, _, _, iters, _ = self._stagewise.stage_wise(w0, x0)
        else:
            assert self._sqp is not None
            w, _, _, iters, _ = self._sqp(w0, x0)
        u, _ = split_w(self.problem, w, x0)
        u = np.clip(u, self.problem.u_min, self.problem.u_max)
        if not np.all(np.isfinite(u)):
            return None
        xs = rollout(self.problem, x0, u)
        return u, xs, int(iters), violation(self.problem, xs)

    def _verdict(
        self, parts: TestParts | None, t0: float
    ) -> tuple[Verdict, Solution | None, float]:
        seconds = time.perf_counter() - t0
        if parts is None:
            return "unsure", None, seconds
        u, xs, iters, v = parts
        if v <= self.tol:
            return "feasible", Solution(u, xs, True, "rollout", iters, seconds, self.name), seconds
        return ("unsure" if v < self.unsure_below else "infeasible"), None, seconds

    def _whole_agrees(self, problem: Problem) -> bool:
        """Does the whole test in C give the Python test's parts bit for bit (inputs,
        states, iterations, violation) at the check states and along a line through the
        sampling box (feasible and infeasible states, certificates and misses)?"""
        lo, hi = problem.box_min, problem.box_max
        states = [*check_states(problem), *(lo + (hi - lo) * t for t in np.linspace(0, 1, 13))]
        for x0 in states:
            code, u, xs, iters, v = self._c.test(x0)
            if code is QuickCode.GUESS_NOT_FINITE:
                continue  # the test stays in Python there anyway
            py = self._python_parts(x0)
            if code is not QuickCode.OK:
                if code is not QuickCode.INPUTS_NOT_FINITE or py is not None:
                    return False
                continue
            if py is None:
                return False
            u_py, xs_py, iters_py, v_py = py
            same = np.array_equal(u, u_py) and iters == iters_py and v == v_py
            if same and v < math.inf:  # (a certificate that left the domain: no states)
                same = np.array_equal(xs, xs_py)
            if not same:
                return False
        return True


@dataclass(frozen=True)
class FeasibilityGrid:
    """Feasibility decided on a lattice over a 2-D state box, trusted only where unanimous.

    A point is answered from the grid when the corners of its cell *and* of the eight
    neighbouring cells (a 4 x 4 block of lattice points) all agree: the feasible set is a
    thin band, so a cell whose own corners agree can still be cut by it; the neighbours
    make that unlikely. Anything else is left to the test (``None``), and so is a block
    with an undecided point (NaN: its row's task was lost with its worker).
    """

    lower: FloatArray
    upper: FloatArray
    values: FloatArray  # (points, points) of 1 / 0 / NaN; axis 0 along x1, axis 1 along x2

    @staticmethod
    def lattice(lower: FloatArray, upper: FloatArray, points: int) -> FloatArray:
        """The lattice points, shape (points * points, 2), x1-major."""
        a = np.linspace(lower[0], upper[0], points)
        b = np.linspace(lower[1], upper[1], points)
        return np.array([(x, y) for x in a for y in b])

    def lookup(self, x: FloatArray) -> bool | None:
        """The trusted answer at ``x``: True / False, or None where the grid is unsure."""
        p = self.values.shape[0]
        lo, step, trust = self._cells
        # Plain floats: this runs for every draw, and NumPy on a 2-vector costs more.
        i = min(max(math.floor((float(x[0]) - lo[0]) / step[0]), 0), p - 2)
        j = min(max(math.floor((float(x[1]) - lo[1]) / step[1]), 0), p - 2)
        answer: bool | None = trust[i][j]
        return answer

    def rules_out(self, xs: FloatArray) -> NDArray[np.bool_]:
        """Where :meth:`lookup` answers False, for each row of ``xs`` (vectorised)."""
        p = self.values.shape[0]
        lo, step, _ = self._cells
        i = np.clip(np.floor((xs[:, 0] - lo[0]) / step[0]), 0, p - 2).astype(np.int64)
        j = np.clip(np.floor((xs[:, 1] - lo[1]) / step[1]), 0, p - 2).astype(np.int64)
        out: NDArray[np.bool_] = self._infeasible[i, j]
        return out

    @cached_property
    def _infeasible(self) -> NDArray[np.bool_]:
        return np.array([[t is False for t in row] for row in self._cells[2]], dtype=bool)

    def corners_feasible(self, x: FloatArray) -> bool:
        """Are the four corners of ``x``'s own cell all feasible? A hint, not an answer:
        such a state is most likely feasible even where the grid does not trust it."""
        p = self.values.shape[0]
        lo, step, _ = self._cells
        i = min(max(math.floor((float(x[0]) - lo[0]) / step[0]), 0), p - 2)
        j = min(max(math.floor((float(x[1]) - lo[1]) / step[1]), 0), p - 2)
        own: bool = self._own[i][j]
        return own

    @cached_property
    def _own(self) -> list[list[bool]]:
        v = self.values
        own: list[list[bool]] = (
            (v[:-1, :-1] == 1.0) & (v[1:, :-1] == 1.0) & (v[:-1, 1:] == 1.0) & (v[1:, 1:] == 1.0)
        ).tolist()
        return own

    @cached_property
    def _cells(self) -> tuple[list[float], list[float], list[list[bool | None]]]:
        """Per cell (i, j): the answer its 4 x 4 block of lattice points agrees on, if any.

        The block of cell (i, j) is points i-1..i+2 x j-1..j+2, cut at the lattice's edge.
        """
        v = self.values
        p = v.shape[0]
        step = (self.upper - self.lower) / (p - 1)
        trust: list[list[bool | None]] = []
        for i in range(p - 1):
            row: list[bool | None] = []
            for j in range(p - 1):
                block = v[max(i - 1, 0) : min(i + 3, p), max(j - 1, 0) : min(j + 3, p)]
                if np.isnan(block).any():
                    row.append(None)
                elif (block == 1.0).all():
                    row.append(True)
                elif (block == 0.0).all():
                    row.append(False)
                else:
                    row.append(None)
            trust.append(row)
        return self.lower.tolist(), step.tolist(), trust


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
        # derivatives are 2 MB of C (~12 s to compile once per machine). The build keeps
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
        # would take ~15 ms to say the same); anything else goes to IPOPT as before.
        # Built when first asked, as IPOPT is: most draws of a small model never get here
        # (the quick test certifies or the outer bound rules them out), and its compile
        # was a quarter of the first try's (3 samples of the getting-started pendulum:
        # 0.6 s of gcc -O0, 2.3 s of -O3).
        self._sqp: BufferedSqp | None = None
        self._sqp_planned = compiled and problem.n <= PHASE1_SQP_MAX_STATES
        self._sqp_built = False
        self._phase1_prob = prob
        # Beyond that, the same problem by FATROP in stage order (feasibility.stagewise),
        # built when first asked, as IPOPT is.
        self._fatrop: StagewisePhase1 | None = None
        self._use_fatrop = problem.n > PHASE1_SQP_MAX_STATES and ca.has_nlpsol(
            "fatrop"
        )  # (a CasADi built without FATROP: IPOPT, as before)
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
    def description(self) -> str:
        """How :meth:`violation` solves it (for the manifest): where the SQP is not built
        yet, as planned."""
        if self._sqp is not None or (self._sqp_planned and not self._sqp_built):
            return "sqp (compiled C) first, ipopt where unsure"
        if self._use_fatrop:
            return (
                "fatrop (stage-wise interior point) first; its infeasible verdicts where its"
                f" trust check passes, else above {FATROP_SURE_ABOVE:g} only, and ipopt's below"
            )
        return "ipopt"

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
        trust check, ~1-2 s): a bench's untimed warm-up calls this, so that its timed
        runs measure the setup's speed, not the machine's first contact with a problem."""
        if self._use_fatrop:
            self._fatrop_trusted()

    def violation(self, x0: FloatArray) -> float:
        """The smallest total violation found for x0 (0 when feasible).

        Two starts: IPOPT's own cold start for the OCP (zero inputs, every state at x0),
        so that the local minimum found is the one IPOPT's verdict rests on; and, if
        that one leaves a violation, the rollout of zero inputs. The smaller counts.
        Where the compiled SQP (``compiled=True``, up to 3 states) converges from the
        first start to a violation PHASE1_SQP_CLEAR times the threshold, that value is
        the answer and IPOPT is not asked.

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
        if self._use_fatrop:
            value, clear = self._fatrop_violation(x0, self._fatrop_trusted())
            if value <= self.infeasible_above or clear:
                return value
        return self.solve_at(x0)[0]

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

    def _fatrop_violation(self, x0: FloatArray, trusted: bool) -> tuple[float, bool]:
        """FATROP from IPOPT's two starts: (the smaller violation, clear: converged from
        both to a violation above the level, PHASE1_SQP_CLEAR times the threshold where
        ``trusted``, else FATROP_SURE_ABOVE). The second start runs where the first leaves
        a violation, and where not ``trusted`` only where the first is clear (else IPOPT
        confirms from both starts anyway: FATROP's second start would only add its
        ~5 ms). (From the cold start alone, 2 of the ~770 phase-1 states of the
        cart-pendulum's 2000 samples were called infeasible where the rollout start
        finds them feasible, as IPOPT's second start does, and the OCP then converges:
        the baseline's verdict. Sample 603's first draw: FATROP's cold start ends at
        0.051, IPOPT's at 0; FATROP's rollout start finds 0.)"""
        assert self._fatrop is not None  # (built by _fatrop_trusted)
        threshold = self.infeasible_above
        level = PHASE1_SQP_CLEAR * threshold if trusted else FATROP_SURE_ABOVE
        value, _, ok = self._fatrop.solve(x0, self._cold_start(x0))
        if value <= threshold or not (trusted or (ok and value > level)):
            return value, False
        other, _, ok2 = self._fatrop.solve(x0, self._start(self._rollout_guess(x0)))
        return min(value, other), ok and ok2 and value > level and other > level

    def solve_at(self, x0: FloatArray) -> tuple[float, FloatArray | None, float]:
        """(violation, the decision vector w of the better start, seconds), remembered for
        the last state asked: the feasibility decision and the retries of
        :mod:`satmpc_bench.feasibility.rescue` ask for the same state one after the other."""
        key = np.asarray(x0, dtype=float).tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1], self._last[2], 0.0
        t0 = time.perf_counter()
        pb = self.problem
        sqp = self.phase1_sqp()
        if sqp is not None:
            start = self._cold_start(x0)
            w_all, ok, _, _, _ = sqp(start, x0)
            nw = pb.horizon * pb.layout.block
            value = float(np.sum(w_all[nw:])) if ok else math.nan
            if ok and value > PHASE1_SQP_CLEAR * self.infeasible_above:
                self._last = (key, value, w_all[:nw].copy())
                return value, w_all[:nw].copy(), time.perf_counter() - t0
        best, w = self._solve(x0, np.tile(x0, (pb.horizon + 1, 1)))
        if best > self.infeasible_above:
            other, w2 = self._solve(x0, self._rollout_guess(x0))
            if other < best:
                best, w = other, w2
        good = w if np.all(np.isfinite(w)) else None
        self._last = (key, best, good)
        return best, good, time.perf_counter() - t0


@dataclass(frozen=True)
class Decision:
    """A feasibility decision at one state; ``solution`` is the first NLP when known."""

    feasible: bool
    seconds: float
    solution: Solution | None = None
    how: str = ""  # which test decided: grid, certificate, phase1, reference


class Decider:
    """The feasibility decision for one worker: quick test, grid, phase-1, reference.

    With ``method: ipopt`` the reference solve is the decision (the baseline). With
    ``method: sqp``: a state the grid trusts as infeasible costs a lookup; one it trusts
    as feasible gets its first NLP solved right away (with ``first: sqp``: converged is
    feasible, else the reference decides); otherwise
    the quick test decides "feasible" by its certificate, and a state it accepts still
    needs a converged first solve (SQP from the certificate, else IPOPT), or it is
    rejected after all. Without a grid, a state the quick test cannot certify goes to
    the phase-1 problem, and a small violation to the reference; with the grid (2-D),
    the grid and the quick test must agree on "infeasible", else the phase-1 problem and
    then the reference decide as without a grid (the phase-1 problem first: a state the
    quick test calls unsure is mostly infeasible, and IPOPT on the OCP took 10-70 ms to
    fail there, then the retries asked the phase-1 problem anyway; the paper's run is
    identical either way).
    """

    def __init__(
        self,
        problem: Problem,
        reference: OCPSolver,
        first: OCPSolver,
        quick: SqpFeasibility | None,
        phase1: Phase1 | None,
        warm_first: bool = True,
        rescue: RescueFn | None = None,
    ) -> None:
        self.problem = problem
        # Start the first NLP from the certificate (SQP), or cold as the baseline does
        # (IPOPT: with several local optima the start decides which one is found).
        self.warm_first = warm_first
        self.reference = reference
        # The baseline's verdict on a state: the reference, then its retries before
        # "infeasible" (feasibility.rescue).
        self._verdict = with_retries(reference, rescue)
        self.first = first
        self.quick = quick
        self.phase1 = phase1
        self.grid: FeasibilityGrid | None = None
        self.outer: OuterSet | None = None
        self._outer_data: object = None
        self._reach: ReachBound | None = None  # built with the first lattice row
        self._reach_screens: bool | None = None  # does it screen draws? (asked once)

    def use_outer(self, data: dict[str, Any] | None) -> None:
        """The proven outer bound of F to rule draws out with (plain data, every chunk
        brings it; an unchanged one is kept)."""
        if data is None:
            self.outer = None
        elif data != self._outer_data:  # ~1 ms for 65k cells, against a rebuild
            self.outer = OuterSet.from_data(data)
        self._outer_data = data

    def use_grid(self, values: list[list[bool | None]] | None) -> None:
        """The lattice to trust; every chunk brings it, so an unchanged one is kept (its
        per-cell answers cost ~20 ms to derive)."""
        if values is None:
            self.grid = None
            return
        array = np.array(values, dtype=float)
        old = self.grid
        if old is not None and np.array_equal(old.values, array, equal_nan=True):
            return
        self.grid = FeasibilityGrid(self.problem.x_min, self.problem.x_max, array)

    def lattice_row(
        self, points: Sequence[Sequence[float]], ruled_out: Sequence[bool] | None = None
    ) -> list[bool]:
        """The quick test at lattice points (for the grid), the reference where unsure;
        points the reachability bound rules out (most of them, far from F) need neither.

        ``ruled_out``: the bound's answer at these points where the caller has it (the
        driver bounds the whole lattice at once: its interval program costs about as much
        for 3721 points as for the 61 of one row), else computed here."""
        assert self.quick is not None
        if ruled_out is None:
            if self._reach is None:
                self._reach = ReachBound(self.problem)
            ruled_out = self._reach.infeasible(np.array(points, dtype=float)).tolist()
        out = []
        for x, infeasible in zip(points, ruled_out, strict=True):
            xa = np.array(x, dtype=float)
            if infeasible or (self.outer is not None and self.outer.excludes(xa)):
                out.append(False)
                continue
            verdict = self.quick.test(xa)[0]
            if verdict == "unsure":
                out.append(self.reference.solve(xa).success)
            else:
                out.append(verdict == "feasible")
        return out

    def _reference(self, x0: FloatArray, t0: float, how: str = "reference") -> Decision:
        sol = self._verdict.solve(x0)
        return Decision(sol.success, time.perf_counter() - t0, sol if sol.success else None, how)

    def _first(self, x0: FloatArray, guess: Solution | None, spent: float, how: str) -> Decision:
        """The first NLP at a state found feasible (the first solver brings its retries
        before "infeasible": ``solvers.fallback.with_retries`` or FallbackSolver's)."""
        sol = self.first.solve(x0, guess)
        return Decision(sol.success, spent, sol if sol.success else None, how)

    def screen(self, xs: FloatArray) -> NDArray[np.bool_] | None:
        """Which of the draws ``xs`` (rows) this decider rules out without a solve (the
        outer bound's proof, the grid's trusted "infeasible"; where neither exists, the
        interval bound on the reachable states where it pays, see REACH_SCREEN_SHARE),
        all at once: the same verdicts :meth:`__call__` gives them (a draw the interval
        bound rules out violates X or T by more than 1e-3 along every input sequence, so
        its minimum violation is above the phase-1 threshold whatever solver looks for
        it), for the price of array operations instead of a Python call per draw. None
        when nothing can be ruled out so."""
        if self.quick is None:
            return None  # (the baseline: plain rejection sampling)
        if self.outer is None and self.grid is None:
            if not self.reach_screens():
                return None
            assert self._reach is not None
            return self._reach.infeasible(xs)
        out = np.zeros(xs.shape[0], dtype=bool)
        if self.outer is not None:
            out |= self.outer.excludes_many(xs)
        if self.grid is not None:
            out |= self.grid.rules_out(xs)
        return out

    def reach_screens(self) -> bool:
        """Does the interval bound screen this decider's draws? (see :func:`reach_screens`)"""
        if self._reach_screens is None:
            reach = self._reach if self._reach is not None else ReachBound(self.problem)
            self._reach_screens = reach_screens(self.problem, reach)
            if self._reach_screens:
                self._reach = reach
        return self._reach_screens

    def __call__(self, x0: FloatArray) -> Decision:
        t0 = time.perf_counter()
        if self.quick is None:
            sol = self._verdict.solve(x0)
            return Decision(sol.success, sol.seconds, sol if sol.success else None, "reference")
        if self.outer is not None and self.outer.excludes(x0):
            return Decision(False, time.perf_counter() - t0, None, "proof")
        trusted = self.grid.lookup(x0) if self.grid is not None else None
        if trusted is False:
            return Decision(False, time.perf_counter() - t0, None, "grid")
        if trusted is True and self.warm_first:
            # Inside a block the grid vouches for, solve the first NLP straight away from
            # the cold start: a converged SQP meets every constraint (to 1e-10), which is
            # a certificate; where it does not converge the reference answers, which is
            # the baseline's own verdict. Measured on 600 paper samples: never failed,
            # the same solution as from the quick test's certificate, in 140 us against
            # 285 us for test plus solve.
            return self._first(x0, None, time.perf_counter() - t0, "grid+first")
        if self.warm_first and self.grid is not None and self.grid.corners_feasible(x0):
            # Near F's edge, but the own cell's corners are feasible: most such states
            # are. The first NLP from the cold start, as inside a trusted block: a
            # converged SQP is a certificate, else the reference answers (the baseline's
            # own verdict). Spares the quick test (~450 us) where it would only have
            # found the certificate to start the same solve from.
            return self._first(x0, None, time.perf_counter() - t0, "cell+first")
        verdict, guess, _ = self.quick.test(x0)
        if verdict == "feasible":
            guess = guess if self.warm_first else None
            return self._first(x0, guess, time.perf_counter() - t0, "certificate")
        if self.grid is not None:
            if verdict == "infeasible" and trusted is None:
                return Decision(False, time.perf_counter() - t0, None, "quick test")
            if self.phase1 is None:
                return self._reference(x0, t0)  # unsure, or the grid and the test disagree
        if self.phase1 is not None:
            v = self.phase1.violation(x0)
            if v > max(self.phase1.infeasible_above, PHASE1_CONFIRM_BELOW):
                return Decision(False, time.perf_counter() - t0, None, "phase1")
            # Feasible, or a small local minimum of the violation, which may be a local
            # solver's miss: the baseline's own computation decides (IPOPT on the OCP,
            # then the retries, whose phase-1 problem is IPOPT's, as in the baseline).
            return self._reference(x0, t0, "phase1+reference")
        if verdict == "infeasible":
            return Decision(False, time.perf_counter() - t0, None, "quick test")
        return self._reference(x0, t0)
