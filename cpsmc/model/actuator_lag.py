"""An actuator with first-order dynamics the controller does not model.

The paper's plant (1) takes the input ``u(k)`` to reach the plant at once. A real
actuator (a fuel valve, a nozzle ram) follows its command with a lag: ``da/dt = (u - a) /
tau_a``, ``u`` held over each period. Sampled exactly, the actuator's state obeys
``a(k+1) = alpha a(k) + (1 - alpha) u(k)`` with ``alpha = e^{-T / tau_a}``, and its output
averaged over period ``k`` is ``beta a(k) + (1 - beta) u(k)`` with ``beta = (tau_a / T)(1 -
alpha)``. A plant given in discrete time only cannot say how it responds within a period,
so the plant here is driven by that period average,

``x(k+1) = A x(k) + B (beta a(k) + (1 - beta) u(k))``,

a plant of ``n + m`` states ``z = [x; a]`` (:func:`actuator_lag_plant`); ``tau_a -> 0``
gives ``alpha = beta = 0`` and the plant (1) back. A controller that does not know the lag
runs on ``z`` through :func:`~cpsmc.model.latency.held_input_model` (its law is the
``n``-state law).
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import positive_float
from .plant import Plant

__all__ = ["actuator_lag_plant", "lag_coefficients"]


def lag_coefficients(T: float, time_constant: float) -> tuple[float, float]:
    """``(alpha, beta)`` of a first-order actuator of time constant ``tau_a`` sampled with ``T``.

    Parameters
    ----------
    T : float
        Sampling period (s).
    time_constant : float
        ``tau_a > 0`` (s).

    Returns
    -------
    tuple of float
        ``alpha = e^{-T/tau_a}`` (the state's decay per period) and ``beta = (tau_a / T)(1 -
        alpha)`` (the weight of the state in the period's mean output).
    """
    T = positive_float(T, "T")
    tau = positive_float(time_constant, "time_constant")
    alpha = math.exp(-T / tau)
    return alpha, tau / T * -math.expm1(-T / tau)


def actuator_lag_plant(plant: Plant, time_constant: float) -> Plant:
    """``plant`` driven through a first-order actuator of time constant ``tau_a``: the
    plant of ``z = [x; a]`` (the actuator's states last, ``held_inputs = m``: the metrics
    stay on ``x``).

    Parameters
    ----------
    plant : Plant
        The discrete plant ``(A, B)``.
    time_constant : float
        ``tau_a > 0`` (s).

    Returns
    -------
    Plant
        ``A_z = [[A, beta B], [0, alpha I]]``, ``B_z = [(1 - beta) B; (1 - alpha) I]``.
    """
    alpha, beta = lag_coefficients(plant.T, time_constant)
    n, m = plant.n_states, plant.n_inputs
    A_z = np.zeros((n + m, n + m))
    A_z[:n, :n], A_z[:n, n:], A_z[n:, n:] = plant.A, beta * plant.B, alpha * np.eye(m)
    B_z = np.vstack([(1.0 - beta) * plant.B, (1.0 - alpha) * np.eye(m)])
    return Plant(A_z, B_z, plant.T, held_inputs=m)
