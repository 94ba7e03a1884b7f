"""Second moments of a Markov jump linear system ``xi(k+1) = F_{theta(k)} xi(k)``.

With ``theta`` a Markov chain on modes ``0..S-1`` (transition matrix ``P``) and
``X_j(k) = E[xi(k) xi(k)' 1{theta(k) = j}]``, the second moments obey the exact linear
recursion (Costa, Fragoso, Marques, *Discrete-Time Markov Jump Linear Systems*, 2005)

    X_j(k+1) = sum_i P[i, j] F_i X_i(k) F_i',

and ``E[xi xi'] = sum_j X_j``. The system is mean-square stable exactly when the spectral
radius of that operator is below 1. The operator is applied matrix-free (batched
``F X F'`` products, then the sparse transition matrix), and its spectral radius is
computed by ARPACK on that linear operator, so it never needs the ``S d^2``-square matrix.

The operator test covers every ``xi`` in every mode. From a given kind of start the
state only visits a subspace ``V_j`` in mode ``j`` (:func:`reachable_subspaces`); the
recursion restricted to those subspaces (projection on ``V_j`` after each step) is exact for such starts, its spectral radius is the mean-square test for
them, and rounding errors can no longer leave the subspaces and grow there.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ..errors import ProblemError

__all__ = ["MarkovJumpSystem", "reachable_subspaces", "stationary_by_iteration"]


@dataclass(frozen=True, eq=False)
class MarkovJumpSystem:
    """``xi(k+1) = F[theta(k)] xi(k)`` with ``theta`` a Markov chain.

    Parameters
    ----------
    F : sequence of numpy.ndarray
        ``S`` matrices ``(d, d)``, one per mode.
    P : array_like
        ``(S, S)`` transition matrix, rows summing to 1.
    bases : sequence of numpy.ndarray, optional
        ``S`` matrices ``(d, r_j)`` with orthonormal columns: each mode's second moment
        is projected on the range of its basis after every step, the recursion
        restricted to those subspaces (see :meth:`restricted`).
    shift : int, optional
        When positive, every ``F_i`` has the form ``[R_i; I 0]``: its rows from
        ``shift`` on copy ``xi[:-shift]`` down by ``shift`` (a delay line, as in the
        loop's history), which is checked. A step then costs ``O(S shift d^2)`` instead
        of ``O(S d^3)``.
    """

    F: Sequence[np.ndarray]
    P: np.ndarray
    bases: Sequence[np.ndarray] | None = None
    shift: int = 0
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
        if self.bases is not None:
            width = max(1, max(np.shape(V)[1] for V in self.bases))
            padded = np.zeros((S, d, width))  # zero columns: the projector V V' is unchanged
            for j, V in enumerate(self.bases):
                V = np.asarray(V, dtype=float)
                if V.ndim != 2 or V.shape[0] != d:
                    raise ProblemError(f"bases[{j}] has shape {V.shape} but must be ({d}, r)")
                padded[j, :, : V.shape[1]] = V
            object.__setattr__(self, "bases", padded)
        stacked = np.stack(F)
        if self.shift:
            r = int(self.shift)
            delay_line = np.eye(d - r, d)
            if not 0 < r < d or any(not np.array_equal(f[r:], delay_line) for f in F):
                raise ProblemError(
                    f"shift = {self.shift}: the rows of every F from {self.shift} on must be "
                    f"[I 0], copying xi[:-{self.shift}] down"
                )
        object.__setattr__(self, "_stacked", stacked)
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
        S, d = X.shape[0], X.shape[1]
        if self.shift:  # F = [R; I 0]: F X F' = [[R X R', (R X)[:, :-r]], [.., X[:-r, :-r]]]
            r = self.shift
            RX = F[:, :r] @ X
            FXF = np.empty_like(X)
            FXF[:, :r, :r] = RX @ F[:, :r].transpose(0, 2, 1)
            FXF[:, :r, r:] = RX[:, :, :-r]
            FXF[:, r:, :r] = RX[:, :, :-r].transpose(0, 2, 1)
            FXF[:, r:, r:] = X[:, :-r, :-r]
        else:
            FXF = (F @ X) @ F.transpose(0, 2, 1)  # batched products, O(S d^3)
        out = np.asarray(self._transposed @ FXF.reshape(S, d * d)).reshape(S, d, d)  # sum_i P[i, j] ..
        if self.bases is not None:  # V (V' Y V) V', cheaper than (V V') Y (V V') for r < d
            V = np.asarray(self.bases)  # stacked and zero-padded in __post_init__
            Vt = V.transpose(0, 2, 1)
            out = V @ (Vt @ out @ V) @ Vt
        return out

    def restricted(self, bases: Sequence[np.ndarray]) -> MarkovJumpSystem:
        """The recursion restricted to the subspaces spanned by ``bases`` (``S`` matrices
        ``(d, r_j)`` with orthonormal columns, as :func:`reachable_subspaces` returns).

        Exact for second moments that start in those subspaces when they are invariant
        (``F_i V_i`` inside ``V_j`` for every transition ``i -> j``); its spectral
        radius is then the mean-square test for such starts."""
        return MarkovJumpSystem(self.F, self.P, bases, self.shift)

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
        start = np.random.default_rng(0).standard_normal(size)  # a fixed start: the same answer every run
        values = scipy.sparse.linalg.eigs(
            operator, k=1, which="LM", tol=tol, return_eigenvectors=False, maxiter=10_000, v0=start
        )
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
        solution, info = scipy.sparse.linalg.gmres(
            operator, rhs, rtol=tol, atol=0.0, restart=200, maxiter=2000
        )
        if info != 0:
            raise ProblemError(f"the stationary second moment did not converge (gmres info {info})")
        return solution.reshape(S, d, d)


def stationary_by_iteration(
    system: MarkovJumpSystem,
    W: np.ndarray,
    distribution: np.ndarray,
    tol: float = 1e-13,
    max_steps: int = 1_000_000,
) -> np.ndarray:
    """:meth:`MarkovJumpSystem.stationary` by the fixed-point iteration ``X <- L(X) + pi W``
    from 0, which converges at the spectral radius: cheaper than GMRES when the system is
    large (each step is one application of the operator, no Krylov basis).

    Parameters
    ----------
    system : MarkovJumpSystem
        A mean-square stable system.
    W : numpy.ndarray
        ``(d, d)`` covariance of the additive noise.
    distribution : numpy.ndarray
        ``(S,)`` stationary mode distribution.
    tol : float
        Stop when a step changes the moments by less than ``tol`` of their size.
    max_steps : int
        Give up after this many steps.
    """
    drive = np.asarray(distribution, dtype=float)[:, None, None] * np.asarray(W, dtype=float)
    X = drive.copy()
    for _ in range(max_steps):
        nxt = system.step(X) + drive
        change = float(np.max(np.abs(nxt - X)))
        X = nxt
        if change <= tol * float(np.max(np.abs(X))):
            return X
    raise ProblemError(f"the stationary second moment did not converge in {max_steps} steps")


def reachable_subspaces(
    system: MarkovJumpSystem,
    start: dict[int, np.ndarray],
    inject: np.ndarray | None = None,
    relevant: np.ndarray | None = None,
    tol: float = 1e-7,
) -> list[np.ndarray]:
    """Orthonormal bases of the subspaces ``V_j`` in which ``xi(k)`` lies when ``theta(k) = j``.

    Parameters
    ----------
    system : MarkovJumpSystem
    start : dict
        ``{mode: basis}``: the starts considered, ``xi(0)`` in the range of ``basis``
        (``(d, r)``) with ``theta(0) = mode``.
    inject : numpy.ndarray, optional
        ``(d, r)``: directions an additive disturbance adds to ``xi`` at every step,
        in every mode.
    relevant : numpy.ndarray, optional
        ``(S, d)`` boolean: the coordinates of ``xi`` that still matter in each mode.
        The others are dropped, which is exact only when they never reach a relevant
        one later: ``T_j F_i = T_j F_i T_i`` for every transition ``i -> j`` (``T`` the
        coordinate masks), which is checked.
    tol : float
        A new direction is kept when it is larger than ``tol`` times the image it comes
        from; smaller ones are rounding errors of directions already held.

    Returns
    -------
    list of numpy.ndarray
        ``S`` bases ``(d, r_j)`` (``r_j = 0`` for a mode the starts never reach), the
        smallest subspaces with ``T_j F_i V_i`` inside ``V_j`` for every transition.
    """
    S, d = system.modes, system.dimension
    keep = np.ones((S, d), dtype=bool) if relevant is None else np.asarray(relevant, dtype=bool)
    if keep.shape != (S, d):
        raise ProblemError(f"relevant has shape {keep.shape} but must be ({S}, {d})")
    successors = [np.flatnonzero(row) for row in system.P]
    for i in range(S):
        for j in successors[i]:
            image = system.F[i][keep[j]]
            if np.any(image[:, ~keep[i]] != 0):
                raise ProblemError(
                    f"coordinates dropped in mode {i} reach a relevant one of mode {j}: "
                    "the relevant masks are not exact"
                )
    bases = [np.zeros((d, 0)) for _ in range(S)]
    pending: deque[int] = deque()
    queued: set[int] = set()

    def absorb(j: int, W: np.ndarray) -> None:
        # rounding errors are relative to the whole image, not to the part mode j keeps
        scale = max(float(np.linalg.norm(W)), np.finfo(float).tiny)  # Frobenius: cheap, within sqrt(r) of 2
        W = np.where(keep[j][:, None], W, 0.0)
        V = bases[j]
        R = W - V @ (V.T @ W)
        R -= V @ (V.T @ R)  # once more: one Gram-Schmidt pass loses orthogonality
        if not R.size or np.linalg.norm(R) <= tol * scale:
            return
        U, sigma, _ = np.linalg.svd(R, full_matrices=False)
        new = U[:, sigma > tol * scale]
        if new.shape[1]:
            bases[j] = np.hstack([V, new])
            if j not in queued:
                queued.add(j)
                pending.append(j)

    for mode, basis in start.items():
        absorb(int(mode), np.asarray(basis, dtype=float))
    if inject is not None:
        for mode in range(S):
            absorb(mode, np.asarray(inject, dtype=float))
    while pending:
        i = pending.popleft()
        queued.discard(i)
        image = system.F[i] @ bases[i]
        for j in successors[i]:
            absorb(int(j), image)
    return bases
