"""Mean-square analysis of the PSMC loop under the two Markov links (work in progress:
the linearized loop as a Markov jump linear system, its exact second moments and its
mean-square stability test)."""

from .loop import LoopModel, MeanSquareAnalysis, analyze, linearized_loop
from .mjls import MarkovJumpSystem

__all__ = ["MarkovJumpSystem", "LoopModel", "MeanSquareAnalysis", "analyze", "linearized_loop"]
