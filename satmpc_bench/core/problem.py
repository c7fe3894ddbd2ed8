"""The problem, its decision-vector layout and one solve's answer: plain data that every
layer above passes around (the OCP of paper eqs. (2)/(3) as arrays, not as CasADi)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.systems import Model


@dataclass(frozen=True)
class Problem:
    """The OCP data as plain arrays; what a worker needs to build its solvers.

    Everything is in the NLP's variables: deviation variables about the equilibrium
    when the model is shifted (bounds shifted with it), the system's own otherwise.
    """

    model: Model
    x_min: FloatArray
    x_max: FloatArray
    u_min: FloatArray
    u_max: FloatArray
    Q: FloatArray
    R: FloatArray
    P: FloatArray
    alpha: float
    horizon: int
    box_min: FloatArray  # the box initial states are drawn from (default X)
    box_max: FloatArray

    @property
    def n(self) -> int:
        return self.model.system.n_states

    @property
    def m(self) -> int:
        return self.model.system.n_inputs

    @cached_property
    def layout(self) -> Layout:
        """The decision vector's layout (asked at every closed-loop step: built once)."""
        return Layout(self.n, self.m, self.horizon)

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Nominal dynamics f(x, u) on floats."""
        return self.model.step(x, u)

    def rollout(self, x0: FloatArray, u: FloatArray) -> FloatArray:
        """States (N+1, n) from applying ``u`` open loop at x0 (NaN past the domain)."""
        return self.model.rollout(x0, u)

    def in_terminal_set(self, x: FloatArray) -> bool:
        """x'Px <= alpha, summed in a fixed order (see :meth:`terminal_form`)."""
        return self.terminal_form(x) <= self.alpha

    def terminal_form(self, x: FloatArray) -> float:
        """x'Px summed in a fixed order (the C loop's, compiled_loop.satmpc_quad, and the
        compiled quick test's): an open-loop plan that ends on the terminal constraint
        (periodic every N, nominal) lands on its boundary to the last bit, where NumPy's
        BLAS (FMA or not, by machine) and the C code could otherwise answer differently."""
        s = 0.0
        xl = x.tolist()
        for c, xc in enumerate(xl):
            t = 0.0
            for r, xr in enumerate(xl):
                t += xr * float(self.P[r, c])
            s += t * xc
        return s

    def stage_cost(self, x: FloatArray, u: FloatArray) -> float:
        return float(x @ self.Q @ x + u @ self.R @ u)

    def objective(self, xs: FloatArray, u: FloatArray) -> float:
        """The OCP's objective at a plan: sum x'Qx + u'Ru over the horizon plus
        x(N)'Px(N), on the states ``xs`` (N+1, n) and inputs ``u`` (N, m)."""
        stage = sum(self.stage_cost(xs[k], u[k]) for k in range(self.horizon))
        return float(stage + self.terminal_form(xs[-1]))


@dataclass(frozen=True)
class Solution:
    """One NLP solve: predicted inputs (N, m) and states (N+1, n, x(0) included)."""

    u: FloatArray
    x: FloatArray
    success: bool
    status: str
    iterations: int
    seconds: float
    solver: str
    w: FloatArray | None = None  # the raw decision vector, when the solver has it
    lam_w: FloatArray | None = None  # multipliers of w's bounds and of g (SQP only): the
    lam_g: FloatArray | None = None  # inputs' activity, and the next solve's warm start
    # Answered by the reference after the fast solver failed (``solver`` is the reference).
    fallback: bool = False
    # Retried from other starts before counting as infeasible (feasibility.rescue); a
    # converged retry names the start that answered in ``retried_from``.
    rescued: bool = False
    retried_from: str | None = None


class OCPSolver(Protocol):
    """What the closed loop needs from a solver: solve at x0, optionally warm-started."""

    name: str

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution: ...


@dataclass(frozen=True)
class Layout:
    """The decision vector w = [u(0), x(1), u(1), x(2), ..., u(N-1), x(N)], defined once.

    Block k holds u(k) and x(k+1); x(0) is the NLP's parameter, not part of w. Every
    piece of code that indexes w (the NLP, the warm start shift, the SQP multipliers,
    the phase-1 problem) asks this class.
    """

    n: int
    m: int
    N: int

    @property
    def block(self) -> int:
        return self.m + self.n

    @cached_property
    def u_index(self) -> NDArray[np.intp]:
        """Positions of u(0..N-1) in w, input-major within a block."""
        return np.concatenate([np.arange(self.m) + k * self.block for k in range(self.N)])

    def x_index(self) -> NDArray[np.intp]:
        """Positions of x(1..N) in w."""
        return np.concatenate([np.arange(self.n) + k * self.block + self.m for k in range(self.N)])

    def split(self, w: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """w -> (inputs (N, m), states (N+1, n) with x(0) = x0)."""
        blocks = w.reshape(self.N, self.block)
        return blocks[:, : self.m].copy(), np.concatenate((x0[None, :], blocks[:, self.m :]))

    @staticmethod
    def join(u: FloatArray, x: FloatArray) -> FloatArray:
        """(inputs (N, m), states (N+1, n)) -> w."""
        return np.hstack([u, x[1:]]).ravel()

    def shift_duals(self, lam_w: FloatArray, lam_g: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Multipliers one step later: drop block 0, repeat the last (g: dynamics blocks of
        n, then the terminal constraint, kept)."""
        b, n = self.block, self.n
        w = np.empty_like(lam_w)
        w[:-b] = lam_w[b:]
        w[-b:] = lam_w[-b:]
        g = np.empty_like(lam_g)
        g[: -n - 1] = lam_g[n:-1]
        g[-n - 1 : -1] = lam_g[-n - 1 : -1]
        g[-1] = lam_g[-1]
        return w, g

    def shift(self, w: FloatArray, step: Any) -> FloatArray:
        """w one step later: drop block 0, repeat the last input, step the last state."""
        b, n = self.block, self.n
        out = np.empty_like(w)
        out[:-b] = w[b:]
        u_last, x_last = w[-b:-n], w[-n:]
        out[-b:-n] = u_last
        out[-n:] = step(x_last, u_last)
        return out


def split_w(problem: Problem, w: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Decision vector -> (inputs (N, m), states (N+1, n))."""
    return problem.layout.split(w, x0)


join_w = Layout.join


def guess_vector(guess: Solution) -> FloatArray:
    """The decision vector of a warm start."""
    return guess.w if guess.w is not None else join_w(guess.u, guess.x)


def cold_guess(problem: Problem, x0: FloatArray) -> FloatArray:
    """The cold start: zero inputs, every predicted state at x0."""
    u = np.zeros((problem.horizon, problem.m))
    x = np.tile(x0, (problem.horizon + 1, 1))
    return join_w(u, x)
