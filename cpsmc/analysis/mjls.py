"""Second moments of a Markov jump linear system ``xi(k+1) = F_{theta(k)} xi(k)``.

With ``theta`` a Markov chain on modes ``0..S-1`` (transition matrix ``P``) and
``X_j(k) = E[xi(k) xi(k)' 1{theta(k) = j}]``, the second moments obey the exact linear
recursion (Costa, Fragoso, Marques, *Discrete-Time Markov Jump Linear Systems*, 2005)

    X_j(k+1) = sum_i P[i, j] F_i X_i(k) F_i',

and ``E[xi xi'] = sum_j X_j``. The system is mean-square stable exactly when the spectral
radius of that operator is below 1. The operator is applied matrix-free (batched
``F X F'`` products, then the sparse transition matrix), and its spectral radius is
computed by ARPACK on that linear operator, so it never needs the ``S d^2``-square matrix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ..errors import ProblemError

__all__ = ["MarkovJumpSystem"]


@dataclass(frozen=True, eq=False)
class MarkovJumpSystem:
    """``xi(k+1) = F[theta(k)] xi(k)`` with ``theta`` a Markov chain.

    Parameters
    ----------
    F : sequence of numpy.ndarray
        ``S`` matrices ``(d, d)``, one per mode.
    P : array_like
        ``(S, S)`` transition matrix, rows summing to 1.
    """

    F: Sequence[np.ndarray]
    P: np.ndarray
    _stacked: np.ndarray = field(init=False, repr=False)
    _transposed: scipy.sparse.csr_matrix = field(init=False, repr=False)

    def __post_init__(self) -> None:
        F = tuple(np.asarray(f, dtype=float) for f in self.F)
        P = np.asarray(self.P, dtype=float)
        S = len(F)
        if P.shape != (S, S):
            raise ProblemError(f"P has shape {P.shape} but there are {S} modes")
        d = F[0].shape[0]
        for i, f in enumerate(F):
            if f.shape != (d, d):
                raise ProblemError(f"F[{i}] has shape {f.shape} but must be ({d}, {d})")
        if np.any(P < 0) or not np.allclose(P.sum(axis=1), 1.0, atol=1e-12):
            raise ProblemError("P must be a transition matrix: nonnegative rows summing to 1")
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "_stacked", np.stack(F))
        object.__setattr__(self, "_transposed", scipy.sparse.csr_matrix(P.T))

    @property
    def modes(self) -> int:
        return len(self.F)

    @property
    def dimension(self) -> int:
        return int(self.F[0].shape[0])

    def step(self, X: np.ndarray) -> np.ndarray:
        """One step of the recursion on ``(S, d, d)`` second moments."""
        F = self._stacked
        FXF = (F @ X) @ F.transpose(0, 2, 1)  # batched products, O(S d^3)
        S, d = X.shape[0], X.shape[1]
        return np.asarray(self._transposed @ FXF.reshape(S, d * d)).reshape(S, d, d)  # sum_i P[i, j] ..

    def second_moments(self, X0: np.ndarray, steps: int) -> np.ndarray:
        """``E[xi(k) xi(k)']`` for ``k = 0..steps`` (``(steps + 1, d, d)``) from the
        mode-wise initial moments ``X0`` (``(S, d, d)``)."""
        X = np.asarray(X0, dtype=float).copy()
        out = np.empty((steps + 1, self.dimension, self.dimension))
        out[0] = X.sum(axis=0)
        for k in range(steps):
            X = self.step(X)
            out[k + 1] = X.sum(axis=0)
        return out

    def spectral_radius(self, tol: float = 1e-10) -> float:
        """Spectral radius of the second-moment operator (mean-square stable iff < 1)."""
        S, d = self.modes, self.dimension
        size = S * d * d

        def apply(v: np.ndarray) -> np.ndarray:
            return self.step(np.asarray(v, dtype=float).reshape(S, d, d)).reshape(-1)

        if size <= 400:  # small: the dense matrix, exactly
            matrix = np.column_stack([apply(e) for e in np.eye(size)])
            return float(np.max(np.abs(np.linalg.eigvals(matrix))))
        operator = scipy.sparse.linalg.LinearOperator((size, size), matvec=apply, dtype=float)
        values = scipy.sparse.linalg.eigs(operator, k=1, which="LM", tol=tol, return_eigenvectors=False,
                                          maxiter=10_000)
        return float(np.max(np.abs(values)))

    def stationary(self, W: np.ndarray, distribution: np.ndarray, tol: float = 1e-12) -> np.ndarray:
        """The stationary second moments ``X_j = sum_i P[i, j] F_i X_i F_i' + pi_j W`` of
        ``xi(k+1) = F xi(k) + w(k)`` with ``E[w w'] = W`` independent of the past, for the
        stationary mode distribution ``pi`` (``(S, d, d)``). Only for a mean-square
        stable system (else it does not exist)."""
        S, d = self.modes, self.dimension
        rhs = (np.asarray(distribution, dtype=float)[:, None, None] * np.asarray(W, dtype=float)).reshape(-1)

        def apply(v: np.ndarray) -> np.ndarray:
            return v - self.step(v.reshape(S, d, d)).reshape(-1)

        operator = scipy.sparse.linalg.LinearOperator((S * d * d,) * 2, matvec=apply, dtype=float)
        solution, info = scipy.sparse.linalg.gmres(operator, rhs, rtol=tol, atol=0.0, restart=200, maxiter=2000)
        if info != 0:
            raise ProblemError(f"the stationary second moment did not converge (gmres info {info})")
        return solution.reshape(S, d, d)
