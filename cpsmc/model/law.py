"""The closed-form PSMC law, paper (23).

``U(k) = -(Psi' Q Psi + R)^-1 Psi' Q [Phi x(k) + H_p E(k) - S_r(k+1)]``

The gain ``K = (Psi' Q Psi + R)^-1 Psi' Q`` is obtained once per law from a Cholesky
factorization (no inverse is formed), so each step is one matrix-vector product after
the reference trajectory (15).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from .._typing import ArrayLike
from ..errors import ProblemError
from .prediction import PredictionModel, weight_matrix
from .reaching import ReachingLaw

__all__ = ["PSMCLaw"]


@dataclass(frozen=True, eq=False)
class PSMCLaw:
    """The closed-form predictive sliding-mode law, paper (23).

    Parameters
    ----------
    prediction : PredictionModel
        ``Phi``, ``Psi`` for the model, surface and horizons ``N``, ``M``.
    reaching : ReachingLaw
        Reference trajectory generator, paper (15).
    Q : float or array_like, optional
        Output weight, ``(mN, mN)`` after expansion by :func:`weight_matrix`; 1 by default
        (``Q = I_{2N}`` in the paper's example).
    R : float or array_like, optional
        Input weight, ``(mM, mM)``; 0 by default (the paper's example).
    H : float or array_like, optional
        Error-feedback correction ``H_p`` of (20), ``(mN, mN)``; identity by default.

    Raises
    ------
    ProblemError
        If ``Psi' Q Psi + R`` is not positive definite (e.g. ``R = 0`` with ``N < M``),
        or a weight has the wrong size or is not positive semidefinite.

    Attributes
    ----------
    gain : numpy.ndarray
        ``K = (Psi' Q Psi + R)^-1 Psi' Q``, ``(mM, mN)``.
    hessian : numpy.ndarray
        ``Psi' Q Psi + R``, the Hessian of cost (22) in ``U`` (up to a factor 2).
    stacked_gain : numpy.ndarray
        ``G = [K, -K Phi]``, ``(mM, mN + n)``: law (23) without error feedback is
        ``U = G [S_r(k+1); x(k)]``, one product per step. Every engine (the step loop,
        the batched engine, the generated C, the real loop's controller) applies this
        matrix, so they agree by construction.
    """

    prediction: PredictionModel
    reaching: ReachingLaw
    # given as a number or an array; stored as the matrices (mN, mN), (mM, mM), (mN, mN)
    Q: ArrayLike = 1.0
    R: ArrayLike = 0.0
    H: ArrayLike = 1.0
    gain: np.ndarray = field(init=False, repr=False)
    hessian: np.ndarray = field(init=False, repr=False)
    stacked_gain: np.ndarray = field(init=False, repr=False)
    _uses_error_feedback: bool = field(init=False, repr=False)
    _reference: Callable[[list[float], int], list[float]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        model = self.prediction
        if not isinstance(model, PredictionModel):
            raise ProblemError(f"prediction is a {type(model).__name__} but must be a PredictionModel")
        m, N, M = model.m, model.N, model.M
        _check_reaching(self.reaching, m)
        if abs(self.reaching.T - model.plant.T) > 1e-12 * model.plant.T:
            raise ProblemError(
                f"the reaching law has T = {self.reaching.T:g} but the model has T = "
                f"{model.plant.T:g}; they must be equal"
            )
        Q = weight_matrix(self.Q, N, m, "Q")
        R = weight_matrix(self.R, M, m, "R")
        H = weight_matrix(self.H, N, m, "H", symmetric=False)
        Psi = model.Psi
        hessian = Psi.T @ Q @ Psi + R
        try:
            factor = scipy.linalg.cho_factor(hessian)
        except np.linalg.LinAlgError:
            eigenvalues = np.linalg.eigvalsh(hessian)
            raise ProblemError(
                f"Psi' Q Psi + R is not positive definite (smallest eigenvalue "
                f"{eigenvalues.min():.3g}): with R = 0 it needs N >= M and Q > 0 on the "
                f"range of Psi (here N = {N}, M = {M}); increase N, decrease M or set R > 0"
            ) from None
        gain = scipy.linalg.cho_solve(factor, Psi.T @ Q)
        for name, value in (("Q", Q), ("R", R), ("H", H), ("hessian", hessian), ("gain", gain)):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)
        # U = K S_r - K Phi x = [K, -K Phi] [S_r; x]: one product per step
        stacked = np.hstack([gain, -(gain @ model.Phi)])
        stacked.setflags(write=False)
        object.__setattr__(self, "stacked_gain", stacked)
        object.__setattr__(self, "_uses_error_feedback", bool(np.any(H)))
        # the reference (15) of every step: the law's recursion, bound once (what
        # ReachingLaw.reference_values runs, without looking it up at each step)
        description = self.reaching.recursion()
        own = type(self.reaching).reference_values is not ReachingLaw.reference_values
        reference = (
            description.values if description is not None and not own else self.reaching.reference_values
        )
        object.__setattr__(self, "_reference", reference)

    @property
    def state_gain(self) -> np.ndarray:
        """``K Phi``, ``(mM, n)``: inside the boundary layer, where the reference (15) is
        O(|s|^2), the law sends ``U = -K Phi x`` to first order (the mean-square analysis)."""
        return self.gain @ self.prediction.Phi

    def reaching_gain(self, decay: float) -> np.ndarray:
        """``K (Phi - Lambda C)``: outside the boundary layer the reference is
        ``s_r(k + p) = decay^p s(k)``, so the law sends ``U = -K (Phi - Lambda C) x``
        with ``Lambda`` the stacked ``decay^p I``.

        Parameters
        ----------
        decay : float
            ``1 - q T``.
        """
        model = self.prediction
        Lam = np.vstack([decay ** (p + 1) * np.eye(model.m) for p in range(model.N)])
        return self.gain @ (model.Phi - Lam @ model.C)

    @property
    def uses_error_feedback(self) -> bool:
        """False when ``H_p = 0``: the simulator then skips computing ``E(k)``."""
        return self._uses_error_feedback

    def sequence(
        self,
        x: np.ndarray,
        E: np.ndarray | None = None,
        equilibrium: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """The whole predicted input sequence ``U(k)`` of law (23).

        Parameters
        ----------
        x : numpy.ndarray
            ``(n,)`` state ``x(k)`` the controller holds.
        E : numpy.ndarray, optional
            ``(N, m)`` prediction errors of (20); zero when omitted.
        equilibrium : tuple of numpy.ndarray, optional
            ``(x_s, u_s)``, the steady state of a reference
            (:class:`~cpsmc.model.reference.Reference`): the law runs on ``x - x_s``
            and returns ``u_s + U``. The origin when omitted.

        Returns
        -------
        numpy.ndarray
            ``(M, m)`` time-major sequence; row ``j`` is ``u(k + j)``.
        """
        model = self.prediction
        x = np.asarray(x, dtype=float)
        if x.shape != (model.plant.n_states,):
            raise ProblemError(
                f"x has shape {x.shape} but the plant has n = {model.plant.n_states} states", parameter="x"
            )
        if equilibrium is not None:
            x_s, u_s = equilibrium
            return self.sequence(x - x_s, E) + u_s
        # products by einsum, whose summation order does not depend on how many runs
        # are stacked: the batched engine (cpsmc.sim.batch) reproduces this bit for bit
        values = self._reference(np.einsum("ij,j->i", model.C, x).tolist(), model.N)
        values += x.tolist()
        stacked = np.array(values)
        if E is not None and self._uses_error_feedback:
            stacked[: model.N * model.m] -= np.einsum(
                "ij,j->i", np.asarray(self.H), np.asarray(E, dtype=float).reshape(-1)
            )
        return np.einsum("ij,j->i", self.stacked_gain, stacked).reshape(model.M, model.m)


def _check_reaching(reaching: ReachingLaw, m: int) -> None:
    """Refuse a reaching law the engines cannot run: no step, or a step that disagrees
    with the recursion() the batched and compiled engines run instead."""
    if not isinstance(reaching, ReachingLaw):
        raise ProblemError(f"reaching is a {type(reaching).__name__} but must be a ReachingLaw")
    name = type(reaching).__name__
    description = reaching.recursion()
    if type(reaching).step is ReachingLaw.step:
        if description is None:
            raise ProblemError(
                f"the reaching law {name} defines neither step(s) nor recursion(); define step(s)"
            )
        return
    if description is None:
        return
    band = description.band if description.band is not None else 1.0
    # outside the band, inside it, and on the switch (the infinity norm decides)
    probes = [np.full(m, 3.0 * band), np.full(m, 0.5 * band), np.linspace(-2.0 * band, 0.25 * band, m)]
    for s in probes:
        expected = np.array(description.values(s.tolist(), 1))
        got = np.asarray(reaching.step(s), dtype=float).reshape(-1)
        if got.shape != expected.shape or not np.allclose(got, expected, rtol=1e-12, atol=1e-15):
            raise ProblemError(
                f"the reaching law {name}: step(s) and recursion() disagree at s = {s.tolist()} "
                f"({got.tolist()} against {expected.tolist()}); the engines run recursion(), so "
                "make them agree or return None from recursion()"
            )
