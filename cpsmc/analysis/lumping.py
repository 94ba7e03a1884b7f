"""Exact lumping of a jump system's modes.

Two modes of a Markov jump linear system can be merged when they have the same mode
matrix and the same probability of moving into every class of merged modes: the chain is
then ordinarily lumpable, and ``Y_c = sum_{j in c} X_j`` obeys the same recursion with the
lumped chain. The summed moments, every cost that reads them and the spectral radius are
the full system's (:func:`lump`). On the paper's loop with error feedback this takes 8268
reachable modes to 4303; on its plain loop with the "timestamp" composition, 636 to 210.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse

from ..errors import ProblemError

__all__ = ["Lumping", "kept_modes", "lump", "transition_matrix"]


@dataclass(frozen=True, eq=False)
class Lumping:
    """A partition of the modes under which the chain is exactly (ordinarily) lumpable.

    Attributes
    ----------
    classes : numpy.ndarray
        ``(S,)``: the class of every mode, numbered by first appearance (so the first
        mode's class is 0).
    representatives : numpy.ndarray
        ``(C,)``: the first mode of every class.
    P : numpy.ndarray or scipy.sparse.csr_matrix
        ``(C, C)``: the lumped chain, ``P[a, b]`` the probability of moving from any mode
        of class ``a`` into class ``b`` (the same for every mode of ``a``).
    """

    classes: np.ndarray
    representatives: np.ndarray
    P: Any

    @property
    def count(self) -> int:
        """The number of classes."""
        return int(self.representatives.size)


def lump(
    keys: Sequence[Hashable],
    transitions: Sequence[tuple[int, int, float]],
    modes: int,
    dense_below: int = 2048,
) -> Lumping:
    """The coarsest partition of the modes that refines ``keys`` and under which the chain
    is exactly lumpable: two modes share a class when they have the same key (the same
    mode matrix ``F``) and the same total probability into every class.

    Then ``Y_c = sum_{j in c} X_j`` obeys ``Y_c(k+1) = sum_a Pbar[a, c] F_a Y_a F_a'``
    exactly, so the summed moments and every cost that reads them are those of the full
    system, and the spectral radius too (the aggregation maps the Perron eigenvector to a
    nonzero positive semidefinite eigenvector of the lumped operator, whose eigenvalues
    are eigenvalues of the full one). No tolerance decides: the probabilities into a class
    are summed in sorted order, so two modes with the same transitions get bit-identical
    sums, and modes whose sums differ at all stay apart.

    Parameters
    ----------
    keys : sequence of hashable
        ``(S,)``: modes with different keys never share a class (what decides ``F_i``).
    transitions : sequence of (int, int, float)
        ``(i, j, p)``: from mode ``i`` to mode ``j`` with probability ``p`` (repeated
        pairs add up).
    modes : int
        ``S``.
    dense_below : int
        The lumped matrix is a dense array below this many classes, else sparse.

    Returns
    -------
    Lumping
    """
    if len(keys) != modes:
        raise ProblemError(f"keys has {len(keys)} entries but there are {modes} modes", parameter="keys")
    moves = np.array(transitions, dtype=float).reshape(-1, 3)
    source, target, probability = moves[:, 0].astype(np.intp), moves[:, 1].astype(np.intp), moves[:, 2]
    ids: dict[Hashable, int] = {}
    classes = np.array([ids.setdefault(key, len(ids)) for key in keys], dtype=np.intp)
    count = len(ids)
    while True:
        sources, groups, sums = _class_sums(source, classes[target], probability)
        # each mode's signature: its class and the (class, probability) pairs it moves into
        bounds = np.searchsorted(sources, np.arange(modes + 1))
        signature: dict[tuple[Any, ...], int] = {}
        refined = np.empty(modes, dtype=np.intp)
        for i in range(modes):
            lo, hi = bounds[i], bounds[i + 1]
            key = (int(classes[i]), groups[lo:hi].tobytes(), sums[lo:hi].tobytes())
            refined[i] = signature.setdefault(key, len(signature))
        if len(signature) == count:
            break
        classes, count = _renumber(refined), len(signature)
    classes = _renumber(classes)
    representatives = np.array([int(np.flatnonzero(classes == c)[0]) for c in range(count)], dtype=np.intp)
    chosen = np.isin(source, representatives)
    rows, cols, values = _class_sums(source[chosen], classes[target[chosen]], probability[chosen])
    order = np.empty(modes, dtype=np.intp)
    order[representatives] = np.arange(count)
    matrix = scipy.sparse.csr_matrix((values, (order[rows], cols)), shape=(count, count))
    return Lumping(classes, representatives, matrix.toarray() if count < dense_below else matrix)


def kept_modes(
    modes: Sequence[Any],
    transitions: Sequence[tuple[int, int, float]],
    keys: Sequence[Hashable],
    lumped: bool = True,
) -> tuple[list[Any], Any]:
    """The modes a jump system keeps and its transition matrix: one mode per class of the
    exact lumping by ``keys`` (:func:`lump`; the first of each class), or every mode.

    Parameters
    ----------
    modes : sequence
        The reachable modes, the start first.
    transitions : sequence of (int, int, float)
        ``(i, j, p)`` between them.
    keys : sequence of hashable
        What decides each mode's matrix.
    lumped : bool
        Lump, or keep every mode.
    """
    if not lumped:
        return list(modes), transition_matrix(transitions, len(modes))
    grouping = lump(keys, transitions, len(modes))
    return [modes[i] for i in grouping.representatives], grouping.P


def transition_matrix(
    transitions: Sequence[tuple[int, int, float]], modes: int, dense_below: int = 2048
) -> Any:
    """The ``(S, S)`` transition matrix of ``(i, j, p)`` moves (repeated pairs add up):
    a dense array below ``dense_below`` modes, else a sparse matrix.

    Parameters
    ----------
    transitions : sequence of (int, int, float)
        The moves.
    modes : int
        ``S``.
    dense_below : int
        Where the matrix becomes sparse.
    """
    moves = np.array(transitions, dtype=float).reshape(-1, 3)
    matrix = scipy.sparse.csr_matrix(
        (moves[:, 2], (moves[:, 0].astype(np.intp), moves[:, 1].astype(np.intp))), shape=(modes, modes)
    )
    return matrix.toarray() if modes < dense_below else matrix


def _class_sums(source: np.ndarray, group: np.ndarray, probability: np.ndarray) -> tuple[np.ndarray, ...]:
    """For every pair ``(source, group)``: the sum of its probabilities, added in sorted
    order (so the same multiset gives the same bits). Sorted by source, then group."""
    if source.size == 0:
        return source, group, probability
    order = np.lexsort((probability, group, source))
    s, g, p = source[order], group[order], probability[order]
    starts = np.flatnonzero(np.r_[True, (s[1:] != s[:-1]) | (g[1:] != g[:-1])])
    return s[starts], g[starts], np.add.reduceat(p, starts)


def _renumber(classes: np.ndarray) -> np.ndarray:
    """Class labels numbered by first appearance."""
    _, first, inverse = np.unique(classes, return_index=True, return_inverse=True)
    rank = np.empty(first.size, dtype=np.intp)
    rank[np.argsort(first)] = np.arange(first.size)
    return rank[inverse]
