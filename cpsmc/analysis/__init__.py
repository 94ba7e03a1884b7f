"""Mean-square analysis of the PSMC loop under the two Markov links: the loop linearized
in the boundary layer as a Markov jump linear system, its exact second moments from the
real start (the delay-free trajectory plus the deviation the exact invariance residuals
drive, :mod:`cpsmc.analysis.invariance`), the mean-square stability test on the full
operator and on the states the loop reaches, and the stationary second moment under an
additive disturbance.

May import: :mod:`cpsmc.model`, :mod:`cpsmc.network`, :mod:`cpsmc.qp`,
:mod:`cpsmc.control`, :mod:`cpsmc.codegen`, :mod:`cpsmc.sim` and :mod:`cpsmc.io`
(a peer of :mod:`cpsmc.realloop`: neither imports the other).
"""

from .loop import LoopModel, MeanSquareAnalysis, analyze, linearized_loop
from .mjls import MarkovJumpSystem, reachable_subspaces

__all__ = [
    "MarkovJumpSystem",
    "reachable_subspaces",
    "LoopModel",
    "MeanSquareAnalysis",
    "analyze",
    "linearized_loop",
]
