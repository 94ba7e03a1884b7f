"""cpsmc: predictive sliding-mode control of networked control systems.

Implements Zhang, Xie, Ren, Zhang, "A New Predictive Sliding Mode Control Approach for
Networked Control Systems With Time Delay and Packet Dropout", IEEE Access 7 (2019)
134280: one Markov chain per link for delay and dropout together (2)-(7), the
chattering-free vector reaching law (12)-(15), the closed-form PSMC law (23) that sends
a whole predicted input sequence, and the logic-ZOH compensator (24)-(27).

The names below are the public API. They are imported when first used (SPEC 1 lazy
loading, with ``lazy_loader``): ``import cpsmc`` and the command line's ``--help`` load
neither numpy nor scipy, and a name costs only the modules it needs. matplotlib
(figures), pyarrow (campaign and packet tables) and tqdm (progress bars) are required
but imported only by the functions that need them, as are the optional packages
(python-control, the QP solvers, CasADi, Dask). Set ``EAGER_IMPORT=1`` to import
everything at once (the tests do, to check every name resolves). The subpackages are layered (docs/architecture.md): :mod:`cpsmc.model` and
:mod:`cpsmc.network` at the bottom, then :mod:`cpsmc.qp`, :mod:`cpsmc.control`,
:mod:`cpsmc.codegen`, :mod:`cpsmc.sim`, :mod:`cpsmc.io`, :mod:`cpsmc.realloop` and
:mod:`cpsmc.analysis`, :mod:`cpsmc.studies` and :mod:`cpsmc.cli` at the top.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import lazy_loader as _lazy

from .errors import (
    BackendNotFound,
    ChannelError,
    CPSMCError,
    CPSMCWarning,
    ProblemError,
    ScenarioError,
    TraceError,
)

if TYPE_CHECKING:  # what the lazy names are, for type checkers and readers
    from ._version import __version__ as __version__
    from .control import PAPER_CONTROLLERS, Compensator, Controller, Selection, paper_controllers
    from .io import Scenario, load_scenario, paper_scenario_path, parse_scenario
    from .model import (
        ChatteringFreeReachingLaw,
        ClassicReachingLaw,
        Disturbance,
        NonlinearPlant,
        Plant,
        PredictionModel,
        PSMCLaw,
        ReachingLaw,
        Reference,
        SlidingSurface,
        design_surface,
        integral_augmentation,
        make_reaching_law,
        reaching_step_bound,
        sliding_dynamics,
        weight_matrix,
    )
    from .network import (
        ChainEstimate,
        DelayChain,
        DelayTrace,
        Network,
        allowed_transitions,
        compose_delays,
        count_free_entries,
        fit_delay_chain,
        logic_zoh,
    )
    from .qp import (
        ConstrainedLaw,
        ConstraintSet,
        InputConstraints,
        LinearConstraint,
        OutputBox,
        QPResult,
        SolverConfig,
        StateBox,
        Status,
    )
    from .sim import (
        BatchResult,
        LoopOptions,
        Metrics,
        SimulationResult,
        StepResponse,
        simulate,
        simulate_batch,
    )

#: Subpackage -> the names imported from it on first use.
_LAZY = {
    "_version": ["__version__"],
    "control": ["PAPER_CONTROLLERS", "Compensator", "Controller", "Selection", "paper_controllers"],
    "io": ["Scenario", "load_scenario", "paper_scenario_path", "parse_scenario"],
    "model": [
        "ChatteringFreeReachingLaw",
        "ClassicReachingLaw",
        "Disturbance",
        "NonlinearPlant",
        "Plant",
        "PredictionModel",
        "PSMCLaw",
        "ReachingLaw",
        "Reference",
        "SlidingSurface",
        "design_surface",
        "integral_augmentation",
        "make_reaching_law",
        "reaching_step_bound",
        "sliding_dynamics",
        "weight_matrix",
    ],
    "network": [
        "ChainEstimate",
        "DelayChain",
        "DelayTrace",
        "Network",
        "allowed_transitions",
        "compose_delays",
        "count_free_entries",
        "fit_delay_chain",
        "logic_zoh",
    ],
    "qp": [
        "ConstrainedLaw",
        "ConstraintSet",
        "InputConstraints",
        "LinearConstraint",
        "OutputBox",
        "QPResult",
        "SolverConfig",
        "StateBox",
        "Status",
    ],
    "sim": [
        "BatchResult",
        "LoopOptions",
        "Metrics",
        "SimulationResult",
        "StepResponse",
        "simulate",
        "simulate_batch",
    ],
}
__getattr__, _lazy_dir, _ = _lazy.attach(__name__, submod_attrs=_LAZY)


def __dir__() -> list[str]:
    """The lazy names and the ones imported already (the errors)."""
    return sorted(set(globals()) | set(_lazy_dir()))


__all__ = [
    "BackendNotFound",
    "BatchResult",
    "CPSMCError",
    "CPSMCWarning",
    "ChainEstimate",
    "ChannelError",
    "ConstraintSet",
    "LinearConstraint",
    "NonlinearPlant",
    "OutputBox",
    "StateBox",
    "ChatteringFreeReachingLaw",
    "ClassicReachingLaw",
    "Compensator",
    "ConstrainedLaw",
    "Controller",
    "DelayChain",
    "DelayTrace",
    "Disturbance",
    "InputConstraints",
    "LoopOptions",
    "Metrics",
    "Network",
    "PAPER_CONTROLLERS",
    "PSMCLaw",
    "Plant",
    "PredictionModel",
    "ProblemError",
    "QPResult",
    "ReachingLaw",
    "Reference",
    "Scenario",
    "ScenarioError",
    "Selection",
    "SimulationResult",
    "SlidingSurface",
    "SolverConfig",
    "Status",
    "StepResponse",
    "TraceError",
    "allowed_transitions",
    "compose_delays",
    "count_free_entries",
    "design_surface",
    "fit_delay_chain",
    "integral_augmentation",
    "load_scenario",
    "logic_zoh",
    "make_reaching_law",
    "paper_controllers",
    "paper_scenario_path",
    "parse_scenario",
    "reaching_step_bound",
    "simulate",
    "simulate_batch",
    "sliding_dynamics",
    "weight_matrix",
]
