"""The second-moment operator of a delay line on the coordinates each mode still reads.

In a delay line ``F_i = [R_i; I 0]`` the oldest coordinates of ``xi`` are only carried
down until they fall off the end. In mode ``i`` the future reads the first ``h_i``
coordinates at most, with ``h`` the smallest prefix lengths such that

    h_i >= (last column R_i reads) + 1   and   h_i >= h_j - r  for every successor j

(the coordinate ``c >= r`` of ``xi(k+1)`` is the coordinate ``c - r`` of ``xi(k)``).
Restricted to those prefixes the recursion is exact for every second moment that
matters: the first ``h_j`` coordinates of ``F_i xi`` depend on the first ``h_i`` of ``xi``
only. The coordinates left out only shift down and fall off (a nilpotent part), so the
restricted operator has the nonzero spectrum, and the spectral radius, of the full one.
On the paper's loop with error feedback the prefixes hold about a third of the ``d^2``
entries per mode, and the transition sum reads about an eighth.

Modes are grouped by prefix length. Moments are one flat vector holding a ``(S_g, h_g,
h_g)`` block per group (:meth:`PrefixOperator.views`), so that the eigensolvers of
:mod:`cpsmc.analysis.spectral` take them as they are; a step stacks the images of all
the modes that move into a group, cropped to its length, and sums them with one sparse
product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse

__all__ = ["PrefixOperator", "prefix_lengths"]


def prefix_lengths(top: np.ndarray, forward: scipy.sparse.csr_matrix) -> np.ndarray:
    """The smallest exact prefix lengths ``h_i`` of a delay line (the module docstring),
    at least ``r``: a monotone fixed point reached from below.

    Parameters
    ----------
    top : numpy.ndarray
        ``(S, r, d)``: the top rows ``R_i``.
    forward : scipy.sparse.csr_matrix
        ``(S, S)``: the transition matrix.
    """
    S, r, d = top.shape
    reads = np.array([np.flatnonzero(np.any(R != 0.0, axis=0)).max(initial=-1) + 1 for R in top])
    sizes = np.maximum(reads, r)
    while True:
        longest = np.maximum.reduceat(sizes[forward.indices], forward.indptr[:-1])
        grown = np.minimum(np.maximum(sizes, longest - r), d)
        if np.array_equal(grown, sizes):
            return sizes
        sizes = grown


@dataclass(frozen=True)
class _Inflow:
    """Everything that moves into the modes of one group: the sources (a group, the rows of
    its modes that move there or None for all of them, their count) stacked in order, and
    the transposed transition probabilities from those stacked sources."""

    sources: tuple[tuple[int, np.ndarray | None, int], ...]
    matrix: scipy.sparse.csr_matrix  # (modes of the group, sum of the counts)


class PrefixOperator:
    """The second-moment operator of a delay line restricted to each mode's relevant
    prefix (the module docstring), on flat vectors.

    Parameters
    ----------
    top : numpy.ndarray
        ``(S, r, d)``: the top rows ``R_i`` of ``F_i = [R_i; I 0]``.
    forward : scipy.sparse.csr_matrix
        ``(S, S)``: the transition matrix ``P``.

    Attributes
    ----------
    sizes : numpy.ndarray
        ``(S,)``: the prefix length ``h_i`` of every mode.
    groups : list of numpy.ndarray
        The modes of each group in the order the flat vector holds them; every mode of a
        group has the same prefix length ``lengths[g]``.
    """

    def __init__(self, top: np.ndarray, forward: scipy.sparse.csr_matrix) -> None:
        S, r, d = top.shape
        self.shift, self.dimension = r, d
        self.sizes = prefix_lengths(top, forward)
        lengths = np.unique(self.sizes)
        self.lengths = [int(h) for h in lengths]
        self.groups = [np.flatnonzero(self.sizes == h) for h in lengths]
        counts = [modes.size * h * h for modes, h in zip(self.groups, self.lengths, strict=True)]
        self._offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)
        group_of = np.empty(S, dtype=np.intp)
        position = np.empty(S, dtype=np.intp)
        for g, modes in enumerate(self.groups):
            group_of[modes] = g
            position[modes] = np.arange(modes.size)
        self._tops = [
            np.ascontiguousarray(top[modes][:, :, :h])
            for modes, h in zip(self.groups, self.lengths, strict=True)
        ]
        transposed = forward.T.tocoo()  # entries (j, i): P[i, j]
        self._inflows: list[_Inflow] = []
        for G, targets in enumerate(self.groups):
            into = group_of[transposed.row] == G
            sources, blocks = [], []
            for g, modes in enumerate(self.groups):
                keep = into & (group_of[transposed.col] == g)
                if not keep.any():
                    continue
                cols = position[transposed.col[keep]]
                used = np.unique(cols)
                rows = position[transposed.row[keep]]
                blocks.append(
                    scipy.sparse.csr_matrix(
                        (transposed.data[keep], (rows, np.searchsorted(used, cols))),
                        shape=(targets.size, used.size),
                    )
                )
                sources.append((g, None if used.size == modes.size else used, int(used.size)))
            matrix = (
                scipy.sparse.hstack(blocks, format="csr")
                if blocks
                else scipy.sparse.csr_matrix((targets.size, 0))
            )
            self._inflows.append(_Inflow(tuple(sources), matrix))
        self._stack: np.ndarray | None = None

    @property
    def size(self) -> int:
        """The length of the flat vectors: ``sum_i h_i^2``."""
        return int(self._offsets[-1])

    def views(self, flat: np.ndarray) -> list[np.ndarray]:
        """The ``(S_g, h_g, h_g)`` blocks of a flat vector (views, not copies).

        Parameters
        ----------
        flat : numpy.ndarray
            ``(size,)`` moments.
        """
        return [
            flat[a:b].reshape(modes.size, h, h)
            for a, b, modes, h in zip(
                self._offsets[:-1], self._offsets[1:], self.groups, self.lengths, strict=True
            )
        ]

    def restrict(self, X: np.ndarray) -> np.ndarray:
        """The prefixes of full ``(S, d, d)`` moments, as a flat vector.

        Parameters
        ----------
        X : numpy.ndarray
            ``(S, d, d)`` moments in the system's mode order.
        """
        flat = np.empty(self.size)
        for view, modes, h in zip(self.views(flat), self.groups, self.lengths, strict=True):
            view[...] = X[modes][:, :h, :h]
        return flat

    def expand(self, flat: np.ndarray) -> np.ndarray:
        """Full ``(S, d, d)`` moments, zero beyond the prefixes.

        Parameters
        ----------
        flat : numpy.ndarray
            ``(size,)`` moments.
        """
        d = self.dimension
        out = np.zeros((int(self.sizes.size), d, d))
        for view, modes, h in zip(self.views(flat), self.groups, self.lengths, strict=True):
            out[modes, :h, :h] = view
        return out

    def identity(self) -> np.ndarray:
        """The identity on every prefix: a positive definite start."""
        flat = np.zeros(self.size)
        for view in self.views(flat):
            view[:] = np.eye(view.shape[1])
        return flat

    def trace_weights(self) -> np.ndarray:
        """1 on the flat positions of every diagonal: ``weights @ flat = sum_j tr(X_j)``."""
        return self.identity()

    def total(self, flat: np.ndarray, size: int) -> np.ndarray:
        """``sum_j X_j`` on the first ``size`` coordinates (at most the shortest prefix).

        Parameters
        ----------
        flat : numpy.ndarray
            ``(size,)`` moments.
        size : int
            How many leading coordinates.
        """
        out = np.zeros((size, size))
        for view in self.views(flat):
            out += view[:, :size, :size].sum(axis=0)
        return out

    def point(self, mode: int, matrix: np.ndarray) -> np.ndarray:
        """Moments that are ``matrix`` (cropped to the prefix) in ``mode`` and 0 elsewhere.

        Parameters
        ----------
        mode : int
            The mode.
        matrix : numpy.ndarray
            ``(d, d)``; zero beyond the mode's prefix (checked).
        """
        h = int(self.sizes[mode])
        if np.any(matrix[h:]) or np.any(matrix[:, h:]):
            raise ValueError(f"the moment of mode {mode} is nonzero beyond its prefix of {h}")
        flat = np.zeros(self.size)
        for view, modes in zip(self.views(flat), self.groups, strict=True):
            if mode in modes:
                view[int(np.searchsorted(modes, mode))] = matrix[:h, :h]
        return flat

    def add_leading(self, flat: np.ndarray, weights: np.ndarray, W: np.ndarray) -> None:
        """Add ``weights[i] W`` to the leading ``W.shape[0]`` coordinates of every mode, in place.

        Parameters
        ----------
        flat : numpy.ndarray
            ``(size,)`` moments, changed.
        weights : numpy.ndarray
            ``(S,)`` one weight per mode.
        W : numpy.ndarray
            ``(q, q)``, ``q`` at most the shortest prefix.
        """
        q = W.shape[0]
        for view, modes in zip(self.views(flat), self.groups, strict=True):
            view[:, :q, :q] += weights[modes][:, None, None] * W

    def quadratic(self, flat: np.ndarray, rows: np.ndarray, weight: np.ndarray) -> float:
        """``sum_i tr(weight U_i X_i U_i')``: ``E[u' weight u]`` for ``u = U_i xi`` in mode
        ``i``, with every ``U_i`` zero beyond its mode's prefix.

        Parameters
        ----------
        flat : numpy.ndarray
            ``(size,)`` moments.
        rows : numpy.ndarray
            ``(S, q, d)``: ``U_i`` of every mode.
        weight : numpy.ndarray
            ``(q, q)``.
        """
        total = 0.0
        for view, modes, h in zip(self.views(flat), self.groups, self.lengths, strict=True):
            U = rows[modes][:, :, :h]
            total += float(np.einsum("sqa,sab,srb,qr->", U, view, U, weight))
        return total

    def step(self, flat: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """One step of the recursion on the prefixes: exact for any moments, symmetric or
        not (``sum_i P[i, j] F_i X_i F_i'`` restricted to ``h_j``).

        Parameters
        ----------
        flat : numpy.ndarray
            ``(size,)`` moments.
        out : numpy.ndarray, optional
            ``(size,)`` where to write the result (not ``flat``); a new array by default.
        """
        r = self.shift
        images = []
        for R, X in zip(self._tops, self.views(np.asarray(flat, dtype=float)), strict=True):
            RX = R @ X  # (S_g, r, h_g)
            images.append((RX @ R.transpose(0, 2, 1), RX, X @ R.transpose(0, 2, 1), X))
        out = np.empty(self.size) if out is None else out
        if self._stack is None:  # one buffer for the stacked images, kept: no page faults per step
            self._stack = np.empty(
                max(
                    inflow.matrix.shape[1] * h * h
                    for inflow, h in zip(self._inflows, self.lengths, strict=True)
                )
            )
        for inflow, h, view in zip(self._inflows, self.lengths, self.views(out), strict=True):
            # F X F' = [[R X R', R X Z'], [Z X R', Z X Z']] (Z = [I 0]) of every source,
            # cropped to h and stacked, then summed into the group's modes at once
            count_all = inflow.matrix.shape[1]
            stacked = self._stack[: count_all * h * h].reshape(count_all, h, h)
            offset = 0
            for g, rows, count in inflow.sources:
                corner, RX, XRt, X = images[g]
                pick = slice(None) if rows is None else rows
                block = stacked[offset : offset + count]
                block[:, :r, :r] = corner[pick]
                block[:, :r, r:] = RX[pick, :, : h - r]
                block[:, r:, :r] = XRt[pick, : h - r, :]
                block[:, r:, r:] = X[pick, : h - r, : h - r]
                offset += count
            view[...] = np.asarray(inflow.matrix @ stacked.reshape(offset, h * h)).reshape(view.shape)
        return out

    @property
    def step_bytes(self) -> float:
        """Bytes a step holds beside its input and output: the stacked images of the largest
        inflow."""
        return 8.0 * max(
            inflow.matrix.shape[1] * h * h for inflow, h in zip(self._inflows, self.lengths, strict=True)
        )
