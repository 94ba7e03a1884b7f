"""The plant and the law: what the controller knows and computes, paper (1), (10)-(23).

Holds the linear plant and its disturbance (1), the nonlinear plant, the sliding
surface (10), the reaching laws and their reference trajectory (11)-(15), the prediction
model ``Phi``, ``Psi`` and the error feedback (16)-(20), the closed-form law (23), and
the setpoints and schedules the law can regulate about (:mod:`cpsmc.model.reference`),
the plant sampled with an input latency within the period (:mod:`cpsmc.model.latency`), and
a plant driven through a first-order actuator (:mod:`cpsmc.model.actuator_lag`).

May import: the private helpers (``cpsmc._validation``) and ``cpsmc.errors`` only. It is
the bottom layer beside :mod:`cpsmc.network`.
"""

from __future__ import annotations

from .baselines import BASELINES, BaselineLaw, networked_predictive_law, packetized_predictive_law
from .law import PSMCLaw
from .nonlinear import NonlinearPlant
from .plant import Disturbance, Plant
from .prediction import ErrorFeedback, PredictionModel, weight_matrix
from .reaching import (
    ChatteringFreeReachingLaw,
    ClassicReachingLaw,
    ReachingLaw,
    make_reaching_law,
    reaching_step_bound,
)
from .reference import Reference, integral_augmentation
from .sliding import SlidingSurface, design_surface, sliding_dynamics

__all__ = [
    "BASELINES",
    "BaselineLaw",
    "ChatteringFreeReachingLaw",
    "ClassicReachingLaw",
    "Disturbance",
    "ErrorFeedback",
    "NonlinearPlant",
    "PSMCLaw",
    "Plant",
    "PredictionModel",
    "ReachingLaw",
    "Reference",
    "SlidingSurface",
    "design_surface",
    "integral_augmentation",
    "make_reaching_law",
    "networked_predictive_law",
    "packetized_predictive_law",
    "reaching_step_bound",
    "sliding_dynamics",
    "weight_matrix",
]
