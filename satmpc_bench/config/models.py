"""The experiment config's schema: one frozen model per block, each field with the
docstring the generated reference shows (``use_attribute_docstrings``).

Every model forbids unknown keys so that a typo is an error naming the field, never a
silently ignored setting. Reading a file, its bases and the one-line errors are
:mod:`satmpc_bench.config.reading`'s; precedence CLI option > YAML > default is
:func:`~satmpc_bench.config.reading.apply_overrides`'. The schema is one module on
purpose, though longer than most: its blocks refer to each other (cross-block checks
in :class:`Experiment`), and the reference and the error formatter walk it as one tree.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal, get_args

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_serializer,
    model_validator,
)

from satmpc_bench.core.policies import Policy, policy_class
from satmpc_bench.core.systems import (
    SYSTEMS,
    EquilibriumError,
    Model,
    PluginError,
    System,
    equilibrium,
    get_system,
)
from satmpc_bench.core.systems.user import user_system

PosInt = Annotated[int, Field(ge=1)]

# Sizes checked before anything is allocated: the NLP is built symbolically (N = 1e9
# hung `run` building it), and the step table holds a row per sample and step.
MAX_HORIZON = 1000
MAX_NLP_VARIABLES = 50_000  # N (n + m)
MAX_SAMPLES = 10_000_000
MAX_STEPS = 100_000
MAX_STEP_ROWS = 1_000_000_000  # n_samples (max_steps + 1): ~40 GB of steps per controller


def _number_leaves(annotation: Any) -> tuple[bool, bool]:
    """(a number is expected somewhere in this annotation, a boolean is allowed there)."""
    if annotation is bool:
        return False, True
    if annotation in (int, float):
        return True, False
    number = boolean = False
    for arg in get_args(annotation):
        a, b = _number_leaves(arg)
        number, boolean = number or a, boolean or b
    return number, boolean


def _first_bool(value: Any, where: str) -> str | None:
    """Where in ``value`` (a dotted path from ``where``) the first boolean is, if any."""
    if isinstance(value, bool):
        return where
    items: Any = ()
    if isinstance(value, list | tuple):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(value))
    elif isinstance(value, dict):
        items = ((f"{where}.{k}", v) for k, v in value.items())
    for path, v in items:
        found = _first_bool(v, path)
        if found is not None:
            return found
    return None


class _Model(BaseModel):
    # Strict: a number is a number, never a string that looks like one (the YAML reader
    # reads 1e-6 as a number, as YAML 1.2 does), no infinite or NaN number anywhere (a
    # cost matrix with .inf made every draw infeasible), and no boolean where a number is
    # expected (`horizon: true` must not run with N = 1).
    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, allow_inf_nan=False,
        use_attribute_docstrings=True,  # each field's docstring is its description
    )  # fmt: skip

    @model_validator(mode="before")
    @classmethod
    def _no_booleans_for_numbers(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for name, info in cls.model_fields.items():
                if name not in data:
                    continue
                number, boolean = _number_leaves(info.annotation)
                found = _first_bool(data[name], name) if number and not boolean else None
                if found is not None:
                    raise ValueError(f"{found}: a boolean (true/false) is not a number")
        return data


class DiscretizationConfig(_Model):
    """How a continuous-time model becomes the discrete map the NMPC predicts with."""

    method: Literal["euler", "rk4"]
    """`euler` (explicit Euler) or `rk4` (classic Runge-Kutta, one step per sample)."""
    h: Annotated[float, Field(gt=0.0)]
    """The sampling time: one step of the discrete map, in the model's time unit."""


class OperatingPointConfig(_Model):
    """The steady inputs u and the (published, possibly rounded) state x they hold.

    The exact equilibrium for u is computed near x; the study runs in deviation
    variables about it.
    """

    u: list[float]
    """The steady inputs, one per input."""
    x: list[float]
    """The state they hold (the equilibrium is computed near it)."""


_MODELS: dict[str, Model] = {}  # SystemConfig.model(), by the block's JSON


class SystemConfig(_Model):
    """A registered (or plugin) system by name, or a user system stated in YAML.

    A user system gives ``states``, ``inputs``, ``params`` and either ``ode`` (with a
    ``discretization``) or ``map``: one expression per state (see docs/systems.md).
    """

    name: str = "chen_allgower"
    """A library system (`chen_allgower`, `cstr`, `quadruple_tank`, `van_de_vusse`,
    `cart_pendulum`), a plugin's, or the name of a system stated here."""
    params: dict[str, float] = Field(default_factory=dict)
    """Parameter values by name: a library system's overrides, or a YAML system's constants."""
    states: list[str] | None = None
    """A YAML system's state names, in order."""
    inputs: list[str] | None = None
    """A YAML system's input names, in order."""
    ode: list[str] | dict[str, str] | None = None
    """A YAML system's d/dt of each state (a list in state order, or a mapping by name);
    needs `discretization`."""
    map: list[str] | dict[str, str] | None = None
    """A YAML system's discrete map x(k+1) of each state, instead of `ode`."""
    discretization: DiscretizationConfig | None = None
    """How `ode` becomes the discrete map."""
    operating_point: OperatingPointConfig | None = None
    """The equilibrium to steer to; left out, the origin with zero inputs."""

    @model_validator(mode="after")
    def _known(self) -> SystemConfig:
        system = self.resolve()
        problems = []
        unknown = set(self.params) - set(system.defaults)
        if unknown:
            problems.append(f"unknown parameter(s) {sorted(unknown)} for {self.name!r}")
        if system.time == "continuous" and self.discretization is None:
            problems.append(
                f"{self.name!r} is a continuous-time model: give "
                "discretization: {method: euler | rk4, h: ...}"
            )
        if system.time == "discrete" and self.discretization is not None:
            problems.append(f"{self.name!r} is a discrete map: discretization does not apply")
        op = self.operating_point
        if op is not None:
            for key, size in (("x", system.n_states), ("u", system.n_inputs)):
                got = len(getattr(op, key))
                if got != size:
                    problems.append(f"operating_point.{key} has {got} entries, system has {size}")
        if problems:
            raise ValueError("\n".join(problems))
        self.model()  # the operating point must be an equilibrium
        return self

    def resolve(self) -> System:
        """The System this block names or states."""
        if self.ode is not None and self.map is not None:
            raise ValueError("give either ode (continuous) or map (discrete), not both")
        equations = self.ode if self.ode is not None else self.map
        if equations is None:
            if self.states is not None or self.inputs is not None:
                raise ValueError("a user system needs ode or map equations")
            try:
                return get_system(self.name)
            except (KeyError, PluginError) as err:
                raise ValueError(str(err).strip("'\"")) from None
        if self.name in SYSTEMS:
            raise ValueError(f"{self.name!r} is a built-in system: name your own system otherwise")
        return user_system(
            self.name,
            self.states or [],
            self.inputs or [],
            self.params,
            equations,
            "continuous" if self.ode is not None else "discrete",
        )

    def model(self) -> Model:
        """The discrete model, about the exact equilibrium of the operating point.

        Built once per distinct block (validation, the experiment's checks, every
        worker's problem ask for it; the equilibrium is a Newton solve).
        """
        key = self.model_dump_json()
        model = _MODELS.get(key)
        if model is None:
            if len(_MODELS) > 64:
                _MODELS.clear()
            model = _MODELS[key] = self._build_model()
        return model

    def _build_model(self) -> Model:
        system = self.resolve()
        params = system.params(self.params)
        d = self.discretization
        method, h = (d.method, d.h) if d is not None else (None, None)
        op = self.operating_point
        point = (op.x, op.u) if op is not None else system.operating_point
        if point is None:
            return Model(system, params, method, h)
        x_guess, u_eq = point
        try:
            x_eq = equilibrium(system, params, x_guess, u_eq)
        except EquilibriumError as err:
            raise ValueError(f"operating_point: {err}") from None
        return Model(system, params, method, h, tuple(map(float, x_eq)), tuple(map(float, u_eq)))


class ConstraintsConfig(_Model):
    """Box constraints X = [x_min, x_max], U = [u_min, u_max] in the system's own units.

    The operating point (the origin unless the system states one) must be interior.
    """

    x_min: list[float]
    """Lower bound of each state."""
    x_max: list[float]
    """Upper bound of each state."""
    u_min: list[float]
    """Lower bound of each input."""
    u_max: list[float]
    """Upper bound of each input."""

    @model_validator(mode="after")
    def _boxes(self) -> ConstraintsConfig:
        problems = []
        for lo_name, hi_name in (("x_min", "x_max"), ("u_min", "u_max")):
            lo, hi = getattr(self, lo_name), getattr(self, hi_name)
            if len(lo) != len(hi):
                problems.append(f"{lo_name} and {hi_name} differ in length")
                continue
            problems += [
                f"{lo_name}[{i}] = {a} is not below {hi_name}[{i}] = {b}"
                for i, (a, b) in enumerate(zip(lo, hi, strict=True))
                if not a < b
            ]
        if problems:
            raise ValueError("\n".join(problems))
        return self


def _sizes(system: Any, bounds: Any) -> tuple[int | None, int | None]:
    """(states, inputs) of a config not yet validated: from the YAML system's names, the
    library system, else the bounds (None where nothing says)."""
    n = m = None
    if isinstance(system, dict):
        states, inputs = system.get("states"), system.get("inputs")
        if isinstance(states, list) and isinstance(inputs, list):
            return len(states), len(inputs)
        name = system.get("name", SystemConfig.model_fields["name"].default)
        if isinstance(name, str) and states is None and inputs is None:
            try:
                library = get_system(name)
                return library.n_states, library.n_inputs
            except (KeyError, PluginError):
                pass
    if isinstance(bounds, dict):
        x, u = bounds.get("x_min"), bounds.get("u_min")
        n = len(x) if isinstance(x, list) else None
        m = len(u) if isinstance(u, list) else None
    return n, m


def _matrix_shorthand(value: Any, size: int) -> Any:
    """A scalar as that times the size x size identity, a flat list of numbers as the
    diagonal; anything else as given (the field checks it)."""

    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool)

    if number(value):
        return [[float(value) if i == j else 0.0 for j in range(size)] for i in range(size)]
    if isinstance(value, list) and value and all(number(v) for v in value):
        return [[float(value[i]) if i == j else 0.0 for j in range(len(value))]
                for i in range(len(value))]  # fmt: skip
    return value


def _spd_problem(name: str, m: list[list[float]], size: int) -> str | None:
    """What is wrong with ``m`` as a size x size symmetric positive definite matrix."""
    try:
        a = np.asarray(m, dtype=float)
    except ValueError:
        return f"{name} must be {size}x{size}: its rows differ in length"
    if a.shape != (size, size):
        return f"{name} must be {size}x{size}, got shape {a.shape}"
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12):
        return f"{name} is not symmetric"
    if np.min(np.linalg.eigvalsh(a)) <= 0.0:
        return f"{name} is not positive definite"
    return None


class TerminalConfig(_Model):
    """How P and alpha are obtained: ``given`` (cost.P, cost.alpha) or ``auto``.

    ``auto`` is the quasi-infinite-horizon recipe (see ``systems.terminal``): K from
    the discrete LQR unless ``K`` is given, P from the Lyapunov equation scaled by
    ``kappa`` >= 1, alpha the largest level meeting the input bounds, the state box and
    the decrease condition.
    """

    method: Literal["given", "auto"] = Field(
        default="given",
        json_schema_extra={"default_text": "`given` where P or alpha is stated, else `auto`"},
    )
    """`given`: cost.P and cost.alpha as stated. `auto`: computed from the LQR of the
    linearisation (printed by `validate` and `run`)."""
    kappa: Annotated[float, Field(ge=1.0)] = 1.1
    """With `auto`: P is the Lyapunov solution scaled by kappa >= 1."""
    K: list[list[float]] | None = None
    """With `auto`: the terminal feedback u = K x; left out, the discrete LQR gain."""


class CostConfig(_Model):
    """Stage cost x'Qx + u'Ru, terminal cost x'Px, terminal set x'Px <= alpha."""

    Q: list[list[float]]
    """State weight: a matrix, a list (its diagonal) or a scalar (times the identity)."""
    R: list[list[float]]
    """Input weight: a matrix, a list (its diagonal) or a scalar (times the identity)."""
    P: list[list[float]] | None = None
    """Terminal weight (with `alpha`, or computed by `terminal: auto`)."""
    alpha: Annotated[float, Field(gt=0.0)] | None = None
    """Terminal set level: T = {x : x'Px <= alpha}."""
    terminal: TerminalConfig = Field(default_factory=TerminalConfig)
    """How P and alpha are obtained."""

    @model_validator(mode="after")
    def _terminal(self) -> CostConfig:
        given = self.P is not None, self.alpha is not None
        if self.terminal.method == "given" and not all(given):
            missing = "P" if self.P is None else "alpha"
            raise ValueError(f"{missing} is needed (or terminal: {{method: auto}})")
        if self.terminal.method == "auto" and any(given):
            raise ValueError("P and alpha are computed with terminal.method auto: remove them")
        return self

    @model_validator(mode="before")
    @classmethod
    def _terminal_method(cls, data: Any) -> Any:
        # A config that states neither P nor alpha wants them computed: asking for
        # `terminal: {method: auto}` as well would only be one more thing to get wrong.
        if not isinstance(data, dict) or "P" in data or "alpha" in data:
            return data
        terminal = data.get("terminal", {})
        if isinstance(terminal, dict) and "method" not in terminal:
            return {**data, "terminal": {**terminal, "method": "auto"}}
        return data


class BoxConfig(_Model):
    """A box [x_min, x_max] in the system's own units."""

    x_min: list[float]
    """Lower corner, one value per state."""
    x_max: list[float]
    """Upper corner, one value per state."""


class SamplingConfig(_Model):
    """Uniform rejection sampling of feasible initial states in a box (default: X).

    A smaller ``box`` (inside X) saves draws when the feasible set is a small part of
    X; the report gives the feasible share of the box sampled either way.
    """

    n_samples: PosInt = 5000
    """Feasible initial states to draw (each runs every controller)."""
    seed: Annotated[int, Field(ge=0)] = 20190612
    """Base seed: sample i's random numbers depend on (seed, i) only, never on the controller
    or the number of workers."""
    max_draws: PosInt = 100_000
    """Draws per sample before it is given up (`no_feasible_draw`)."""
    box: BoxConfig | None = None
    """Where states are drawn; left out, the state constraints' box X."""


class DisturbanceConfig(_Model):
    """Additive disturbance w uniform in [-bound, bound], i.i.d. per step.

    Left out of a config, there is none; a block that gives a ``bound`` is on unless it
    says ``enabled: false``.
    """

    enabled: bool = True
    """Whether the disturbed study runs besides the nominal one."""
    bound: list[Annotated[float, Field(ge=0.0)]] | None = None
    """Per state: w(k) is uniform in [-bound, bound], independent per step."""
    samples: Literal["saturated", "all"] = "saturated"
    """`saturated`: the disturbed study runs only the samples whose first input is saturated
    (as the paper); `all`: every sample."""

    @model_validator(mode="after")
    def _bound(self) -> DisturbanceConfig:
        if self.enabled and self.bound is None:
            raise ValueError("bound: needed while the disturbance is enabled (or enabled: false)")
        return self


NO_DISTURBANCE = {"enabled": False}


class ClosedLoopConfig(_Model):
    """Closed-loop simulation settings and the reuse rule."""

    max_steps: PosInt = 200
    """Steps before a trajectory that has not converged ends (`max_steps`)."""
    state_tol: Annotated[float, Field(ge=0.0)] = 1e-6
    """A trajectory has converged when every state is within this of the equilibrium."""
    reuse_rule: Literal["first", "every"] = "first"
    """`first`: Algorithm 1, reuse only after the first NLP of a trajectory; `every`: after
    any NLP whose first input saturates."""
    # Variants beyond the paper; the defaults are its Algorithm 1.
    min_run: Annotated[int, Field(ge=2)] = 2
    """Reuse only when at least this many predicted inputs (the first included) saturate at
    the same bound."""
    max_reuse: Annotated[int, Field(ge=0)] | None = None
    """At most this many inputs applied open loop per reuse; left out, the whole saturated
    run."""


_LABEL = re.compile(r"^[A-Za-z0-9_.+-]+$")


class ControllerConfig(_Model):
    """One controller a run compares: a policy by name (built in or plugin), its options.

    YAML: a name (``- reuse``) or a mapping with ``policy``, an optional ``name`` (the
    label in the tables, to compare one policy with several option sets) and the
    policy's options inline (``- {policy: event, threshold: 0.01}``).
    """

    policy: str
    """A built-in policy (`classic`, `reuse`, `event`, `periodic`, `reuse+event`, `rti`) or a
    plugin's name."""
    name: str | None = None
    """Its label in the tables (to compare one policy with several option sets); left out,
    the policy's name."""
    options: dict[str, Any] = Field(default_factory=dict)
    """The policy's own options (written inline in YAML)."""

    @model_validator(mode="before")
    @classmethod
    def _inline(cls, data: Any) -> Any:
        if isinstance(data, str):
            return {"policy": data}
        if isinstance(data, dict) and "options" not in data:
            rest = {k: v for k, v in data.items() if k not in ("policy", "name")}
            return {k: v for k, v in data.items() if k in ("policy", "name")} | {"options": rest}
        return data

    @model_validator(mode="after")
    def _known(self) -> ControllerConfig:
        cls = policy_class_or_error(self.policy)
        check_options(self.policy, cls, self.options)
        if not _LABEL.match(self.label):
            raise ValueError(
                f"name {self.label!r}: use letters, digits and _ . + - only (it labels tables)"
            )
        return self

    @field_serializer("options")
    def _json_safe(self, options: dict[str, Any]) -> dict[str, Any]:
        # JSON has no infinity (an event threshold of .inf): written as "inf", which
        # the policy's options read back as the same float.
        return {
            k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in options.items()
        }

    @property
    def label(self) -> str:
        """The controller's name in every table (the policy's name unless given)."""
        return self.name or self.policy


def policy_class_or_error(name: str) -> type[Policy]:
    """The policy class, or a ValueError naming the known policies (plugins included)."""
    try:
        return policy_class(name)
    except KeyError as err:
        raise ValueError(str(err.args[0])) from None


def check_options(name: str, cls: type[Policy], options: dict[str, Any]) -> BaseModel:
    """The policy's options validated, or a ValueError naming the option and the reason."""
    try:
        return cls.Options.model_validate(options)
    except ValidationError as err:
        # A misspelt option first: it explains a "missing" one too.
        first = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")[0]
        key = ".".join(str(p) for p in first["loc"])
        fields = ", ".join(cls.Options.model_fields) or "none"
        if first["type"] == "extra_forbidden":
            raise ValueError(
                f"policy {name!r} takes no option {key!r} (its options: {fields})"
            ) from None
        msg = first["msg"].removeprefix("Value error, ")
        where = f" option {key!r}" if key else ""
        raise ValueError(f"policy {name!r}{where}: {msg}") from None


class SaturationConfig(_Model):
    """An input is at a bound when it lies within ``tol`` of it."""

    tol: Annotated[float, Field(gt=0.0)] = 1e-6
    """An input within this of a bound is at that bound."""


class IpoptConfig(_Model):
    """The reference solver, converged tightly so bound activity is unambiguous.

    ``retry``: before an NLP counts as infeasible, the phase-1 problem and IPOPT from
    other starts are tried (``feasibility/rescue.py``), in the fast setup and the
    baseline alike: IPOPT's "infeasible" from one start is a local verdict.
    """

    tol: Annotated[float, Field(gt=0.0)] = 1e-10
    """IPOPT's convergence tolerance (tight, so that a bound's activity is unambiguous)."""
    max_iter: PosInt = 200
    """IPOPT's iteration limit per NLP."""
    retry: bool = True
    """Before an NLP counts as infeasible, try the phase-1 problem and other starts."""


class SqpConfig(_Model):
    """CasADi sqpmethod + qrqp (exact Hessian); an active-set method lands on bounds."""

    tol: Annotated[float, Field(gt=0.0)] = 1e-10
    """SQP's convergence tolerance (primal and dual)."""
    max_iter: PosInt = 50
    """SQP's iteration limit per NLP (IPOPT answers where it is reached)."""
    compiled: Literal["auto", "always", "off"] = "auto"
    """`auto`: the SQP as generated C, compiled once per machine (the same iterates); a large
    one (over 500 KB of C) only in runs of 500 samples or more, or when cached; without a
    C compiler the library solver. `always`: compile in any run, fully optimised. `off`:
    CasADi's library solver."""
    condensed: Literal["auto", "off"] = "auto"
    """`auto`: where the stage-wise solver is off or cannot be built, warm-started closed-loop
    NLPs are solved in condensed form (inputs only, QPs by DAQP), multiple shooting
    where that does not converge; needs `compiled`. `off`: not used. The same solutions
    either way."""
    riccati: Literal["auto", "off"] = "auto"
    """`auto`: warm-started closed-loop NLPs are solved by an SQP whose QPs are solved stage
    by stage (the predicted active set, else an interior point method, on Riccati
    recursions), compiled C; multiple shooting where that fails. `off`: the condensed
    solver where it builds, else multiple shooting."""


class FeasibilityConfig(_Model):
    """How a drawn state is decided feasible during rejection sampling.

    ``ipopt``: the reference solve itself. ``sqp``: a convex-Hessian SQP with at most
    ``max_iter`` iterations whose inputs, rolled out, must meet every constraint within
    ``tol``. ``grid`` > 0 decides a grid x grid lattice over the state box first and
    trusts it in cells whose corners and neighbours' corners all agree (2 states only).
    Without a grid, a state the quick test cannot certify is decided by the phase-1
    (minimum-violation) problem, ``confirm: phase1``, in any dimension; ``none`` trusts
    the quick test's "infeasible" (faster, not as strong as IPOPT's verdict).
    ``outer: auto`` (with ``method: sqp``, no grid and at most 3 states) first rules out
    the draws outside a proven outer bound of the feasible set, built once per run in
    about a second (see ``feasibility/outer.py``): a proof, so the verdicts are unchanged.
    """

    method: Literal["auto", "ipopt", "sqp"] = "auto"
    """`ipopt`: the reference solve decides; `sqp`: the quick test (a certificate: its
    inputs, rolled out, meet every constraint); `auto`: the fast choice."""
    max_iter: PosInt = 15
    """The quick test's SQP iterations."""
    tol: Annotated[float, Field(gt=0.0)] = 1e-8
    """How far a certificate's rollout may violate a constraint."""
    grid: Annotated[int, Field(ge=0)] = 0
    """Points per axis of a lattice decided first (2 states only; 0: none)."""
    confirm: Literal["phase1", "none"] = "phase1"
    """`phase1`: a state the quick test cannot certify is decided by the minimum-violation
    problem; `none`: the quick test's verdict stands."""
    outer: Literal["auto", "off"] = "auto"
    """`auto`: rule out draws outside a proven outer bound of the feasible set (with `sqp`,
    no grid, up to 3 states); `off`: not used. A proof: verdicts are unchanged."""

    @model_validator(mode="after")
    def _grid(self) -> FeasibilityConfig:
        if 0 < self.grid < 3:
            raise ValueError(f"grid must be 0 (off) or >= 3 points per axis, got {self.grid}")
        if self.grid and self.method == "ipopt":
            raise ValueError("grid needs method: sqp (it is decided by the quick test)")
        return self


# What ``solver: {preset: baseline}`` fixes: IPOPT for every NLP from cold starts, a draw
# feasible when IPOPT solves its OCP (no lattice).
BASELINE_FIXES: dict[str, Any] = {"first": "ipopt", "closed_loop": "ipopt", "warm_start": False}
BASELINE_FEASIBILITY_FIXES: dict[str, Any] = {"method": "ipopt", "grid": 0}


class SolverConfig(_Model):
    """Which solver answers which NLP.

    IPOPT (``reference``) is the baseline for every NLP. ``auto`` (the default of
    ``first``, ``closed_loop`` and ``feasibility.method``) is the fast setup, chosen by
    :func:`satmpc_bench.execution.plan.resolve_solver`. ``first`` solves the NLP at x0,
    which classifies the sample: ``ipopt``, or ``sqp`` warm-started from the feasibility
    certificate (cold where the lattice vouches for the state).
    ``closed_loop`` solves the later NLPs: ``ipopt`` (cold start unless ``warm_start``)
    or ``sqp``, warm-started from the shifted previous solution and multipliers. Every
    ``sqp`` solve falls back to the reference whenever it does not converge.
    """

    preset: Literal["baseline"] | None = None
    """`baseline`: IPOPT for every NLP from cold starts and plain rejection sampling, in one
    line; a setting it fixes may be stated only with the value it fixes."""
    reference: IpoptConfig = Field(default_factory=IpoptConfig)
    """The reference solver (IPOPT): the baseline, and every fast solver's fallback."""
    feasibility: FeasibilityConfig = Field(default_factory=FeasibilityConfig)
    """How a drawn state is decided feasible."""
    first: Literal["auto", "ipopt", "sqp"] = "auto"
    """The NLP at x0, which classifies the sample: `ipopt`, `sqp` (warm-started from the
    certificate), or `auto`."""
    closed_loop: Literal["auto", "ipopt", "sqp"] = "auto"
    """The later NLPs: `ipopt`, `sqp` (warm-started from the shifted previous solution and
    multipliers), or `auto`."""
    warm_start: bool = False
    """With `closed_loop: ipopt`: warm-start IPOPT from the shifted previous solution."""
    sqp: SqpConfig = Field(default_factory=SqpConfig)
    """The SQP's settings and implementations."""

    @model_validator(mode="before")
    @classmethod
    def _preset(cls, data: Any) -> Any:
        if not isinstance(data, dict) or data.get("preset") != "baseline":
            return data
        fixed = BASELINE_FIXES
        for key, value in fixed.items():
            if key in data and data[key] != value:
                raise ValueError(
                    f"preset baseline sets {key}: {str(value).lower()}; remove {key} or the preset"
                )
        feasibility = data.get("feasibility") or {}
        if not isinstance(feasibility, dict):
            return data  # the field's own validation says what is wrong
        for key, value in BASELINE_FEASIBILITY_FIXES.items():
            if key in feasibility and feasibility[key] != value:
                raise ValueError(
                    f"preset baseline sets feasibility.{key}: {value}; remove "
                    f"feasibility.{key} or the preset"
                )
        return {**data, **fixed, "feasibility": {**feasibility, **BASELINE_FEASIBILITY_FIXES}}


class ParallelConfig(_Model):
    """Where the work runs: jobs (-1 = all cores), samples per work chunk, backend.

    ``backend: loky`` runs ``jobs`` worker processes here (``jobs: 1``: in this process).
    ``backend: dask`` runs the same work as Dask futures: on the cluster at
    ``scheduler`` (e.g. ``tcp://127.0.0.1:8786``; workers with any number of threads),
    or without one on a ``distributed.LocalCluster`` of ``jobs`` single-threaded workers.
    """

    jobs: int = -1
    """Worker processes (-1: every core; 1: in this process)."""
    chunk_size: PosInt = 25
    """Samples per task (a chunk is saved as it finishes: an interrupted run keeps it)."""
    backend: Literal["loky", "dask"] = "loky"
    """`loky`: worker processes here; `dask`: Dask futures."""
    scheduler: str | None = None
    """With `dask`: the scheduler's address (e.g. tcp://127.0.0.1:8786); left out, a local
    cluster of `jobs` workers."""

    @model_validator(mode="after")
    def _jobs(self) -> ParallelConfig:
        if self.jobs < 1 and self.jobs != -1:
            raise ValueError(f"jobs must be >= 1 or -1 (all cores), got {self.jobs}")
        if self.scheduler is not None and self.backend != "dask":
            raise ValueError("scheduler needs backend: dask")
        return self


class Experiment(_Model):
    """One Monte-Carlo experiment: system, OCP, sampling, disturbances, execution."""

    name: str = Field(json_schema_extra={"default_text": "the system's name"})
    """The run's name: its default directory and the report's title."""
    system: SystemConfig = Field(default_factory=SystemConfig)
    """The model."""
    constraints: ConstraintsConfig
    """The state and input boxes X and U."""
    cost: CostConfig
    """The stage and terminal costs and the terminal set."""
    horizon: PosInt
    """The prediction horizon N (steps)."""
    sampling: SamplingConfig = Field(default_factory=SamplingConfig)
    """How initial states are drawn."""
    disturbance: DisturbanceConfig = Field(
        default_factory=lambda: DisturbanceConfig.model_validate(NO_DISTURBANCE),
        json_schema_extra={"default_text": "none (`enabled: false`)"},
    )
    """The bounded additive disturbance of the disturbed study."""
    closed_loop: ClosedLoopConfig = Field(default_factory=ClosedLoopConfig)
    """The closed-loop simulation and the reuse rule."""
    controllers: list[ControllerConfig] | None = None
    """The controllers compared; left out, the paper's pair: classic NMPC and Algorithm 1."""
    saturation: SaturationConfig = Field(default_factory=SaturationConfig)
    """When an input counts as saturated."""
    solver: SolverConfig = Field(default_factory=SolverConfig)
    """Which solver answers which NLP."""
    parallel: ParallelConfig = Field(default_factory=ParallelConfig)
    """Where the work runs."""

    @model_validator(mode="before")
    @classmethod
    def _shorthands(cls, data: Any) -> Any:
        """The name from the system, and Q, R as a scalar (that times the identity) or a
        list (the diagonal), as a user writes them by hand; the sizes come from the
        bounds, so a shorthand of a config without bounds is left for the field to refuse.
        """
        if not isinstance(data, dict):
            return data
        data = dict(data)
        system = data.get("system", {})
        if "name" not in data and isinstance(system, dict):
            name = system.get("name", SystemConfig.model_fields["name"].default)
            if isinstance(name, str):
                data["name"] = name
        cost = data.get("cost")
        if isinstance(cost, dict):
            n, m = _sizes(system, data.get("constraints"))
            cost = dict(cost)
            for key, size in (("Q", n), ("R", m), ("P", n)):
                if key in cost and size is not None:
                    cost[key] = _matrix_shorthand(cost[key], size)
            data["cost"] = cost
        return data

    @model_validator(mode="after")
    def _dimensions(self) -> Experiment:
        problems = self._problems()
        if problems:
            raise ValueError("\n".join(problems))
        return self

    def _problems(self) -> list[str]:
        """Every check across blocks, all of them: a user fixes them in one edit."""
        out: list[str] = []
        model = self.system.model()
        n, m = model.system.n_states, model.system.n_inputs
        c = self.constraints
        sizes_ok = True
        for key, size in (("x_min", n), ("x_max", n), ("u_min", m), ("u_max", m)):
            got = len(getattr(c, key))
            if got != size:
                sizes_ok = False
                out.append(f"constraints.{key} has {got} entries, system has {size}")
        if sizes_ok:
            for lo_name, hi_name, eq, what in (
                ("x_min", "x_max", model.x_eq, "x"),
                ("u_min", "u_max", model.u_eq, "u"),
            ):
                for i, (a, b, e) in enumerate(
                    zip(getattr(c, lo_name), getattr(c, hi_name), eq, strict=True)
                ):
                    if not a < e < b:
                        point = (
                            "0" if not model.shifted
                            else f"the operating point {what}[{i}] = {e:g}"
                        )  # fmt: skip
                        out.append(
                            f"constraints: {point} is not inside [{lo_name}[{i}], "
                            f"{hi_name}[{i}]] = [{a}, {b}]"
                        )
        for name, matrix, size in (
            ("cost.Q", self.cost.Q, n),
            ("cost.R", self.cost.R, m),
            ("cost.P", self.cost.P, n),
        ):
            if matrix is not None:
                problem = _spd_problem(name, matrix, size)
                if problem:
                    out.append(problem)
        box = self.sampling.box
        if box is not None:
            box_ok = True
            for name in ("x_min", "x_max"):
                if len(getattr(box, name)) != n:
                    box_ok = False
                    out.append(
                        f"sampling.box.{name} has {len(getattr(box, name))} entries, system has {n}"
                    )
            if box_ok and sizes_ok:
                rows = zip(box.x_min, box.x_max, c.x_min, c.x_max, strict=True)
                for i, (a, b, lo, hi) in enumerate(rows):
                    if not lo <= a < b <= hi:
                        out.append(
                            f"sampling.box: [{a}, {b}] in state {i} is not a box inside X = "
                            f"[{lo}, {hi}]"
                        )
        K = self.cost.terminal.K
        if K is not None and np.asarray(K, dtype=float).shape != (m, n):
            out.append(f"cost.terminal.K must be {m}x{n}, got shape {np.shape(K)}")
        if self.solver.feasibility.grid and n != 2:
            out.append(f"solver.feasibility.grid needs 2 states, the system has {n}")
        if self.solver.first == "sqp" and self.solver.feasibility.method == "ipopt":
            out.append("solver.first: sqp needs solver.feasibility.method: sqp")
        N = self.horizon
        if N > MAX_HORIZON:
            out.append(f"horizon: {N} is more than {MAX_HORIZON} (the NLP is built "
                       "symbolically: such a horizon would take hours and GBs)")  # fmt: skip
        elif N * (n + m) > MAX_NLP_VARIABLES:
            out.append(
                f"horizon: N (n + m) = {N * (n + m)} NLP variables, more than "
                f"{MAX_NLP_VARIABLES}: a shorter horizon, or fewer states"
            )
        samples, steps = self.sampling.n_samples, self.closed_loop.max_steps
        if samples > MAX_SAMPLES:
            out.append(f"sampling.n_samples: {samples} is more than {MAX_SAMPLES}")
        if steps > MAX_STEPS:
            out.append(f"closed_loop.max_steps: {steps} is more than {MAX_STEPS}")
        if samples * (steps + 1) > MAX_STEP_ROWS:
            out.append(
                f"sampling.n_samples x (closed_loop.max_steps + 1) = {samples * (steps + 1)}"
                f" step rows per controller, more than {MAX_STEP_ROWS} (tens of GB of "
                "results): fewer samples or steps, or several runs"
            )
        bound = self.disturbance.bound
        if bound is not None and len(bound) != n:
            out.append(f"disturbance.bound has {len(bound)} entries, system has {n}")
        labels = [c.label for c in self.controllers or []]
        for label in dict.fromkeys(labels):
            if labels.count(label) > 1:
                out.append(f"controllers: two controllers are named {label!r}; give one a name:")
        return out

    def controller_list(self) -> list[ControllerConfig]:
        """The controllers this run compares, classic NMPC first (always included).

        Algorithm 1's options not set in its entry come from the ``closed_loop`` block
        (where the paper's configs and the sweeps set them).
        """
        cl = self.closed_loop
        reuse_defaults = {
            "reuse_rule": cl.reuse_rule, "min_run": cl.min_run, "max_reuse": cl.max_reuse
        }  # fmt: skip
        given = self.controllers
        if given is None:
            given = [ControllerConfig(policy="reuse")]
        out = [ControllerConfig(policy="classic")]
        for c in given:
            if c.policy == "classic" and c.label == "classic":
                continue
            if c.policy in ("reuse", "reuse+event"):
                c = ControllerConfig(
                    policy=c.policy, name=c.name, options=reuse_defaults | c.options
                )
            out.append(c)
        return out
