"""Files in and out: the scenario schema and parser (TOML in, TOML out), result files and
the run-folder protocol, and the figures.

May import: :mod:`cpsmc.model`, :mod:`cpsmc.network`, :mod:`cpsmc.qp`,
:mod:`cpsmc.control`, :mod:`cpsmc.codegen` and :mod:`cpsmc.sim` (a scenario builds
controllers and runs them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import lazy_loader as _lazy

if TYPE_CHECKING:
    from .run_folder import RunFolder
    from .scenario import Scenario, load_scenario, paper_scenario_path, parse_scenario

# imported on first use: the command line reads cpsmc.io.formats and the starters alone
__getattr__, __dir__, _ = _lazy.attach(
    __name__,
    submod_attrs={
        "run_folder": ["RunFolder"],
        "scenario": ["Scenario", "load_scenario", "paper_scenario_path", "parse_scenario"],
    },
)

__all__ = ["RunFolder", "Scenario", "load_scenario", "paper_scenario_path", "parse_scenario"]
