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
from .budget import mode_budget, too_many_modes
from .lumping import kept_modes
from .mjls import DelayLine, MarkovJumpSystem, stationary_distribution
from .prefix import PrefixOperator

__all__ = ["FeedbackLoop", "feedback_loop"]


@dataclass(frozen=True, eq=False)
class FeedbackLoop:
    """The loop with error feedback as a jump system.

    Attributes
    ----------
    system : MarkovJumpSystem
        On ``xi = [z(k); ..; z(k-L)]``, ``z = [x; u(k-1)]``, one mode per class of the
        exact lumping of the reachable modes (:func:`~cpsmc.analysis.mjls.lump`).
    modes : tuple of tuple
        For each of the system's modes a reachable mode ``(tau_ca, tau_sc, a, q, ..)`` of
        its class (the first; the start ``(0, 0, 0, 0, ..)`` is mode 0).
    inputs : numpy.ndarray
        ``(S, m, d)``: ``u(k) = inputs[i] xi(k)`` in mode ``i``.
    n_states : int
        ``n``.
    lags : int
        ``L``.
    reachable_modes : int
        The reachable modes before lumping.
    """

    system: MarkovJumpSystem
    modes: tuple[tuple[int, ...], ...]
    inputs: np.ndarray
    n_states: int
    lags: int
    reachable_modes: int = 0

    @property
    def prefix(self) -> PrefixOperator:
        """The operator on each mode's relevant prefix (:mod:`cpsmc.analysis.prefix`)."""
        prefix = self.system.prefix_operator()
        assert prefix is not None  # a delay line without bases
        return prefix

    def memory_bytes(self, method: str) -> float:
        """What the analysis holds at once: the moments, their image and a step's stacked
        images, or the spectral radius's vectors (``method``), whichever is larger, beside
        the mode matrices and the input rows.

        Parameters
        ----------
        method : {"dense", "arnoldi", "power"}
            The spectral radius's method.
        """
        prefix = self.prefix
        moments = 3 * 8.0 * prefix.size + prefix.step_bytes
        return max(moments, self.system.radius_memory(method)) + 3 * self.inputs.nbytes

    def moments(
        self, x0: np.ndarray, steps: int, weights: tuple[np.ndarray, np.ndarray], W: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``E|x(k)|^2`` for ``k = 0..steps`` from ``xi(0) = [x0; 0; ..]`` in the start mode,
        and the expected stage cost ``E[x' Q_x x + u' R_u u]`` for ``k = 0..steps - 1``: the
        exact recursion on the prefixes, with ``W`` (the disturbance's covariance) added to
        ``x(k+1)`` in every mode.

        Parameters
        ----------
        x0 : numpy.ndarray
            ``(n,)`` the start.
        steps : int
            Steps.
        weights : (numpy.ndarray, numpy.ndarray)
            ``(Q_x, R_u)``.
        W : numpy.ndarray, optional
            ``(n, n)`` covariance of an additive white disturbance.
        """
        prefix, system, n = self.prefix, self.system, self.n_states
        Q_x, R_u = weights
        xi0 = np.zeros(system.dimension)
        xi0[:n] = x0
        X = prefix.point(0, np.outer(xi0, xi0))
        spare = np.empty_like(X)
        p = np.zeros(system.modes)
        p[0] = 1.0
        second, stage = np.empty(steps + 1), np.empty(steps)
        for k in range(steps + 1):
            total = prefix.total(X, n)
            second[k] = float(np.trace(total))
            if k == steps:
                break
            stage[k] = float(np.sum(Q_x * total)) + (
                prefix.quadratic(X, self.inputs, R_u) if np.any(R_u) else 0.0
            )
            p = system.propagate(p)
            X, spare = prefix.step(X, spare), X
            if W is not None:
                prefix.add_leading(X, p, W)
        return second, stage

    def stationary(
        self,
        W: np.ndarray,
        weights: tuple[np.ndarray, np.ndarray],
        tol: float = 1e-13,
        max_steps: int = 1_000_000,
    ) -> tuple[np.ndarray, float]:
        """The stationary covariance of ``x`` under an additive white disturbance of
        covariance ``W`` and the expected stage cost per step then: the fixed point of
        ``X <- L(X) + pi W`` from 0 on the prefixes (it converges at the spectral radius).

        Parameters
        ----------
        W : numpy.ndarray
            ``(n, n)`` the disturbance's covariance.
        weights : (numpy.ndarray, numpy.ndarray)
            ``(Q_x, R_u)``.
        tol : float
            Stop when a step changes the moments by less than ``tol`` of their size.
        max_steps : int
            Give up after this many steps.
        """
        prefix, n = self.prefix, self.n_states
        Q_x, R_u = weights
        distribution = stationary_distribution(self.system)
        X = np.zeros(prefix.size)
        prefix.add_leading(X, distribution, W)
        for _ in range(max_steps):
            nxt = prefix.step(X)
            prefix.add_leading(nxt, distribution, W)
            change = float(np.max(np.abs(nxt - X)))
            X = nxt
            if change <= tol * float(np.max(np.abs(X))):
                covariance = prefix.total(X, n)
                return covariance, float(np.sum(Q_x * covariance)) + prefix.quadratic(X, self.inputs, R_u)
        raise ProblemError(f"the stationary second moment did not converge in {max_steps} steps")


def _modes(
    network: Network, N: int, max_modes: int | None = None, per_step: int = 1
) -> tuple[list[tuple[int, ...]], list[tuple[int, int, float]]]:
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
                    if max_modes is not None and len(modes) >= max_modes:
                        raise too_many_modes(max_modes, network, per_step)
                    index[nxt] = len(modes)
                    modes.append(nxt)
                    queue.append(nxt)
                transitions.append((index[mode], index[nxt], float(Pi[ca, ca_next] * Delta[sc, sc_next])))
    return modes, transitions


def feedback_loop(
    controller: Controller,
    network: Network,
    plant: Plant | None = None,
    phase: str = "layer",
    *,
    lumped: bool = True,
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
    lumped : bool
        Merge the exactly lumpable modes (the default), or keep every reachable mode.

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
    modes, transitions = _modes(network, N, mode_budget(network, n + m), n + m)
    D = max(mode[2] for mode in modes)
    L = D + N
    z = n + m
    d = z * (L + 1)
    kept, P = kept_modes(modes, transitions, [mode[2:4] for mode in modes], lumped)  # F depends on (a, q)
    S = len(kept)
    CA = [C]
    for _ in range(N):
        CA.append(CA[-1] @ A)
    compensator = Compensator(model.M, m, controller.compensation)
    inputs = np.zeros((S, m, d))
    top = np.zeros((S, z, d))

    def x_block(lag: int) -> slice:
        return slice(lag * z, lag * z + n)

    def u_block(lag: int) -> slice:  # u(k - 1 - lag) is the input part of z(k - lag)
        return slice(lag * z + n, (lag + 1) * z)

    for i, mode in enumerate(kept):
        a, q = mode[2], mode[3]
        e = compensator.entry(a)
        row = inputs[i]
        row[:, x_block(a)] -= gain[e * m : (e + 1) * m]
        KHe = KH[e * m : (e + 1) * m]
        for lag in range(q):  # delta(k - a - lag), weighted by the rows p > lag it enters
            weight = sum(KHe[:, p * m : (p + 1) * m] for p in range(lag, q))
            row[:, x_block(a + lag)] -= weight @ CA[lag]
            row[:, x_block(a + lag + 1)] += weight @ CA[lag + 1]
            row[:, u_block(a + lag)] += weight @ CA[lag] @ B
        top[i, :n] = plant.B @ row
        top[i, :n, :n] += plant.A
        top[i, n:z] = row  # u(k) becomes the input part of z(k+1); below, the delay line
    return FeedbackLoop(MarkovJumpSystem(DelayLine(top), P), tuple(kept), inputs, n, L, len(modes))
