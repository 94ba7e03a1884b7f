"""One chunk of a campaign: the rows of ``runs`` closed loops at one sweep point, for one
controller and backend, as a pure function of the spec and the chunk's coordinates (so
serial, multi-process and Dask executions give bit-identical tables)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ...control.controller import Controller
from ...io.scenario import Scenario
from ...qp.constraints import BoundViolation, ConstraintSet, bound_violations
from ...sim.batch import simulate_batch
from ...sim.records import Events, LoopOptions, SolverSummary
from .data import (
    METRIC_COLUMNS,
)
from .spec import CampaignSpec, cell

__all__ = ["run_chunk"]


def _controller(scenario: Scenario, name: str, backend: str) -> Controller:
    if scenario.constraints is not None:
        scenario = scenario.with_backend(backend)
    return scenario.named_controllers()[name]


def run_chunk(
    spec: CampaignSpec, point: int, controller_name: str, backend: str, index: int
) -> dict[str, np.ndarray]:
    """The rows of one chunk: a pure function of the spec and the chunk's coordinates.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    point : int
        The sweep point.
    controller_name : {"PSMC", "#1", "#2"}
        The controller.
    backend : str
        The QP backend.
    index : int
        The chunk's index at that point.
    """
    scenario = spec.scenario(point)
    keys = spec.chunk_keys((point, controller_name, backend, index))
    seeds = keys["seed"]
    metrics: list[Any] = []
    events: list[Events] = []
    solver: list[SolverSummary | None] = []
    violations: list[dict[str, BoundViolation]] = []
    traces = None
    if spec.network is not None:  # ns-3 runs, or posterior draws: one trace per run
        traces = spec.network.traces(scenario, spec.netspec(point), seeds)
    if backend == "closed-form":
        # the closed form ignores the limits when planning: the batched engine, with the
        # actuator saturating at the scenario's limits, gives the same runs
        controller = scenario.named_controllers()[controller_name]
        if controller.constraints is not None:
            controller = replace(controller, constraints=None, solver=None)
        given = None
        if traces is not None and scenario.disturbance is not None:  # drawn as simulate draws it
            n = scenario.plant.n_states
            given = np.stack(
                [scenario.disturbance.sample(scenario.steps, n, np.random.default_rng(int(s))) for s in seeds]
            )
        batch = simulate_batch(
            controller,
            scenario.x0,
            seeds=None if traces is not None else [int(s) for s in seeds],
            traces=traces,
            network=None if traces is not None else scenario.network,
            steps=None if traces is not None else scenario.steps,
            engine=spec.engine,
            options=LoopOptions(
                plant=scenario.true_plant,
                disturbance=given if traces is not None else scenario.disturbance,
                actuator=scenario.constraints,
                u_prev0=scenario.u_prev0,
                x_tolerance=scenario.x_tolerance,
            ),
        )
        metrics = batch.metrics
        events = [batch.events.run(r) for r in range(batch.runs)]
        solver = [None] * batch.runs
        violations = [bound_violations(batch.x[r], scenario.constraints) for r in range(batch.runs)]
    else:
        controller = _controller(scenario, controller_name, backend)
        for i, seed in enumerate(seeds):
            trace = None if traces is None else traces[i]
            result = scenario.simulate(controller, trace=trace, rng=int(seed))
            metrics.append(result.metrics)
            events.append(result.events)
            solver.append(result.solver)
            violations.append(result.violations)
    table: dict[str, Any] = dict(keys)
    for i, name in enumerate(spec.axes):
        value = spec.points[point][i]
        table[f"axis:{name}"] = np.array([cell(value)] * len(seeds))
    for name in METRIC_COLUMNS:
        table[name] = np.array([getattr(m, name) for m in metrics], dtype=float)
    table["converged"] = np.isfinite(table["settling_time"])
    for key in ("hold_last", "diverged_at", "actuator_clipped", "rate_violations"):
        table[key] = np.array([getattr(e, key) or 0 for e in events], dtype=np.int64)
    table["fallbacks"] = np.array([s.fallbacks if s else 0 for s in solver], dtype=np.int64)
    table["fast_path"] = np.array([s.fast_path if s else 0 for s in solver], dtype=np.int64)
    table["solve_time_median"] = np.array([s.solve_time_median if s else 0.0 for s in solver], dtype=float)
    if isinstance(scenario.constraints, ConstraintSet) and scenario.constraints.bounds:
        # realized violations of the state and output bounds: the largest count and amount
        table["violation_steps"] = np.array(
            [max((v.steps for v in r.values()), default=0) for r in violations], dtype=np.int64
        )
        table["violation_max"] = np.array(
            [max((v.max for v in r.values()), default=0.0) for r in violations], dtype=float
        )
    return table
