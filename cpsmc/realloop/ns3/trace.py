"""From packets to the chains' equivalent delays: the rule ``cpsmc network`` documents.

Timing within period ``k`` (times ``t`` in periods after ``k T``): the sensor sends the
state packet stamped ``k`` at 0; the controller reads what has arrived at
``phase_c`` and sends the sequence stamped ``k`` at once; the actuator reads at
``phase_a``. A receiver reads a packet at the first of its reading instants at or after
the packet's arrival, so packet ``j`` of a link whose receiver reads at ``phi`` has the
delay, in periods,

    delta_j = max(0, ceil((recv_j - (j + phi) T) / T)),

computed in integer nanoseconds. The equivalent delay of the link at step ``k`` is the
age of the newest packet the receiver holds:

    tau(k) = min(k - max{j : delta_j <= tau_max, j + delta_j <= k}, k).

A packet that arrives more than ``tau_max`` periods late is a dropout (the chain's
states above ``tau_max`` count consecutive dropouts, paper (2)-(7)); the warm-up's
packets (stamps below 0) count as held, and the clip at ``k`` starts the trace from an
on-time packet, as the chains start in state 0. With these rules every transition of
the trace is one the chain allows.
"""

from __future__ import annotations

import numpy as np

__all__ = ["packet_delays", "equivalent_delays", "choose_tau_max", "longest_run"]


def packet_delays(
    step: np.ndarray, recv_ns: np.ndarray, lost: np.ndarray, period_ns: int, read_ns: int
) -> np.ndarray:
    """Each packet's delay in periods, -1 for a lost one.

    Parameters
    ----------
    step : numpy.ndarray
        The packets' stamps.
    recv_ns : numpy.ndarray
        Their arrival times in ns after step 0's sensor send (any value where lost).
    lost : numpy.ndarray
        Booleans: the packet never arrived.
    period_ns : int
        The period T in ns.
    read_ns : int
        When the receiver reads, in ns after ``k T``.
    """
    step = np.asarray(step, dtype=np.int64)
    recv = np.asarray(recv_ns, dtype=np.int64)
    late = recv - (step * period_ns + read_ns)
    delta = np.maximum(0, -((-late) // period_ns))  # ceil division, in integers
    return np.where(np.asarray(lost, dtype=bool), -1, delta)


def equivalent_delays(step: np.ndarray, delta: np.ndarray, steps: int, tau_max: int) -> np.ndarray:
    """The link's equivalent delay ``tau(0) .. tau(steps - 1)`` (see the module).

    Parameters
    ----------
    step : numpy.ndarray
        The packets' stamps (the warm-up's are negative).
    delta : numpy.ndarray
        Their delays from :func:`packet_delays` (-1: lost).
    steps : int
        Length of the trace.
    tau_max : int
        Packets later than this are dropouts.
    """
    step = np.asarray(step, dtype=np.int64)
    delta = np.asarray(delta, dtype=np.int64)
    usable = (delta >= 0) & (delta <= tau_max)
    ready = np.maximum(step + delta, 0)[usable]  # a warm-up packet held by step 0 counts at 0
    newest = np.full(steps, np.iinfo(np.int64).min)
    inside = ready < steps
    np.maximum.at(newest, ready[inside], step[usable][inside])
    newest = np.maximum.accumulate(newest)
    k = np.arange(steps, dtype=np.int64)
    age = np.where(newest == np.iinfo(np.int64).min, k, k - newest)
    return np.minimum(age, k)


def choose_tau_max(delta: np.ndarray, quantile: float) -> int:
    """The smallest delay that covers ``quantile`` of the arrived packets (0 if none).

    Parameters
    ----------
    delta : numpy.ndarray
        Packet delays in periods (-1: lost).
    quantile : float
        The share of arrivals, in (0, 1].
    """
    arrived = np.sort(np.asarray(delta)[np.asarray(delta) >= 0])
    if arrived.size == 0:
        return 0
    index = int(np.ceil(quantile * arrived.size)) - 1
    return int(arrived[min(max(index, 0), arrived.size - 1)])


def longest_run(trace: np.ndarray, tau_max: int) -> int:
    """The most consecutive dropouts in a trace: ``max(tau) - tau_max``, at least 0.

    Parameters
    ----------
    trace : numpy.ndarray
        Equivalent delays.
    tau_max : int
        The link's tau_max.
    """
    return max(0, int(np.max(trace)) - tau_max) if np.size(trace) else 0
