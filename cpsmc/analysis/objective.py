"""The objective of ``cpsmc design``: the expected cost of the loop that really runs.

The loop that runs is not the linearized one of :mod:`cpsmc.analysis.loop`: it starts in
the reaching phase (from an ``x0`` usually far outside the boundary layer), switches to
the layer's branch (14) when ``||s||_inf <= eta``, runs under both links and, with
limits, through the QP. Its expected cost over the ``[analysis]`` weights and ``steps``,

    J = E sum_{k=0}^{steps-1} x(k)' Q_x x(k) + u(k)' R_u u(k),

is computed here

- exactly where the loop is deterministic: the closed-form law with the compensator
  (``kind = "psmc"``), ``N = M``, no mismatch, no disturbance and no limits. Then every
  applied input equals the delay-free loop's (the compensator's delay invariance, which
  needs the square ``Psi`` of ``N = M``), so one delay-free run gives ``J``;
- otherwise by Monte Carlo over :class:`CommonRuns`: the same link realizations (and
  disturbance draws) for every candidate, so that two candidates are compared on the
  same runs and their difference has a much smaller variance than either cost
  (common random numbers). The estimate carries its 95 % interval.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._records import Record
from .._validation import positive_int
from ..errors import CPSMCWarning, ProblemError
from ..io.scenario import Scenario
from ..network.channel import DelayTrace
from ..sim.metrics import Z95

__all__ = [
    "CommonRuns",
    "CostEstimate",
    "exact_applies",
    "loop_costs",
    "loop_runs",
    "estimate",
    "paired_difference",
]


@dataclass(frozen=True, eq=False)
class CommonRuns:
    """The random numbers every candidate of a design is evaluated on.

    Run ``i`` draws both links and then the disturbance from
    ``default_rng(SeedSequence(seed, spawn_key=(i,)))``, exactly as
    :func:`~cpsmc.sim.simulate.simulate` with that ``rng`` draws them, and before the
    controller acts: every candidate meets the same link realizations and disturbance,
    and the first ``R`` runs of a larger set are the runs of a smaller one.

    Parameters
    ----------
    seed : int
        The root seed (``>= 0``).
    runs : int
        Number of runs (``>= 1``).
    steps : int
        Length of each run (``>= 1``).
    """

    seed: int
    runs: int
    steps: int

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ProblemError(f"seed = {self.seed!r} but must be an integer >= 0", parameter="seed")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "runs", positive_int(self.runs, "runs"))
        object.__setattr__(self, "steps", positive_int(self.steps, "steps"))

    @property
    def seeds(self) -> list[np.random.SeedSequence]:
        """One seed per run."""
        return [np.random.SeedSequence(self.seed, spawn_key=(i,)) for i in range(self.runs)]

    def first(self, runs: int) -> CommonRuns:
        """The first ``runs`` of these runs (or more: the same seeds continued)."""
        return CommonRuns(self.seed, runs, self.steps)


@dataclass(frozen=True, eq=False)
class CostEstimate(Record):
    """The expected cost of one loop: exact, or a Monte Carlo mean with its interval.

    Parameters
    ----------
    mean : float
        ``J`` (inf when a run diverged).
    half_width : float
        Half the 95 % interval of the mean (0 when exact).
    runs : int
        Runs behind the mean (1 when exact: the delay-free run).
    exact : bool
        ``J`` is exact (see the module docstring).
    diverged : int
        Runs whose state left the floats.
    violating : int
        Runs whose state left a state or output bound of the limits (0 without bounds).
    per_run : numpy.ndarray
        Each run's cost (the exact value repeated for an exact one), for paired
        comparisons; not written to files.
    """

    mean: float
    half_width: float
    runs: int
    exact: bool
    diverged: int = 0
    violating: int = 0
    per_run: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def interval(self) -> tuple[float, float]:
        """The 95 % interval ``(low, high)`` of ``J``."""
        return (self.mean - self.half_width, self.mean + self.half_width)

    def to_dict(self) -> dict[str, Any]:
        """``value``, ``interval``, ``runs``, ``exact``, ``diverged`` and ``violating`` for JSON."""
        return {
            "value": self.mean,
            "interval": list(self.interval),
            "runs": self.runs,
            "exact": self.exact,
            "diverged": self.diverged,
            "violating": self.violating,
        }


def exact_applies(scenario: Scenario) -> bool:
    """Whether the loop of ``scenario`` is deterministic: every applied input equals the
    delay-free loop's (closed form with the compensator, ``N = M`` with ``M`` above the
    largest lumped delay, the model is the plant, no disturbance, no limits, no
    reference).

    Parameters
    ----------
    scenario : Scenario
        The loop.
    """
    return (
        scenario.kind == "psmc"
        and scenario.N == scenario.M
        and scenario.network is not None
        and scenario.network.bound + 1 <= scenario.M  # an entry for every delay: no hold of the last
        and scenario.true_plant is None
        and scenario.disturbance is None
        and scenario.constraints is None
        and scenario.reference is None
    )


def loop_costs(
    scenario: Scenario, common: CommonRuns, weights: tuple[np.ndarray, np.ndarray], delay_free: bool = False
) -> np.ndarray:
    """Each common run's cost ``sum_k x' Q_x x + u' R_u u`` of ``scenario``'s loop (inf for a
    run that diverged).

    Parameters
    ----------
    scenario : Scenario
        The loop: its controller, channel, simulated plant, disturbance and limits.
    common : CommonRuns
        The runs.
    weights : (numpy.ndarray, numpy.ndarray)
        ``(Q_x, R_u)``.
    delay_free : bool
        One run without delay instead (``common`` gives its length).

    Returns
    -------
    numpy.ndarray
        ``(runs,)`` costs (``(1,)`` with ``delay_free``).
    """
    return stage_costs(*loop_runs(scenario, common, delay_free), weights)


def loop_runs(
    scenario: Scenario, common: CommonRuns, delay_free: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The states ``(runs, steps + 1, n)`` and inputs ``(runs, steps, m)`` of
    ``scenario``'s loop on the common runs (one delay-free run with ``delay_free``).

    Parameters
    ----------
    scenario : Scenario
        The loop: its controller, channel, simulated plant, disturbance and limits.
    common : CommonRuns
        The runs.
    delay_free : bool
        One run without delay instead (``common`` gives its length).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``x`` and ``u``.
    """
    from ..sim.batch import simulate_batch
    from ..sim.records import LoopOptions
    from ..sim.simulate import simulate

    controller = scenario.controller()
    options = LoopOptions(
        plant=scenario.true_plant,
        disturbance=scenario.disturbance,
        delay_free_reference=False,
        u_prev0=scenario.u_prev0,
    )
    steps = common.steps
    zeros = np.zeros(steps, dtype=np.int64)
    free = DelayTrace(zeros, zeros.copy(), np.ones(steps, dtype=bool))
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", CPSMCWarning)
        if controller.constraints is None and delay_free:
            result = simulate_batch(controller, scenario.x0, traces=[free], metrics=False, options=options)
            x, u = result.x, result.u
        elif controller.constraints is None:
            result = simulate_batch(
                controller,
                scenario.x0,
                seeds=common.seeds,
                network=scenario.network,
                steps=steps,
                metrics=False,
                options=options,
            )
            x, u = result.x, result.u
        else:  # one QP workspace per run, as the loop runs it
            runs = [
                simulate(
                    controller,
                    scenario.x0,
                    **({"trace": free} if delay_free else {"network": scenario.network, "steps": steps}),
                    rng=None if delay_free else seed,
                    options=options,
                )
                for seed in (common.seeds[:1] if delay_free else common.seeds)
            ]
            x, u = np.stack([run.x for run in runs]), np.stack([run.u for run in runs])
    return x, u


def stage_costs(x: np.ndarray, u: np.ndarray, weights: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Each run's ``sum_{k<steps} x' Q_x x + u' R_u u`` (inf where it is not finite).

    Parameters
    ----------
    x, u : numpy.ndarray
        ``(runs, steps + 1, n)`` states and ``(runs, steps, m)`` inputs.
    weights : (numpy.ndarray, numpy.ndarray)
        ``(Q_x, R_u)``.
    """
    Q_x, R_u = weights
    steps = u.shape[1]
    xs = x[:, :steps]
    with np.errstate(all="ignore"):
        cost = np.einsum("rki,ij,rkj->r", xs, Q_x, xs) + np.einsum("rki,ij,rkj->r", u, R_u, u)
    return np.where(np.isfinite(cost), cost, np.inf)


def estimate(scenario: Scenario, common: CommonRuns, weights: tuple[np.ndarray, np.ndarray]) -> CostEstimate:
    """``J`` of ``scenario``'s loop over ``common.steps``: exact where
    :func:`exact_applies`, else the mean over ``common`` with its 95 % interval.

    Parameters
    ----------
    scenario : Scenario
        The loop.
    common : CommonRuns
        The runs of the Monte Carlo estimate.
    weights : (numpy.ndarray, numpy.ndarray)
        ``(Q_x, R_u)``.

    Returns
    -------
    CostEstimate
        The estimate.
    """
    if exact_applies(scenario):
        value = float(loop_costs(scenario, common, weights, delay_free=True)[0])
        return CostEstimate(
            value, 0.0, 1, True, int(not math.isfinite(value)), 0, np.full(common.runs, value)
        )
    x, u = loop_runs(scenario, common)
    costs = stage_costs(x, u, weights)
    violating = _violating(x, scenario)
    diverged = int(np.sum(~np.isfinite(costs)))
    if diverged:
        return CostEstimate(math.inf, math.inf, common.runs, False, diverged, violating, costs)
    spread = float(np.std(costs, ddof=1)) if costs.size > 1 else math.inf
    mean, half = float(np.mean(costs)), Z95 * spread / math.sqrt(costs.size)
    return CostEstimate(mean, half, common.runs, False, 0, violating, costs)


def _violating(x: np.ndarray, scenario: Scenario) -> int:
    """Runs whose states left a state or output bound of the scenario's limits."""
    from ..qp.constraints import bound_violations

    if scenario.constraints is None:
        return 0
    return sum(any(v.steps for v in bound_violations(run, scenario.constraints).values()) for run in x)


def paired_difference(first: CostEstimate, second: CostEstimate) -> tuple[float, float]:
    """``(mean, half-width of its 95 % interval)`` of ``J(first) - J(second)`` over their
    common runs: the comparison common random numbers make sharp (exact when both are).

    Parameters
    ----------
    first, second : CostEstimate
        Two estimates on the same common runs.

    Raises
    ------
    ProblemError
        When the two were not evaluated on the same number of runs.
    """
    a, b = first.per_run, second.per_run
    if a.shape != b.shape:
        raise ProblemError(
            f"the estimates have {a.size} and {b.size} runs; compare them on the same common runs"
        )
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return math.nan, math.inf
    difference = a - b
    if first.exact and second.exact:
        return float(first.mean - second.mean), 0.0
    spread = float(np.std(difference, ddof=1)) if difference.size > 1 else math.inf
    return float(np.mean(difference)), Z95 * spread / math.sqrt(difference.size)
