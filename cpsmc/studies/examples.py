"""Worked examples beyond the paper: ``cpsmc example NAME --out DIR``.

``quadruple-tank``: PSMC on the nonlinear quadruple-tank process
(:mod:`cpsmc.model.systems.quadruple_tank`) over the paper's two Markov links, with the
controller's model linearized at the operating point (the mismatch is the plant's own).
Pump voltages are limited to ``[0, 10]`` V and ``1`` V per sampling period. Four ways
of planning share one delay realization: the closed form saturated by the pumps, the QP
of the limits, and the QP with level bounds (bottom tanks at most 2 cm above their
operating levels, top tanks never below 0.5 cm), hard and soft; plus the QP on the
linearized plant, to show what the nonlinearity changes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._records import Record
from ..control.controller import Controller
from ..io.output import versions, write_json, write_table
from ..io.plotting import check_format, plot_components
from ..io.scenario import load_scenario, paper_scenario_path
from ..model.law import PSMCLaw
from ..model.prediction import PredictionModel
from ..model.reaching import make_reaching_law
from ..model.reference import Reference
from ..model.sliding import design_surface
from ..model.systems.quadruple_tank import equilibrium, quadruple_tank
from ..qp.constrained import SolverConfig
from ..qp.constraints import ConstraintSet, StateBox, bound_violations
from ..qp.problem import InputConstraints
from ..sim.records import LoopOptions
from ..sim.simulate import SimulationResult, simulate
from . import catalog

__all__ = ["EXAMPLES", "quadruple_tank_example", "QuadrupleTankSummary"]

log = logging.getLogger(__name__)

COLUMNS = ("settling_time", "iae_x", "tv_u", "max_abs_u")


@dataclass(frozen=True)
class QuadrupleTankSummary(Record):
    """``quadruple_tank_summary.json`` of ``cpsmc example quadruple-tank``.

    Attributes
    ----------
    seed : int
        The seed of the delay realization.
    steps : int
        The run's length.
    T : float
        The sampling time (seconds).
    backend : str
        The QP backend.
    h_eq, v_eq : list of float
        The operating point: levels (cm) and pump voltages (V).
    x0_deviation : list of float
        The start, as a deviation from the operating point.
    sliding_poles : list of float
        The sliding poles the surface is designed from.
    C : list of list of float
        The surface matrix.
    model_A, model_B : list of list of float
        The linearized model the controller uses.
    metrics : dict
        Per controller, its metrics.
    violations : dict
        Per controller, the realized violations of the level bounds.
    solver : dict
        Per controller, its :class:`~cpsmc.sim.records.SolverSummary`.
    max_delay : int
        The largest applied delay of the realization.
    schedule : list
        How each row of the level schedule was followed.
    versions : dict
        Python, cpsmc and CasADi.
    """

    seed: int
    steps: int
    T: float
    backend: str
    h_eq: list[float]
    v_eq: list[float]
    x0_deviation: list[float]
    sliding_poles: list[float]
    C: list[list[float]]
    model_A: list[list[float]]
    model_B: list[list[float]]
    metrics: dict[str, Any]
    violations: dict[str, Any]
    solver: dict[str, Any]
    max_delay: int
    schedule: Any
    versions: dict[str, str]


def quadruple_tank_example(
    out: Path,
    seed: int = 2019,
    steps: int = 240,
    backend: str = "daqp",
    fmt: str = "png",
    report: Callable[[str], None] = log.info,
) -> dict[str, Any]:
    """Run the quadruple-tank example and write its figures, table and summary into ``out``.

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    seed : int
        Seed of the delay realization.
    steps : int
        Steps of each run.
    backend : str
        The QP backend.
    fmt : {"png", "pdf", "svg"}
        Format of the figures.
    report : callable
        Called with each progress line.

    Returns
    -------
    dict
        The content of ``summary.json``.
    """
    check_format(fmt)
    T = 1.0
    v_eq = np.array([3.0, 3.0])
    h_eq = equilibrium(v_eq)
    plant = quadruple_tank(T)
    model = plant.linearize(h_eq, v_eq)
    deviation_plant = plant.about(h_eq, v_eq)
    surface = design_surface(model, [0.8, 0.85])
    law = PSMCLaw(PredictionModel(surface, 12, 9), make_reaching_law("chattering-free", 0.3, 0.05, T))
    network = load_scenario(paper_scenario_path()).network  # the paper's links (Sec. IV)
    assert network is not None
    trace = network.sample(steps, seed)
    # deviations: v in [0, 10] V, |dv| <= 1 V per period; h1, h2 <= h_eq + 2; h3, h4 >= 0.5
    limits = (2, -v_eq, 10.0 - v_eq, -1.0, 1.0)
    lower = np.array([-np.inf, -np.inf, 0.5 - h_eq[2], 0.5 - h_eq[3]])
    upper = np.array([2.0, 2.0, np.inf, np.inf])
    bounded = {
        soft: ConstraintSet(
            *limits,
            bounds=[StateBox(lower, upper, soft=soft)],
            soft_l1=100.0 if soft else 0.0,
            soft_l2=1000.0 if soft else 0.0,
        )
        for soft in (False, True)
    }
    x0 = np.array([-6.0, -6.0, 1.5, 1.5])  # bottom tanks low, top tanks high
    actuator = InputConstraints(*limits)
    controllers = {
        "closed form, saturated": Controller(law, "psmc", "closed form"),
        "QP of the limits": Controller(law, "psmc", "QP", constraints=actuator, solver=SolverConfig(backend)),
        "QP + level bounds, hard": Controller(
            law, "psmc", "hard", constraints=bounded[False], solver=SolverConfig(backend)
        ),
        "QP + level bounds, soft": Controller(
            law, "psmc", "soft", constraints=bounded[True], solver=SolverConfig(backend)
        ),
    }
    results: dict[str, SimulationResult] = {}
    rows = []
    for name, controller in controllers.items():
        results[name] = simulate(
            controller,
            x0,
            trace=trace,
            options=LoopOptions(
                plant=deviation_plant, actuator=actuator, x_tolerance=0.05, delay_free_reference=False
            ),
        )
        report(f"simulated {name}")
    linear = simulate(
        controllers["QP + level bounds, hard"],
        x0,
        trace=trace,
        options=LoopOptions(plant=model, actuator=actuator, x_tolerance=0.05, delay_free_reference=False),
    )
    runs = {**results, "QP + level bounds, hard, on the linearized plant": linear}
    violations_of = {name: bound_violations(result.x, bounded[False]) for name, result in runs.items()}
    for name, result in runs.items():
        violations = violations_of[name]
        rows.append(
            [name]
            + [getattr(result.metrics, c) for c in COLUMNS]
            + [
                float(np.max(result.x[:, 0] + h_eq[0])),
                float(np.max(result.x[:, 1] + h_eq[1])),
                float(np.min(result.x[:, 2] + h_eq[2])),
                float(np.min(result.x[:, 3] + h_eq[3])),
                max(v.steps for v in violations.values()),
                max(v.max for v in violations.values()),
                result.solver.fallbacks if result.solver else 0,
            ]
        )
    header = [
        "planning",
        *COLUMNS,
        "max h1 (cm)",
        "max h2 (cm)",
        "min h3 (cm)",
        "min h4 (cm)",
        "steps breaking a level bound",
        "largest excess (cm)",
        "fallbacks",
    ]
    for path in write_table(out, "quadruple_tank_metrics", header, rows):
        report(f"wrote {path}")
    names = ["h1", "h2", "h3", "h4"]
    path = plot_components(
        {**results, "hard, linearized plant": linear},
        "x",
        out / f"quadruple_tank_levels.{fmt}",
        offset=h_eq,
        names=names,
        lower=lower + h_eq,
        upper=upper + h_eq,
        unit=" (cm)",
        title="Quadruple tank under the paper's channels: levels (dotted: the bounds)",
    )
    report(f"wrote {path}")
    path = plot_components(
        results,
        "u",
        out / f"quadruple_tank_inputs.{fmt}",
        offset=v_eq,
        names=["v1", "v2"],
        lower=np.zeros(2),
        upper=np.full(2, 10.0),
        unit=" (V)",
        title="Quadruple tank: pump voltages (dotted: 0 and 10 V)",
    )
    report(f"wrote {path}")
    tracking = _follow_schedule(out, law, model, deviation_plant, trace, actuator, backend, h_eq, fmt, report)
    summary = QuadrupleTankSummary(
        seed=seed,
        steps=steps,
        T=T,
        backend=backend,
        h_eq=h_eq.tolist(),
        v_eq=v_eq.tolist(),
        x0_deviation=x0.tolist(),
        sliding_poles=[0.8, 0.85],
        C=surface.C.tolist(),
        model_A=model.A.tolist(),
        model_B=model.B.tolist(),
        metrics={row[0]: dict(zip(header[1:], row[1:], strict=True)) for row in rows},
        violations={name: violations_of[name] for name in results},
        solver={name: r.solver for name, r in results.items()},
        max_delay=int(trace.applied.max()),
        schedule=tracking,
        versions=versions(("casadi",)),
    ).to_dict()
    report(f"wrote {write_json(out / 'quadruple_tank_summary.json', summary)}")
    return summary


#: The levels the bottom tanks follow, as deviations from their operating levels (cm):
#: rows of (time in s, h1 - h1_eq, h2 - h2_eq).
LEVEL_SCHEDULE = ((0.0, 0.0, 0.0), (80.0, 1.5, 1.0), (160.0, -1.0, 0.5))


def _follow_schedule(
    out: Path,
    law: PSMCLaw,
    model: Any,
    plant: Any,
    trace: Any,
    actuator: InputConstraints,
    backend: str,
    h_eq: np.ndarray,
    fmt: str,
    report: Callable[[str], None],
) -> dict[str, Any]:
    """The closed form and the QP of the limits on :data:`LEVEL_SCHEDULE`; writes the
    tracking table and the levels figure, returns what the summary says about them."""
    rows = np.array(LEVEL_SCHEDULE)
    schedule = Reference(model, rows[:, 1:], rows[:, 0], C_r=np.eye(4)[:2])
    controllers = {
        "closed form, saturated": Controller(law, "psmc", "closed form", reference=schedule),
        "QP of the limits": Controller(
            law, "psmc", "QP", constraints=actuator, solver=SolverConfig(backend), reference=schedule
        ),
    }
    x0 = np.zeros(4)  # at the operating point
    results = {}
    table = []
    for name, controller in controllers.items():
        result = simulate(
            controller,
            x0,
            trace=trace,
            options=LoopOptions(plant=plant, actuator=actuator, x_tolerance=0.05, delay_free_reference=False),
        )
        results[name] = result
        table += [[name, *t.to_dict().values()] for t in result.tracking]
        report(f"simulated {name} on the level schedule")
    header = ["planning", *results[name].tracking[0].to_dict()]
    for path in write_table(out, "quadruple_tank_tracking", header, table):
        report(f"wrote {path}")
    first = next(iter(results.values()))
    path = plot_components(
        results,
        "x",
        out / f"quadruple_tank_schedule.{fmt}",
        offset=h_eq,
        names=["h1", "h2", "h3", "h4"],
        unit=" (cm)",
        references={0: first.r[:, 0], 1: first.r[:, 1]} if first.r is not None else None,
        title="Quadruple tank following a schedule of bottom levels (dashed) under the paper's channels",
    )
    report(f"wrote {path}")
    return {
        "rows_s_cm": [list(row) for row in LEVEL_SCHEDULE],
        "steady_inputs_V": (schedule.u_s + 3.0).tolist(),
        "tracking": {name: [t.to_dict() for t in r.tracking] for name, r in results.items()},
    }


#: name -> (runner, one line)
EXAMPLES: dict[str, tuple[Callable[..., dict[str, Any]], str]] = {
    "quadruple-tank": (quadruple_tank_example, catalog.EXAMPLES["quadruple-tank"]),
}
