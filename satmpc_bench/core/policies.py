"""Policies: when a closed loop solves an NLP and when it applies predicted inputs.

The saturation analysis and the paper's Algorithm 1 are pure functions on arrays, so
they can be tested on hand-made input sequences; the policies built on them (classic
NMPC, Algorithm 1, the event, periodic and real-time-iteration comparators, plugins)
share one small interface, :class:`Policy`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from typing import Annotated, ClassVar, Literal, cast

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from satmpc_bench.core.arrays import FloatArray

# A sample's class: the bound of each input of u(0), "lower" | "upper" | "none", one
# entry per input (stored so: the samples' ``bound`` list column). Its label, for a
# table's key or a legend, is rendered by class_label: "lower", "upper,none".
BoundClass = tuple[str, ...]
BoundLabel = str
BOUNDS_OF_ONE = ("lower", "upper")
Controller = Literal["classic", "reuse"]
CONTROLLERS: tuple[Controller, ...] = ("classic", "reuse")


@dataclass(frozen=True)
class Saturation:
    """Where u(0) sits and how many leading predicted inputs stay at that bound.

    ``run`` counts u(0) itself: run = 5 means u(0..4) are at the bound, so Algorithm 1
    applies those five inputs after one NLP and solves again at step 5.
    """

    bounds: BoundClass
    run: int

    @property
    def label(self) -> BoundLabel:
        """The class's label (:func:`class_label`)."""
        return class_label(self.bounds)


def saturation(u: FloatArray, u_min: FloatArray, u_max: FloatArray, tol: float) -> Saturation:
    """Classify a predicted input sequence ``u`` of shape (N, m).

    An input is at a bound when within ``tol`` of it: IPOPT, an interior-point method,
    returns active bounds ~1e-8 inside (or outside) them, so exact equality misses most.
    With several inputs (the paper's extension) the label is the bound of each input
    at step 0 ("upper,none", ...); reuse needs every input saturated at step 0, each
    keeps its own bound, and the run is the shortest of the per-input runs.
    """
    if u.ndim != 2 or u.shape[0] == 0:
        raise ValueError(f"expected inputs of shape (N, m), got {u.shape}")
    at_lo = np.abs(u - u_min) <= tol
    at_hi = np.abs(u - u_max) <= tol
    first_lo, first_hi = at_lo[0], at_hi[0]
    parts = tuple(
        "lower" if lo else "upper" if hi else "none"
        for lo, hi in zip(first_lo, first_hi, strict=True)
    )
    if not np.all(first_lo | first_hi):
        return Saturation(parts, 0)
    # An input within tol of both bounds is impossible for a valid box (u_min < 0 < u_max)
    # unless tol is absurd; prefer the lower bound then, deterministically.
    same = np.where(first_lo, at_lo, at_hi)  # (N, m): still at the bound u(0) hit
    runs = [int(np.argmin(col)) if not np.all(col) else len(col) for col in same.T]
    return Saturation(parts, min(runs))


def class_label(bounds: Sequence[str]) -> BoundLabel:
    """A class's label: its inputs' bounds joined ("lower"; "upper,none")."""
    return ",".join(_entries(bounds))


def _entries(bounds: Sequence[str]) -> list[str]:
    """A class's entries; a label given where a class is expected is an error (the
    label "lower" would read as five one-letter inputs)."""
    if isinstance(bounds, str):
        raise TypeError(f"a class is one entry per input, not the label {bounds!r}")
    return list(bounds)


def all_saturated(bounds: Sequence[str]) -> bool:
    """Every input of u(0) at a bound (``bounds``: a class, one entry per input): the
    class Algorithm 1 can reuse in."""
    return "none" not in _entries(bounds)


def reused_inputs(
    u: FloatArray,
    u_min: FloatArray,
    u_max: FloatArray,
    tol: float,
    min_run: int = 2,
    max_reuse: int | None = None,
) -> FloatArray:
    """The inputs u(1..k) Algorithm 1 applies without solving after an NLP gave ``u``.

    Empty (shape (0, m)) when u(0) is not saturated or u(1) already left the bound.
    Variants beyond the paper (its Algorithm 1 is the default): reuse only when the
    saturated run u(0..r-1) has r >= ``min_run``, and apply at most ``max_reuse``
    inputs open loop before solving again.
    """
    sat = saturation(u, u_min, u_max, tol)
    if sat.run < max(min_run, 2):
        return u[1:1]
    stop = sat.run if max_reuse is None else min(sat.run, 1 + max_reuse)
    return u[1:stop]


# ---------------------------------------------------------------- the policy interface
#
# After each solve a policy decides how many of the predicted inputs the closed loop may
# apply open loop (``plan``), and, for policies that watch the measured state, whether
# to go on with the plan at each later step (``keep``). Classic NMPC plans one input;
# the paper's Algorithm 1 plans the saturated run. A policy instance serves many
# trajectories of one worker: ``reset`` starts each one, so a trajectory's result never
# depends on which trajectories ran before it in the same process.


@dataclass(slots=True)
class SolveInfo:
    """What a policy knows right after an NLP: the measured state and the prediction.

    ``u_pred`` (N, m) and ``x_pred`` (N+1, n; ``x_pred[0] == x``) are the solver's
    predicted inputs and states; ``n_solves`` counts this trajectory's NLPs, this one
    included; ``status`` and ``solver`` are the solver's; ``history`` holds the states
    visited so far (k+1 of them, ``x`` last).
    """

    k: int
    x: FloatArray
    u_pred: FloatArray
    x_pred: FloatArray
    n_solves: int
    status: str
    solver: str
    u_min: FloatArray
    u_max: FloatArray
    sat_tol: float
    history: tuple[FloatArray, ...] = ()


class NoOptions(BaseModel):
    """A policy that takes no options."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Policy:
    """Base class of every policy, built in or plugin (entry-point group
    ``satmpc_bench.policies``: a subclass of this, with its options as a pydantic model
    ``Options`` that forbids unknown keys).

    ``solver``: ``"converged"`` (every solve is the closed loop's NLP, solved to its
    tolerance) or ``"rti"`` (one SQP iteration from the shifted previous solution).
    ``watches_state``: ``keep`` is called before each planned open-loop input (else the
    plan is applied whole, and the simulator skips the call).
    """

    Options: ClassVar[type[BaseModel]] = NoOptions
    solver: ClassVar[Literal["converged", "rti"]] = "converged"
    watches_state: ClassVar[bool] = False
    #: Where the rule comes from, for the README and reports.
    source: ClassVar[str] = ""

    def __init__(self, options: BaseModel, horizon: int, label: str = "") -> None:
        self.options = options
        self.horizon = horizon
        self.label = label or type(self).__name__.lower()

    def reset(self) -> None:
        """A new trajectory starts (stateful policies clear their state here)."""

    def plan(self, info: SolveInfo) -> int:
        """How many predicted inputs, u(0) included, to apply before the next solve at most."""
        return 1

    def keep(self, j: int, x: FloatArray, info: SolveInfo) -> bool:
        """Before applying ``info.u_pred[j]`` (j >= 1) at the measured state ``x``: go on?"""
        return True


class Classic(Policy):
    """Classic NMPC: solve at every step, apply u(0)."""

    source = "the paper's classic NMPC (every step an NLP)"


class ReuseOptions(BaseModel):
    """Algorithm 1's options; unset ones take the ``closed_loop`` block's values."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    reuse_rule: Literal["first", "every"] = "first"
    min_run: Annotated[int, Field(ge=2)] = 2
    max_reuse: Annotated[int, Field(ge=0)] | None = None


class Reuse(Policy):
    """The paper's Algorithm 1: after an NLP whose u(0) and u(1) share a bound, apply the
    saturated run open loop (after the first NLP only, or after every one)."""

    Options = ReuseOptions
    source = "the paper, Algorithm 1 (reuse_rule: every is its remark after it)"

    def plan(self, info: SolveInfo) -> int:
        return _algorithm1_run(info, cast(ReuseOptions, self.options))


def _algorithm1_run(info: SolveInfo, o: ReuseOptions) -> int:
    """How many inputs, u(0) included, Algorithm 1 applies after this solve."""
    if o.reuse_rule == "first" and info.n_solves != 1:
        return 1
    reused = reused_inputs(
        info.u_pred, info.u_min, info.u_max, info.sat_tol, o.min_run, o.max_reuse
    )
    return 1 + len(reused)


Norm = Literal["inf", "2", "1"]


def _finite_or_inf(v: float) -> float:
    if math.isnan(v):
        raise ValueError("threshold is not a number")
    return v


class EventOptions(BaseModel):
    """The event rule: re-solve once ``||x - x_pred(j)|| > threshold``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    threshold: Annotated[float, Field(ge=0.0), AfterValidator(_finite_or_inf)]
    norm: Norm = "inf"


def _norm(v: FloatArray, norm: Norm) -> float:
    a = np.abs(v)
    if norm == "inf":
        return float(a.max())
    if norm == "1":
        return float(a.sum())
    return float(np.sqrt((a * a).sum()))


def _follows(x: FloatArray, x_pred: FloatArray, o: EventOptions | ReuseEventOptions) -> bool:
    """The event rule: the measured state is within the threshold of the predicted one."""
    return _norm(x - x_pred, o.norm) <= o.threshold


class Event(Policy):
    """Event-triggered NMPC: apply the prediction open loop while the measured state stays
    within ``threshold`` of the predicted one; re-solve when it leaves, or when the
    prediction runs out. Nominally (no disturbance) it solves about once per horizon."""

    Options = EventOptions
    watches_state = True
    source = (
        "event-triggered MPC (threshold on the prediction error), e.g. Eqtami, Dimarogonas,"
        " Kyriakopoulos, ACC 2011; Brunner, Heemels, Allgower, Automatica 2016"
    )

    def plan(self, info: SolveInfo) -> int:
        return self.horizon

    def keep(self, j: int, x: FloatArray, info: SolveInfo) -> bool:
        return _follows(x, info.x_pred[j], cast(EventOptions, self.options))


class PeriodicOptions(BaseModel):
    """Solve every ``every`` steps (1: classic NMPC; N: the whole prediction)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    every: Annotated[int, Field(ge=1)]


class Periodic(Policy):
    """Solve every k steps and apply the predicted inputs in between (multi-step MPC)."""

    Options = PeriodicOptions
    source = "multi-step / periodic MPC, e.g. Grune, Palma, SCL 2015"

    def plan(self, info: SolveInfo) -> int:
        return min(cast(PeriodicOptions, self.options).every, self.horizon)


class ReuseEventOptions(ReuseOptions):
    """Algorithm 1's options and the event rule's."""

    threshold: Annotated[float, Field(ge=0.0), AfterValidator(_finite_or_inf)]
    norm: Norm = "inf"


class ReuseEvent(Policy):
    """Algorithm 1's saturated run open loop, then the event rule for the rest of the
    prediction (the unsaturated inputs kept while the state follows the prediction)."""

    Options = ReuseEventOptions
    watches_state = True
    source = "the paper's Algorithm 1 followed by the event rule (this tool)"

    def reset(self) -> None:
        self._run = 1

    def plan(self, info: SolveInfo) -> int:
        self._run = _algorithm1_run(info, cast(ReuseEventOptions, self.options))
        return self.horizon

    def keep(self, j: int, x: FloatArray, info: SolveInfo) -> bool:
        if j < self._run:
            return True  # inside the saturated run: Algorithm 1 applies it regardless
        return _follows(x, info.x_pred[j], cast(ReuseEventOptions, self.options))


class RtiOptions(BaseModel):
    """``suboptimality``: also solve the converged NLP at every step (not timed, not
    counted) to report how far the applied input is from the converged one."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    suboptimality: bool = True


class Rti(Policy):
    """Real-time iteration: one SQP iteration (one QP, full step, Gauss-Newton-type
    Hessian) per step from the shifted previous solution; no NLP skipped, each cheap."""

    Options = RtiOptions
    solver = "rti"
    source = "Diehl, Bock, Schloder, SIAM J. Control Optim. 2005 (the real-time iteration)"


BUILTIN: dict[str, type[Policy]] = {
    "classic": Classic,
    "reuse": Reuse,
    "event": Event,
    "periodic": Periodic,
    "reuse+event": ReuseEvent,
    "rti": Rti,
}
ENTRY_POINTS = "satmpc_bench.policies"


class PolicyPluginError(ValueError):
    """A policy plugin that fails to load or does not provide a Policy subclass."""


def _plugins() -> dict[str, type[Policy]]:
    out: dict[str, type[Policy]] = {}
    for ep in metadata.entry_points(group=ENTRY_POINTS):
        try:
            obj = ep.load()
        except Exception as err:  # a plugin's own bug: name it, do not start the run
            msg = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise PolicyPluginError(
                f"policy plugin {ep.name!r} ({ep.value}) failed to load: "
                f"{type(err).__name__}: {msg}"
            ) from None
        if not (isinstance(obj, type) and issubclass(obj, Policy)):
            raise PolicyPluginError(
                f"policy plugin {ep.name!r} ({ep.value}) gives {obj!r}, not a Policy subclass"
            )
        if ep.name in BUILTIN:
            raise PolicyPluginError(f"policy plugin {ep.name!r}: that policy is built in")
        out[ep.name] = obj
    return out


def available_policies() -> dict[str, type[Policy]]:
    """Every policy a config can name: the built-in ones and the installed plugins'."""
    return {**BUILTIN, **_plugins()}


def policy_class(name: str) -> type[Policy]:
    """Look up a policy by name; ``KeyError`` lists the known names, plugins included."""
    if name in BUILTIN:
        return BUILTIN[name]
    known = available_policies()
    try:
        return known[name]
    except KeyError:
        raise KeyError(f"unknown policy {name!r} (known: {', '.join(sorted(known))})") from None
