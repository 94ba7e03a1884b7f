"""``cpsmc design``: the sliding poles, ``q``, ``eps``, ``N``, the error-feedback gain and
(with limits) the QP's input weight of least expected cost of the loop that really runs,
under a mean-square certificate with a margin.

The objective is :mod:`cpsmc.analysis.objective`'s: the expected cost over the
``[analysis]`` weights and horizon of the loop that starts in the reaching phase and runs
under the links (and limits), exact where that loop is deterministic (``N = M``, no
mismatch, no disturbance, no limits) and otherwise a Monte Carlo mean over common random
numbers, the same runs for every candidate.

The parameters, searched jointly:

- the sliding poles, ``n - m`` real poles ``r, 0.9 r, 0.8 r, ..`` (``r`` the pole radius);
- the reaching law's ``q`` and ``eps``, through ``q T`` and ``eps T``;
- ``N`` from ``M`` to ``M + 6`` (``M`` stays the channels' largest lumped delay plus one,
  so the compensator has an entry for every delay);
- ``H_p = h I`` where error feedback acts and is analysed exactly (a mismatch or a
  disturbance, the "timestamp" composition; :mod:`cpsmc.analysis.feedback`);
- the input weight ``R = w I`` of the controller's cost, where the scenario has limits.

A candidate is admissible when the layer's and the reaching phase's mean-square spectral
radii are at most ``1 - margin`` (of the law without its limits, as ``cpsmc check``
analyses it), no run diverged and, with state or output bounds, at most the share
``violation`` of the runs left a bound. The search is global, then local: a coarse grid
over all the parameters (each candidate's radii first; the cost only where they pass),
then a bounded compass search in ``(r, log qT, log epsT)`` from the best grid points of
different cells ``(N, h, w)``. The runner-up is
the best admissible candidate outside the chosen one's grid cell. Both are then
evaluated on more common runs until the interval of their paired difference excludes 0
(the choice is distinguishable) or ``max_runs`` is reached (a tie, reported). The choice
is certified (:func:`~cpsmc.analysis.certificate.certify` at ``gamma = 1 - margin``).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._progress import progress, working
from .._records import Record
from .._validation import check_memory, positive_int
from ..errors import CPSMCWarning, ProblemError
from ..io.scenario import Scenario
from ..model.sliding import design_surface
from .certificate import certify
from .figures import EQUAL_COSTS
from .objective import CommonRuns, CostEstimate, estimate, paired_difference
from .summary import scenario_system

__all__ = ["Design", "DesignSpace", "design", "best_on_grid", "tradeoffs"]


@dataclass(frozen=True)
class DesignSpace:
    """Where :func:`design` searches.

    Parameters
    ----------
    pole_radius : (float, float)
        Bounds of ``r``, within ``(0, 1)``.
    qT, epsT : (float, float)
        Bounds of ``q T`` (within ``(0, 1)``: the reaching law needs ``0 < 1 - qT < 1``)
        and of ``eps T`` (within ``(0, 1)``).
    extra_horizons : int
        ``N`` runs from ``M`` to ``M + extra_horizons``.
    horizon_step : int
        The coarse grid takes every ``horizon_step``-th of those ``N`` (and the last); the
        local searches move ``N`` by one.
    grid : int
        Points per continuous parameter in the coarse grid (``>= 2``).
    gains : tuple of float
        The values of ``h`` (``H_p = h I``) tried where error feedback acts.
    input_weights : tuple of float
        The values of ``w`` (``R = w I``) tried where the scenario has limits (``>= 0``).
    local_evaluations : int
        Most evaluations of each local search.
    starts : int
        Local searches, from the best grid points of different basins.
    """

    pole_radius: tuple[float, float] = (0.05, 0.98)
    qT: tuple[float, float] = (0.005, 0.9)
    epsT: tuple[float, float] = (1e-4, 0.5)
    extra_horizons: int = 6
    horizon_step: int = 2
    grid: int = 6
    gains: tuple[float, ...] = (0.0, 0.5, 1.0)
    input_weights: tuple[float, ...] = (0.0, 1e-4, 1e-2, 1.0)
    local_evaluations: int = 120
    starts: int = 2

    def __post_init__(self) -> None:
        for name in ("pole_radius", "qT", "epsT"):
            low, high = getattr(self, name)
            if not 0.0 < low < high < 1.0:
                raise ProblemError(
                    f"{name} = {getattr(self, name)!r} but must be (low, high) with 0 < low < high < 1",
                    parameter=name,
                )
        if (
            isinstance(self.extra_horizons, bool)
            or not isinstance(self.extra_horizons, int)
            or not (0 <= self.extra_horizons <= 50)
        ):
            raise ProblemError(
                f"extra_horizons = {self.extra_horizons!r} but must be an integer in 0 .. 50",
                parameter="extra_horizons",
            )
        if (
            isinstance(self.horizon_step, bool)
            or not isinstance(self.horizon_step, int)
            or self.horizon_step < 1
        ):
            raise ProblemError(
                f"horizon_step = {self.horizon_step!r} but must be an integer >= 1", parameter="horizon_step"
            )
        if isinstance(self.grid, bool) or not isinstance(self.grid, int) or not 2 <= self.grid <= 50:
            raise ProblemError(f"grid = {self.grid!r} but must be an integer in 2 .. 50", parameter="grid")
        for name in ("gains", "input_weights"):
            values = getattr(self, name)
            if not values or any(
                not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0) for v in values
            ):
                raise ProblemError(
                    f"{name} = {values!r} but must be a non-empty tuple of finite numbers >= 0",
                    parameter=name,
                )
        positive_int(self.local_evaluations, "local_evaluations")
        positive_int(self.starts, "starts")


@dataclass(frozen=True, eq=False)
class Design(Record):
    """The chosen design and the search that found it.

    Parameters
    ----------
    scenario : Scenario
        The designed scenario (``cpsmc simulate`` runs its ``design.toml``).
    pole_radius : float
        ``r``: the sliding poles are ``r, 0.9 r, ..``.
    N, M : int
        The horizons.
    q, eps : float
        The reaching law's rate and switching gain.
    cost : float
        The objective: the expected cost of the loop that runs (``objective`` holds its
        interval).
    spectral_radius, reaching_radius : float
        Of the layer's loop and of the reaching phase.
    certificate_margin : float
        ``1 - gamma`` of the certificate of the chosen design (``verified`` below).
    verified : bool
        The certificate passed its check.
    candidates : list of dict
        Every candidate evaluated, with its parameters, radii, objective and verdict.
    H : float
        The error-feedback gain ``H_p = H I`` of the design.
    input_weight : float or None
        ``w`` of ``R = w I`` where the scenario has limits (None otherwise).
    objective : CostEstimate or None
        The objective at the chosen design on the final runs.
    runner_up : dict
        The runner-up's parameters and objective, the paired difference (chosen minus
        runner-up) with its 95 % interval, and ``equal_to_rounding`` (the two costs
        differ by at most 1e-9 of the cost: the same loop to rounding).
    distinguishable : bool
        The difference's interval excludes 0 and the two are not equal to rounding
        (False: a tie at ``runs`` runs, reported).
    runs : int
        Common runs behind the final comparison.
    rejected : list of dict
        The rejected regions: per reason, the number of candidates and the range of each
        parameter among them.
    timing : dict
        Seconds and evaluations of each stage of the search.
    margin, violation : float
        The margin and the bound share of violating runs the design was made with.
    search_runs : int
        Common runs of the search's estimates.
    seed : int
        Root seed of the common runs.
    space : DesignSpace or None
        Where the search ran (``design.json``: its bounds).
    """

    scenario: Scenario
    pole_radius: float
    N: int
    M: int
    q: float
    cost: float
    spectral_radius: float
    reaching_radius: float
    certificate_margin: float
    verified: bool
    candidates: list[dict[str, Any]] = field(default_factory=list)
    H: float = 0.0
    eps: float = math.nan
    input_weight: float | None = None
    objective: CostEstimate | None = None
    runner_up: dict[str, Any] = field(default_factory=dict)
    distinguishable: bool = False
    runs: int = 0
    rejected: list[dict[str, Any]] = field(default_factory=list)
    timing: dict[str, Any] = field(default_factory=dict)
    margin: float = 0.1
    violation: float = 0.05
    search_runs: int = 64
    seed: int = 0
    space: DesignSpace | None = None

    def to_dict(self) -> dict[str, Any]:
        """What ``design.json`` records."""
        count = self.scenario.plant.n_states - self.scenario.plant.n_inputs
        return {
            "pole_radius": self.pole_radius,
            "sliding_poles": _poles(self.pole_radius, count),
            "N": self.N,
            "M": self.M,
            "q": self.q,
            "eps": self.eps,
            "H": self.H,
            "input_weight": self.input_weight,
            "objective": None if self.objective is None else self.objective.to_dict(),
            "expected_cost": self.cost,
            "spectral_radius": self.spectral_radius,
            "reaching_phase_spectral_radius": self.reaching_radius,
            "margin": self.margin,
            "violation": self.violation,
            "search_runs": self.search_runs,
            "seed": self.seed,
            "space": None if self.space is None else dataclasses.asdict(self.space),
            "certificate": {"margin": self.certificate_margin, "verified": self.verified},
            "runner_up": self.runner_up,
            "distinguishable": self.distinguishable,
            "runs": self.runs,
            "rejected": self.rejected,
            "timing": self.timing,
            "candidates": self.candidates,
        }


def _poles(radius: float, count: int) -> list[float]:
    return [radius * (1.0 - 0.1 * i) for i in range(count)]


@dataclass(frozen=True)
class _Point:
    """One candidate's parameters: the continuous ``(r, qT, epsT)`` and the discrete
    ``(N, h, w)``."""

    r: float
    qT: float
    epsT: float
    N: int
    h: float
    w: float | None

    def cell(self) -> tuple[int, float, float | None]:
        return (self.N, self.h, self.w)


class _Search:
    """The candidates of one design: each evaluated once (radii, then the objective),
    remembered with its verdict."""

    def __init__(
        self,
        base: Scenario,
        common: CommonRuns,
        weights: tuple[np.ndarray, np.ndarray],
        limit: float,
        violation: float,
        feedback: bool,
    ) -> None:
        self.base, self.common, self.weights = base, common, weights
        self.limit, self.violation, self.feedback = limit, violation, feedback
        self.T = base.plant.T
        self.count = base.plant.n_states - base.plant.n_inputs
        self.candidates: list[dict[str, Any]] = []
        self._radii: dict[tuple[Any, ...], float] = {}
        self._seen: dict[_Point, dict[str, Any]] = {}

    def scenario(self, p: _Point) -> Scenario:
        surface = (
            design_surface(self.base.plant, _poles(p.r, self.count)) if self.count else self.base.surface
        )
        changes: dict[str, Any] = {"surface": surface, "N": p.N, "q": p.qT / self.T, "eps": p.epsT / self.T}
        if self.feedback:
            changes["H"] = p.h
        if p.w is not None:
            changes["R"] = p.w
        return self.base.with_overrides(**changes)

    def _radius(self, key: tuple[Any, ...], scenario: Scenario, phase: str) -> float:
        if key not in self._radii:
            self._radii[key] = float(scenario_system(scenario, phase).spectral_radius())
        return self._radii[key]

    def evaluate(self, p: _Point, stage: str, above: float | None = None) -> dict[str, Any]:
        """The candidate at ``p``: its radii, objective and verdict (``admissible`` or why
        not); each point is evaluated once.

        With ``above`` (the local searches: the best admissible cost so far in the cell) the objective
        comes first, and a point whose cost is not below ``above`` is not analysed further:
        it cannot be the choice whatever its radii (verdict ``not below the best``)."""
        if p in self._seen:
            return self._seen[p]
        entry: dict[str, Any] = {
            "pole_radius": p.r,
            "q": p.qT / self.T,
            "eps": p.epsT / self.T,
            "N": p.N,
            "H": p.h,
            "input_weight": p.w,
            "stage": stage,
            "spectral_radius": None,
            "reaching_radius": None,
            "objective": None,
            "verdict": "",
        }
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CPSMCWarning)
                scenario = self.scenario(p)
                entry["verdict"] = self._verdict(p, scenario, entry, above)
        except (ProblemError, np.linalg.LinAlgError) as exc:  # e.g. C B singular at this radius
            entry["verdict"] = f"failed: {exc}"
        self._seen[p] = entry
        self.candidates.append(entry)
        return entry

    def _verdict(self, p: _Point, scenario: Scenario, entry: dict[str, Any], above: float | None) -> str:
        def cost() -> CostEstimate:
            result = estimate(scenario, self.common, self.weights)
            entry["objective"], entry["scenario"] = result, scenario
            return result

        if above is not None and cost().mean >= above:
            return NOT_BELOW
        # the layer's radius depends on neither q nor eps, the reaching phase's not on eps
        layer = entry["spectral_radius"] = self._radius(("layer", p.r, p.N, p.h, p.w), scenario, "layer")
        if layer > self.limit:
            return "layer radius above 1 - margin"
        reaching = self._radius(("reaching", p.r, p.N, p.h, p.w, p.qT), scenario, "reaching")
        entry["reaching_radius"] = reaching
        if reaching > self.limit:
            return "reaching-phase radius above 1 - margin"
        result = entry["objective"] or cost()
        if result.diverged:
            return "a run diverged"
        if result.violating > self.violation * result.runs:
            return "runs left a state or output bound"
        return "admissible"

    @staticmethod
    def value(entry: dict[str, Any]) -> float:
        """The penalized objective: the cost of an admissible point, inf for a rejected
        one, the cost itself (a lower bound) for one not below the best."""
        if entry["verdict"] == "admissible" or entry["verdict"] == NOT_BELOW:
            return float(entry["objective"].mean)
        return math.inf

    def best(self, cell: tuple[int, float, float | None]) -> float:
        """The least admissible cost so far in the cell ``(N, h, w)`` (inf before any)."""
        return min(
            (
                c["objective"].mean
                for c in self.candidates
                if c["verdict"] == "admissible" and (c["N"], c["H"], c["input_weight"]) == cell
            ),
            default=math.inf,
        )


#: The verdict of a local-search point whose cost is not below the best admissible one.
NOT_BELOW = "not below the best so far (radii not computed)"


def _grid(space: DesignSpace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The coarse grid: ``r`` denser towards 1 (geometric in ``1 - r``), ``qT`` and
    ``epsT`` geometric."""
    low, high = space.pole_radius
    r = 1.0 - np.geomspace(1.0 - low, 1.0 - high, space.grid)
    return r, np.geomspace(*space.qT, space.grid), np.geomspace(*space.epsT, max(space.grid - 1, 2))


def design(
    scenario: Scenario,
    margin: float = 0.1,
    steps: int | None = None,
    *,
    runs: int = 64,
    max_runs: int = 4096,
    seed: int = 0,
    violation: float = 0.05,
    space: DesignSpace | None = None,
) -> Design:
    """Choose the poles, ``q``, ``eps``, ``N``, ``H`` (and the input weight with limits) of
    least expected cost of the loop that runs (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        The starting scenario: plant, channel, weights (``[analysis]``), ``x0``, limits.
    margin : float
        Required distance of both spectral radii from 1, in ``(0, 1)``.
    steps : int, optional
        Horizon of the expected cost (the scenario's steps by default).
    runs : int
        Common runs of the search's Monte Carlo estimates (``>= 2``).
    max_runs : int
        Most common runs of the final comparison with the runner-up (``>= runs``).
    seed : int
        Root seed of the common runs.
    violation : float
        With state or output bounds: the largest share of runs that may leave one, in
        ``[0, 1]``.
    space : DesignSpace, optional
        Bounds and grid of the search.

    Raises
    ------
    ProblemError
        For a bad argument, without a channel, with a reference, or when no candidate is
        admissible.
    """
    if not (isinstance(margin, (int, float)) and 0.0 < margin < 1.0):
        raise ProblemError(f"margin = {margin!r} but must lie in (0, 1)", parameter="margin")
    if not (isinstance(violation, (int, float)) and 0.0 <= violation <= 1.0):
        raise ProblemError(f"violation = {violation!r} but must lie in [0, 1]", parameter="violation")
    runs = positive_int(runs, "runs")
    if runs < 2:
        raise ProblemError(
            f"runs = {runs} but must be at least 2 (an interval needs two runs)", parameter="runs"
        )
    max_runs = positive_int(max_runs, "max_runs")
    if max_runs < runs:
        raise ProblemError(f"max_runs = {max_runs} but must be at least runs = {runs}", parameter="max_runs")
    space = DesignSpace() if space is None else space
    if not isinstance(space, DesignSpace):
        raise ProblemError(f"space is a {type(space).__name__}; give a DesignSpace", parameter="space")
    if scenario.network is None:
        raise ProblemError(f"{scenario.source}: a design needs a [channel] table")
    if scenario.reference is not None:
        raise ProblemError(
            f"{scenario.source}: design regulates to the origin; remove the [reference] table to design the law",
            parameter="scenario",
        )
    steps = positive_int(scenario.steps if steps is None else steps, "steps")
    n, m = scenario.plant.n_states, scenario.plant.n_inputs
    check_memory(  # the largest batch of runs the comparison holds: refused before the search
        8.0 * 2 * max_runs * (steps + 1) * (n + 3 * m),
        f"{max_runs} runs of steps = {steps}",
        "use fewer steps or runs",
        "steps",
    )
    search, cells = _prepare(scenario, margin, steps, runs, seed, float(violation), space)
    M = search.base.M
    limit = search.limit
    timing: dict[str, Any] = {}

    # 1. the coarse grid of every parameter
    r_grid, q_grid, e_grid = _grid(space)
    start = time.perf_counter()
    with working(
        f"design: the grid ({len(cells)} cells of N, H, R; {space.grid} pole radii, q and eps each)"
    ):
        for N, h, w in progress(cells, what="design: grid"):
            _grid_cell(search, N, h, w, r_grid, q_grid, e_grid)
    timing["grid"] = {"seconds": time.perf_counter() - start, "candidates": len(search.candidates)}
    admissible = [c for c in search.candidates if c["verdict"] == "admissible"]
    if not admissible:
        raise ProblemError(_none_admissible(search.candidates, limit, margin))

    # 2. local searches from the best grid points of different cells
    start, before = time.perf_counter(), len(search.candidates)
    best_per_cell: dict[tuple[Any, ...], dict[str, Any]] = {}
    for c in sorted(admissible, key=search.value):
        best_per_cell.setdefault((c["N"], c["H"], c["input_weight"]), c)
    starts = sorted(best_per_cell.values(), key=search.value)[: space.starts]
    with working(f"design: local searches from the {len(starts)} best grid cells"):
        for c in progress(starts, what="design: local search"):
            _local(search, c, space)
    timing["local"] = {"seconds": time.perf_counter() - start, "candidates": len(search.candidates) - before}

    # 3. the chosen one and the runner-up on more common runs
    start = time.perf_counter()
    ranked = sorted((c for c in search.candidates if c["verdict"] == "admissible"), key=search.value)
    chosen = ranked[0]
    runner = next((c for c in ranked[1:] if not _same_cell(c, chosen, space)), None)
    final, chosen, runner, difference = _compare(search, chosen, runner, runs, max_runs)
    timing["comparison"] = {"seconds": time.perf_counter() - start, "runs": final}
    designed: Scenario = chosen["scenario"]
    with working("design: certifying the choice"):
        proof = certify(scenario_system(designed), gamma=limit, radius=chosen["spectral_radius"])
    objective: CostEstimate = chosen["final"]
    runner_up: dict[str, Any] = {}
    distinguishable = False
    if runner is not None:
        low, high = difference[0] - difference[1], difference[0] + difference[1]
        rounding = abs(difference[0]) <= EQUAL_COSTS * abs(objective.mean)
        distinguishable = bool(high < 0.0) and not rounding
        runner_up = {
            **_parameters(runner),
            "objective": runner["final"].to_dict(),
            "difference": difference[0],
            "difference_interval": [low, high],
            "equal_to_rounding": rounding,
        }
    return Design(
        scenario=designed,
        pole_radius=float(chosen["pole_radius"]),
        N=int(chosen["N"]),
        M=M,
        q=float(chosen["q"]),
        cost=float(objective.mean),
        spectral_radius=float(chosen["spectral_radius"]),
        reaching_radius=float(chosen["reaching_radius"]),
        certificate_margin=proof.margin,
        verified=proof.verified,
        candidates=[_row(c) for c in search.candidates],
        H=float(chosen["H"]),
        eps=float(chosen["eps"]),
        input_weight=chosen["input_weight"],
        objective=objective,
        runner_up=runner_up,
        distinguishable=distinguishable,
        runs=final,
        rejected=_rejected(search.candidates),
        timing=timing,
        margin=float(margin),
        violation=float(violation),
        search_runs=runs,
        seed=int(seed),
        space=space,
    )


def _prepare(
    scenario: Scenario, margin: float, steps: int, runs: int, seed: int, violation: float, space: DesignSpace
) -> tuple[_Search, list[tuple[int, float, float | None]]]:
    """The search of a design and the cells ``(N, h, w)`` of its grid."""
    assert scenario.network is not None
    M = scenario.network.bound + 1
    base = scenario.with_overrides(M=M)
    disturbed = base.true_plant is not None or base.disturbance is not None
    feedback = disturbed and scenario.network.compose == "timestamp"
    if disturbed and not feedback:
        base = base.with_overrides(H=0.0)  # E(k) is not analysed under "sum": no error feedback
    search = _Search(base, CommonRuns(seed, runs, steps), _weights(base), 1.0 - margin, violation, feedback)
    horizons = sorted({*range(M, M + space.extra_horizons + 1, space.horizon_step), M + space.extra_horizons})
    gains = [float(h) for h in space.gains] if feedback else [float(np.max(np.asarray(base.H, dtype=float)))]
    weights = [float(w) for w in space.input_weights] if base.constraints is not None else [None]
    return search, [(N, h, w) for N in horizons for h in gains for w in weights]


def best_on_grid(
    scenario: Scenario,
    margin: float = 0.1,
    steps: int | None = None,
    *,
    runs: int = 64,
    seed: int = 0,
    violation: float = 0.05,
    space: DesignSpace | None = None,
) -> dict[str, Any]:
    """The least-cost admissible point of the grid of ``space`` alone (no local search),
    on the objective and common runs :func:`design` uses with the same arguments: the
    check of the search (a fine grid should not beat the design by more than its
    resolution).

    Parameters
    ----------
    scenario, margin, steps, runs, seed, violation
        As for :func:`design`.
    space : DesignSpace, optional
        The grid (for a fine one, a large ``grid``).

    Returns
    -------
    dict
        The point (``pole_radius``, ``q``, ``eps``, ``N``, ``H``, ``input_weight``), its
        ``objective`` (a :class:`~cpsmc.analysis.objective.CostEstimate`) and
        ``evaluated``, the number of candidates evaluated.

    Raises
    ------
    ProblemError
        As :func:`design`, when no grid point is admissible.
    """
    space = DesignSpace() if space is None else space
    if scenario.network is None:
        raise ProblemError(f"{scenario.source}: a design needs a [channel] table")
    steps = positive_int(scenario.steps if steps is None else steps, "steps")
    search, cells = _prepare(scenario, margin, steps, runs, seed, violation, space)
    r_grid, q_grid, e_grid = _grid(space)
    for N, h, w in progress(cells, what="design: the grid alone"):
        _grid_cell(search, N, h, w, r_grid, q_grid, e_grid)
    admissible = [c for c in search.candidates if c["verdict"] == "admissible"]
    if not admissible:
        raise ProblemError(_none_admissible(search.candidates, search.limit, margin))
    best = min(admissible, key=search.value)
    return {**_parameters(best), "objective": best["objective"], "evaluated": len(search.candidates)}


def _grid_cell(
    search: _Search,
    N: int,
    h: float,
    w: float | None,
    r_grid: np.ndarray,
    q_grid: np.ndarray,
    e_grid: np.ndarray,
) -> None:
    """The grid at one ``(N, h, w)``: the layer's radius depends on ``r`` only and the
    reaching phase's on ``r`` and ``q``, so a point rejected by one skips the rest of it."""
    for r in r_grid:
        for qT in q_grid:
            for epsT in e_grid:
                verdict = search.evaluate(_Point(float(r), float(qT), float(epsT), N, h, w), "grid")[
                    "verdict"
                ]
                if verdict.startswith(("layer", "reaching", "failed")):
                    break
            if verdict.startswith(("layer", "failed")):
                break


def _weights(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    n, m = scenario.plant.n_states, scenario.plant.n_inputs
    if scenario.analysis_weights is None:
        return np.eye(n), np.zeros((m, m))
    Q_x, R_u = scenario.analysis_weights
    return np.asarray(Q_x, dtype=float), np.asarray(R_u, dtype=float)


def _local(search: _Search, start: dict[str, Any], space: DesignSpace) -> None:
    """A bounded compass search in ``(r, log qT, log epsT)`` and ``N`` from ``start`` (its
    ``h`` and ``w`` kept): try a step each way along each continuous parameter and move on
    the first that lowers the cost of an admissible point; when none does, try ``N - 1``
    and ``N + 1``, then halve the steps. The optimum of these loops often lies on the
    radius bounds (the largest ``r`` the layer admits, the smallest ``q`` the reaching
    phase admits); halving steps creeps up to them where a simplex stalls."""
    h, w = start["H"], start["input_weight"]
    N = start["N"]
    M = search.base.M
    T = search.T
    r_grid, q_grid, e_grid = _grid(space)
    lows = np.array([space.pole_radius[0], math.log(space.qT[0]), math.log(space.epsT[0])])
    highs = np.array([space.pole_radius[1], math.log(space.qT[1]), math.log(space.epsT[1])])
    steps = np.array(
        [
            np.max(np.diff(r_grid)) / 2,
            math.log(q_grid[1] / q_grid[0]) / 2,
            math.log(e_grid[1] / e_grid[0]) / 2,
        ]
    )
    tolerance = np.array([1e-4, 1e-4, 1e-3])  # in r, log qT, log epsT
    x = np.array([start["pole_radius"], math.log(start["q"] * T), math.log(start["eps"] * T)])
    value = search.value(start)
    evaluations = 0

    def better(z: np.ndarray, n: int) -> bool:
        nonlocal evaluations
        evaluations += 1
        entry = search.evaluate(_at(z, n, h, w), "local", above=value)
        return entry["verdict"] == "admissible" and entry["objective"].mean < value

    while np.any(steps > tolerance) and evaluations < space.local_evaluations:
        moved = False
        for i in np.argsort(-steps / tolerance):  # the coarsest step first
            if steps[i] <= tolerance[i]:
                continue
            for sign in (1.0, -1.0):
                y = x.copy()
                y[i] = min(max(x[i] + sign * steps[i], lows[i]), highs[i])
                if y[i] != x[i] and better(y, N):
                    x, value, moved = y, search.value(search.evaluate(_at(y, N, h, w), "local")), True
                    break
            if moved:
                break
        if not moved:
            for n in (N - 1, N + 1):
                if M <= n <= M + space.extra_horizons and better(x, n):
                    N, value, moved = n, search.value(search.evaluate(_at(x, n, h, w), "local")), True
                    break
        if not moved:
            steps = steps / 2.0


def _at(z: np.ndarray, N: int, h: float, w: float | None) -> _Point:
    return _Point(float(z[0]), float(math.exp(z[1])), float(math.exp(z[2])), N, h, w)


def _same_cell(a: dict[str, Any], b: dict[str, Any], space: DesignSpace) -> bool:
    """Whether two candidates lie in one cell of the coarse grid (the same ``N, H, w`` and
    within one grid step in each continuous parameter): the runner-up is outside it."""
    if (a["N"], a["H"], a["input_weight"]) != (b["N"], b["H"], b["input_weight"]):
        return False
    r_grid, q_grid, e_grid = _grid(space)
    r_step = float(np.max(np.diff(r_grid)))
    return (
        abs(a["pole_radius"] - b["pole_radius"]) <= r_step
        and abs(math.log(a["q"] / b["q"])) <= math.log(q_grid[1] / q_grid[0])
        and abs(math.log(a["eps"] / b["eps"])) <= math.log(e_grid[1] / e_grid[0])
    )


def _compare(
    search: _Search, chosen: dict[str, Any], runner: dict[str, Any] | None, runs: int, max_runs: int
) -> tuple[int, dict[str, Any], dict[str, Any] | None, tuple[float, float]]:
    """The chosen and the runner-up on ``runs``, ``4 runs``, .. common runs until their
    paired difference's interval excludes 0 or ``max_runs`` is reached; the better one on
    the final runs is chosen."""
    count = runs
    while True:
        common = search.common.first(count)
        for c in (chosen, runner):
            if c is not None:
                c["final"] = (
                    c["objective"]
                    if count == search.common.runs
                    else estimate(c["scenario"], common, search.weights)
                )
        if runner is None:
            return count, chosen, None, (math.nan, math.nan)
        mean, half = paired_difference(chosen["final"], runner["final"])
        if mean > 0:  # the runner-up is better on these runs
            chosen, runner = runner, chosen
            mean = -mean
        if abs(mean) <= EQUAL_COSTS * abs(chosen["final"].mean):  # equal to rounding: a tie, more runs or not
            return count, chosen, runner, (mean, half)
        settled = (chosen["final"].exact and runner["final"].exact) or mean + half < 0.0
        if settled or count >= max_runs:
            return count, chosen, runner, (mean, half)
        count = min(4 * count, max_runs)


def _parameters(c: dict[str, Any]) -> dict[str, Any]:
    return {k: c[k] for k in ("pole_radius", "q", "eps", "N", "H", "input_weight")}


def _row(c: dict[str, Any]) -> dict[str, Any]:
    """A candidate as ``design.json`` lists it."""
    objective = c["objective"]
    return {
        **_parameters(c),
        "stage": c["stage"],
        "spectral_radius": c["spectral_radius"],
        "reaching_radius": c["reaching_radius"],
        "objective": None if objective is None else objective.to_dict(),
        "verdict": c["verdict"],
        "admissible": c["verdict"] == "admissible",
    }


def _rejected(candidates: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rejected regions: for each reason, how many candidates, the range of each
    parameter and of the radii among them, and ``alone``: the intervals of grid values of
    a parameter at which every grid candidate was rejected for that reason (e.g. the pole
    radii the layer's radius rules out whatever ``q`` and ``eps``)."""
    out = []
    grid = [c for c in candidates if c["stage"] == "grid"]
    reasons = sorted({c["verdict"] for c in candidates if c["verdict"] != "admissible"})
    for reason in reasons:
        members = [c for c in candidates if c["verdict"] == reason]
        ranges, alone = {}, {}
        for key in ("pole_radius", "q", "eps", "N", "H", "input_weight"):
            values = [c[key] for c in members if c[key] is not None]
            if values:
                ranges[key] = [min(values), max(values)]
            intervals = _ruled_out(grid, key, reason)
            if intervals:
                alone[key] = intervals
        radii = {
            key: [min(v), max(v)]
            for key in ("spectral_radius", "reaching_radius")
            if (v := [c[key] for c in members if c[key] is not None])
        }
        out.append(
            {"reason": reason, "candidates": len(members), "ranges": ranges, "radii": radii, "alone": alone}
        )
    return out


#: The order of a candidate's tests: a verdict is reached only past the earlier ones.
_TESTS = ("failed", "layer", "reaching", "a run diverged", "runs left")


def _stage_of(verdict: str) -> int:
    return next((i for i, test in enumerate(_TESTS) if verdict.startswith(test)), len(_TESTS))


def _ruled_out(grid: list[dict[str, Any]], key: str, reason: str) -> list[list[float]]:
    """Intervals of consecutive grid values of ``key`` ruled out by ``reason``: no grid
    candidate there is admissible, some fail this test, none gets past it (none when
    every value is ruled out, or when ``key`` has one value)."""
    values = sorted({c[key] for c in grid if c[key] is not None})
    if len(values) < 2:
        return []
    stage = _stage_of(reason)

    def ruled(v: float) -> bool:
        here = [c for c in grid if c[key] == v]
        return any(c["verdict"] == reason for c in here) and all(
            _stage_of(c["verdict"]) <= stage for c in here
        )

    out_of = {v for v in values if ruled(v)}
    if not out_of or len(out_of) == len(values):
        return []
    intervals: list[list[float]] = []
    for i, v in enumerate(values):
        if v not in out_of:
            continue
        if intervals and values[i - 1] in out_of:
            intervals[-1][1] = v
        else:
            intervals.append([v, v])
    return intervals


def _none_admissible(candidates: list[dict[str, Any]], limit: float, margin: float) -> str:
    failed = sorted({c["verdict"] for c in candidates if c["verdict"].startswith("failed")})
    if failed and len(failed) == 1 and all(c["verdict"].startswith("failed") for c in candidates):
        return f"no candidate could be analysed: {failed[0][len('failed: ') :]}"
    counts: dict[str, int] = {}
    for c in candidates:
        counts[c["verdict"]] = counts.get(c["verdict"], 0) + 1
    return (
        f"no candidate has both spectral radii <= {limit:g} (margin {margin:g}) and passes the runs; "
        "lower the margin, or change the channel or M ("
        + ", ".join(f"{count} {verdict}" for verdict, count in sorted(counts.items()))
        + ")"
    )


def tradeoffs(
    chosen: Design, path: Any, steps: int | None = None, points: int = 7
) -> tuple[Any, list[dict[str, Any]]]:
    """The figure of the trade-offs around a design: the objective (on the design's common
    runs, with 95 % intervals) against the pole radius, ``q``, ``eps`` and ``N``, each
    with the others at the choice (the points a radius or the runs reject drawn apart, as
    open markers: the optimum often lies on those bounds), and against the dropout rate
    (both links' dropout entries scaled by 0.5 .. 2).

    Parameters
    ----------
    chosen : Design
        A design (:func:`design`).
    path : pathlib.Path
        The figure file.
    steps : int, optional
        Horizon of the expected cost (the scenario's steps by default).
    points : int
        Points of each section (``>= 2``).

    Returns
    -------
    (pathlib.Path, list of dict)
        The figure, and the dropout rows (``scale``, ``cost``, ``half_width``,
        ``spectral_radius``).
    """
    from ..network.constructors import scaled_network
    from .figures import plot_cost_curves

    scenario = chosen.scenario
    network = scenario.network
    assert network is not None
    steps = positive_int(scenario.steps if steps is None else steps, "steps")
    points = positive_int(points, "points")
    common = CommonRuns(chosen.seed, chosen.search_runs, steps)
    weights = _weights(scenario)
    # the design's own admissibility; the chosen scenario already carries its H and R
    search = _Search(scenario, common, weights, 1.0 - chosen.margin, chosen.violation, False)
    T = scenario.plant.T
    here = _Point(chosen.pole_radius, chosen.q * T, chosen.eps * T, chosen.N, chosen.H, chosen.input_weight)
    space = chosen.space or DesignSpace()
    (r_low, r_high), (q_low, q_high), (e_low, e_high) = space.pole_radius, space.qT, space.epsT
    sections = {
        "r": np.unique(np.r_[np.linspace(max(r_low, here.r - 0.1), min(r_high, here.r + 0.05), points), here.r]),
        "qT": np.unique(np.r_[np.geomspace(max(here.qT / 4, q_low), min(here.qT * 4, q_high), points), here.qT]),
        "epsT": np.unique(np.r_[np.geomspace(max(here.epsT / 8, e_low), min(here.epsT * 8, e_high), points), here.epsT]),
        "N": np.arange(chosen.M, chosen.M + space.extra_horizons + 1),
    }  # fmt: skip
    curves: dict[str, list[tuple[float, float, float, bool]]] = {}
    with working("design: the trade-offs around the choice"):
        for name, values in sections.items():
            rows = []
            for value in values:
                p = _Point(**{**here.__dict__, name: int(value) if name == "N" else float(value)})
                entry = search.evaluate(p, "tradeoff")
                # the cost of every point, the rejected ones too (drawn apart: the constraints bite here)
                result = entry["objective"] or estimate(search.scenario(p), common, weights)
                x = value / T if name in ("qT", "epsT") else value
                rows.append((float(x), result.mean, result.half_width, entry["verdict"] == "admissible"))
            curves[name] = rows
        dropouts: list[dict[str, Any]] = []
        for scale in progress((0.5, 1.0, 1.5, 2.0), what="design: sensitivity to the dropouts"):
            trial = scenario.with_overrides(network=scaled_network(network, scale))
            result = estimate(trial, common, weights)
            dropouts.append(
                {
                    "scale": scale,
                    "cost": result.mean,
                    "half_width": result.half_width,
                    "spectral_radius": float(scenario_system(trial).spectral_radius()),
                }
            )
    panels: list[tuple[Any, str, float]] = [
        (curves["r"], f"sliding pole radius (N = {chosen.N})", chosen.pole_radius),
        (curves["qT"], "q (1/s)", chosen.q),
        (curves["epsT"], "eps", chosen.eps),
        (curves["N"], "N", chosen.N),
        (
            [(r["scale"], r["cost"], r["half_width"], True) for r in dropouts],
            "dropout entry probabilities, times",
            1.0,
        ),
    ]
    kind = (
        "exact" if chosen.objective is not None and chosen.objective.exact else f"{common.runs} common runs"
    )
    title = f"design: expected cost of the loop {chosen.cost:.5g} ({kind}; dotted: the choice)"
    return plot_cost_curves(panels, path, title, ylabel="expected cost of the loop"), dropouts
