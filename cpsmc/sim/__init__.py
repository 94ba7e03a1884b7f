"""Closed-loop simulation: the step-by-step loop of Fig. 1, the batched engines that run
many delay realizations at once (numpy, or the generated C), and the metrics of a run.

May import: :mod:`cpsmc.model`, :mod:`cpsmc.network`, :mod:`cpsmc.qp`,
:mod:`cpsmc.control` and :mod:`cpsmc.codegen` (the compiled engine is one of the
batched engines).
"""

from __future__ import annotations

from .batch import ENGINES, BatchResult, Engine, simulate_batch
from .metrics import Metrics, compute_metrics
from .records import DEFAULT_X_TOLERANCE, Events, LoopOptions, SolverLog, SolverSummary
from .simulate import SimulationResult, Trajectory, about_reference, advance, simulate
from .tracking import StepResponse, tracking_metrics

__all__ = [
    "BatchResult",
    "DEFAULT_X_TOLERANCE",
    "ENGINES",
    "Engine",
    "Events",
    "LoopOptions",
    "Metrics",
    "SimulationResult",
    "SolverLog",
    "SolverSummary",
    "StepResponse",
    "Trajectory",
    "about_reference",
    "advance",
    "compute_metrics",
    "simulate",
    "simulate_batch",
    "tracking_metrics",
]
