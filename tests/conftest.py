"""Shared fixtures: the paper's example (Sec. IV) as library objects."""

import numpy as np
import pytest

from cpsmc import (
    DelayChain,
    Network,
    Plant,
    PredictionModel,
    PSMCLaw,
    SlidingSurface,
    make_reaching_law,
)

A = np.array([[-0.8641, 0.1491, -0.01559], [-0.0073, 0.9445, -0.00532], [0.4759, -0.08775, 0.5990]])
B = np.array([[0.01935, 0.00468], [0.01731, 0.01059], [0.1853, -0.0959]])
C = np.array([[0.5028, 1.0, 0.0], [24.5525, 0.0, 1.0]])
X0 = np.array([1.2, 0.6, -0.8])
PI = [
    [0.8, 0.2, 0, 0, 0],
    [0.6, 0.3, 0.1, 0, 0],
    [0.4, 0.3, 0.2, 0.1, 0],
    [0.3, 0.3, 0.3, 0, 0.1],
    [0.5, 0.4, 0.1, 0, 0],
]
DELTA = [
    [0.7, 0.3, 0, 0, 0],
    [0.5, 0.4, 0.1, 0, 0],
    [0.3, 0.3, 0.2, 0.2, 0],
    [0.4, 0.2, 0.2, 0, 0.2],
    [0.4, 0.4, 0.2, 0, 0],
]


@pytest.fixture
def plant():
    return Plant(A, B, 0.01)


@pytest.fixture
def surface(plant):
    return SlidingSurface(C, plant)


def make_law(surface, N=12, M=9, law="chattering-free", **weights):
    reaching = make_reaching_law(law, 8.0, 0.5, surface.plant.T)
    return PSMCLaw(PredictionModel(surface, N, M), reaching, **weights)


@pytest.fixture
def law(surface):
    return make_law(surface)


@pytest.fixture
def network():
    return Network(DelayChain(2, 2, PI, "Pi"), DelayChain(2, 2, DELTA, "Delta"))


def random_admissible_trace(rng, steps, bound):
    """A lumped trace with d(k) <= min(k, bound) and d(k+1) <= d(k) + 1."""
    d = np.zeros(steps, dtype=np.int64)
    for k in range(1, steps):
        d[k] = rng.integers(0, min(d[k - 1] + 1, bound) + 1)
    return d


def skip_unless_checked(summary, checked, what):
    """The end of a real-loop test whose strict property (``what``) holds only when the run
    itself says so (every deadline kept, or replayable): when this run did not let any of
    it be checked, skip with the run's own reason, so that the test never passes without
    checking it. The weaker properties the test asserted before still hold."""
    if not checked:
        replay = summary.get("replay") or {}
        pytest.skip(
            f"{what} not checked: this run missed {summary.get('deadline_misses')} deadlines, "
            f"{(summary.get('events') or {}).get('zero_input')} steps had no input yet, and it is "
            f"{'' if summary.get('replayable') else 'not '}replayable ({replay.get('why', 'no reason recorded')})"
        )
