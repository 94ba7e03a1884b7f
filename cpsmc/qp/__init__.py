"""The PSMC cost as a QP: limits and constraint rows, the sequence QP, solver statuses and
results, the constrained law with its solver configuration, the backends and their
registry, and the probe of what is installed.

=====================  ======================================================
module                 holds
=====================  ======================================================
``problem``            :class:`InputConstraints`, :class:`SequenceQP`, :class:`Status`, :class:`QPResult`
``constraints``        state, output and linear bounds on the predictions (:class:`ConstraintSet`)
``constrained``        :class:`ConstrainedLaw` (one QP per step) and :class:`SolverConfig`
``backends``           one module per solver family and the registry of backends
``probe``              which backends are installed and how accurate each is
=====================  ======================================================

May import: :mod:`cpsmc.model` (the QP is built from the law's prediction model).
"""

from __future__ import annotations

from .backends import (
    BackendRecord,
    make_backend,
    register_backend,
    registered_backends,
    unregister_backend,
)
from .constrained import ConstrainedLaw, SolverConfig
from .constraints import (
    BoundViolation,
    ConstraintSet,
    LinearConstraint,
    OutputBox,
    PredictionConstraint,
    StateBox,
    bound_violations,
)
from .problem import InputConstraints, QPResult, RowBlock, SequenceQP, Status

__all__ = [
    "BackendRecord",
    "BoundViolation",
    "ConstrainedLaw",
    "ConstraintSet",
    "InputConstraints",
    "LinearConstraint",
    "OutputBox",
    "PredictionConstraint",
    "QPResult",
    "RowBlock",
    "SequenceQP",
    "SolverConfig",
    "StateBox",
    "Status",
    "bound_violations",
    "make_backend",
    "register_backend",
    "registered_backends",
    "unregister_backend",
]
