"""The real networked loop: sensor, controller and actuator as processes exchanging UDP
datagrams on the loopback interface, through one channel relay per link
(docs/real-loop.md)."""

from .links import GilbertElliott, ParametricLink, plan_from_link, plans_from_lumped
from .loop import NODES, Faults, LoopError, LoopInterrupted, run_loop
from .packet import REASONS, Packet, decode, encode

__all__ = ["run_loop", "Faults", "LoopError", "LoopInterrupted", "NODES", "Packet", "encode", "decode", "REASONS",
           "ParametricLink", "GilbertElliott", "plan_from_link", "plans_from_lumped"]
