"""The real networked loop: sensor, controller and actuator as processes exchanging UDP
datagrams on the loopback interface, through one channel relay per link
(docs/real-loop.md).

May import: :mod:`cpsmc.model`, :mod:`cpsmc.network`, :mod:`cpsmc.qp`,
:mod:`cpsmc.control`, :mod:`cpsmc.sim` and :mod:`cpsmc.io` (the nodes run the same
controller, compensator and plant update as :func:`~cpsmc.sim.simulate`).
"""

from ..network.parametric import GilbertElliott, ParametricLink
from .links import plan_from_link, plans_from_lumped
from .loop import NODES, Faults, LoopError, LoopInterrupted, LoopSettings, run_loop
from .packet import REASONS, Link, Packet, Reason, decode, encode

__all__ = [
    "run_loop",
    "LoopSettings",
    "Faults",
    "LoopError",
    "LoopInterrupted",
    "NODES",
    "Packet",
    "Link",
    "Reason",
    "encode",
    "decode",
    "REASONS",
    "ParametricLink",
    "GilbertElliott",
    "plan_from_link",
    "plans_from_lumped",
]
