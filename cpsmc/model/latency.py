"""A fractional input latency: the actuator applies ``u(k)`` at ``kT + tau``, not at ``kT``.

The paper's plant (1) assumes the input of step ``k`` acts on the whole period ``[kT,
(k + 1)T)``. A real actuator reads its packet some time into the period (the network
runs read it at ``0.7 T``), so over ``[kT, kT + tau)`` the plant still sees ``u(k - 1)``.
Sampling ``dx/dt = A_c x + B_c u`` with that latency ``0 <= tau < T`` gives, exactly
(Åström and Wittenmark, *Computer-Controlled Systems*, Sec. 2.3),

``x(k+1) = Phi x(k) + Gamma_0 u(k) + Gamma_1 u(k-1)``,

``Phi = e^{A_c T}``, ``Gamma_0 = int_0^{T - tau} e^{A_c s} ds B_c``, ``Gamma_1 = e^{A_c (T -
tau)} int_0^tau e^{A_c s} ds B_c``: a discrete plant of ``n + m`` states ``z = [x;
u(k-1)]``,

``z(k+1) = [[Phi, Gamma_1], [0, 0]] z(k) + [Gamma_0; I] u(k)``,

which every part of cpsmc (the law, the simulator's engines, the mean-square analysis,
the network runs) takes as it takes any plant. A controller that *ignores* the latency
predicts with the zero-order-hold plant ``(Phi, Gamma_0 + Gamma_1)`` instead: written on
the same ``z`` (:func:`held_input_model`), it is exactly the ``n``-state law, so both
controllers run against the same simulated plant.

The held input is measured, not estimated: the plant's side of the loop knows the input
its actuator holds, and the state packet already carries it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._typing import ArrayLike
from .._validation import as_matrix, positive_float
from ..errors import ProblemError
from .plant import Plant

__all__ = ["InputLatency", "latency_plant", "held_input_model", "held_input_surface", "latency_blocks"]


@dataclass(frozen=True)
class InputLatency:
    """How a scenario's plant was built from a latency (``[plant] input_latency``).

    Parameters
    ----------
    seconds : float
        ``tau``: the input of step ``k`` acts from ``kT + tau``.
    in_model : bool
        True: the controller predicts with :func:`latency_plant`; False: with the
        zero-order-hold plant (:func:`held_input_model`), the simulated plant keeping the
        latency.
    n_states : int
        ``n``, the states of ``x``; the plant has ``n + m``, the last ``m`` the held input.
    """

    seconds: float
    in_model: bool
    n_states: int

    def __post_init__(self) -> None:
        if not (isinstance(self.seconds, float) and np.isfinite(self.seconds) and self.seconds >= 0):
            raise ProblemError(f"seconds = {self.seconds!r} but must be a float >= 0", parameter="seconds")
        if not isinstance(self.in_model, bool):
            raise ProblemError(
                f"in_model = {self.in_model!r} but must be True or False", parameter="in_model"
            )
        if isinstance(self.n_states, bool) or not isinstance(self.n_states, int) or self.n_states < 1:
            raise ProblemError(
                f"n_states = {self.n_states!r} but must be an integer >= 1", parameter="n_states"
            )


def latency_blocks(A: ArrayLike, B: ArrayLike, T: float, latency: float) -> tuple[np.ndarray, ...]:
    """``(Phi, Gamma_0, Gamma_1)`` of ``dx/dt = A x + B u`` sampled with period ``T`` and
    the input applied ``latency`` seconds into each period.

    Parameters
    ----------
    A, B : array_like
        The continuous-time ``(n, n)`` and ``(n, m)`` matrices.
    T : float
        Sampling period (s).
    latency : float
        ``0 <= latency < T`` (s).

    Returns
    -------
    tuple of numpy.ndarray
        ``Phi`` ``(n, n)``, ``Gamma_0`` and ``Gamma_1`` ``(n, m)``; ``Gamma_1 = 0`` at zero
        latency, and ``Gamma_0 + Gamma_1`` is the zero-order-hold input matrix for every
        latency.
    """
    from scipy.linalg import expm

    A = as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise ProblemError(f"A has shape {A.shape} but must be square (n, n)")
    B = as_matrix(B, "B", (A.shape[0], None))
    T = positive_float(T, "T")
    latency = float(latency)
    if not (np.isfinite(latency) and 0.0 <= latency < T):
        raise ProblemError(
            f"input_latency = {latency!r} s but must be in [0, T) = [0, {T}): the input of step k "
            "must act before step k + 1",
            parameter="input_latency",
        )
    n, m = B.shape

    def hold(t: float) -> tuple[np.ndarray, np.ndarray]:
        # Van Loan: expm([[A, B], [0, 0]] t) = [[e^{At}, int_0^t e^{As} ds B], [0, I]]
        block = np.zeros((n + m, n + m))
        block[:n, :n], block[:n, n:] = A, B
        E = expm(block * t)
        return E[:n, :n], E[:n, n:]

    Phi, _ = hold(T)
    Phi_rest, Gamma_0 = hold(T - latency)
    _, Gamma_tau = hold(latency)
    return Phi, Gamma_0, Phi_rest @ Gamma_tau


def latency_plant(A: ArrayLike, B: ArrayLike, T: float, latency: float) -> Plant:
    """The discrete plant of ``n + m`` states ``z = [x; u(k-1)]`` that ``dx/dt = A x + B u``
    is with the input applied ``latency`` seconds into each period of ``T``.

    Parameters
    ----------
    A, B : array_like
        Continuous-time matrices.
    T : float
        Sampling period (s).
    latency : float
        ``0 <= latency < T`` (s).

    Returns
    -------
    Plant
        ``A_z = [[Phi, Gamma_1], [0, 0]]``, ``B_z = [Gamma_0; I]`` (:func:`latency_blocks`).
    """
    Phi, Gamma_0, Gamma_1 = latency_blocks(A, B, T, latency)
    n, m = Gamma_0.shape
    A_z = np.zeros((n + m, n + m))
    A_z[:n, :n], A_z[:n, n:] = Phi, Gamma_1
    return Plant(A_z, np.vstack([Gamma_0, np.eye(m)]), T, held_inputs=m)


def held_input_model(plant: Plant) -> Plant:
    """A plant of ``n`` states written on ``z = [x; u(k-1)]``, the held input having no
    effect: ``A_z = [[A, 0], [0, 0]]``, ``B_z = [B; I]``.

    The model of a controller that ignores the latency, on the state of the plant that has
    it (:func:`latency_plant`); with :func:`held_input_surface` its law is the ``n``-state
    law.

    Parameters
    ----------
    plant : Plant
        The zero-order-hold plant ``(A, B)`` of ``n`` states.

    Returns
    -------
    Plant
        Of ``n + m`` states, ``held_inputs = m``.
    """
    n, m = plant.n_states, plant.n_inputs
    A_z = np.zeros((n + m, n + m))
    A_z[:n, :n] = plant.A
    return Plant(A_z, np.vstack([plant.B, np.eye(m)]), plant.T, held_inputs=m)


def held_input_surface(C: ArrayLike, m: int) -> np.ndarray:
    """``[C, 0]``: a surface ``s = C x`` of ``n`` states written on ``z = [x; u(k-1)]``.

    Parameters
    ----------
    C : array_like
        ``(m, n)``.
    m : int
        Inputs (the held inputs' columns added).

    Returns
    -------
    numpy.ndarray
        ``(m, n + m)``.
    """
    C = as_matrix(C, "C")
    return np.hstack([C, np.zeros((C.shape[0], m))])
