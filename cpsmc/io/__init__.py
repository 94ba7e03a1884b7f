"""Files in and out: the scenario schema and parser (TOML in, TOML out), result files and
the run-folder protocol, and the figures.

May import: :mod:`cpsmc.model`, :mod:`cpsmc.network`, :mod:`cpsmc.qp`,
:mod:`cpsmc.control`, :mod:`cpsmc.codegen` and :mod:`cpsmc.sim` (a scenario builds
controllers and runs them).
"""

from __future__ import annotations

from .run_folder import RunFolder
from .scenario import Scenario, load_scenario, paper_scenario_path, parse_scenario

__all__ = ["RunFolder", "Scenario", "load_scenario", "paper_scenario_path", "parse_scenario"]
