"""Nonlinear plants: simulated as they are, linearized for the controller's model.

The paper's future work is plants with modelling error and nonlinear plants. A
:class:`NonlinearPlant` takes the dynamics ``f(x, u)`` written with CasADi symbols
(``casadi.sqrt``, ``casadi.sin``, arithmetic) or, for a discrete map, any numpy
function. ``simulate(..., plant=nonlinear)`` runs the closed loop on it, while the
controller keeps the linear model from :meth:`NonlinearPlant.linearize`: the mismatch
is then the plant's own, not injected.

Continuous dynamics ``dx/dt = f(x, u)`` are integrated over each sampling period with
the input held (zero-order hold), by the classic 4th-order Runge-Kutta method with
``substeps`` steps per period (local error O(h^5), ``h = T / substeps``) compiled once
into one CasADi function, or by CVODES (``integrator="cvodes"``, relative and absolute
tolerance 1e-10).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._typing import ArrayLike
from .._validation import as_vector, positive_float, positive_int
from ..errors import BackendNotFound, CPSMCWarning, ProblemError
from .plant import Plant

__all__ = ["NonlinearPlant", "INTEGRATORS", "require_casadi"]

INTEGRATORS: tuple[str, ...] = ("rk4", "cvodes")


def require_casadi() -> Any:
    """The casadi module, or :class:`BackendNotFound` saying how to install it."""
    try:
        import casadi
    except ImportError as exc:
        raise BackendNotFound('nonlinear plants need CasADi: pip install "cpsmc[casadi]"') from exc
    return casadi


@dataclass(frozen=True, eq=False)
class NonlinearPlant:
    """A nonlinear plant ``dx/dt = f(x, u)`` (or ``x(k+1) = f(x(k), u(k))``).

    Parameters
    ----------
    f : callable
        ``f(x, u)`` returning the ``n`` derivatives (continuous) or the next state
        (discrete). Continuous dynamics must accept CasADi symbols; a discrete map may be
        plain numpy (it is then called as it is, and linearized by central differences).
    n_states, n_inputs : int
    T : float
        Sampling time in seconds.
    continuous : bool
        True: integrate ``dx/dt = f(x, u)`` over each period with the input held.
    substeps : int
        Runge-Kutta steps per sampling period (``integrator="rk4"``).
    integrator : {"rk4", "cvodes"}

    Examples
    --------
    >>> import casadi as ca
    >>> pendulum = NonlinearPlant(lambda x, u: ca.vertcat(x[1], -9.81 * ca.sin(x[0]) + u[0]), 2, 1, 0.01)
    >>> model = pendulum.linearize([0.0, 0.0], [0.0])     # a Plant, ZOH-discretized
    """

    f: Callable[[Any, Any], Any]
    n_states: int
    n_inputs: int
    T: float
    continuous: bool = True
    substeps: int = 10
    integrator: str = "rk4"
    _step: Callable[[np.ndarray, np.ndarray], np.ndarray] = field(init=False, repr=False)
    _symbolic: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not callable(self.f):
            raise ProblemError(f"f must be a function f(x, u); got {self.f!r}")
        object.__setattr__(self, "n_states", positive_int(self.n_states, "n_states"))
        object.__setattr__(self, "n_inputs", positive_int(self.n_inputs, "n_inputs"))
        object.__setattr__(self, "T", positive_float(self.T, "T"))
        object.__setattr__(self, "substeps", positive_int(self.substeps, "substeps"))
        if not isinstance(self.continuous, bool):
            raise ProblemError(f"continuous must be True or False; got {self.continuous!r}")
        if self.integrator not in INTEGRATORS:
            raise ProblemError(f"integrator = {self.integrator!r} but must be one of {INTEGRATORS}")
        symbolic = self._try_symbolic()
        object.__setattr__(self, "_symbolic", symbolic)
        if self.continuous:
            if symbolic is None:
                raise ProblemError(
                    "continuous dynamics f(x, u) must accept CasADi symbols (use casadi.sqrt, "
                    "casadi.sin, ... instead of numpy's) so that they can be integrated"
                )
            step = self._integrate(symbolic)
        else:
            step = self._discrete_map()
        object.__setattr__(self, "_step", step)

    def _try_symbolic(self) -> tuple[Any, Any, Any] | None:
        """``(x, u, f(x, u))`` as CasADi SX, or None if ``f`` does not take symbols."""
        try:
            ca = require_casadi()
        except BackendNotFound:
            if self.continuous:
                raise
            return None
        x = ca.SX.sym("x", self.n_states)
        u = ca.SX.sym("u", self.n_inputs)
        try:
            with warnings.catch_warnings():  # numpy calls on symbols warn before they fail
                warnings.simplefilter("ignore")
                value = self.f(x, u)
            if isinstance(value, (list, tuple)):
                value = ca.vertcat(*value)
            elif not isinstance(value, (ca.SX, ca.MX, ca.DM)):
                return None  # numpy turned the symbols into an object array: a numpy-only map
        except Exception:  # a numpy-only map: called as it is
            return None
        value = ca.reshape(value, -1, 1)
        if value.shape[0] != self.n_states:
            raise ProblemError(f"f(x, u) has {value.shape[0]} entries but n_states = {self.n_states}")
        return x, u, value

    def _integrate(self, symbolic: tuple[Any, Any, Any]) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        ca = require_casadi()
        x, u, xdot = symbolic
        if self.integrator == "cvodes":
            solver = ca.integrator(
                "cpsmc_plant",
                "cvodes",
                {"x": x, "p": u, "ode": xdot},
                0.0,
                self.T,
                {"abstol": 1e-10, "reltol": 1e-10},
            )

            def step(state: np.ndarray, held: np.ndarray) -> np.ndarray:
                return np.array(solver(x0=state, p=held)["xf"], dtype=float).reshape(-1)

            return step
        rate = ca.Function("cpsmc_rate", [x, u], [xdot])
        h = self.T / self.substeps
        state = x
        for _ in range(self.substeps):  # classic RK4 with the input held
            k1 = rate(state, u)
            k2 = rate(state + h / 2 * k1, u)
            k3 = rate(state + h / 2 * k2, u)
            k4 = rate(state + h * k3, u)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        function = ca.Function("cpsmc_step", [x, u], [state])

        def rk4(state_now: np.ndarray, held: np.ndarray) -> np.ndarray:
            return np.array(function(state_now, held), dtype=float).reshape(-1)

        return rk4

    def _discrete_map(self) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        n = self.n_states

        def step(state: np.ndarray, held: np.ndarray) -> np.ndarray:
            value = self.f(state, held)
            array = np.asarray(value, dtype=float).reshape(-1)
            if array.size != n:
                raise ProblemError(f"f(x, u) returned {array.size} values but n_states = {n}")
            return array

        return step

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x(k+1)`` from ``x(k)`` and the input held over the period.

        Parameters
        ----------
        x : numpy.ndarray
            ``(n_states,)`` state.
        u : numpy.ndarray
            ``(n_inputs,)`` input.
        """
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        if x.shape != (self.n_states,):
            raise ProblemError(
                f"x has shape {x.shape} but the plant has n = {self.n_states} states", parameter="x"
            )
        if u.shape != (self.n_inputs,):
            raise ProblemError(
                f"u has shape {u.shape} but the plant has m = {self.n_inputs} inputs", parameter="u"
            )
        return self._step(x, u)

    def linearize(self, x_eq: ArrayLike, u_eq: ArrayLike) -> Plant:
        """The linear model at ``(x_eq, u_eq)``, in deviations from it.

        Continuous dynamics: ``A_c = df/dx``, ``B_c = df/du`` by CasADi's automatic
        differentiation, discretized by zero-order hold (:meth:`Plant.from_continuous`).
        A discrete map: ``A = df/dx``, ``B = df/du`` (by AD when ``f`` takes symbols, else
        by central differences with step ``1e-6 max(1, |x|)``). Warns if the point is not
        an equilibrium (the linear model then misses a constant drift).
        """
        x_eq = as_vector(x_eq, "x_eq", self.n_states)
        u_eq = as_vector(u_eq, "u_eq", self.n_inputs)
        if self._symbolic is not None:
            ca = require_casadi()
            x, u, value = self._symbolic
            jacobians = ca.Function(
                "cpsmc_jac", [x, u], [value, ca.jacobian(value, x), ca.jacobian(value, u)]
            )
            f0, A, B = (np.array(v, dtype=float) for v in jacobians(x_eq, u_eq))
            f0 = f0.reshape(-1)
        else:
            f0 = self.step(x_eq, u_eq)
            A = np.empty((self.n_states, self.n_states))
            B = np.empty((self.n_states, self.n_inputs))
            for i in range(self.n_states):
                d = 1e-6 * max(1.0, abs(x_eq[i]))
                e = np.zeros(self.n_states)
                e[i] = d
                A[:, i] = (self.step(x_eq + e, u_eq) - self.step(x_eq - e, u_eq)) / (2 * d)
            for i in range(self.n_inputs):
                d = 1e-6 * max(1.0, abs(u_eq[i]))
                e = np.zeros(self.n_inputs)
                e[i] = d
                B[:, i] = (self.step(x_eq, u_eq + e) - self.step(x_eq, u_eq - e)) / (2 * d)
        drift = f0 if self.continuous else f0 - x_eq
        if np.max(np.abs(drift)) > 1e-8 * max(1.0, float(np.max(np.abs(x_eq)))):
            warnings.warn(
                f"({x_eq.tolist()}, {u_eq.tolist()}) is not an equilibrium: |f| = "
                f"{float(np.max(np.abs(drift))):.3g}; the linear model ignores that drift",
                CPSMCWarning,
                stacklevel=2,
            )
        if self.continuous:
            return Plant.from_continuous(A, B, self.T)
        return Plant(A, B, self.T)

    def about(self, x_eq: ArrayLike, u_eq: ArrayLike) -> NonlinearPlant:
        """The same plant in deviations ``(x - x_eq, u - u_eq)``, the coordinates of the
        controller's linear model (so the origin is the operating point)."""
        x_eq = as_vector(x_eq, "x_eq", self.n_states)
        u_eq = as_vector(u_eq, "u_eq", self.n_inputs)
        f = self.f
        if self.continuous:

            def shifted(x: Any, u: Any) -> Any:
                return f(x + x_eq, u + u_eq)
        else:

            def shifted(x: Any, u: Any) -> Any:
                return f(x + x_eq, u + u_eq) - x_eq

        return NonlinearPlant(
            shifted, self.n_states, self.n_inputs, self.T, self.continuous, self.substeps, self.integrator
        )
