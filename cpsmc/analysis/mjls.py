"""Second moments of a Markov jump linear system ``xi(k+1) = F_{theta(k)} xi(k)``.

With ``theta`` a Markov chain on modes ``0..S-1`` (transition matrix ``P``) and
``X_j(k) = E[xi(k) xi(k)' 1{theta(k) = j}]``, the second moments obey the exact linear
recursion (Costa, Fragoso, Marques, *Discrete-Time Markov Jump Linear Systems*, 2005)

    X_j(k+1) = sum_i P[i, j] F_i X_i(k) F_i',

and ``E[xi xi'] = sum_j X_j``. The system is mean-square stable exactly when the spectral
radius of that operator ``L`` is below 1.

The operator is applied matrix-free (batched ``F X F'`` products, then the sparse
transition matrix), never as the ``S d^2``-square matrix, and exactly for any ``X``,
symmetric or not. For a delay line (:class:`DelayLine`, ``F_i = [R_i; I 0]``) a step
costs ``O(S r d^2)``, and the spectral radius is computed on each mode's relevant prefix
(:mod:`cpsmc.analysis.prefix`), which has the same radius at a fraction of the size. The
radius (:meth:`MarkovJumpSystem.radius`) comes from a dense eigendecomposition when the
operator is small, from ARPACK when its Krylov basis fits in memory, and otherwise from
power iteration on positive definite iterates (:mod:`cpsmc.analysis.spectral`), and says
which method gave it and how well it converged. Exactly lumpable modes are merged
before (:mod:`cpsmc.analysis.lumping`).

The operator test covers every ``xi`` in every mode. From a given kind of start the
state only visits a subspace ``V_j`` in mode ``j`` (:func:`reachable_subspaces`); the
recursion restricted to those subspaces (projection on ``V_j`` after each step) is exact
for such starts, its spectral radius is the mean-square test for them, and rounding
errors can no longer leave the subspaces and grow there.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .._validation import memory_limit
from ..errors import ProblemError
from .prefix import PrefixOperator
from .spectral import SpectralRadius, arnoldi_radius, arrays_held, dense_radius, power_radius

__all__ = [
    "DelayLine",
    "MarkovJumpSystem",
    "SpectralRadius",
    "reachable_subspaces",
    "stationary_by_iteration",
    "stationary_distribution",
]

#: Operators of at most this many entries (``S d^2``) get a dense eigendecomposition.
DENSE_SIZE = 400
#: ARPACK is chosen only while its vectors stay below this many bytes (else power iteration).
ARNOLDI_BUDGET = 3 * 1024**3
#: What a matrix-free radius holds whatever the operator's size (ARPACK's small arrays).
FIXED_BYTES = 1024**2
#: Rows of the ``d x d`` moments built at once in a delay-line step (bounds its temporaries).
CHUNK_BYTES = 64 * 1024**2


class DelayLine(Sequence[np.ndarray]):
    """Mode matrices of the form ``F_i = [R_i; I 0]``, stored by their top rows.

    The rows of every ``F_i`` from ``r`` on copy ``xi[:-r]`` down by ``r`` (a delay line,
    as in the loop's history), so only ``R_i`` (``r x d``) is stored; ``F[i]`` builds the
    whole matrix when asked.

    Parameters
    ----------
    top : array_like
        ``(S, r, d)``: ``R_i`` of every mode, ``0 < r < d``.
    """

    def __init__(self, top: Any) -> None:
        top = np.array(top, dtype=float)
        if top.ndim != 3 or not 0 < top.shape[1] < top.shape[2]:
            raise ProblemError(f"top has shape {top.shape} but must be (S, r, d) with 0 < r < d")
        top.setflags(write=False)
        self.top = top

    def __len__(self) -> int:
        return int(self.top.shape[0])

    @overload
    def __getitem__(self, index: int) -> np.ndarray: ...

    @overload
    def __getitem__(self, index: slice) -> list[np.ndarray]: ...

    def __getitem__(self, index: int | slice) -> np.ndarray | list[np.ndarray]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        r, d = self.top.shape[1:]
        block = np.zeros((d, d))
        block[:r] = self.top[index]
        block[r:, : d - r] = np.eye(d - r)
        return block

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[i] for i in range(len(self)))


@dataclass(frozen=True, eq=False)
class MarkovJumpSystem:
    """``xi(k+1) = F[theta(k)] xi(k)`` with ``theta`` a Markov chain.

    Parameters
    ----------
    F : sequence of numpy.ndarray or DelayLine
        ``S`` matrices ``(d, d)``, one per mode.
    P : array_like or scipy.sparse matrix
        ``(S, S)`` transition matrix, rows summing to 1 (sparse for many modes).
    bases : sequence of numpy.ndarray, optional
        ``S`` matrices ``(d, r_j)`` with orthonormal columns: each mode's second moment
        is projected on the range of its basis after every step, the recursion
        restricted to those subspaces (see :meth:`restricted`).
    shift : int, optional
        When positive, every ``F_i`` has the form ``[R_i; I 0]``: its rows from
        ``shift`` on copy ``xi[:-shift]`` down by ``shift`` (a delay line, as in the
        loop's history), which is checked. A step then costs ``O(S shift d^2)`` instead
        of ``O(S d^3)``. A :class:`DelayLine` gives it by itself.
    """

    F: Sequence[np.ndarray]
    P: Any
    bases: Sequence[np.ndarray] | None = None
    shift: int = 0
    _top: np.ndarray | None = field(init=False, repr=False)
    _stacked: np.ndarray | None = field(init=False, repr=False)
    _forward: scipy.sparse.csr_matrix = field(init=False, repr=False)
    _transposed: scipy.sparse.csr_matrix = field(init=False, repr=False)
    _prefix: PrefixOperator | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        if isinstance(self.F, DelayLine):
            top = self.F.top
            S, r, d = top.shape
            if self.shift not in (0, r):
                raise ProblemError(f"shift = {self.shift} but the delay line's top rows number {r}")
            object.__setattr__(self, "shift", r)
            stacked = None
        else:
            F = tuple(np.asarray(f, dtype=float) for f in self.F)
            if not F:
                raise ProblemError("F is empty: give one matrix per mode")
            S, d = len(F), F[0].shape[0]
            for i, f in enumerate(F):
                if f.shape != (d, d):
                    raise ProblemError(f"F[{i}] has shape {f.shape} but must be ({d}, {d})")
            object.__setattr__(self, "F", F)
            stacked = np.stack(F)
            top = None
            if self.shift:
                r = int(self.shift)
                delay_line = np.eye(d - r, d)
                if not 0 < r < d or any(not np.array_equal(f[r:], delay_line) for f in F):
                    raise ProblemError(
                        f"shift = {self.shift}: the rows of every F from {self.shift} on must be "
                        f"[I 0], copying xi[:-{self.shift}] down"
                    )
                top = np.ascontiguousarray(stacked[:, :r])
                stacked = None  # the step reads the top rows only
        forward = scipy.sparse.csr_matrix(self.P, dtype=float)
        if forward.shape != (S, S):
            raise ProblemError(f"P has shape {forward.shape} but there are {S} modes")
        sums = np.asarray(forward.sum(axis=1)).ravel()
        if (forward.data < 0).any() or not np.allclose(sums, 1.0, atol=1e-12):
            raise ProblemError("P must be a transition matrix: nonnegative rows summing to 1")
        if not scipy.sparse.issparse(self.P):
            object.__setattr__(self, "P", np.asarray(self.P, dtype=float))
        if self.bases is not None:
            width = max(1, max(np.shape(V)[1] for V in self.bases))
            padded = np.zeros((S, d, width))  # zero columns: the projector V V' is unchanged
            for j, V in enumerate(self.bases):
                V = np.asarray(V, dtype=float)
                if V.ndim != 2 or V.shape[0] != d:
                    raise ProblemError(f"bases[{j}] has shape {V.shape} but must be ({d}, r)")
                padded[j, :, : V.shape[1]] = V
            object.__setattr__(self, "bases", padded)
        object.__setattr__(self, "_top", top)
        object.__setattr__(self, "_stacked", stacked)
        object.__setattr__(self, "_forward", forward)
        object.__setattr__(self, "_transposed", forward.T.tocsr())

    @property
    def modes(self) -> int:
        return len(self.F)

    @property
    def dimension(self) -> int:
        return int(self._top.shape[2] if self._top is not None else self.F[0].shape[0])

    @property
    def moment_bytes(self) -> float:
        """Bytes of one array of mode-wise second moments, ``(S, d, d)`` floats."""
        return 8.0 * self.modes * self.dimension**2

    def successors(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The modes ``j`` with ``P[i, j] > 0`` and those probabilities.

        Parameters
        ----------
        i : int
            The mode.
        """
        start, stop = self._forward.indptr[i], self._forward.indptr[i + 1]
        keep = self._forward.data[start:stop] > 0
        return self._forward.indices[start:stop][keep], self._forward.data[start:stop][keep]

    def same_chain(self, other: MarkovJumpSystem) -> bool:
        """Whether ``other`` has the same modes and transition matrix.

        Parameters
        ----------
        other : MarkovJumpSystem
            The system to compare with.
        """
        return self._forward.shape == other._forward.shape and (self._forward != other._forward).nnz == 0

    def propagate(self, distribution: np.ndarray) -> np.ndarray:
        """The mode distribution one step later: ``P' p``.

        Parameters
        ----------
        distribution : numpy.ndarray
            ``(S,)`` probabilities of the modes now.
        """
        return np.asarray(self._transposed @ np.asarray(distribution, dtype=float))

    def step(self, X: np.ndarray) -> np.ndarray:
        """One step of the recursion on ``(S, d, d)`` second moments.

        Exact for any ``X`` (not only symmetric ones): ``sum_i P[i, j] F_i X_i F_i'``.
        """
        X = np.asarray(X, dtype=float)
        S, d = self.modes, self.dimension
        if self._top is None:
            F = self._stacked
            assert F is not None
            out = self.propagate_images((F @ X) @ F.transpose(0, 2, 1))  # batched, O(S d^3)
        else:
            out = self._delay_line_step(X)
        if self.bases is not None:  # V (V' Y V) V', cheaper than (V V') Y (V V') for r < d
            V = np.asarray(self.bases)  # stacked and zero-padded in __post_init__
            Vt = V.transpose(0, 2, 1)
            out = V @ (Vt @ out @ V) @ Vt
        return out.reshape(S, d, d)

    def propagate_images(self, images: np.ndarray) -> np.ndarray:
        """``sum_i P[i, j] images_i`` for every ``j``: what each mode's image adds to the
        modes it moves to.

        Parameters
        ----------
        images : numpy.ndarray
            ``(S, ...)``: one array per mode.
        """
        S = images.shape[0]
        return np.asarray(self._transposed @ images.reshape(S, -1)).reshape(images.shape)

    def apply_modes(self, vectors: np.ndarray) -> np.ndarray:
        """``F_i v_i`` for every mode ``i``.

        Parameters
        ----------
        vectors : numpy.ndarray
            ``(S, d)``: one vector per mode.
        """
        v = np.asarray(vectors, dtype=float)
        if self._top is None:
            F = self._stacked
            assert F is not None
            return np.einsum("sij,sj->si", F, v)
        r = self._top.shape[1]
        out = np.empty_like(v)
        out[:, :r] = np.einsum("sij,sj->si", self._top, v)
        out[:, r:] = v[:, :-r]
        return out

    def _delay_line_step(self, X: np.ndarray) -> np.ndarray:
        """The step for ``F_i = [R_i; I 0]``: with ``Z = [I 0]``,

        ``F X F' = [[R X R', R X Z'], [Z X R', Z X Z']]``, where ``R X Z' = (R X)[:, :-r]``,
        ``Z X R' = (X R')[:-r, :]`` and ``Z X Z' = X[:-r, :-r]``. The rows of every
        ``F_i X_i F_i'`` are built a chunk at a time and summed into their destinations at
        once, so the step holds the input, the output and one chunk."""
        top = self._top
        assert top is not None
        S, r, d = top.shape
        RX = top @ X  # (S, r, d)
        XRt = X @ top.transpose(0, 2, 1)  # (S, d, r); its rows r.. are Z X R'
        corner = RX @ top.transpose(0, 2, 1)  # R X R'
        out = np.empty((S, d, d))
        rows = max(1, int(CHUNK_BYTES // (8 * S * d)))
        for first in range(0, d, rows):
            last = min(d, first + rows)
            block = np.empty((S, last - first, d))
            split = min(max(r, first), last)  # rows first..split-1 are R's, split..last-1 the shift's
            block[:, : split - first, :r] = corner[:, first:split]
            block[:, : split - first, r:] = RX[:, first:split, :-r]
            block[:, split - first :, :r] = XRt[:, split - r : last - r]
            block[:, split - first :, r:] = X[:, split - r : last - r, :-r]
            out[:, first:last] = self.propagate_images(block)
        return out

    def adjoint_step(self, Pm: np.ndarray) -> np.ndarray:
        """The adjoint operator ``L*(P)_i = F_i' (sum_j P[i, j] P_j) F_i`` on ``(S, d, d)``.

        ``sum_i tr(P_i L(X)_i) = sum_i tr(L*(P)_i X_i)``: a coupled Lyapunov certificate
        is a fixed point of it (:mod:`cpsmc.analysis.certificate`).

        Parameters
        ----------
        Pm : numpy.ndarray
            ``(S, d, d)`` matrices, one per mode.
        """
        Pm = np.asarray(Pm, dtype=float)
        S, d = self.modes, self.dimension
        expected = np.asarray(self._forward @ Pm.reshape(S, d * d)).reshape(S, d, d)
        if self._top is None:
            F = self._stacked
            assert F is not None
            return F.transpose(0, 2, 1) @ expected @ F
        top = self._top
        r = top.shape[1]
        Rt = top.transpose(0, 2, 1)  # (S, d, r)
        # F = [R; Z]: F' E F = R' E11 R + R' E12 Z + Z' E21 R + Z' E22 Z, Z = [I 0]
        out = Rt @ expected[:, :r, :r] @ top
        out[:, :, : d - r] += Rt @ expected[:, :r, r:]
        out[:, : d - r, :] += expected[:, r:, :r] @ top
        out[:, : d - r, : d - r] += expected[:, r:, r:]
        return out

    def restricted(self, bases: Sequence[np.ndarray]) -> MarkovJumpSystem:
        """The recursion restricted to the subspaces spanned by ``bases`` (``S`` matrices
        ``(d, r_j)`` with orthonormal columns, as :func:`reachable_subspaces` returns).

        Exact for second moments that start in those subspaces when they are invariant
        (``F_i V_i`` inside ``V_j`` for every transition ``i -> j``); its spectral
        radius is then the mean-square test for such starts.

        Parameters
        ----------
        bases : sequence of numpy.ndarray
            One orthonormal basis per mode.
        """
        return MarkovJumpSystem(self.F, self.P, bases, self.shift)

    def second_moments(self, X0: np.ndarray, steps: int) -> np.ndarray:
        """``E[xi(k) xi(k)']`` for ``k = 0..steps`` (``(steps + 1, d, d)``) from the
        mode-wise initial moments ``X0`` (``(S, d, d)``).

        Parameters
        ----------
        X0 : numpy.ndarray
            ``(S, d, d)`` initial moments per mode.
        steps : int
            Steps of the recursion.
        """
        X = np.asarray(X0, dtype=float).copy()
        out = np.empty((steps + 1, self.dimension, self.dimension))
        out[0] = X.sum(axis=0)
        for k in range(steps):
            X = self.step(X)
            out[k + 1] = X.sum(axis=0)
        return out

    def prefix_operator(self) -> PrefixOperator | None:
        """The operator on each mode's relevant prefix (:mod:`cpsmc.analysis.prefix`) for
        a delay line without ``bases``, else None. Built once."""
        if self._top is None or self.bases is not None:
            return None
        if self._prefix is None:
            object.__setattr__(self, "_prefix", PrefixOperator(self._top, self._forward))
        return self._prefix

    def operator_size(self) -> int:
        """The length of the vectors the matrix-free radius works on: ``sum_i h_i^2`` on
        the prefixes of a delay line, else ``S d^2``."""
        prefix = self.prefix_operator()
        return prefix.size if prefix is not None else self.modes * self.dimension**2

    def radius_memory(self, method: str) -> float:
        """Bytes of the arrays :meth:`radius` holds with ``method``: the dense matrix and
        its eigendecomposition's copy, or the method's vectors of :meth:`operator_size`
        (:func:`~cpsmc.analysis.spectral.arrays_held`) and one step's output and stacked
        images.

        Parameters
        ----------
        method : {"dense", "arnoldi", "power"}
            The method.
        """
        if method == "dense":
            size = self.modes * self.dimension**2
            return 16.0 * size * size
        vectors = 8.0 * arrays_held(method, self.arnoldi_basis() or 20) * self.operator_size()
        return vectors + self._step_bytes() + FIXED_BYTES

    def _step_bytes(self) -> float:
        """What one step holds beside its input and output."""
        prefix = self.prefix_operator()
        if prefix is not None:
            return prefix.step_bytes
        return 3.0 * self.moment_bytes  # the batched products and their transition sum

    def arnoldi_basis(self) -> int:
        """ARPACK's Krylov basis size for this operator: 20, or fewer (down to 8) so that
        its vectors stay below :data:`ARNOLDI_BUDGET` and half the machine's memory; 0
        when even 8 do not fit."""
        vector = 8.0 * self.operator_size()
        budget = min(ARNOLDI_BUDGET, memory_limit()) - self._step_bytes() - FIXED_BYTES
        for basis in range(20, 7, -1):
            if arrays_held("arnoldi", basis) * vector <= budget:
                return basis
        return 0

    def choose_method(self) -> str:
        """The method :meth:`radius` takes by default: ``"dense"`` for an operator of at
        most :data:`DENSE_SIZE` entries, ``"arnoldi"`` while a Krylov basis of at least 8
        vectors fits (:meth:`arnoldi_basis`), else ``"power"``."""
        if self.modes * self.dimension**2 <= DENSE_SIZE:
            return "dense"
        return "arnoldi" if self.arnoldi_basis() else "power"

    def radius(
        self, tol: float = 1e-10, method: str | None = None, max_iterations: int = 20_000
    ) -> SpectralRadius:
        """The spectral radius of the second-moment operator, with how it was found
        (:mod:`cpsmc.analysis.spectral`). The matrix-free methods act on the prefixes of
        a delay line (:meth:`prefix_operator`), which have the same radius, and start from
        the identity in every mode (on the subspaces, when the system is restricted).

        Parameters
        ----------
        tol : float
            Relative tolerance of the radius.
        method : {"dense", "arnoldi", "power"}, optional
            By default :meth:`choose_method`.
        max_iterations : int
            Applications of the operator (power) or restarts (ARPACK) at most.

        Returns
        -------
        SpectralRadius
        """
        method = self.choose_method() if method is None else method
        memory = self.radius_memory(method)
        S, d = self.modes, self.dimension
        if method == "dense":
            return dense_radius(self._flat_step, S * d * d, memory)
        prefix = self.prefix_operator()
        into = None
        if prefix is not None:
            buffer = np.empty(prefix.size)  # ARPACK copies each image out: one buffer serves

            def apply(v: np.ndarray) -> np.ndarray:
                return prefix.step(v, buffer)

            into, start = prefix.step, prefix.identity()
        else:
            apply = self._flat_step
            if self.bases is not None:
                V = np.asarray(self.bases)
                start = (V @ V.transpose(0, 2, 1)).reshape(-1)
            else:
                start = np.broadcast_to(np.eye(d), (S, d, d)).reshape(-1).copy()
        if method == "arnoldi":
            return arnoldi_radius(apply, start, tol, max_iterations, memory, self.arnoldi_basis() or 20)
        if method == "power":
            weights = (
                np.broadcast_to(np.eye(d), (S, d, d)).reshape(-1)
                if prefix is None
                else prefix.trace_weights()
            )
            return power_radius(apply, start, weights, tol, max_iterations, memory, into)
        raise ProblemError(
            f"method = {method!r} but must be 'dense', 'arnoldi' or 'power'", parameter="method"
        )

    def spectral_radius(self, tol: float = 1e-10) -> float:
        """Spectral radius of the second-moment operator (mean-square stable iff < 1).

        Parameters
        ----------
        tol : float
            Relative tolerance (:meth:`radius`).
        """
        return self.radius(tol).value

    def _flat_step(self, v: np.ndarray) -> np.ndarray:
        S, d = self.modes, self.dimension
        return self.step(np.asarray(v, dtype=float).reshape(S, d, d)).reshape(-1)

    def stationary(self, W: np.ndarray, distribution: np.ndarray, tol: float = 1e-12) -> np.ndarray:
        """The stationary second moments ``X_j = sum_i P[i, j] F_i X_i F_i' + pi_j W`` of
        ``xi(k+1) = F xi(k) + w(k)`` with ``E[w w'] = W`` independent of the past, for the
        stationary mode distribution ``pi`` (``(S, d, d)``). Only for a mean-square
        stable system (else it does not exist).

        Parameters
        ----------
        W : numpy.ndarray
            ``(d, d)`` covariance of the additive noise.
        distribution : numpy.ndarray
            ``(S,)`` stationary mode distribution.
        tol : float
            Relative tolerance of GMRES.
        """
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


def stationary_distribution(system: MarkovJumpSystem) -> np.ndarray:
    """The stationary distribution ``pi = P' pi`` of the system's mode chain: the
    eigenvector of ``P'`` for the eigenvalue nearest 1 (dense, for fewer than 2048
    modes), or a sparse solve of ``(P' - I) pi = 0`` with ``sum(pi) = 1`` (the loop's
    chains are irreducible on their reachable modes).

    Parameters
    ----------
    system : MarkovJumpSystem
        The system whose transition matrix is used.
    """
    S = system.modes
    if S < 2048:
        values, vectors = np.linalg.eig(system._transposed.toarray())
        vector = np.real(vectors[:, np.argmin(np.abs(values - 1.0))])
        return np.asarray(vector / vector.sum(), dtype=float)
    matrix = (system._transposed - scipy.sparse.identity(S, format="csr")).tolil()
    matrix[0, :] = np.ones(S)
    rhs = np.zeros(S)
    rhs[0] = 1.0
    pi = scipy.sparse.linalg.spsolve(matrix.tocsc(), rhs)
    return np.asarray(pi / pi.sum(), dtype=float)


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
        nxt = system.step(X)
        nxt += drive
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
    successors = [system.successors(i)[0] for i in range(S)]
    for i in range(S):
        Fi = system.F[i]
        for j in successors[i]:
            image = Fi[keep[j]]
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
