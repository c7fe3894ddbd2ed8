"""The feasibility decision's routes give the same answer: near F's edge, a state whose
own cell has feasible corners gets its first NLP solved from the cold start instead of
after the quick test; the decision and the first solution must not change."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from satmpc_bench.config.models import Experiment, apply_overrides, load_config
from satmpc_bench.execution.runner import iter_chunks
from satmpc_bench.execution.worker import Worker
from satmpc_bench.feasibility.decider import FeasibilityGrid
from tests.helpers import CONFIGS


def test_corner_hint_on_a_hand_made_grid() -> None:
    v = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]])
    grid = FeasibilityGrid(np.array([0.0, 0.0]), np.array([2.0, 2.0]), v)
    assert grid.corners_feasible(np.array([0.5, 0.5]))  # cell (0, 0): all four are 1
    assert not grid.corners_feasible(np.array([0.5, 1.5]))  # cell (0, 1): v[0, 2] = 0
    assert not grid.corners_feasible(np.array([1.5, 0.5]))  # cell (1, 0): v[2, 0] = 0
    assert grid.corners_feasible(np.array([1.5, 1.5]))
    assert grid.lookup(np.array([0.5, 0.5])) is None  # the 3 x 3 lattice is mixed


def test_cell_first_route_decides_as_the_quick_test_route() -> None:
    worker = Worker(load_config(CONFIGS / "paper.yaml"))
    pb, decide = worker.problem, worker.decide
    lattice = FeasibilityGrid.lattice(pb.x_min, pb.x_max, 61).tolist()
    decide.use_grid([decide.lattice_row(lattice[i : i + 61]) for i in range(0, 3721, 61)])
    grid = decide.grid
    assert grid is not None
    rng = np.random.default_rng(3)
    states = []
    while len(states) < 40:  # untrusted states whose own cell has feasible corners
        x = rng.uniform(pb.box_min, pb.box_max)
        if grid.lookup(x) is None and grid.corners_feasible(x):
            states.append(x)
    hinted = [decide(x) for x in states]
    assert {d.how for d in hinted} <= {"cell+first"}
    object.__setattr__(grid, "corners_feasible", lambda x: False)  # the old route
    plain = [decide(x) for x in states]
    assert {d.how for d in plain} <= {"certificate", "quick test", "reference"}
    assert [d.feasible for d in hinted] == [d.feasible for d in plain]
    assert sum(d.feasible for d in hinted) >= 30  # the hint is right most of the time
    for a, b in zip(hinted, plain, strict=True):
        if a.feasible:
            assert a.solution is not None and b.solution is not None
            assert a.solution.success and b.solution.success
            np.testing.assert_allclose(a.solution.u, b.solution.u, rtol=0, atol=1e-8)


def test_the_quick_tests_qp_solver_follows_the_qp_size() -> None:
    """DAQP (dense) for the small QPs where it is faster, qrqp (sparse) beyond."""
    import dataclasses

    from satmpc_bench.config.problem import problem_of
    from satmpc_bench.feasibility.decider import DAQP_MAX_VARIABLES, SqpFeasibility

    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    assert pb.horizon * (pb.n + pb.m) <= DAQP_MAX_VARIABLES
    assert SqpFeasibility(pb).qp_solver == "daqp"
    long = dataclasses.replace(pb, horizon=24)
    assert SqpFeasibility(long).qp_solver == "qrqp"
    x = np.array([0.5, -0.5])  # feasible at both horizons, decided alike by both QPs
    assert SqpFeasibility(pb).test(x)[0] == SqpFeasibility(long).test(x)[0] == "feasible"


class _Bar:
    """What a progress bar is told, in order."""

    disable = False

    def __init__(self) -> None:
        self.desc = "paper"
        self.calls: list[tuple[str, str]] = []

    def set_description_str(self, desc: str, refresh: bool = True) -> None:
        self.desc = desc
        self.calls.append(("desc", desc))

    def set_postfix_str(self, s: str, refresh: bool = True) -> None:
        self.calls.append(("postfix", s))

    def update(self, n: int) -> None:
        self.calls.append(("update", str(n)))


def test_the_lattice_phase_is_named_on_the_progress_bar() -> None:
    exp = apply_overrides(load_config(CONFIGS / "paper.yaml"), samples=1, jobs=1)
    data = exp.model_dump(mode="json")
    data["solver"]["feasibility"]["grid"] = 5
    exp = Experiment.model_validate(data)
    bar = _Bar()
    clock: dict[str, object] = {}
    assert [n for n, _ in iter_chunks(exp, {0: [0]}, timings=clock, bar=bar)] == [0]
    assert bar.calls[0] == ("desc", "paper (feasibility lattice)")
    rows = [s for kind, s in bar.calls if kind == "postfix" and s]
    assert rows == [f"lattice rows {k}/5" for k in range(1, 6)]
    # the phase's name is gone before the first sample is counted
    first_update = next(i for i, (kind, _) in enumerate(bar.calls) if kind == "update")
    assert ("desc", "paper") in bar.calls[:first_update] and bar.desc == "paper"
    assert clock["grid_seconds"] > 0


def test_a_quiet_bar_is_left_alone() -> None:
    exp = apply_overrides(load_config(CONFIGS / "paper.yaml"), samples=1, jobs=1)
    data = exp.model_dump(mode="json")
    data["solver"]["feasibility"]["grid"] = 3
    bar = tqdm(total=1, disable=True)  # as --quiet or a non-terminal stderr makes it
    got = list(iter_chunks(Experiment.model_validate(data), {0: [0]}, bar=bar))
    assert [n for n, _ in got] == [0]
