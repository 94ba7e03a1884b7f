"""Baselines from the networked-control literature, in PSMC's interface: laws that send a
whole input sequence computed from the state they hold, ``U(k) = -G x(k)``, so that the
same compensator (entry ``d(k)`` of the newest sequence), the same channels and every
engine (the step loop, the batched and compiled engines, the real loop, the QP and the
mean-square analysis) run them unchanged.

- **Packetized predictive control** (PPC; Quevedo, Nesic and others): the sequence of
  ``M`` inputs that minimizes the finite-horizon cost
  ``sum_{p=1}^{N} x(k+p)' Q_x x(k+p) + sum_{j=0}^{M-1} u(k+j)' R_u u(k+j)`` of the model's predictions (inputs after ``M``
  zero, as PSMC's ``Psi``), buffered at the actuator. With input or rate limits it is the
  QP of that cost under the limits (:class:`~cpsmc.qp.constrained.ConstrainedLaw`
  solves it, centred on this closed form with this Hessian): PSMC's nearest relative,
  with a cost on the state instead of the sliding variable.
- **Networked predictive control** (NPC; Liu, Xia, Chen and Rees 2007): the
  infinite-horizon LQR gain ``K`` of ``(A, B, Q_x, R_u)`` applied to the model's
  predicted states, ``u(k+j) = -K (A - B K)^j x(k)``: whatever entry the delay selects,
  the actuator applies the LQR input for the state the model predicts for that step, so
  with a perfect model the loop is the delay-free LQR loop whenever the delay stays
  within ``M - 1``. (Not the jump system's own optimal controller: its gains do not
  depend on the links' statistics.)

Both law objects keep PSMC's reaching law for the metrics (``eta``, the reach time) only;
the sequence does not depend on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from ..errors import ProblemError
from .law import PSMCLaw
from .prediction import PredictionModel
from .reaching import ReachingLaw

__all__ = ["BaselineLaw", "BASELINES", "packetized_predictive_law", "networked_predictive_law"]

#: The baselines' names and what they are.
BASELINES: dict[str, str] = {
    "PPC": "packetized predictive control: the sequence of least quadratic cost of the predicted states",
    "NPC": "networked predictive control: the LQR gain on the model's predicted states",
}


@dataclass(frozen=True, eq=False)
class BaselineLaw(PSMCLaw):
    """A linear sequence law ``U(k) = -G x(k)`` with PSMC's interface.

    Parameters
    ----------
    prediction, reaching : PredictionModel, ReachingLaw
        As for :class:`~cpsmc.model.law.PSMCLaw` (the reaching law is kept for the
        metrics only).
    G : numpy.ndarray
        ``(M m, n)``: row block ``j`` gives ``u(k + j) = -G_j x(k)``.
    cost_hessian : numpy.ndarray
        ``(M m, M m)`` positive definite: the Hessian of the cost the QP minimizes under
        limits, centred on ``-G x``.
    label : str
        ``"PPC"`` or ``"NPC"``.
    """

    G: Any = None
    cost_hessian: Any = None
    label: str = "PPC"
    _state_gain: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        model = self.prediction
        n, m, M, N = model.plant.n_states, model.m, model.M, model.N
        G = np.array(self.G, dtype=float)
        if G.shape != (m * M, n) or not np.all(np.isfinite(G)):
            raise ProblemError(f"G must be a finite (M m, n) = ({m * M}, {n}) matrix; got shape {G.shape}")
        hessian = np.array(self.cost_hessian, dtype=float)
        if hessian.shape != (m * M, m * M):
            raise ProblemError(f"cost_hessian must be ({m * M}, {m * M}); got {hessian.shape}")
        hessian = (hessian + hessian.T) / 2
        if np.linalg.eigvalsh(hessian).min() <= 0:
            raise ProblemError("cost_hessian must be positive definite")
        zero = np.zeros((m * M, m * N))
        # U = 0 S_r - G x: the reference (15) is computed by the engines and multiplied by 0
        stacked = np.hstack([zero, -G])
        for name, value in (("G", G), ("hessian", hessian), ("gain", zero), ("stacked_gain", stacked)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "cost_hessian", hessian)
        object.__setattr__(self, "_state_gain", G)
        object.__setattr__(self, "_uses_error_feedback", False)

    @property
    def state_gain(self) -> np.ndarray:
        """``G``: the law sends ``U = -G x``, in every phase (it has no reaching phase)."""
        return self._state_gain

    def reaching_gain(self, decay: float) -> np.ndarray:
        """The same ``G``: the sequence does not follow the reaching law.

        Parameters
        ----------
        decay : float
            Unused (``1 - qT`` for PSMC).
        """
        return self._state_gain


def _weights(Q_x: Any, R_u: Any, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    Q = np.asarray(Q_x, dtype=float)
    R = np.asarray(R_u, dtype=float)
    Q = Q * np.eye(n) if Q.ndim == 0 else Q
    R = R * np.eye(m) if R.ndim == 0 else R
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ProblemError(f"Q_x must be ({n}, {n}) and R_u ({m}, {m}); got {Q.shape} and {R.shape}")
    if np.linalg.eigvalsh((Q + Q.T) / 2).min() < 0 or np.linalg.eigvalsh((R + R.T) / 2).min() < 0:
        raise ProblemError("Q_x and R_u must be positive semidefinite")
    return Q, R


def packetized_predictive_law(
    prediction: PredictionModel, reaching: ReachingLaw, Q_x: Any = 1.0, R_u: Any = 1e-4
) -> BaselineLaw:
    """PPC: ``U = -(Psi_x' Qbar Psi_x + Rbar)^-1 Psi_x' Qbar Phi_x x`` over the model's
    ``N``-step state predictions with ``M`` inputs.

    Parameters
    ----------
    prediction : PredictionModel
        Model and horizons.
    reaching : ReachingLaw
        PSMC's reaching law (for the metrics).
    Q_x : float or array_like
        ``(n, n)`` state weight, or a number times the identity.
    R_u : float or array_like
        ``(m, m)`` input weight, or a number times the identity.
    """
    model = prediction
    n, m, N, M = model.plant.n_states, model.m, model.N, model.M
    Q, R = _weights(Q_x, R_u, n, m)
    Qbar, Rbar = np.kron(np.eye(N), Q), np.kron(np.eye(M), R)
    hessian = model.Psi_x.T @ Qbar @ model.Psi_x + Rbar
    try:
        factor = scipy.linalg.cho_factor(hessian)
    except np.linalg.LinAlgError:
        raise ProblemError(
            "Psi_x' Q Psi_x + R is not positive definite: give R_u > 0, or Q_x > 0 with N >= M"
        ) from None
    G = scipy.linalg.cho_solve(factor, model.Psi_x.T @ Qbar @ model.Phi_x)
    return BaselineLaw(model, reaching, G=G, cost_hessian=hessian, label="PPC")


def networked_predictive_law(
    prediction: PredictionModel, reaching: ReachingLaw, Q_x: Any = 1.0, R_u: Any = 1e-4
) -> BaselineLaw:
    """NPC: ``u(k+j) = -K (A - B K)^j x(k)``, ``K`` the LQR gain of ``(A, B, Q_x, R_u)``.

    Parameters
    ----------
    prediction : PredictionModel
        Model and horizon ``M``.
    reaching : ReachingLaw
        PSMC's reaching law (for the metrics).
    Q_x : float or array_like
        ``(n, n)`` state weight.
    R_u : float or array_like
        ``(m, m)`` input weight, positive definite.
    """
    model = prediction
    A, B = model.plant.A, model.plant.B
    n, m, M = model.plant.n_states, model.m, model.M
    Q, R = _weights(Q_x, R_u, n, m)
    if np.linalg.eigvalsh((R + R.T) / 2).min() <= 0:
        raise ProblemError("the LQR of networked predictive control needs R_u positive definite")
    try:
        X = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ProblemError(f"the LQR Riccati equation has no stabilizing solution: {exc}") from None
    K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    closed = A - B @ K
    blocks, power = [], np.eye(n)
    for _ in range(M):
        blocks.append(K @ power)
        power = closed @ power
    # under limits: the sequence nearest to the LQR one in the inputs' own metric
    hessian = np.kron(np.eye(M), R + B.T @ X @ B)
    return BaselineLaw(model, reaching, G=np.vstack(blocks), cost_hessian=hessian, label="NPC")
