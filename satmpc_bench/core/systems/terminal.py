"""Terminal ingredients by the quasi-infinite-horizon recipe, in discrete time.

Linearise the model at the equilibrium (x~ = 0, u~ = 0): x+ = A x + B u. Take K from the
discrete LQR (or as given), A_K = A + B K, and P from the Lyapunov equation
A_K' P A_K - P = -kappa (Q + K' R K) with kappa >= 1. The terminal set is
T = {x : x' P x <= alpha} with alpha the largest level on which

1. the local controller meets the input bounds: max over T of K_i x is
   sqrt(alpha K_i P^-1 K_i'), exact for an ellipsoid;
2. T lies in the state box: max over T of x_j is sqrt(alpha (P^-1)_jj), exact too;
3. the decrease condition V_f(f(x, Kx)) - V_f(x) <= -l(x, Kx) holds on T (nonlinear):
   its left side plus l is maximised over T by dense sampling and a multi-start NLP
   (IPOPT from the worst samples), and alpha is bisected until the maximum is <= 0.

Chen & Allgoewer (1998) derive the continuous-time version; with kappa > 1 the
linearisation leaves a margin of (kappa - 1) l(x, Kx) that absorbs the nonlinearity
near the origin, so some alpha > 0 exists whenever A_K is stable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray

from .base import Model


class TerminalError(ValueError):
    """The recipe finds no terminal set; the message says which condition fails."""


@dataclass(frozen=True)
class Terminal:
    """The computed ingredients and which condition bounds alpha."""

    K: FloatArray
    P: FloatArray
    alpha: float
    kappa: float
    bound_by: str  # "input bounds" | "state box" | "decrease condition"
    limits: dict[str, float]  # alpha allowed by each condition alone
    max_decrease: float  # max over T of V_f(f(x, Kx)) - V_f(x) + l(x, Kx) (<= 0)

    def record(self) -> dict[str, Any]:
        return {
            "method": "auto",
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            "alpha": self.alpha,
            "kappa": self.kappa,
            "bound_by": self.bound_by,
            "limits": self.limits,
            "max_decrease": self.max_decrease,
        }

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> Terminal:
        """The ingredients back from :meth:`record` (floats round-trip exactly)."""
        return cls(
            np.array(record["K"], dtype=float),
            np.array(record["P"], dtype=float),
            float(record["alpha"]),
            float(record["kappa"]),
            str(record["bound_by"]),
            {k: float(v) for k, v in record["limits"].items()},
            float(record["max_decrease"]),
        )


def terminal_key(model: Model, *arrays: FloatArray | float | None) -> list[bytes]:
    """What :func:`terminal_ingredients` depends on besides its own code: the model's map
    as CasADi serialises it (its dynamics, parameters, discretisation, shift) and the
    arrays and numbers it is given."""
    n, m = model.system.n_states, model.system.n_inputs
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    f = ca.Function("map", [x, u], [ca.vertcat(*model.map(ca.vertsplit(x), ca.vertsplit(u)))])
    parts = [f.serialize().encode()]
    for a in arrays:
        parts.append(b"none" if a is None else np.ascontiguousarray(a, dtype=float).tobytes())
    return parts


def linearise(model: Model) -> tuple[FloatArray, FloatArray]:
    """(A, B) of the model's map at x = 0, u = 0 (the equilibrium)."""
    n, m = model.system.n_states, model.system.n_inputs
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    f = ca.vertcat(*model.map(ca.vertsplit(x), ca.vertsplit(u)))
    jac = ca.Function("linearisation", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    A, B = (np.array(v, dtype=float) for v in jac(np.zeros(n), np.zeros(m)))
    return A, B


def unstabilisable_modes(A: FloatArray, B: FloatArray) -> list[complex]:
    """The eigenvalues of A on or outside the unit circle that no input reaches (the
    Popov-Belevitch-Hautus test: rank [A - lambda I, B] < n). Empty: (A, B) is
    stabilisable, and a local controller, so a terminal set, can exist."""
    n = A.shape[0]
    out = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - 1e-9:
            continue
        pencil = np.hstack([A - lam * np.eye(n), B.astype(complex)])
        s = np.linalg.svd(pencil, compute_uv=False)
        if s[-1] <= 1e-9 * max(1.0, float(s[0])) or len(s) < n:
            out.append(complex(lam))
    return out


def check_stabilisable(A: FloatArray, B: FloatArray) -> None:
    """``TerminalError`` naming the modes no input can stabilise, if there are any."""
    modes = unstabilisable_modes(A, B)
    if modes:
        shown = ", ".join(f"{m.real:.4g}" if abs(m.imag) < 1e-12 else f"{m:.4g}" for m in modes)
        raise TerminalError(
            f"the linearisation at the operating point is not stabilisable: the mode(s) with "
            f"eigenvalue {shown} (|lambda| >= 1) cannot be moved by the inputs, so no local "
            "controller and no terminal set exist; check the equations and which inputs "
            "enter them"
        )


def dlqr(A: FloatArray, B: FloatArray, Q: FloatArray, R: FloatArray) -> FloatArray:
    """The discrete LQR gain K (u = K x) from the Riccati equation, by doubling.

    The structure-preserving doubling algorithm converges quadratically for a
    stabilisable (A, B) and detectable (A, Q); ``TerminalError`` if it does not.
    """
    n = A.shape[0]
    G = B @ np.linalg.solve(R, B.T)
    Ak, Gk, Hk = A.copy(), G.copy(), Q.copy()
    for _ in range(200):
        W = np.eye(n) + Gk @ Hk
        try:
            V1 = np.linalg.solve(W, Ak)
            V2 = np.linalg.solve(W.T, Hk).T  # H (I + G H)^-1 ... kept symmetric below
        except np.linalg.LinAlgError:
            raise TerminalError(
                "the Riccati iteration broke down (is (A, B) stabilisable?)"
            ) from None
        G_next = Gk + Ak @ np.linalg.solve(W, Gk) @ Ak.T
        H_next = Hk + Ak.T @ V2 @ Ak
        Ak = Ak @ V1
        scale = max(1.0, float(np.linalg.norm(H_next)))
        done = float(np.linalg.norm(H_next - Hk)) <= 1e-14 * scale
        Gk, Hk = (G_next + G_next.T) / 2, (H_next + H_next.T) / 2
        if done:
            break
    else:
        raise TerminalError("the Riccati iteration did not converge (is (A, B) stabilisable?)")
    X = Hk
    K = np.asarray(-np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A), dtype=float)
    return K


def lyapunov(A_K: FloatArray, S: FloatArray) -> FloatArray:
    """P with A_K' P A_K - P = -S (A_K stable), by the Kronecker form (small n)."""
    n = A_K.shape[0]
    lhs = np.eye(n * n) - np.kron(A_K.T, A_K.T)
    P = np.linalg.solve(lhs, S.reshape(-1, order="F")).reshape(n, n, order="F")
    out: FloatArray = (P + P.T) / 2
    return out


def _ball(rng: np.random.Generator, count: int, n: int, surface: bool) -> FloatArray:
    z = rng.standard_normal((count, n))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    if not surface:
        z *= rng.uniform(0.0, 1.0, (count, 1)) ** (1.0 / n)
    return z


class _Decrease:
    """phi(x) = V_f(f(x, Kx)) - V_f(x) + l(x, Kx), vectorised and as an NLP over T."""

    def __init__(self, model: Model, K: FloatArray, P: FloatArray, Q: FloatArray, R: FloatArray):
        n = model.system.n_states
        x = ca.SX.sym("x", n)
        u = ca.mtimes(ca.DM(K), x)
        xn = ca.vertcat(*model.map(ca.vertsplit(x), ca.vertsplit(u)))
        Pd, Qd, Rd = ca.DM(P), ca.DM(Q), ca.DM(R)
        phi = ca.bilin(Pd, xn, xn) - ca.bilin(Pd, x, x) + ca.bilin(Qd, x, x) + ca.bilin(Rd, u, u)
        self.n = n
        self.P = P
        self.phi = ca.Function("phi", [x], [phi])
        level = ca.SX.sym("alpha")
        nlp = {"x": x, "p": level, "f": -phi, "g": ca.bilin(Pd, x, x) - level}
        ipopt = {"print_level": 0, "sb": "yes", "tol": 1e-10, "max_iter": 200}
        opts: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "show_eval_warnings": False,  # a start outside the model's domain just fails
            "ipopt": ipopt,
        }
        self.solver = ca.nlpsol("decrease", "ipopt", nlp, opts)
        self.L_inv_T = np.linalg.inv(np.linalg.cholesky(P)).T  # maps the unit ball onto x'Px<=1

    def worst(self, alpha: float, rng: np.random.Generator, samples: int, starts: int) -> float:
        """max phi over {x'Px <= alpha}: dense samples, then IPOPT from the worst ones."""
        pts = (
            np.vstack(
                [_ball(rng, samples // 2, self.n, True), _ball(rng, samples // 2, self.n, False)]
            )
            @ self.L_inv_T.T
            * np.sqrt(alpha)
        )
        values = np.array(self.phi.map(len(pts))(pts.T), dtype=float).ravel()
        best = float(np.max(values))
        for i in np.argsort(values)[::-1][:starts]:
            res = self.solver(x0=pts[i], p=alpha, lbg=-np.inf, ubg=0.0)
            x = np.array(res["x"], dtype=float).ravel()
            if x @ self.P @ x <= alpha * (1 + 1e-9):
                best = max(best, float(np.array(self.phi(x)).ravel()[0]))
        return best


def terminal_ingredients(
    model: Model,
    Q: FloatArray,
    R: FloatArray,
    x_min: FloatArray,
    x_max: FloatArray,
    u_min: FloatArray,
    u_max: FloatArray,
    kappa: float = 1.1,
    K: FloatArray | None = None,
    samples: int = 4000,
    starts: int = 8,
    seed: int = 0,
) -> Terminal:
    """K, P and the largest alpha meeting the three conditions (bounds about 0)."""
    A, B = linearise(model)
    if K is None:
        check_stabilisable(A, B)
    K = dlqr(A, B, Q, R) if K is None else np.asarray(K, dtype=float)
    A_K = A + B @ K
    rho = float(np.max(np.abs(np.linalg.eigvals(A_K))))
    if rho >= 1.0:
        raise TerminalError(f"A + B K is not stable (spectral radius {rho:.4g} >= 1)")
    P = lyapunov(A_K, kappa * (Q + K.T @ R @ K))
    P_inv = np.linalg.inv(P)
    u_room = np.minimum(-u_min, u_max)
    x_room = np.minimum(-x_min, x_max)
    k_norm = np.einsum("ij,jk,ik->i", K, P_inv, K)
    limits = {
        "input bounds": float(np.min(u_room**2 / np.maximum(k_norm, 1e-300))),
        "state box": float(np.min(x_room**2 / np.diag(P_inv))),
    }
    hi = min(limits.values())
    bound_by = min(limits, key=lambda k: limits[k])
    dec = _Decrease(model, K, P, Q, R)
    rng = np.random.default_rng(seed)

    def holds(alpha: float) -> tuple[bool, float]:
        worst = dec.worst(alpha, rng, samples, starts)
        return worst <= 1e-12 * alpha, worst

    ok, worst = holds(hi)
    if ok:
        limits["decrease condition"] = float("inf")
        return Terminal(K, P, hi, kappa, bound_by, limits, worst)
    lo = 0.0
    alpha = hi
    for _ in range(40):  # bisection in log scale until within 1 %
        alpha = np.sqrt(lo * hi) if lo > 0 else hi / 8.0
        ok, w = holds(alpha)
        if ok:
            lo, worst = alpha, w
        else:
            hi = alpha
        if lo > 0 and hi / lo < 1.01:
            break
        if lo == 0 and hi < 1e-12 * min(limits.values()):
            raise TerminalError(
                "no alpha > 0: the decrease condition V_f(f(x, Kx)) - V_f(x) <= -l(x, Kx) fails "
                f"on every level tried (kappa = {kappa}; try a larger kappa)"
            )
    if lo == 0:
        raise TerminalError(
            "no alpha > 0: the decrease condition fails on every level tried "
            f"(kappa = {kappa}; try a larger kappa)"
        )
    limits["decrease condition"] = lo
    return Terminal(K, P, lo, kappa, "decrease condition", limits, worst)
