"""The result tables' columns, defined once: workers fill them, run directories store them.

Plain names and type names, no pyarrow: a worker process builds its rows from this
module without importing the Parquet stack (the driver makes the Arrow tables).
"""

from __future__ import annotations

FLOAT_LIST = "list<float64>"
INT_LIST = "list<int64>"
STRING_LIST = "list<string>"

COLUMNS: dict[str, tuple[tuple[str, str], ...]] = {
    "samples": (
        ("sample_id", "int64"),
        ("status", "string"),
        ("detail", "string"),
        ("x0", FLOAT_LIST),
        ("bound", STRING_LIST),  # the class: the bound of each input of u(0)
        ("sat_run", "int64"),
        ("n_draws", "int64"),
        ("decide_seconds", "float64"),
        # Each draw's decision, in draw order: its route (feasibility.decider.Route) and
        # its seconds (a version-3 run has neither: null).
        ("decision_routes", STRING_LIST),
        ("decision_seconds", FLOAT_LIST),
        ("u_pred", FLOAT_LIST),
        ("first_status", "string"),
        ("first_retried_from", "string"),
        ("first_iterations", "int64"),
        ("first_seconds", "float64"),
    ),
    "trajectories": (
        ("sample_id", "int64"),
        ("controller", "string"),
        ("scenario", "string"),
        ("status", "string"),
        ("n_nlp", "int64"),
        ("cost", "float64"),
        ("n_steps", "int64"),
        ("detail", "string"),
        ("solve_seconds", "float64"),
        ("iterations", "int64"),
        ("n_fallback", "int64"),
        ("retried_nlps", INT_LIST),
        ("retried_from", STRING_LIST),
        ("copied", "bool"),
        ("u_gap_max", "float64"),
        ("u_gap_mean", "float64"),
    ),
    "steps": (
        ("sample_id", "int64"),
        ("controller", "string"),
        ("scenario", "string"),
        ("k", "int64"),
        ("x", FLOAT_LIST),
        ("u", FLOAT_LIST),
        ("nlp", "bool"),
    ),
}
SORT_KEYS: dict[str, list[str]] = {
    "samples": ["sample_id"],
    "trajectories": ["sample_id", "scenario", "controller"],
    "steps": ["sample_id", "scenario", "controller", "k"],
}
TABLES = tuple(COLUMNS)


def column_names(table: str) -> tuple[str, ...]:
    """The columns of ``table`` in their stored order."""
    return tuple(name for name, _ in COLUMNS[table])
