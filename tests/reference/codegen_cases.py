"""The loops the compiled engine is held to the numpy engine on, and the DAQP runs the
generated constrained steps are held to, shared by tests/test_codegen.py and
benchmarks/codegen_accuracy.py (which measures what the test bounds)."""

from __future__ import annotations

from typing import Any

import numpy as np

from cpsmc import (
    Controller,
    DelayChain,
    Disturbance,
    Network,
    Plant,
    PredictionModel,
    PSMCLaw,
    design_surface,
    make_reaching_law,
    paper_controllers,
)
from cpsmc.qp.problem import InputConstraints
from cpsmc.sim import LoopOptions

from ..conftest import DELTA, PI, X0, A, B, make_law


def engine_cases() -> list[tuple[str, Controller, Plant | None]]:
    """(name, controller, simulated plant): the paper, a SISO and a 4-state plant, both
    reaching laws, both compensations, a mismatched plant without error feedback."""
    out: list[tuple[str, Controller, Plant | None]] = []
    paper = Plant(A, B, 0.01)
    for law_name in ("chattering-free", "classic"):
        law = make_law(design_surface(paper, [0.6]), law=law_name)
        for name, controller in paper_controllers(law).items():
            if name != "#2":
                out.append((f"paper {law_name} {name}", controller, None))
    siso = Plant([[1.0, 0.01], [0.0, 0.99]], [[0.0], [0.01]], 0.01)
    for law_name in ("chattering-free", "classic"):
        reaching = make_reaching_law(law_name, 5.0, 0.3, 0.01)
        law = PSMCLaw(PredictionModel(design_surface(siso, [0.7]), 8, 5), reaching, R=1e-4)
        out.append((f"siso {law_name}", Controller(law, "psmc", "siso"), None))
    rng = np.random.default_rng(4)
    A4 = np.eye(4) + 0.01 * rng.standard_normal((4, 4))
    B4 = 0.1 * rng.standard_normal((4, 2))  # gains of order 1e2 (docs: larger gains, larger rounding)
    four = Plant(A4, B4, 0.01)
    law = PSMCLaw(
        PredictionModel(design_surface(four, [0.5, 0.6]), 10, 6),
        make_reaching_law("chattering-free", 6.0, 0.4, 0.01),
        H=0.0,
    )
    out.append(
        ("4-state, mismatched plant", Controller(law, "psmc", "four"), Plant(A4 * 1.02, B4 * 0.97, 0.01))
    )
    return out


def engine_run(controller: Controller, plant: Plant | None, saturate: bool | None = None) -> dict[str, Any]:
    """``x0`` and the keyword arguments of ``simulate_batch`` for one case: 40 runs of 200
    steps on the paper's chains, a gaussian disturbance of 1e-3 and input and rate limits;
    by default a mismatched loop runs without the limits (saturated, it amplifies the
    rounding differences of the engines: docs/codegen.md)."""
    n, m = controller.law.prediction.plant.n_states, controller.law.prediction.m
    network = Network(DelayChain(2, 2, PI), DelayChain(2, 2, DELTA))
    x0 = X0 if n == 3 else np.linspace(1.0, -1.0, n)
    saturation = InputConstraints(m, u_min=-5.0, u_max=5.0, du_min=-1.0, du_max=1.0)
    if saturate is None:
        saturate = plant is None
    loop = LoopOptions(
        plant=plant, disturbance=Disturbance("gaussian", 1e-3), actuator=saturation if saturate else None
    )
    return {"x0": x0, "seeds": list(range(40)), "network": network, "steps": 200, "options": loop}


def daqp_run(scenario_file: str) -> tuple[Controller, Any, Any]:
    """``(controller, run, planner)``: the constrained example (``"paper-constrained"``) or
    the state-bounds study's scenario (``"state-bounds"``, the hard bound ``x3 <= 4``) with
    DAQP, one run of it (seed 1) and its planner, whose solves are the reference."""
    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.studies import study_path

    path = (
        paper_scenario_path(constrained=True)
        if scenario_file == "paper-constrained"
        else study_path("state-bounds").with_name("state-bounds-scenario.toml")
    )
    scenario = load_scenario(path).with_backend("daqp")
    controller = scenario.controller()
    return controller, scenario.simulate(controller, rng=1), controller.planner()
