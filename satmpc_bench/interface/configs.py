"""The commands that only read configs: validate, list and write out packaged ones.

Kept apart from :mod:`satmpc_bench.interface.api` (which this module's functions are
re-exported from) so that ``validate`` loads the config layer, CasADi and the solver
plan (execution.plan, which names the solvers without building any), not the runner or
pandas: it answers in a fraction of a second.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from satmpc_bench.config import packaged
from satmpc_bench.config.models import Experiment
from satmpc_bench.config.problem import preflight, problem_record
from satmpc_bench.config.reading import parse_config, read_yaml
from satmpc_bench.config.sweeps import expand
from satmpc_bench.core.errors import ConfigError


def validate(config: Path) -> str:
    """Load and validate a config (every point of a sweep) without running anything."""
    config = packaged.resolve(config)
    data = read_yaml(config)
    if isinstance(data, dict) and "sweep" in data:
        sweep, points = expand(data, config)
        for point in points:
            try:
                preflight(point.exp)
            except ConfigError as err:
                raise err.within(f"{config}: sweep point {point.slug}") from None
        return f"{config}: ok (sweep, {sweep.combine}: {len(points)} points)"
    exp = parse_config(data, config)
    try:
        resolved, terminal = preflight(exp)
    except ConfigError as err:  # found while preparing the run (terminal ingredients)
        raise err.within(config) from None
    head = f"{config}: ok ({exp.name}: {exp.sampling.n_samples} samples, N = {exp.horizon})"
    lines = [head, *problem_lines(problem_record(resolved, terminal)), plan_line(resolved)]
    return "\n".join(lines)


def plan_line(exp: Experiment) -> str:
    """Which solver would answer each kind of NLP on this machine, as the solver plan
    says before anything is built (a run's manifest records what was built: a candidate
    whose compile or self-check fails leaves the next one)."""
    from satmpc_bench.execution.plan import Capabilities, plan_solvers, resolve_solver

    resolved = resolve_solver(exp)[0]
    plan = plan_solvers(resolved, Capabilities.detect(resolved))
    roles = "; ".join(f"{role.replace('_', ' ')}: {label}" for role, label in plan.labels().items())
    return f"solvers planned here: {roles}"


def problem_lines(prob: Mapping[str, Any]) -> list[str]:
    """What a run settled before its first sample, as ``run`` and ``validate`` say it: the
    computed terminal set, the deviation variables."""
    out = []
    term = prob.get("terminal") or {}
    if term.get("method") == "auto":
        out.append(
            f"terminal set computed (kappa {term['kappa']:g}): alpha = {term['alpha']:.6g}, "
            f"bound by the {term['bound_by']}; K = {rounded(term['K'])}; P = {rounded(term['P'])}"
        )
    if prob.get("deviation_variables"):
        out.append(
            f"deviation variables about x_eq = {rounded(prob['x_eq'])}, "
            f"u_eq = {rounded(prob['u_eq'])}"
        )
    return out


def packaged_configs() -> str:
    """The names of the configs shipped with the tool, one per line."""
    return "\n".join(packaged.names())


def init(name: str, dest: Path | None = None, force: bool = False) -> str:
    """Write the packaged config ``name`` out to edit; says where and how to run it."""
    target = packaged.write_out(name, dest, force=force)
    return f"wrote {target} (edit it, then: satmpc-bench run {target})"


def rounded(values: Any, digits: int = 6) -> Any:
    """Nested lists of floats to ``digits`` significant digits, for printing."""
    if isinstance(values, list):
        return [rounded(v, digits) for v in values]
    return float(f"{values:.{digits}g}")
