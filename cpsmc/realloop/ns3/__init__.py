"""The loop's traffic through ns-3: a network simulated packet by packet, its per-packet
trace, the links' equivalent delays and the chains fitted to them (``cpsmc network``).

May import what :mod:`cpsmc.realloop` may import (this is part of that layer).
"""

from __future__ import annotations

from .build import build_program, find_ns3
from .run import COLUMNS, LINKS, NetworkRun, estimate_seconds, simulate_network, write_network
from .spec import KEYS, KINDS, TOP_KEYS, NetSpec, load_netspec, parse_netspec
from .trace import choose_tau_max, equivalent_delays, longest_run, packet_delays

__all__ = [
    "COLUMNS",
    "KEYS",
    "KINDS",
    "LINKS",
    "TOP_KEYS",
    "NetSpec",
    "NetworkRun",
    "build_program",
    "choose_tau_max",
    "equivalent_delays",
    "estimate_seconds",
    "find_ns3",
    "load_netspec",
    "longest_run",
    "packet_delays",
    "parse_netspec",
    "simulate_network",
    "write_network",
]
