"""The report as typed values: what every renderer takes.

:func:`~satmpc_bench.reporting.report.build_report` computes the report as the JSON
document the tool writes (``report --format json``, a contract: a number ``x`` beside its
95 % interval ``x_ci``). :meth:`Report.from_json` reads that document into these types
once, so that the renderers work with named fields and :class:`Estimate` values instead
of key conventions; the conventions live in this module alone.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from satmpc_bench.reporting.report import POLICY_FIELDS, TABLE_FIELDS, TIME_FIELDS

CI_SUFFIX = "_ci"


@dataclass(frozen=True)
class Estimate:
    """A number and its 95 % bootstrap interval (None where there is none)."""

    value: float | int | None
    ci: tuple[float, float] | None = None

    @classmethod
    def of(cls, block: Mapping[str, Any], field: str) -> Estimate:
        ci = block.get(field + CI_SUFFIX)
        return cls(block.get(field), None if ci is None else (float(ci[0]), float(ci[1])))

    def excludes(self, value: float | None) -> bool:
        """Does ``value`` (the paper's) lie outside this interval?"""
        return value is not None and self.ci is not None and not self.ci[0] <= value <= self.ci[1]


@dataclass(frozen=True)
class Distribution:
    """Table 1: where u(0) sits over the feasible samples."""

    shares: dict[str, Estimate]  # class label ("lower", "upper", "other", "upper,none") -> %
    n_feasible: int
    n_draws: int
    draws_per_sample: float | None
    feasible_share_pct: Estimate

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Distribution:
        names = [f for f in d if f.endswith("_pct") and f != "feasible_share_pct"]
        return cls(
            shares={f.removesuffix("_pct"): Estimate.of(d, f) for f in names},
            n_feasible=int(d["n_feasible"]),
            n_draws=int(d["n_draws"]),
            draws_per_sample=d.get("draws_per_sample"),
            feasible_share_pct=Estimate.of(d, "feasible_share_pct"),
        )


# The numbers of one classic/reuse table (Tables 2-5), as the report computes them.
PAIR_TABLE_NUMBERS = tuple(f for f in TABLE_FIELDS if f not in ("n", "n_removed")) + TIME_FIELDS


@dataclass(frozen=True)
class PairTable:
    """One of Tables 2-5: classic against reuse over the pairs of one class and scenario."""

    n: int
    n_removed: int
    numbers: dict[str, Estimate]  # PAIR_TABLE_NUMBERS

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PairTable:
        return cls(
            n=int(d["n"]),
            n_removed=int(d["n_removed"]),
            numbers={f: Estimate.of(d, f) for f in PAIR_TABLE_NUMBERS},
        )


OVERALL_NUMBERS = (
    "nlp_saving_pct",
    "nlp_saving_total_pct",
    "saturated_pct",
    "time_saving_total_pct",
    "cost_change_total_pct",
    "disturbed_nlp_saving_pct",
)


@dataclass(frozen=True)
class PaperValues:
    """The paper's published numbers (see :mod:`satmpc_bench.reporting.paper`)."""

    distribution: dict[str, float | int | None]
    tables: dict[str, dict[str, float | int | None]]
    overall: dict[str, float | None]
    disturbed_removed: tuple[int, int]  # (removed, of)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PaperValues:
        removed = d["disturbed_removed"]
        return cls(
            distribution=dict(d["distribution"]),
            tables={k: dict(v) for k, v in d["tables"].items()},
            overall=dict(d["overall"]),
            disturbed_removed=(int(removed["removed"]), int(removed["of"])),
        )


@dataclass(frozen=True)
class PolicyRow:
    """One policy against classic NMPC in one scenario, paired."""

    numbers: dict[str, Estimate]  # POLICY_FIELDS
    nlp_classic: float | None
    nlp_reuse: float | None
    n: int
    n_removed: int
    n_fallback: int
    u_gap_mean: float | None = None  # the real-time iteration only
    u_gap_max: float | None = None

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PolicyRow:
        return cls(
            numbers={f: Estimate.of(d, f) for f in POLICY_FIELDS},
            nlp_classic=d.get("nlp_classic"),
            nlp_reuse=d.get("nlp_reuse"),
            n=int(d["n"]),
            n_removed=int(d["n_removed"]),
            n_fallback=int(d["n_fallback"]),
            u_gap_mean=d.get("u_gap_mean"),
            u_gap_max=d.get("u_gap_max"),
        )


@dataclass(frozen=True)
class Policies:
    """Every policy against classic NMPC: per scenario, per policy (in ``order``)."""

    order: list[str]
    by_scenario: dict[str, dict[str, PolicyRow]]

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Policies:
        return cls(
            order=list(d["order"]),
            by_scenario={
                s: {name: PolicyRow.from_json(r) for name, r in rows.items()}
                for s, rows in d.items()
                if s != "order" and rows
            },
        )


@dataclass(frozen=True)
class RouteRow:
    """The feasibility decisions one route took (report.decision_routes)."""

    n: int
    share_pct: float
    median_ms: float
    p95_ms: float
    total_seconds: float


@dataclass(frozen=True)
class Decisions:
    """Every feasibility decision of a run, by route (most used first)."""

    n: int
    median_ms: float
    total_seconds: float
    routes: dict[str, RouteRow]

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Decisions:
        return cls(
            n=int(d["n"]),
            median_ms=float(d["median_ms"]),
            total_seconds=float(d["total_seconds"]),
            routes={str(k): RouteRow(**v) for k, v in d["routes"].items()},
        )


@dataclass(frozen=True)
class RunInfo:
    """Where the report's numbers come from."""

    path: str
    name: str
    seed: int | None
    wall_seconds: float | None

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> RunInfo:
        config = d.get("config") or {}
        wall = d.get("wall_seconds")
        return cls(
            path=str(d.get("path", "?")),
            name=str(config.get("name", "?")),
            seed=(config.get("sampling") or {}).get("seed"),
            wall_seconds=float(wall) if isinstance(wall, int | float) else None,
        )


@dataclass(frozen=True)
class Report:
    """The whole report (see the module docstring)."""

    distribution: Distribution
    tables: dict[str, PairTable]  # "lower/nominal", ... (several inputs: "upper,none/...")
    overall: dict[str, Estimate] | None  # OVERALL_NUMBERS; None without reuse pairs
    paper: PaperValues | None  # the paper's system only
    sample_statuses: dict[str, int]
    trajectory_statuses: dict[str, dict[str, int]]  # "nominal/classic" -> status -> count
    run: RunInfo | None
    flags: list[str]  # "table.field" where the paper's value lies outside our interval
    policies: Policies | None
    few_samples: list[str]  # blocks whose intervals rest on too few samples (report.is_few)
    decisions: Decisions | None = None  # None for runs before schema version 4

    @classmethod
    def from_json(cls, rep: Mapping[str, Any]) -> Report:
        overall = rep.get("overall")
        paper = rep.get("paper")
        run = rep.get("run")
        policies = rep.get("policies")
        return cls(
            distribution=Distribution.from_json(rep["distribution"]),
            tables={k: PairTable.from_json(t) for k, t in rep["tables"].items()},
            overall=None
            if overall is None
            else {f: Estimate.of(overall, f) for f in OVERALL_NUMBERS},
            paper=None if paper is None else PaperValues.from_json(paper),
            sample_statuses=dict(rep["statuses"]["samples"]),
            trajectory_statuses={k: dict(v) for k, v in rep["statuses"]["trajectories"].items()},
            run=RunInfo.from_json(run) if run else None,
            flags=list(rep.get("flags") or []),
            policies=Policies.from_json(policies) if policies else None,
            few_samples=list(rep.get("few_samples") or []),
            decisions=Decisions.from_json(rep["decisions"]) if rep.get("decisions") else None,
        )
