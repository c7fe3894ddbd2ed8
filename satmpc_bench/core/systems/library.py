"""The registered benchmark systems, each with its source.

Parameters, input bounds and operating points are the cited sources'; where a source
states no bound, the docstring and the config under ``configs/systems/`` say whose bound
is used or that it is our choice. Continuous-time models are discretised by the config
(``system.discretization``); the paper's example is the explicit-Euler map it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .base import System
from .expressions import Ops


def _chen_allgower(
    x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops
) -> list[Any]:
    # Paper eq. (12): the Chen-Allgoewer example, explicit Euler with step h.
    h = p["h"]
    mu = p["mu"]
    x1, x2 = x[0], x[1]
    v = u[0]
    return [
        x1 + h * x2 + h * (mu + (1.0 - mu) * x1) * v,
        x2 + h * x1 + h * (mu - 4.0 * (1.0 - mu) * x2) * v,
    ]


def _cstr(x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops) -> list[Any]:
    # Isothermal CSTR, A -> B with rate kr cA; Q is the flow through the reactor.
    ca_, cb = x[0], x[1]
    q = u[0]
    d = q / p["V"]
    return [
        d * (p["cAf"] - ca_) - p["kr"] * ca_,
        d * (p["cBf"] - cb) + p["kr"] * ca_,
    ]


def _cart_pendulum(
    x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops
) -> list[Any]:
    # Cart position p, pole angle theta (0 = upright), their velocities; force F.
    _, th, v, om = x
    force = u[0]
    mc, m, ell, g = p["M"], p["m"], p["l"], p["g"]
    s, c = ops.functions["sin"](th), ops.functions["cos"](th)
    den = mc + m - m * c * c
    return [
        v,
        om,
        (-m * ell * s * om * om + m * g * c * s + force) / den,
        (-m * ell * c * s * om * om + force * c + (mc + m) * g * s) / (ell * den),
    ]


def _quadruple_tank(
    x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops
) -> list[Any]:
    # Johansson (2000) eq. (1): levels h1..h4 (cm), pump voltages v1, v2 (V).
    sqrt = ops.functions["sqrt"]
    h1, h2, h3, h4 = x
    v1, v2 = u
    g2 = 2.0 * p["g"]
    q1, q2 = p["k1"] * v1, p["k2"] * v2
    return [
        (-p["a1"] * sqrt(g2 * h1) + p["a3"] * sqrt(g2 * h3) + p["gamma1"] * q1) / p["A1"],
        (-p["a2"] * sqrt(g2 * h2) + p["a4"] * sqrt(g2 * h4) + p["gamma2"] * q2) / p["A2"],
        (-p["a3"] * sqrt(g2 * h3) + (1.0 - p["gamma2"]) * q2) / p["A3"],
        (-p["a4"] * sqrt(g2 * h4) + (1.0 - p["gamma1"]) * q1) / p["A4"],
    ]


def _van_de_vusse(
    x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops
) -> list[Any]:
    # Van de Vusse reaction A -> B -> C, 2A -> D in a cooled CSTR; time in hours.
    exp = ops.functions["exp"]
    c_a, c_b, t_r, t_k = x
    f, q_dot = u
    kelvin = t_r + 273.15
    k1 = p["k0_ab"] * exp(-p["E_ab"] / kelvin)
    k2 = p["k0_bc"] * exp(-p["E_bc"] / kelvin)
    k3 = p["k0_ad"] * exp(-p["E_ad"] / kelvin)
    heat = k1 * c_a * p["H_ab"] + k2 * c_b * p["H_bc"] + k3 * c_a * c_a * p["H_ad"]
    wall = p["K_w"] * p["A_R"] * (t_r - t_k)
    return [
        f * (p["c_A0"] - c_a) - k1 * c_a - k3 * c_a * c_a,
        -f * c_b + k1 * c_a - k2 * c_b,
        heat / (-p["rho"] * p["Cp"])
        + f * (p["T_in"] - t_r)
        - wall / (p["rho"] * p["Cp"] * p["V_R"]),
        (q_dot + wall) / (p["m_k"] * p["Cp_k"]),
    ]


# fmt: off
# Johansson (2000) Tables I and II, setting P-: areas in cm^2, k in cm^3/(V s), g in cm/s^2.
_QUADRUPLE_TANK = {
    "A1": 28.0, "A2": 32.0, "A3": 28.0, "A4": 32.0,
    "a1": 0.071, "a2": 0.057, "a3": 0.071, "a4": 0.057,
    "k1": 3.33, "k2": 3.35, "gamma1": 0.70, "gamma2": 0.60, "g": 981.0,
}
# do-mpc's CSTR example (alpha = beta = 1): k0 in 1/h (k0_ad in L/(mol h)), E/R in K,
# enthalpies in kJ/mol, rho in kg/L, heat capacities in kJ/(kg K), K_w in kJ/(h m^2 K).
_VAN_DE_VUSSE = {
    "k0_ab": 1.287e12, "k0_bc": 1.287e12, "k0_ad": 9.043e9,
    "E_ab": 9758.3, "E_bc": 9758.3, "E_ad": 8560.0,
    "H_ab": 4.2, "H_bc": -11.0, "H_ad": -41.85,
    "rho": 0.9342, "Cp": 3.01, "Cp_k": 2.0, "A_R": 0.215, "V_R": 10.01,
    "m_k": 5.0, "T_in": 130.0, "K_w": 4032.0, "c_A0": 5.1,
}
# fmt: on

SYSTEMS: dict[str, System] = {}


def _register(system: System) -> None:
    SYSTEMS[system.name] = system


_register(
    System(
        name="chen_allgower",
        states=("x1", "x2"),
        inputs=("u",),
        defaults={"h": 0.1, "mu": 0.5},
        rhs=_chen_allgower,
        time="discrete",
        description=(
            "Chen & Allgoewer (1998) example, explicit Euler with step h (paper eq. 12; "
            "mu = 0.5 gives the paper's coefficients 0.5, 0.5 and 2.0)"
        ),
        source=(
            "Dyrska, Mitze, Moennigmann, Accelerated NMPC by Exploiting Saturation, eq. (12) "
            "and Sec. 4; H. Chen, F. Allgoewer, Automatica 34(10):1205-1217, 1998"
        ),
    )
)
_register(
    System(
        name="cstr",
        states=("cA", "cB"),
        inputs=("Q",),
        defaults={"V": 10.0, "cAf": 1.0, "cBf": 0.0, "kr": 1.2},
        rhs=_cstr,
        time="continuous",
        description=(
            "isothermal CSTR A -> B (concentrations in mol/L, flow Q in L/min, time in "
            "min); equilibrium (0.5, 0.5) at Q = 12, 0 <= Q <= 20"
        ),
        source=(
            "M. Diehl, R. Amrit, J. B. Rawlings, A Lyapunov function for economic optimizing "
            "model predictive control, IEEE TAC 56(3):703-707, 2011, Sec. V (as stated in "
            "the nMPyC documentation's chemical-reactor example)"
        ),
        operating_point=((0.5, 0.5), (12.0,)),
    )
)
_register(
    System(
        name="cart_pendulum",
        states=("p", "theta", "v", "omega"),
        inputs=("F",),
        defaults={"M": 1.0, "m": 0.1, "l": 0.8, "g": 9.81},
        rhs=_cart_pendulum,
        time="continuous",
        description=(
            "inverted pendulum on a cart (cart 1 kg, ball 0.1 kg, rod 0.8 m; theta = 0 "
            "upright), force |F| <= 80 N"
        ),
        source=(
            "acados pendulum-on-cart example (examples/acados_python/getting_started: "
            "pendulum_model.py, minimal_example_ocp.py: Fmax = 80 N, Tf = 1 s, N = 20); "
            "R. Verschueren et al., acados - a modular open-source framework for fast "
            "embedded optimal control, Math. Prog. Comp. 14:147-183, 2022"
        ),
    )
)
_register(
    System(
        name="quadruple_tank",
        states=("h1", "h2", "h3", "h4"),
        inputs=("v1", "v2"),
        defaults=_QUADRUPLE_TANK,
        rhs=_quadruple_tank,
        time="continuous",
        description=(
            "quadruple-tank process, minimum-phase setting P- (levels in cm, pump "
            "voltages in V, time in s); published operating point h = (12.4, 12.7, 1.8, "
            "1.4) cm at v = (3, 3) V"
        ),
        source=(
            "K. H. Johansson, The quadruple-tank process: a multivariable laboratory process "
            "with an adjustable zero, IEEE TCST 8(3):456-465, 2000, eq. (1), Tables I-II; "
            "input bounds |v - 3 V| <= 1 V as in the Multi-Parametric Toolbox's "
            "fourtanksdemo (M. Kvasnica, P. Grieder, M. Baotic, MPT 2, 2004)"
        ),
        operating_point=((12.4, 12.7, 1.8, 1.4), (3.0, 3.0)),
    )
)
_register(
    System(
        name="van_de_vusse",
        states=("c_A", "c_B", "T_R", "T_K"),
        inputs=("F", "Q_dot"),
        defaults=_VAN_DE_VUSSE,
        rhs=_van_de_vusse,
        time="continuous",
        description=(
            "Van de Vusse CSTR (c in mol/L, temperatures in deg C, F in 1/h, Q_dot in "
            "kJ/h, time in h), 5 <= F <= 100, -8500 <= Q_dot <= 0"
        ),
        source=(
            "do-mpc CSTR example (examples/CSTR/template_model.py, template_mpc.py: "
            "parameters, bounds, t_step = 0.005 h, N = 20), after K.-U. Klatt, S. Engell, "
            "Gain-scheduling trajectory control of a continuous stirred tank reactor, "
            "Comput. Chem. Eng. 22(4-5):491-502, 1998; steady inputs F = 18 1/h, "
            "Q_dot = -4500 kJ/h are our choice (do-mpc states none)"
        ),
        operating_point=((1.214, 0.891, 133.8, 128.6), (18.0, -4500.0)),
    )
)


def registered() -> dict[str, System]:
    """The built-in systems by name."""
    return dict(SYSTEMS)
