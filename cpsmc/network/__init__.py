"""The two links of the loop: Markov equivalent-delay chains, paper (2)-(7).

Holds the delay chains, their sampling and their fit from a trace, delay traces and the
composition of the two links into the delay the actuator applies, the parametric links
(delay with jitter, Gilbert-Elliott burst loss) and the constructors of channel
matrices that studies sweep (:func:`lossy_link`, :func:`scale_dropouts`).

May import: the private helpers and ``cpsmc.errors`` only (the bottom layer beside
:mod:`cpsmc.model`).
"""

from __future__ import annotations

from .channel import (
    ChainEstimate,
    DelayChain,
    DelayTrace,
    Network,
    allowed_transitions,
    check_lumped_trace,
    compose_delays,
    count_free_entries,
    fit_delay_chain,
    joint_boxes,
    logic_zoh,
)
from .constructors import lossy_link, scale_dropouts
from .parametric import GilbertElliott, ParametricLink

__all__ = [
    "ChainEstimate",
    "DelayChain",
    "DelayTrace",
    "GilbertElliott",
    "Network",
    "ParametricLink",
    "allowed_transitions",
    "check_lumped_trace",
    "compose_delays",
    "count_free_entries",
    "fit_delay_chain",
    "joint_boxes",
    "logic_zoh",
    "lossy_link",
    "scale_dropouts",
]
