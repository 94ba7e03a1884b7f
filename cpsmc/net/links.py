"""How the channel relays treat each datagram: delivery plans from delay traces and
chains, and the parametric model (delay with jitter, Gilbert-Elliott burst loss).

A link's equivalent delay ``tau(k)`` (paper (2)-(7)) says which packet the receiver
holds at step ``k``: the one sent at ``k - tau(k)``. A relay realizes a trace of
``tau`` exactly by delivering packet ``j`` at the first step ``k`` with ``k - tau(k) =
j`` and dropping every packet that is never held (:func:`plan_from_link`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..channel import ChainEstimate, DelayChain, allowed_transitions, check_lumped_trace, fit_delay_chain
from ..errors import ProblemError

__all__ = ["plan_from_link", "plans_from_lumped", "ParametricLink", "GilbertElliott", "measured_link_trace",
           "fit_from_packets"]


def plan_from_link(tau: np.ndarray, name: str = "link delays") -> np.ndarray:
    """``target[j]``: the step at which packet ``j`` is delivered, or -1 (dropped)."""
    tau = check_lumped_trace(tau, name)
    target = np.full(tau.size, -1, dtype=np.int64)
    for k, d in enumerate(tau.tolist()):
        j = k - d
        if target[j] < 0:
            target[j] = k
    return target


def plans_from_lumped(delays: np.ndarray, name: str = "--delays") -> tuple[np.ndarray, np.ndarray]:
    """Plans of the S-C and C-A relays that make the actuator apply the lumped trace
    ``d`` exactly: the states ``k - d(k)`` reach the controller at once and the others
    are dropped (what ``DelayTrace.from_lumped`` assumes the controller received); the
    sequence the controller sends at step ``j`` carries the newest state, ``j`` itself
    when ``j`` is used, and is delivered at the first step that applies it."""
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


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst loss: Good -> Bad with ``p_gb``, Bad -> Good with ``p_bg`` per
    packet; a packet is lost with ``loss_good`` or ``loss_bad`` in each state. With
    ``loss_good = 0`` and ``loss_bad = 1`` a loss run has a geometric length of mean
    ``1 / p_bg``."""

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 <= value <= 1.0:
                raise ProblemError(f"{name} = {value!r} but must be a probability in [0, 1]")
        if self.p_bg == 0.0 and self.p_gb > 0.0:
            raise ProblemError("p_bg = 0 makes the Bad state absorbing: every packet after the first burst is lost")


@dataclass(frozen=True)
class ParametricLink:
    """A link of the parametric model: delay ``delay + U(-jitter, jitter)`` seconds
    (clipped at 0), and Gilbert-Elliott loss."""

    delay: float
    jitter: float
    loss: GilbertElliott

    def __post_init__(self) -> None:
        for name in ("delay", "jitter"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 <= value < float("inf"):
                raise ProblemError(f"{name} = {value!r} seconds but must be a finite number >= 0")

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> ParametricLink:
        allowed = {"delay", "jitter", "p_gb", "p_bg", "loss_good", "loss_bad"}
        extra = sorted(set(data) - allowed)
        if extra:
            raise ProblemError(f"{where}: unknown key {extra[0]!r}; allowed: {', '.join(sorted(allowed))}")
        try:
            return cls(float(data.get("delay", 0.0)), float(data.get("jitter", 0.0)),
                       GilbertElliott(float(data.get("p_gb", 0.0)), float(data.get("p_bg", 1.0)),
                                      float(data.get("loss_good", 0.0)), float(data.get("loss_bad", 1.0))))
        except (ProblemError, TypeError, ValueError) as exc:
            raise ProblemError(f"{where}: {exc}") from None

    def as_dict(self) -> dict[str, float]:
        return {"delay": self.delay, "jitter": self.jitter, "p_gb": self.loss.p_gb, "p_bg": self.loss.p_bg,
                "loss_good": self.loss.loss_good, "loss_bad": self.loss.loss_bad}


class ParametricSampler:
    """The per-packet draws of a :class:`ParametricLink` (state of the loss chain kept)."""

    def __init__(self, link: ParametricLink, rng: np.random.Generator) -> None:
        self.link, self.rng, self.bad = link, rng, False

    def draw(self) -> float | None:
        """Seconds of delay for the next packet, or None when it is lost."""
        loss = self.link.loss
        lost = self.rng.random() < (loss.loss_bad if self.bad else loss.loss_good)
        self.bad = self.rng.random() < ((1.0 - loss.p_bg) if self.bad else loss.p_gb)
        if lost:
            return None
        return max(0.0, self.link.delay + self.link.jitter * (2.0 * self.rng.random() - 1.0))


def measured_link_trace(rows: list[dict[str, Any]], link: str, steps: int) -> np.ndarray:
    """A link's equivalent delay as the packets realized it: ``tau(k) = k -`` the newest
    packet the relay delivered by step ``k`` (rows of ``packets.parquet`` as dicts),
    from the first step at which the receiver holds a packet."""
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
    return (np.arange(steps) - newest)[int(np.argmax(newest >= 0)):]


def fit_from_packets(trace: np.ndarray, tau_max: int, rho_max: int) -> tuple[ChainEstimate, int]:
    """:func:`~cpsmc.channel.fit_delay_chain` on a measured trace, and the number of
    transitions the model forbids that the trace holds.

    A real network can do what the chain cannot, e.g. a relay late by a whole period
    shows a delay beyond ``tau_max``: such transitions (and values past the bound) are
    not counted; the fit sums the counts of the segments between them.
    """
    mask = allowed_transitions(tau_max, rho_max)
    bound = tau_max + rho_max
    values = np.asarray(trace, dtype=np.int64)
    inside = values <= bound
    ok = inside[:-1] & inside[1:]
    ok[ok] = mask[values[:-1][ok], values[1:][ok]]
    forbidden = int(np.sum(~ok))
    counts = np.zeros(mask.shape)
    start = 0
    for cut in [*np.flatnonzero(~ok), values.size - 1]:
        segment = values[start:cut + 1]
        if segment.size >= 2 and np.all(segment <= bound):
            counts += fit_delay_chain(segment, tau_max, rho_max).counts
        start = cut + 1
    totals = counts.sum(axis=1, keepdims=True)
    P = np.where(totals > 0, counts / np.where(totals > 0, totals, 1.0), mask / mask.sum(axis=1, keepdims=True))
    chain = DelayChain(tau_max, rho_max, P, name="fit from packets")
    with np.errstate(invalid="ignore", divide="ignore"):
        stderr = np.sqrt(P * (1 - P) / totals)
    stderr[totals[:, 0] == 0] = np.nan
    unvisited = tuple(int(i) for i in np.flatnonzero(totals[:, 0] == 0))
    return ChainEstimate(counts=counts, P=chain.P, standard_error=stderr, unvisited=unvisited, chain=chain), forbidden
