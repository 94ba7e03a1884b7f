"""The prediction model of PSMC, paper (16)-(20): ``Phi``, ``Psi`` and ``E(k)``.

With horizon ``N`` (prediction) and ``M`` (control), the predicted sliding vectors
stack as ``S_p(k+1) = Phi x(k) + Psi U(k)`` (17), where

- ``Phi = vstack(C A^p, p = 1..N)``, ``(mN, n)``;
- ``Psi`` is ``(mN, mM)`` with block ``(p, j) = C A^(p-j) B`` for ``j <= p`` and zero
  otherwise (inputs after the control horizon are zero; the printed Psi of the paper
  repeats a row, a typo).

Error feedback (18)-(20): ``e_p(k) = s(k) - s_p(k | k-p)``, the p-step prediction of
``s(k)`` made at ``k - p`` with the model and the inputs applied in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import as_matrix, as_vector, check_finite, check_memory, float_array, positive_int
from ..errors import ProblemError
from .plant import Plant
from .sliding import SlidingSurface

__all__ = ["PredictionModel", "ErrorFeedback", "weight_matrix"]


@dataclass(frozen=True, eq=False)
class PredictionModel:
    """``Phi`` and ``Psi`` of paper (17) for a model, a surface and two horizons.

    Parameters
    ----------
    surface : SlidingSurface
        ``s = C x`` with the controller's model ``(A, B)``.
    N : int
        Prediction horizon.
    M : int
        Control horizon, ``1 <= M``; the paper sets ``M = tau_bar + 1``.

    Attributes
    ----------
    Phi : numpy.ndarray
        ``(m N, n)``.
    Psi : numpy.ndarray
        ``(m N, m M)``, block lower triangular.
    Phi_x : numpy.ndarray
        ``(n N, n)``: the predicted states ``X = Phi_x x + Psi_x U``, block ``j`` is ``A^j``.
    Psi_x : numpy.ndarray
        ``(n N, m M)``: block ``(j, i)`` is ``A^(j-1-i) B`` for ``i < min(j, M)``, so
        ``x(k+j|k) = A^j x(k) + sum_{i=0}^{min(j,M)-1} A^(j-1-i) B u(k+i)``, ``j = 1..N``
        (inputs beyond the control horizon are zero, as in ``Psi``).
    """

    surface: SlidingSurface
    N: int
    M: int
    Phi: np.ndarray = field(init=False, repr=False)
    Psi: np.ndarray = field(init=False, repr=False)
    Phi_x: np.ndarray = field(init=False, repr=False)
    Psi_x: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        N = positive_int(self.N, "N")
        M = positive_int(self.M, "M")
        rows, states = self.surface.C.shape
        inputs = self.surface.plant.n_inputs
        # Phi, Psi, their state forms and the law's gains: a few (N p) x (M m) and N p x n
        check_memory(
            8.0 * (6 * N * rows * M * inputs + 4 * (N + 1) * rows * states),
            f"the prediction matrices of N = {N}, M = {M}",
            "use a shorter horizon",
            "N",
        )
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "M", M)
        plant, C = self.surface.plant, self.surface.C
        A, B = plant.A, plant.B
        m, n = C.shape
        # C A^p for p = 0..N
        CA_powers = np.empty((N + 1, m, n))
        CA_powers[0] = C
        for p in range(1, N + 1):
            CA_powers[p] = CA_powers[p - 1] @ A
        markov = CA_powers[:N] @ B  # C A^i B, i = 0..N-1
        Phi = CA_powers[1:].reshape(m * N, n)
        Psi = np.zeros((m * N, m * M))
        for p in range(1, N + 1):
            for j in range(1, min(p, M) + 1):
                Psi[(p - 1) * m : p * m, (j - 1) * m : j * m] = markov[p - j]
        # the states themselves: A^j and A^(j-1-i) B
        A_powers = np.empty((N + 1, n, n))
        A_powers[0] = np.eye(n)
        for p in range(1, N + 1):
            A_powers[p] = A_powers[p - 1] @ A
        Phi_x = A_powers[1:].reshape(n * N, n)
        Psi_x = np.zeros((n * N, m * M))
        for j in range(1, N + 1):
            for i in range(min(j, M)):
                Psi_x[(j - 1) * n : j * n, i * m : (i + 1) * m] = A_powers[j - 1 - i] @ B
        for name, value in (("Phi", Phi), ("Psi", Psi), ("Phi_x", Phi_x), ("Psi_x", Psi_x)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def plant(self) -> Plant:
        """The controller's model."""
        return self.surface.plant

    @property
    def C(self) -> np.ndarray:
        """The surface matrix."""
        return self.surface.C

    @property
    def m(self) -> int:
        """Number of inputs (and sliding variables)."""
        return self.surface.C.shape[0]

    def predict_states(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``x(k+1|k) .. x(k+N|k) = Phi_x x + Psi_x U`` as an ``(N, n)`` time-major array
        (the model's prediction, without error feedback)."""
        stacked = self.Phi_x @ np.asarray(x) + self.Psi_x @ np.asarray(U).reshape(-1)
        return stacked.reshape(self.N, self.plant.n_states)

    def predict(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``S_p(k+1) = Phi x + Psi U`` as an ``(N, m)`` time-major array.

        ``U`` may be ``(M, m)`` or stacked ``(m M,)``.
        """
        stacked = self.Phi @ np.asarray(x) + self.Psi @ np.asarray(U).reshape(-1)
        return stacked.reshape(self.N, self.m)


def weight_matrix(
    value: Any, blocks: int, block_size: int, name: str, *, symmetric: bool = True
) -> np.ndarray:
    """Expand a weight given as a scalar, a diagonal or a full matrix.

    Parameters
    ----------
    value : float, array_like
        A scalar ``w`` (``w I``); a vector of length ``blocks`` (one weight per step,
        ``blockdiag(w_i I_m)`` as ``q_i`` in (21)); a vector of length ``blocks *
        block_size`` (the diagonal); or a full square matrix of that size.
    blocks, block_size : int
        Number of steps and inputs per step: ``(N, m)`` for Q and H, ``(M, m)`` for R.
    name : str
        Name in error messages.
    symmetric : bool
        Require a symmetric positive semidefinite matrix (Q and R; not H).

    Returns
    -------
    numpy.ndarray
        The ``(blocks * block_size)``-square matrix.
    """
    size = blocks * block_size
    array = float_array(value, name, "a number, a list or a matrix of numbers")
    matrix: np.ndarray
    if array.ndim == 0:
        check_finite(array.reshape(1), name)  # inf * eye would warn (0 * inf) before the error
        matrix = float(array) * np.eye(size)
    elif array.ndim == 1:
        vector = as_vector(array, name)
        if vector.size == size:
            matrix = np.diag(vector)
        elif vector.size == blocks:
            matrix = np.kron(np.diag(vector), np.eye(block_size))
        else:
            raise ProblemError(
                f"{name} has {vector.size} entries but a diagonal needs {blocks} (one per "
                f"step) or {size} (one per entry)"
            )
    else:
        matrix = as_matrix(array, name, (size, size))
    if not np.all(np.isfinite(matrix)):
        raise ProblemError(f"{name} must be finite")
    if symmetric:
        if not np.allclose(matrix, matrix.T, rtol=0, atol=1e-12 * max(1.0, np.abs(matrix).max())):
            raise ProblemError(f"{name} must be symmetric")
        smallest = np.linalg.eigvalsh(matrix).min() if size else 0.0
        if smallest < -1e-12 * max(1.0, np.abs(matrix).max()):
            raise ProblemError(f"{name} has eigenvalue {smallest:.3g} < 0; it must be positive semidefinite")
    matrix.setflags(write=False)
    return matrix


class ErrorFeedback:
    """Prediction errors ``E(k)`` of paper (18)-(20) from one-step model residuals.

    With ``delta(j) = x(j) - A x(j-1) - B u(j-1)`` (the model's one-step residual,
    ``A``, ``B`` the controller's model), unrolling the model gives

        e_p(k) = s(k) - s_p(k | k-p) = sum_{i=0}^{p-1} C A^i delta(k-i),

    so a simulation records one residual per step, and ``E`` costs nothing while the
    residuals are exactly zero (a perfect model without disturbance: then ``E = 0``
    exactly, as the paper assumes). A row whose prediction would start before time 0,
    or needs packets the controller did not receive, is 0.

    Parameters
    ----------
    prediction : PredictionModel
        The controller's model and horizon.
    steps : int
        Number of steps to record.
    """

    def __init__(self, prediction: PredictionModel, steps: int) -> None:
        N, m, n = prediction.N, prediction.m, prediction.plant.n_states
        CA = np.empty((N, m, n))
        CA[0] = prediction.C
        for i in range(1, N):
            CA[i] = CA[i - 1] @ prediction.plant.A
        self._CA = CA
        self._N = N
        self._m = m
        self._residuals = np.zeros((steps + 1, n))
        self._last_nonzero = -1  # newest step with a nonzero residual

    def record(self, k: int, x: np.ndarray, predicted: np.ndarray) -> None:
        """Record ``delta(k) = x(k) - predicted``, ``predicted = A x(k-1) + B u(k-1)``."""
        residual = x - predicted
        if residual.any():
            self._residuals[k] = residual
            self._last_nonzero = k

    def errors(self, k: int, rows: int | None = None) -> np.ndarray | None:
        """``E(k)`` as ``(N, m)``, keeping only its first ``rows`` rows (the others 0);
        None when every residual it needs is zero (``E = 0``)."""
        rows = min(self._N, k) if rows is None else min(rows, self._N, k)
        if rows <= 0 or self._last_nonzero <= k - rows or not self._residuals[k - rows + 1 : k + 1].any():
            return None
        recent = self._residuals[k - np.arange(rows)]  # delta(k), delta(k-1), ..
        terms = np.einsum("imn,in->im", self._CA[:rows], recent)
        E = np.zeros((self._N, self._m))
        E[:rows] = np.cumsum(terms, axis=0)
        return E
