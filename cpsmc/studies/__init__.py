"""Studies built on the library: Monte Carlo campaigns (spec, executors, data, report),
the paper's reproduction, the worked examples, the solver benchmark with its peers, and
the shipped study specs.

May import: every layer below it (:mod:`cpsmc.model` up to :mod:`cpsmc.io`,
:mod:`cpsmc.realloop` and :mod:`cpsmc.analysis`); only :mod:`cpsmc.cli` imports it.
"""

from __future__ import annotations

from .specs import PROGRAM_STUDIES, STUDIES, study_path

__all__ = ["PROGRAM_STUDIES", "STUDIES", "study_path"]
