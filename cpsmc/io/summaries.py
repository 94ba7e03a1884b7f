"""The summary of a simulated run, ``summary.json`` of ``cpsmc simulate``, as a typed record.

docs/outputs.md shows its fields (generated from this docstring of :class:`RunSummary`;
``tests/test_output.py`` checks the page and the files ``cpsmc simulate`` writes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .._records import OMIT_EMPTY, Record
from ..qp.constraints import BoundViolation
from ..sim.metrics import Metrics
from ..sim.records import Events, SolverSummary
from ..sim.tracking import StepResponse

__all__ = ["RunSummary"]


@dataclass(frozen=True)
class RunSummary(Record):
    """``summary.json`` of ``cpsmc simulate`` (written last: present means complete).

    Attributes
    ----------
    controller : str
        The controller's label.
    seed : int or None
        The seed of the links and the disturbance (the one drawn when the file has none);
        None when the delays came from files and no random disturbance was drawn.
    delays : str
        Where the delays came from: a delay file, per-link files, or the scenario's chains.
    links : dict or None
        With per-link files: the composition; per link the steps without a new packet
        (lost or late), their fraction and longest run, and the dropout steps of the chain
        model (delays above tau_max); the steps the actuator ran on an older sequence and
        held its last entry. Omitted otherwise.
    metrics : Metrics
        Settling and reaching times, IAE, total variation of u, delay invariance.
    events : Events
        What the loop did: entries held, zero inputs, sequences used, ZOH caps, dropouts.
    solver : SolverSummary or None
        For a QP: backend, counts per status, fast-path solves, fallbacks, solve times.
    violations : dict
        Per state or output bound, its realized violation (empty without such bounds).
    tracking : tuple of StepResponse
        With a reference: per schedule row and output, error, overshoot, settling; omitted
        without one.
    scenario : dict
        The scenario as run (its tables, plain data).
    versions : dict
        Python, cpsmc and the packages that computed the run.
    """

    controller: str
    seed: int | None
    delays: str
    links: dict[str, Any] | None = field(metadata=OMIT_EMPTY)
    metrics: Metrics
    events: Events
    solver: SolverSummary | None
    violations: dict[str, BoundViolation]
    tracking: tuple[StepResponse, ...] = field(metadata=OMIT_EMPTY)
    scenario: dict[str, Any]
    versions: dict[str, str]
