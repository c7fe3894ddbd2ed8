"""Reproducible random streams and rejection sampling of feasible initial states.

Sample i draws from its own stream, seeded by (base seed, i) through
``numpy.random.SeedSequence``: its initial state and its disturbance sequence never
depend on the controller, the chunking or the number of workers. Sample i is the first
feasible draw of its stream, so the accepted states are uniform on the feasible set.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Solution
from satmpc_bench.feasibility.decider import Decision, Route

# Keys of the two child streams of a sample; fixed forever so old runs stay reproducible.
_STATE_STREAM, _DISTURBANCE_STREAM = 0, 1


def state_rng(seed: int, index: int) -> np.random.Generator:
    """The generator sample ``index`` draws its initial states from."""
    state = np.random.SeedSequence(entropy=seed, spawn_key=(index, _STATE_STREAM))
    return np.random.default_rng(state)


def disturbance_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of sample ``index``'s disturbance sequence (built only for the samples
    that get a disturbed loop: seeding costs a tenth of a sample's Python)."""
    dist = np.random.SeedSequence(entropy=seed, spawn_key=(index, _DISTURBANCE_STREAM))
    return np.random.default_rng(dist)


def disturbance_sequence(rng: np.random.Generator, bound: FloatArray, n_steps: int) -> FloatArray:
    """w(k) uniform in [-bound, bound], i.i.d. per step, shape (n_steps, n)."""
    return rng.uniform(-bound, bound, size=(n_steps, bound.size))


@dataclass(frozen=True)
class Draw:
    """The outcome of rejection sampling for one sample index."""

    x0: FloatArray | None  # None when no feasible state was found within max_draws
    n_draws: int
    decide_seconds: float
    solution: Solution | None  # the reference NLP at x0
    # Each decision's route (a decider.Route; a draw a batch screen ruled out costs the
    # batch's screen time shared by its draws) and its seconds, in draw order.
    routes: tuple[str, ...] = ()
    route_seconds: tuple[float, ...] = ()


# Draws are taken in batches, growing from FIRST_BATCH to MAX_BATCH: a batch of 16 costs
# about what one draw costs (the generator's call dominates), and a batch's values are
# the draws one at a time would give, so the states, and which draw is accepted, do not
# depend on it. The paper's system needs ~8 draws per sample.
FIRST_BATCH = 16
MAX_BATCH = 256


def draw_feasible(
    rng: np.random.Generator,
    x_min: FloatArray,
    x_max: FloatArray,
    decide: Callable[[FloatArray], Decision],
    max_draws: int,
    screen: Callable[[FloatArray], NDArray[np.bool_] | None] | None = None,
) -> Draw:
    """Draw uniformly in the box until ``decide`` accepts a state (at most ``max_draws``).

    ``screen`` (optional) marks, for a batch of draws at once, those known infeasible
    without a solve; it must give the verdicts ``decide`` would give them.
    """
    spent = 0.0
    n = 0
    batch = FIRST_BATCH
    routes: list[str] = []
    seconds: list[float] = []
    while n < max_draws:
        k = min(batch, max_draws - n)
        xs = rng.uniform(x_min, x_max, size=(k, x_min.size))
        t0 = time.perf_counter()
        ruled_out = screen(xs) if screen is not None else None
        screen_time = time.perf_counter() - t0
        spent += screen_time
        share = screen_time / k
        for j in range(k):
            if ruled_out is not None and ruled_out[j]:
                routes.append(Route.SCREEN)
                seconds.append(share)
                continue
            d = decide(xs[j].copy())
            spent += d.seconds
            routes.append(d.how)
            seconds.append(d.seconds + (share if ruled_out is not None else 0.0))
            if d.feasible:
                return Draw(
                    xs[j].copy(), n + j + 1, spent, d.solution, tuple(routes), tuple(seconds)
                )
        n += k
        batch = min(2 * batch, MAX_BATCH)
    return Draw(None, max_draws, spent, None, tuple(routes), tuple(seconds))
