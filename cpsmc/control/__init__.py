"""The controller and the actuator side: the law with its compensation strategy, and the
logic ZOH with the delay compensator, paper (24)-(27).

May import: :mod:`cpsmc.model` and :mod:`cpsmc.qp` (a controller holds the QP's limits
and solver configuration).
"""

from __future__ import annotations

from .compensator import Compensator, Selection
from .controller import COMPENSATIONS, PAPER_CONTROLLERS, Compensation, Controller, paper_controllers

__all__ = [
    "COMPENSATIONS",
    "Compensation",
    "Compensator",
    "Controller",
    "PAPER_CONTROLLERS",
    "Selection",
    "paper_controllers",
]
