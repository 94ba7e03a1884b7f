"""The linearized loop with error feedback under mismatch or a disturbance.

With a plant that differs from the model, or a disturbance, the prediction errors of
(18)-(20) are not zero: row ``p`` of ``E`` at stamp ``j`` is ``sum_{i<p} C A^i delta(j -
i)`` with the model's one-step residual ``delta(t) = x(t) - A x(t-1) - B u(t-1)``
(:class:`~cpsmc.model.prediction.ErrorFeedback`), and the controller keeps only the rows
whose packets it has: ``rows = min(N, r - 1)`` with ``r`` the run of consecutive state
packets it received ending at ``j``. Inside the boundary layer the law then sends

    U(j) = -K Phi x(j) - K H E(j),

linear in the states and inputs back to ``j - N``. The loop is a Markov jump linear
system on ``xi(k) = [z(k); z(k-1); ..; z(k-L)]``, ``z(t) = [x(t); u(t-1)]``, ``L = D +
N`` (``D`` the largest applied delay), a delay line of ``n + m`` per step. Its mode
carries what the input needs: the links' states, the applied delay ``a``, the rows ``q``
of the applied sequence, and, for the "timestamp" composition, the S-C states and
received runs back to ``k - tau_ca(k)`` (the sequence held at ``k`` was sent then, from
the newest state the controller held). Only the "timestamp" composition is covered: with
"sum" the applied stamp need not be a state the controller received, and its rows would
depend on the whole reception pattern.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..control.compensator import Compensator
from ..control.controller import Controller
from ..errors import ProblemError
from ..model.plant import Plant
from ..network.channel import Network
from .mjls import MarkovJumpSystem

__all__ = ["FeedbackLoop", "feedback_loop"]


@dataclass(frozen=True, eq=False)
class FeedbackLoop:
    """The loop with error feedback as a jump system.

    Attributes
    ----------
    system : MarkovJumpSystem
        On ``xi = [z(k); ..; z(k-L)]``, ``z = [x; u(k-1)]``.
    modes : tuple of tuple
        ``(tau_ca, tau_sc, a, q, ..)`` per mode, the start ``(0, 0, 0, 0, ..)`` first.
    inputs : numpy.ndarray
        ``(S, m, d)``: ``u(k) = inputs[i] xi(k)`` in mode ``i``.
    n_states : int
        ``n``.
    lags : int
        ``L``.
    """

    system: MarkovJumpSystem
    modes: tuple[tuple[int, ...], ...]
    inputs: np.ndarray
    n_states: int
    lags: int


def _modes(network: Network, N: int) -> tuple[list[tuple[int, ...]], list[tuple[int, int, float]]]:
    """Reachable modes ``(ca, sc, a, q, sc(k-1)..sc(k-ca), r(k)..r(k-ca))`` and transitions."""
    Pi, Delta = network.ca.P, network.sc.P
    start: tuple[int, ...] = (0, 0, 0, 0, 1)  # r(0) = 1: packet 0 is held, no run before it
    modes: list[tuple[int, ...]] = [start]
    index: dict[tuple[int, ...], int] = {start: 0}
    transitions: list[tuple[int, int, float]] = []
    queue = deque([start])
    while queue:
        mode = queue.popleft()
        ca, sc, a = mode[:3]
        past_sc = (sc, *mode[4 : 4 + ca])  # sc(k), sc(k-1), .., sc(k - ca)
        past_r = mode[4 + ca :]  # r(k), .., r(k - ca)
        for ca_next in map(int, np.flatnonzero(Pi[ca])):
            for sc_next in map(int, np.flatnonzero(Delta[sc])):
                # the run of received stamps ending at the newest one n = k - tau_sc
                if sc_next == sc + 1:
                    r_next = past_r[0]  # nothing new
                elif sc_next == sc:
                    r_next = min(past_r[0] + 1, N + 1)  # the next stamp
                else:
                    r_next = 1  # a jump past lost stamps
                sc_all = (sc_next, *past_sc)[: ca_next + 1]
                r_all = (r_next, *past_r)[: ca_next + 1]
                lumped = ca_next + sc_all[ca_next]
                if lumped <= a + 1:  # the newest sequence: sent at k+1 - ca_next
                    a_next, q_next = lumped, min(N, r_all[ca_next] - 1)
                else:  # nothing newer: the held sequence ages
                    a_next, q_next = a + 1, mode[3]
                nxt: tuple[int, ...] = (ca_next, sc_next, a_next, q_next, *sc_all[1:], *r_all)
                if nxt not in index:
                    index[nxt] = len(modes)
                    modes.append(nxt)
                    queue.append(nxt)
                transitions.append((index[mode], index[nxt], float(Pi[ca, ca_next] * Delta[sc, sc_next])))
    return modes, transitions


def feedback_loop(
    controller: Controller, network: Network, plant: Plant | None = None, phase: str = "layer"
) -> FeedbackLoop:
    """The jump system of the loop with error feedback (see the module docstring).

    Parameters
    ----------
    controller : Controller
        The closed-form controller with ``H != 0``.
    network : Network
        The two links, composed by ``"timestamp"``.
    plant : Plant, optional
        The simulated plant (the model by default).
    phase : {"layer", "reaching"}
        The gain on ``x(j)``: ``K Phi`` inside the boundary layer, ``K (Phi - Lambda C)``
        outside it (:func:`~cpsmc.analysis.loop.linearized_loop`).

    Raises
    ------
    ProblemError
        For the "sum" composition.
    """
    if network.compose != "timestamp":
        raise ProblemError(
            'error feedback under mismatch or a disturbance is analyzed for compose = "timestamp" only: '
            'with "sum" the applied stamp need not be a state the controller received, and E(k) '
            'would depend on the whole reception pattern; set compose = "timestamp" or H = 0'
        )
    law = controller.law
    model = law.prediction
    plant = model.plant if plant is None else plant
    n, m, N = model.plant.n_states, model.m, model.N
    A, B, C = model.plant.A, model.plant.B, model.C
    gain = law.state_gain if phase == "layer" else law.reaching_gain(1.0 - law.reaching.q * model.plant.T)
    KH = law.gain @ law.H  # (mM, mN): U = -K Phi x - K H E
    modes, transitions = _modes(network, N)
    D = max(mode[2] for mode in modes)
    L = D + N
    z = n + m
    d = z * (L + 1)
    S = len(modes)
    P = np.zeros((S, S))
    for i, j, p in transitions:
        P[i, j] += p
    CA = [C]
    for _ in range(N):
        CA.append(CA[-1] @ A)
    compensator = Compensator(model.M, m, controller.compensation)
    F, inputs = [], np.zeros((S, m, d))

    def x_block(lag: int) -> slice:
        return slice(lag * z, lag * z + n)

    def u_block(lag: int) -> slice:  # u(k - 1 - lag) is the input part of z(k - lag)
        return slice(lag * z + n, (lag + 1) * z)

    for i, mode in enumerate(modes):
        a, q = mode[2], mode[3]
        e = compensator.entry(a)
        row = np.zeros((m, d))
        row[:, x_block(a)] -= gain[e * m : (e + 1) * m]
        KHe = KH[e * m : (e + 1) * m]
        for lag in range(q):  # delta(k - a - lag), weighted by the rows p > lag it enters
            weight = sum(KHe[:, p * m : (p + 1) * m] for p in range(lag, q))
            row[:, x_block(a + lag)] -= weight @ CA[lag]
            row[:, x_block(a + lag + 1)] += weight @ CA[lag + 1]
            row[:, u_block(a + lag)] += weight @ CA[lag] @ B
        inputs[i] = row
        block = np.zeros((d, d))
        block[:n] = plant.B @ row
        block[:n, :n] += plant.A
        block[n:z] = row  # u(k) becomes the input part of z(k+1)
        block[z:, :-z] = np.eye(d - z)  # the delay line
        F.append(block)
    return FeedbackLoop(MarkovJumpSystem(F, P, shift=z), tuple(modes), inputs, n, L)
