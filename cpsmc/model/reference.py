"""Setpoints and reference schedules: the loop regulates about a moving equilibrium.

The paper regulates to the origin. A reference ``r`` for the tracked outputs
``y_r = C_r x`` (all states when ``C_r`` is omitted) defines the steady state
``(x_s, u_s)`` of the controller's model that holds ``y_r = r``:

    [A - I, B; C_r, 0] [x_s; u_s] = [0; r]

solved in the least-squares sense (the minimum-norm solution when it is not unique) and
refused when its residual is not zero: then no constant input holds ``r``. The law then
runs in the deviation coordinates ``x - x_s``, ``u - u_s``: the sliding variable is
``s = C (x - x_s)`` (10), law (23) computes ``U = u_s + U(x - x_s)``, and since
``(x_s, u_s)`` is an equilibrium of the model, the prediction of the absolute state is the
prediction of the deviation plus ``x_s``, so input, rate, state and output bounds stay
in absolute units.

A :class:`Reference` is a piecewise-constant schedule: rows ``(t_i, r_i)``, ``t_0 = 0``,
the value ``r_i`` in force from ``t_i`` until the next row. A sequence computed from the
state stamped ``k`` uses the reference in force at ``k T`` (the reference is scheduled at
the controller, so a buffered sequence keeps the reference it was computed for).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import as_matrix, check_finite, float_array
from ..errors import ProblemError
from .plant import Plant

__all__ = ["Reference", "integral_augmentation"]

#: Relative residual of the steady-state equations above which ``r`` cannot be held.
HOLD_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class Reference:
    """A setpoint or a piecewise-constant schedule of the tracked outputs.

    Parameters
    ----------
    plant : Plant
        The controller's model (its ``A``, ``B`` give the steady states).
    values : array_like
        ``(p,)`` a constant setpoint, or ``(K, p)`` one row per entry of ``times``.
    times : array_like, optional
        ``(K,)`` seconds at which each row takes over; strictly increasing from 0.
        ``(0.0,)`` by default (a constant setpoint).
    C_r : array_like, optional
        ``(p, n)`` what is tracked, ``y_r = C_r x``; the identity (every state) when
        omitted.

    Raises
    ------
    ProblemError
        For a schedule that does not start at 0 or does not increase, values of the
        wrong size, or a value the inputs cannot hold in steady state.

    Attributes
    ----------
    steady_map : numpy.ndarray
        ``(n + m, p)``: ``[x_s; u_s] = steady_map @ r`` (the pseudo-inverse's last ``p``
        columns).
    x_s, u_s : numpy.ndarray
        ``(K, n)``, ``(K, m)``: the steady state of each row.
    """

    plant: Plant
    values: Any
    times: Any = (0.0,)
    C_r: Any = None
    steady_map: np.ndarray = field(init=False, repr=False)
    x_s: np.ndarray = field(init=False, repr=False)
    u_s: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, Plant):
            raise ProblemError(f"plant is a {type(self.plant).__name__} but must be a Plant")
        n, m = self.plant.n_states, self.plant.n_inputs
        C_r = np.eye(n) if self.C_r is None else as_matrix(self.C_r, "C_r", (None, n))
        p = C_r.shape[0]
        times = np.atleast_1d(float_array(self.times, "times", "seconds, one per row"))
        values = float_array(self.values, "value", "numbers, one per tracked output")
        if values.ndim <= 1 and times.size == 1:
            values = values.reshape(1, -1)
        elif values.ndim == 1 and p == 1:
            values = values.reshape(-1, 1)
        if times.ndim != 1 or values.ndim != 2 or values.shape != (times.size, p):
            raise ProblemError(
                f"the reference has {values.shape[-1] if values.ndim else 1} values per row and "
                f"{times.size} times but C_r tracks p = {p} outputs; give (K, {p}) values for K times",
                parameter="value",
            )
        check_finite(times, "times")
        check_finite(values, "value")
        if times[0] != 0.0 or np.any(np.diff(times) <= 0):
            raise ProblemError(
                f"schedule times {times.tolist()[:6]} must start at 0 and increase strictly",
                parameter="schedule",
            )
        W = np.block([[self.plant.A - np.eye(n), self.plant.B], [C_r, np.zeros((p, m))]])
        steady_map = np.linalg.pinv(W)[:, n:]
        states = values @ steady_map.T  # (K, n + m)
        target = np.hstack([np.zeros((times.size, n)), values])
        residual = np.abs(states @ W.T - target).max(axis=1)
        scale = np.maximum(1.0, np.abs(values).max(axis=1))
        for i in np.flatnonzero(residual > HOLD_TOLERANCE * scale):
            raise ProblemError(
                f"reference value {values[i].tolist()} (row {i}, from t = {times[i]:g} s) cannot be held: "
                f"no constant input keeps C_r x at it (residual {residual[i]:.3g}); track fewer "
                "outputs (set C_r) or choose a value in the range of the steady states",
                parameter="value",
            )
        derived = {
            "C_r": C_r,
            "times": times,
            "values": values,
            "steady_map": steady_map,
            "x_s": states[:, :n],
            "u_s": states[:, n:],
        }
        for name, value in derived.items():
            value = np.ascontiguousarray(value)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n_outputs(self) -> int:
        """``p``, the number of tracked outputs."""
        return int(self.C_r.shape[0])

    @property
    def changes(self) -> int:
        """Rows of the schedule (1 for a constant setpoint)."""
        return int(self.times.size)

    def row_at(self, steps: int) -> np.ndarray:
        """``(steps,)`` index of the row in force at ``k T``, ``k = 0 .. steps - 1``.

        A row that starts at ``t_i`` is in force from the first ``k`` with ``k T >= t_i``
        (within ``1e-9 T``, so that ``t_i = 1.5`` with ``T = 0.1`` starts at ``k = 15``).
        """
        T = self.plant.T
        k = np.arange(steps, dtype=float)
        return np.searchsorted(self.times, k * T + 1e-9 * T, side="right") - 1

    def per_step(self, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(r, x_s, u_s)`` of each step ``k = 0 .. steps - 1``: ``(steps, p)``,
        ``(steps, n)``, ``(steps, m)``."""
        row = self.row_at(steps)
        return self.values[row], self.x_s[row], self.u_s[row]

    def steady_state(self, r: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(x_s, u_s)`` of any value ``r`` (``(p,)``), checked as the schedule's rows."""
        single = Reference(self.plant, r, (0.0,), self.C_r)
        return single.x_s[0].copy(), single.u_s[0].copy()

    def outputs(self, x: np.ndarray) -> np.ndarray:
        """``y_r = C_r x`` of time-major states ``(..., n)``."""
        return np.einsum("ij,...j->...i", self.C_r, x)


def integral_augmentation(plant: Plant, C_r: Any) -> Plant:
    """The plant with one integrator per tracked output: state ``[x; z]``,
    ``z(k+1) = z(k) + C_r x(k) - r(k)``.

    Regulating the augmented state (``[surface]`` designed on it) removes the offset of
    any constant disturbance: at an equilibrium of the closed loop ``z`` is constant, so
    ``C_r x = r`` exactly. The reference enters as the disturbance ``[w(k); -r(k)]`` of
    the augmented plant (the integrator runs beside the sensor, which sends ``[x; z]``).

    Parameters
    ----------
    plant : Plant
        The plant ``(A, B)``.
    C_r : array_like
        ``(p, n)`` the tracked outputs.

    Returns
    -------
    Plant
        ``A_a = [[A, 0], [C_r, I]]``, ``B_a = [[B], [0]]``, the same ``T``.
    """
    n, m = plant.n_states, plant.n_inputs
    C_r = as_matrix(C_r, "C_r", (None, n))
    p = C_r.shape[0]
    A = np.block([[plant.A, np.zeros((n, p))], [C_r, np.eye(p)]])
    B = np.vstack([plant.B, np.zeros((p, m))])
    return Plant(A, B, plant.T)
