"""Which solver answers which NLP: the solver plan, as data.

A run solves five kinds of NLP (the roles below) and may solve a sixth (the RTI
policies' single iteration). Which implementation answers each depends on the config
(``solver:``), on the problem's size and on the machine (a C compiler, DAQP, FATROP).
:func:`plan_solvers` makes every one of those choices, in one place, from plain inputs
(:class:`Capabilities`), and says why; a worker builds what the plan says
(:class:`satmpc_bench.execution.worker.Worker`) and records what it got
(:meth:`SolverPlan.realised`): where a candidate does not build (its compile failed, it
disagreed with the library solver in its self-check, its source was too large for a
short run), the next candidate answers and the plan says which were passed over. The
manifest stores the realised plan (``plan``) and the one-line labels rendered from it
(``solvers``).

``resolve_solver`` lives here too: it turns the config's ``auto`` choices of ``first``,
``closed_loop`` and ``feasibility.method`` into concrete ones before any plan is made.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

from satmpc_bench.config.models import Experiment
from satmpc_bench.core.policies import policy_class
from satmpc_bench.feasibility.phase1 import FATROP_SURE_ABOVE, PHASE1_SQP_MAX_STATES
from satmpc_bench.feasibility.quick import DAQP_MAX_VARIABLES

FAST_SETUP = (
    "SQP for the first and the closed-loop NLPs (warm-started; IPOPT as reference and "
    "fallback, retried from other starts before any NLP counts as infeasible), feasibility "
    "by a quick SQP test whose certificate is a feasible plan, a proven outer bound of F "
    "and the phase-1 problem; compiled C where a compiler is found"
)


class Role(StrEnum):
    """The kinds of NLP a run solves (the manifest's keys)."""

    REFERENCE = "reference"  # IPOPT: the baseline's every answer, the fast setup's fallback
    FEASIBILITY = "feasibility"  # the quick test of a draw
    PHASE1 = "phase1"  # the decision's minimum-violation problem
    FIRST = "first"  # the NLP at x0 that classifies the sample
    CLOSED_LOOP = "closed_loop"  # every NLP of a closed loop after the first
    RTI = "rti"  # the RTI policies' one SQP iteration (planned where a policy needs it)


class Method(StrEnum):
    """An implementation that can answer a role."""

    IPOPT = "ipopt"  # the reference solver (IPOPT on the multiple-shooting NLP)
    REFERENCE = "reference"  # the role is answered by the reference itself, with retries
    SQP = "sqp"  # sqpmethod + qrqp on the multiple-shooting NLP (library or generated C)
    SQP_CONDENSED = "sqp_condensed"  # the condensed SQP with DAQP first (solvers.condensed)
    SQP_STAGEWISE = "sqp_stagewise"  # the stage-wise (Riccati) SQP (solvers.riccati)
    QUICK_CONDENSED = "quick_condensed"  # the quick test's C SQP, condensed QPs by DAQP
    QUICK_STAGEWISE = "quick_stagewise"  # the quick test with stage-wise convex QPs
    PHASE1_SQP = "phase1_sqp"  # a compiled SQP on the phase-1 problem, IPOPT where unsure
    PHASE1_FATROP = "phase1_fatrop"  # FATROP on the phase-1 problem, IPOPT where unsure
    RTI = "rti"  # one convex-Hessian SQP iteration


class Fallback(StrEnum):
    """What answers, in order, where a role's solver does not converge."""

    RESTART = "restart"  # the same solver from the primal start alone (fallback.restarts)
    MULTIPLE_SHOOTING = "multiple_shooting"  # the multiple-shooting SQP from the same start
    REFERENCE = "reference"  # IPOPT from its cold start
    RETRIES = "retries"  # IPOPT from other starts, the phase-1 problem before "infeasible"
    PHASE1 = "phase1"  # the phase-1 problem decides (a feasibility decision)
    # the first NLP's SQP alone from the cold start: converged, it is a certificate (and
    # the sample's first NLP); a feasibility decision's, before the phase-1 problem
    FIRST = "first"


@dataclass(frozen=True)
class Capabilities:
    """What the machine and the problem allow: the inputs of the plan besides the config.

    ``compiler``: a C compiler is found; ``daqp`` / ``fatrop``: CasADi has these
    solvers; ``states`` and ``qp_variables`` (N (n + m), the multiple-shooting QP's
    size) decide where the condensed quick test and the phase-1 SQP are built.
    """

    compiler: bool
    daqp: bool
    fatrop: bool
    states: int
    qp_variables: int

    @classmethod
    def detect(cls, exp: Experiment) -> Capabilities:
        """This machine's capabilities for ``exp``'s problem (its sizes from the config)."""
        import casadi as ca

        from satmpc_bench.native.cache import compiler, daqp_available

        states, inputs = len(exp.constraints.x_min), len(exp.constraints.u_min)
        return cls(
            compiler=compiler() is not None,
            daqp=daqp_available(),
            fatrop=bool(ca.has_nlpsol("fatrop")),
            states=states,
            qp_variables=exp.horizon * (states + inputs),
        )


@dataclass(frozen=True)
class RolePlan:
    """How one role is answered.

    ``candidates``: the implementations in the order they are tried at build time (the
    first that builds answers); ``method`` and ``compiled``: the one planned (before the
    build) or built (after it); ``passed_over``: candidates before it that did not build;
    ``fallback``: what answers, in order, where it does not converge; ``reason``: why
    this is the plan, in a sentence.
    """

    method: Method
    compiled: bool
    reason: str
    candidates: tuple[Method, ...] = ()
    fallback: tuple[Fallback, ...] = ()
    passed_over: tuple[Method, ...] = ()

    def record(self) -> dict[str, Any]:
        """Plain data (the manifest's ``plan``)."""
        return {
            "method": self.method.value,
            "compiled": self.compiled,
            "reason": self.reason,
            "candidates": [m.value for m in self.candidates],
            "fallback": [f.value for f in self.fallback],
            "passed_over": [m.value for m in self.passed_over],
        }

    @classmethod
    def from_record(cls, data: Mapping[str, Any]) -> RolePlan:
        return cls(
            method=Method(data["method"]),
            compiled=bool(data["compiled"]),
            reason=str(data["reason"]),
            candidates=tuple(Method(m) for m in data.get("candidates", ())),
            fallback=tuple(Fallback(f) for f in data.get("fallback", ())),
            passed_over=tuple(Method(m) for m in data.get("passed_over", ())),
        )

    def label(self, role: Role) -> str:
        """The one-line label of the manifest's ``solvers`` (and ``run``'s output)."""
        return label_of(role, self.method, self.compiled)


def label_of(role: Role, method: Method, compiled: bool) -> str:
    """The label of ``method`` answering ``role``: rendered from the plan, never parsed."""
    if method is Method.IPOPT:
        if role is Role.REFERENCE and compiled:
            return "ipopt, NLP functions in compiled C"
        return "ipopt"
    if method is Method.REFERENCE:
        return "ipopt"
    if method is Method.SQP:
        return "sqp (compiled C)" if compiled else "sqp (CasADi library)"
    if method is Method.RTI:
        return "sqp 1 iteration (compiled C)" if compiled else "sqp 1 iteration (CasADi library)"
    fixed = {
        Method.SQP_CONDENSED: "sqp, condensed + DAQP first (compiled C)",
        Method.SQP_STAGEWISE: (
            "sqp, stage-wise QPs (active set, else interior point; Riccati; compiled C)"
        ),
        Method.QUICK_CONDENSED: "sqp, condensed QPs by DAQP (compiled C)",
        Method.QUICK_STAGEWISE: "sqp, convex Hessian, stage-wise QPs (Riccati; compiled C)",
        Method.PHASE1_SQP: "sqp (compiled C) first, ipopt where unsure",
        Method.PHASE1_FATROP: (
            "fatrop (stage-wise interior point) first; its infeasible verdicts where its"
            f" trust check passes, else above {FATROP_SURE_ABOVE:g} only, and ipopt's below"
        ),
    }
    return fixed[method]


@dataclass(frozen=True)
class SolverPlan:
    """Every role's plan, and how the closed loop runs.

    ``warm_start``: closed-loop NLPs start from the shifted previous plan;
    ``compiled_loop``: the closed loop itself runs in C around the compiled solver
    (:mod:`satmpc_bench.simulation.compiled_loop`) for the policies it supports, where
    it builds; ``phase1_object``: a phase-1 problem is built (for the decision or for
    the retries before "infeasible"), solved by ``phase1_method``.
    """

    roles: Mapping[Role, RolePlan]
    warm_start: bool
    compiled_loop: bool
    phase1_object: bool = False
    phase1_method: Method = Method.IPOPT
    notes: tuple[str, ...] = field(default=())

    def __getitem__(self, role: Role) -> RolePlan:
        return self.roles[role]

    def get(self, role: Role) -> RolePlan | None:
        return self.roles.get(role)

    def labels(self) -> dict[str, str]:
        """role -> label (the manifest's ``solvers``)."""
        return {role.value: p.label(role) for role, p in self.roles.items()}

    def record(self) -> dict[str, dict[str, Any]]:
        """role -> plain data (the manifest's ``plan``)."""
        return {role.value: p.record() for role, p in self.roles.items()}

    def realised(self, role: Role, method: Method, compiled: bool, reason: str = "") -> SolverPlan:
        """This plan with ``role`` answered by what was built: ``method`` (one of its
        candidates; the ones before it are recorded as passed over) and ``compiled``."""
        planned = self.roles[role]
        passed: tuple[Method, ...] = ()
        if method in planned.candidates:
            passed = planned.candidates[: planned.candidates.index(method)]
        why = planned.reason
        if passed:
            names = ", ".join(m.value for m in passed)
            why = f"{why}; {names} did not build here (no compile, or its self-check failed)"
        if reason:
            why = f"{why}; {reason}"
        fallback = planned.fallback
        if method is not Method.SQP_STAGEWISE:  # (multiple shooting is behind it only)
            fallback = tuple(f for f in fallback if f is not Fallback.MULTIPLE_SHOOTING)
        got = replace(planned, method=method, compiled=compiled, reason=why,
                      passed_over=passed, fallback=fallback)  # fmt: skip
        return replace(self, roles={**self.roles, role: got})


def _closed_loop_fallback(stage_wise: bool, retries: tuple[Fallback, ...]) -> tuple[Fallback, ...]:
    """A failed warm solve: the restart without multipliers, multiple shooting (behind
    the stage-wise SQP), the reference, its retries (fallback.FallbackSolver,
    riccati.RiccatiSqp, compiled_loop.Handback: the same order)."""
    head = (Fallback.RESTART, Fallback.MULTIPLE_SHOOTING) if stage_wise else (Fallback.RESTART,)
    return (*head, Fallback.REFERENCE, *retries)


def plan_solvers(exp: Experiment, caps: Capabilities) -> SolverPlan:
    """The plan of an experiment whose ``auto`` choices are resolved (:func:`resolve_solver`).

    Pure: the config and ``caps`` decide everything. Build outcomes the plan cannot know
    (a compile that fails, a self-check that disagrees, a large source in a short run)
    are recorded by the worker with :meth:`SolverPlan.realised`.
    """
    s, f = exp.solver, exp.solver.feasibility
    compiled = s.sqp.compiled != "off"
    can_compile = compiled and caps.compiler
    baseline = s.preset == "baseline"
    # The fast setup's IPOPT evaluates the NLP's functions as compiled C (the same
    # iterates, bit for bit); the baseline's stays CasADi's plain IPOPT.
    fast_ipopt = compiled and not baseline
    retries = (Fallback.RETRIES,) if s.reference.retry else ()
    roles: dict[Role, RolePlan] = {
        Role.REFERENCE: RolePlan(
            Method.IPOPT,
            fast_ipopt,
            "IPOPT is the reference; its NLP functions as compiled C where they give the "
            "same iterates"
            if fast_ipopt
            else "IPOPT is the reference (CasADi's plain IPOPT)",
            candidates=(Method.IPOPT,),
            fallback=retries,
        )
    }
    stage_wise = s.sqp.riccati == "auto" and can_compile
    # One phase-1 problem serves the feasibility decision and the retries before
    # "infeasible" (the same computation: both setups reach the same verdict).
    phase1_object = s.reference.retry or f.confirm == "phase1"
    if compiled and caps.states <= PHASE1_SQP_MAX_STATES and caps.compiler:
        phase1_method = Method.PHASE1_SQP
    elif caps.states > PHASE1_SQP_MAX_STATES and caps.fatrop:
        phase1_method = Method.PHASE1_FATROP
    else:
        phase1_method = Method.IPOPT
    quick = f.method == "sqp"
    decision_phase1 = quick and f.confirm == "phase1"
    # -- the quick feasibility test
    if quick:
        small = caps.qp_variables <= DAQP_MAX_VARIABLES
        cands: list[Method] = []
        if compiled and small and caps.daqp and caps.compiler:
            cands.append(Method.QUICK_CONDENSED)
        # (its verdicts but "feasible" are then confirmed by the phase-1 problem)
        if stage_wise and decision_phase1 and not f.grid:
            cands.append(Method.QUICK_STAGEWISE)
        cands.append(Method.SQP)
        why = (
            "a convex-Hessian SQP whose rollout certifies feasible states; "
            + ("condensed QPs by DAQP in C (the QP has at most "
               f"{DAQP_MAX_VARIABLES} variables)" if cands[0] is Method.QUICK_CONDENSED
               else "stage-wise QPs (the QP is beyond DAQP's size)"
               if cands[0] is Method.QUICK_STAGEWISE
               else "CasADi's sqpmethod" + (" as generated C" if can_compile else ""))
        )  # fmt: skip
        chain: tuple[Fallback, ...] = (
            (Fallback.PHASE1, Fallback.REFERENCE) if decision_phase1 else (Fallback.REFERENCE,)
        )
        if decision_phase1 and s.first == "sqp" and not f.grid:
            # A state the quick test does not certify: the first NLP's SQP from the cold
            # start before the phase-1 problem (see feasibility.decider, "cold+first").
            chain = (Fallback.FIRST, *chain)
        roles[Role.FEASIBILITY] = RolePlan(
            cands[0], compiled and (cands[0] is not Method.SQP or can_compile), why,
            candidates=tuple(cands), fallback=chain,
        )  # fmt: skip
    else:
        roles[Role.FEASIBILITY] = RolePlan(
            Method.REFERENCE, False, "feasibility.method: ipopt: the reference solve decides",
            candidates=(Method.REFERENCE,), fallback=retries,
        )  # fmt: skip
    if phase1_object:
        if decision_phase1:
            roles[Role.PHASE1] = RolePlan(
                phase1_method,
                phase1_method is Method.PHASE1_SQP,
                {
                    Method.PHASE1_SQP: "the phase-1 problem by a compiled SQP (up to "
                    f"{PHASE1_SQP_MAX_STATES} states), IPOPT where its verdict is unsure",
                    Method.PHASE1_FATROP: "the phase-1 problem by FATROP in stage order "
                    f"(beyond {PHASE1_SQP_MAX_STATES} states), IPOPT where unsure",
                    Method.IPOPT: "the phase-1 problem by IPOPT",
                }[phase1_method],
                candidates=(phase1_method, Method.IPOPT)
                if phase1_method is not Method.IPOPT
                else (Method.IPOPT,),
                fallback=(Fallback.REFERENCE, *retries),
            )
        else:
            roles[Role.PHASE1] = RolePlan(
                Method.IPOPT, False, "the phase-1 problem of the retries, by IPOPT",
                candidates=(Method.IPOPT,),
            )  # fmt: skip
    # -- the first NLP
    if s.first == "sqp":
        cands = [Method.SQP_STAGEWISE, Method.SQP] if stage_wise else [Method.SQP]
        roles[Role.FIRST] = RolePlan(
            cands[0],
            can_compile,
            "SQP from the certificate (or the cold start); the reference decides where a "
            "bound is weakly active" + ("; stage-wise QPs where they build" if stage_wise else ""),
            candidates=tuple(cands),
            fallback=(
                *((Fallback.MULTIPLE_SHOOTING,) if stage_wise else ()),
                Fallback.REFERENCE,
                *retries,
            ),
        )
    else:
        roles[Role.FIRST] = RolePlan(
            Method.REFERENCE, fast_ipopt, "first: ipopt: the reference, with its retries",
            candidates=(Method.REFERENCE,), fallback=retries,
        )  # fmt: skip
    # -- the closed loop
    if s.closed_loop == "sqp":
        cands = []
        if stage_wise:
            # The stage-wise SQP with its active-set QPs, the fastest warm solve
            # wherever measured (docs/performance.md).
            cands.append(Method.SQP_STAGEWISE)
        if s.sqp.condensed == "auto" and can_compile:
            cands.append(Method.SQP_CONDENSED)
        cands.append(Method.SQP)
        roles[Role.CLOSED_LOOP] = RolePlan(
            cands[0],
            can_compile,
            "warm-started SQP from the shifted plan; the first of "
            + ", ".join(m.value for m in cands)
            + " that builds",
            candidates=tuple(cands),
            fallback=_closed_loop_fallback(stage_wise, retries),
        )
    else:
        roles[Role.CLOSED_LOOP] = RolePlan(
            Method.REFERENCE, fast_ipopt, "closed_loop: ipopt: the reference",
            candidates=(Method.REFERENCE,), fallback=retries,
        )  # fmt: skip
    if any(policy_class(c.policy).solver == "rti" for c in exp.controller_list()):
        roles[Role.RTI] = RolePlan(
            Method.RTI, can_compile,
            "a policy runs the real-time iteration: one convex-Hessian SQP step",
            candidates=(Method.RTI,), fallback=(Fallback.REFERENCE,),
        )  # fmt: skip
    return SolverPlan(
        roles=roles,
        warm_start=s.warm_start or s.closed_loop == "sqp",
        compiled_loop=s.closed_loop == "sqp" and can_compile,
        phase1_object=phase1_object,
        phase1_method=phase1_method,
    )


# A plan as plain data: role -> RolePlan.record() (what a worker sends back).
PlanRecord = dict[str, dict[str, Any]]


def label_of_record(role: str, entry: Mapping[str, Any]) -> str:
    """The label of one role's plan record."""
    return RolePlan.from_record(entry).label(Role(role))


def labels_of(plan: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """role -> label of a plan record."""
    return {role: label_of_record(role, entry) for role, entry in plan.items()}


def merged_record(plans: Iterable[Mapping[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """role -> the distinct plans the workers of a run realised (nearly always one:
    workers differ only where a build failed in one of them)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for plan in plans:
        for role, entry in plan.items():
            seen = out.setdefault(role, [])
            if entry not in seen:
                seen.append(entry)
    return out


def resolve_solver(exp: Experiment) -> tuple[Experiment, str | None]:
    """The experiment with every ``auto`` solver choice made, and the one line saying
    which setup was chosen and why (None where the config chose everything itself).

    The fast setup gives the baseline's answers by construction where it can (a
    feasible verdict needs a certificate, an infeasible one a proof or the phase-1
    problem IPOPT's own verdict rests on, every failed SQP solve is answered by IPOPT)
    and measured everywhere else (``satmpc-bench bench CONFIG`` runs both and counts
    every disagreement). ``sqp.compiled`` and ``sqp.condensed`` are ``auto`` already:
    chosen per machine and problem by :func:`plan_solvers` (the manifest records it).
    """
    s = exp.solver
    auto = [k for k in ("first", "closed_loop") if getattr(s, k) == "auto"]
    if s.feasibility.method == "auto":
        auto.append("feasibility.method")
    if not auto:
        return exp, None
    method = "sqp" if s.feasibility.method == "auto" else s.feasibility.method
    first = s.first if s.first != "auto" else ("sqp" if method == "sqp" else "ipopt")
    closed_loop = s.closed_loop if s.closed_loop != "auto" else "sqp"
    feasibility = s.feasibility.model_copy(update={"method": method})
    solver = s.model_copy(
        update={"first": first, "closed_loop": closed_loop, "feasibility": feasibility}
    )
    resolved = exp.model_copy(update={"solver": solver})
    if len(auto) == 3:
        line = (
            f"setup: fast, the default ({FAST_SETUP}); solver: {{preset: baseline}} asks for "
            "IPOPT everywhere"
        )
    else:
        chosen = ", ".join(f"{k}: {'sqp' if k != 'first' else first}" for k in auto)
        line = f"setup: {chosen} (auto: the fast choice where the config leaves it open)"
    return resolved, line
