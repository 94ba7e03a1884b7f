"""How the channel relays treat each datagram: delivery plans from delay traces and
chains (the parametric model lives in :mod:`cpsmc.network.parametric`).

A link's equivalent delay ``tau(k)`` (paper (2)-(7)) says which packet the receiver
holds at step ``k``: the one sent at ``k - tau(k)``. A relay realizes a trace of
``tau`` exactly by delivering packet ``j`` at the first step ``k`` with ``k - tau(k) =
j`` and dropping every packet that is never held (:func:`plan_from_link`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..network.channel import check_lumped_trace, fit_segments

#: The fit of a trace measured from packets (:func:`~cpsmc.network.channel.fit_segments`).
fit_from_packets = fit_segments

__all__ = ["plan_from_link", "plans_from_lumped", "measured_link_trace", "fit_from_packets"]


def plan_from_link(tau: np.ndarray, name: str = "link delays") -> np.ndarray:
    """``target[j]``: the step at which packet ``j`` is delivered, or -1 (dropped).

    Parameters
    ----------
    tau : numpy.ndarray
        A link's equivalent delay per step.
    name : str
        Its name in error messages.
    """
    tau = check_lumped_trace(tau, name)
    target = np.full(tau.size, -1, dtype=np.int64)
    for k, d in enumerate(tau.tolist()):
        j = k - d
        if target[j] < 0:
            target[j] = k
    return target


def plans_from_lumped(delays: np.ndarray, name: str = "delays") -> tuple[np.ndarray, np.ndarray]:
    """Plans of the S-C and C-A relays that make the actuator apply the lumped trace
    ``d`` exactly: the states ``k - d(k)`` reach the controller at once and the others
    are dropped (what ``DelayTrace.from_lumped`` assumes the controller received); the
    sequence the controller sends at step ``j`` carries the newest state, ``j`` itself
    when ``j`` is used, and is delivered at the first step that applies it.

    Parameters
    ----------
    delays : numpy.ndarray
        The lumped applied delay per step.
    name : str
        Its name in error messages.
    """
    d = check_lumped_trace(delays, name)
    stamps = np.arange(d.size) - d
    used = np.zeros(d.size, dtype=bool)
    used[stamps] = True
    sc = np.where(used, np.arange(d.size), -1)
    ca = np.full(d.size, -1, dtype=np.int64)
    for k, j in enumerate(stamps.tolist()):
        if ca[j] < 0:
            ca[j] = k
    return sc, ca


def measured_link_trace(rows: list[dict[str, Any]], link: str, steps: int) -> np.ndarray:
    """A link's equivalent delay as the packets realized it: ``tau(k) = k -`` the newest
    packet the relay delivered by step ``k`` (rows of ``packets.parquet`` as dicts),
    from the first step at which the receiver holds a packet.

    Parameters
    ----------
    rows : list of dict
        The rows of ``packets.parquet``.
    link : {"sc", "ca"}
        The relay.
    steps : int
        The run's length.
    """
    arrival = np.full(steps, np.iinfo(np.int64).max)
    for row in rows:
        if row["node"] == link and row["outcome"] == "delivered" and 0 <= row["seq"] < steps:
            arrival[row["seq"]] = row["seq"] + row["delay_samples"]
    order = np.argsort(arrival, kind="stable")
    newest, best, pointer = np.empty(steps, dtype=np.int64), -1, 0
    for k in range(steps):
        while pointer < steps and arrival[order[pointer]] <= k:
            best = max(best, int(order[pointer]))
            pointer += 1
        newest[k] = best
    return (np.arange(steps) - newest)[int(np.argmax(newest >= 0)) :]
