"""The spectral radius of a second-moment operator, three ways, and what each one reports.

The operators here map positive semidefinite moments to positive semidefinite moments, so
their spectral radius is an eigenvalue with a positive semidefinite eigenvector
(Krein-Rutman), and the iterations start from a positive definite matrix in every mode:

- ``"dense"``: the operator's matrix, built column by column, and its eigenvalues;
- ``"arnoldi"``: ARPACK's implicitly restarted Arnoldi on the matrix-free operator (a
  Krylov basis of 20 vectors, fewer where memory asks for it);
- ``"power"``: power iteration, two vectors, normalized by the trace over every mode (a
  positive functional on the cone); it stops when the error the last steps' rate
  extrapolates to is below the tolerance.

The operators are given as a function on flat vectors (:meth:`cpsmc.analysis.mjls.MarkovJumpSystem.radius` gives them). Every result is a
:class:`SpectralRadius` that says which method gave it, whether it converged, the last
growth ratios and the residual ``||L v - rho v|| / ||L v||`` at the returned vector.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse.linalg

from .._records import Record
from ..errors import ProblemError

__all__ = ["METHODS", "SpectralRadius", "arnoldi_radius", "dense_radius", "power_radius"]

#: The methods, in the order of the vectors they hold (none, two, about 26).
METHODS = ("dense", "power", "arnoldi")

Apply = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SpectralRadius(Record):
    """The spectral radius of a second-moment operator and how it was found.

    Attributes
    ----------
    value : float
        The spectral radius.
    method : {"dense", "arnoldi", "power"}
        See the module docstring.
    converged : bool
        The method met its tolerance (always true for ``"dense"``).
    iterations : int
        Applications of the operator.
    residual : float
        ``||L(v) - value v|| / ||L(v)||`` at the returned eigenvector (0 for
        ``"dense"``, where the eigendecomposition is the answer).
    last_ratios : tuple of float
        Power iteration: the last growth ratios ``t(L(v)) / t(v)`` (``t`` the trace over
        every mode), whose agreement shows the convergence.
    tolerance : float
        The relative tolerance asked for.
    size : int
        The operator's size (the length of the vectors it acts on).
    memory_bytes : float
        The estimate of the arrays the method holds.
    """

    value: float
    method: str
    converged: bool
    iterations: int
    residual: float
    last_ratios: tuple[float, ...] = ()
    tolerance: float = 0.0
    size: int = 0
    memory_bytes: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Plain data for ``analysis.json``."""
        return {
            "value": self.value,
            "method": self.method,
            "converged": self.converged,
            "iterations": self.iterations,
            "residual": self.residual,
            "last_ratios": list(self.last_ratios),
            "tolerance": self.tolerance,
            "operator_size": self.size,
            "memory_bytes": self.memory_bytes,
        }


def arrays_held(method: str, basis: int = 20) -> int:
    """How many vectors of the operator's size ``method`` holds at its peak (``"dense"``:
    none; its matrix is counted apart): power iteration the start, the trace weights, its
    iterate, image and spare, and the residual's two temporaries; ARPACK its Krylov ``basis``,
    three work vectors, the residual, the start, the Ritz vectors it returns (two real,
    one complex) and the real eigenvector with its image (measured: the paper's loop with
    error feedback peaks within 7 % below this count).

    Parameters
    ----------
    method : {"dense", "arnoldi", "power"}
        The method.
    basis : int
        ARPACK's Krylov basis size.
    """
    return {"dense": 0, "power": 7, "arnoldi": basis + 12}[_checked(method)]


def _checked(method: str) -> str:
    if method not in METHODS:
        raise ProblemError(f"method = {method!r} but must be one of {', '.join(METHODS)}", parameter="method")
    return method


def dense_radius(apply: Apply, size: int, memory_bytes: float = 0.0) -> SpectralRadius:
    """The largest ``|eigenvalue|`` of the operator's matrix, built from ``size`` columns.

    Parameters
    ----------
    apply : callable
        The operator on flat vectors of length ``size``.
    size : int
        The operator's size.
    memory_bytes : float
        Recorded in the result.
    """
    matrix = np.column_stack([apply(e) for e in np.eye(size)])
    value = float(np.max(np.abs(np.linalg.eigvals(matrix))))
    return SpectralRadius(value, "dense", True, size, 0.0, size=size, memory_bytes=memory_bytes)


def arnoldi_radius(
    apply: Apply,
    start: np.ndarray,
    tol: float,
    max_iterations: int,
    memory_bytes: float = 0.0,
    basis: int = 20,
) -> SpectralRadius:
    """ARPACK's largest-magnitude eigenvalue from a positive definite ``start`` (its Krylov
    space then holds the Perron eigenvector's component). If ARPACK does not converge,
    its best value is returned with ``converged`` false.

    Parameters
    ----------
    apply : callable
        The operator on flat vectors.
    start : numpy.ndarray
        The flat start.
    tol : float
        ARPACK's relative tolerance.
    max_iterations : int
        ARPACK's restarts at most.
    memory_bytes : float
        Recorded in the result.
    basis : int
        The Krylov basis size (ARPACK's ``ncv``).
    """
    size = start.size
    count = [0]

    def counted(v: np.ndarray) -> np.ndarray:
        count[0] += 1
        return apply(v)

    operator = scipy.sparse.linalg.LinearOperator((size, size), matvec=counted, dtype=float)
    try:
        values, vectors = scipy.sparse.linalg.eigs(
            operator, k=1, which="LM", tol=tol, maxiter=max_iterations, v0=start, ncv=min(basis, size - 1)
        )
        converged = True
    except scipy.sparse.linalg.ArpackNoConvergence as exc:
        values, vectors, converged = exc.eigenvalues, exc.eigenvectors, False
        if not len(values):
            return power_radius(apply, start, np.ones(size), tol, max_iterations, memory_bytes)
    top = int(np.argmax(np.abs(values)))
    value = complex(values[top])
    # the Perron root is real with a real eigenvector: ARPACK's vector up to a phase
    vector = vectors[:, top]
    vector = (vector * np.exp(-1j * np.angle(vector[np.argmax(np.abs(vector))]))).real.copy()
    del vectors
    image = np.array(apply(vector))
    norm = float(np.linalg.norm(image))
    image -= value.real * vector
    residual = float(np.linalg.norm(image) / norm) if norm > 0 else 0.0
    return SpectralRadius(
        float(abs(value)),
        "arnoldi",
        converged,
        count[0],
        residual,
        tolerance=tol,
        size=size,
        memory_bytes=memory_bytes,
    )


def power_radius(
    apply: Apply,
    start: np.ndarray,
    trace_weights: np.ndarray,
    tol: float,
    max_iterations: int,
    memory_bytes: float = 0.0,
    into: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> SpectralRadius:
    """Power iteration from a positive definite ``start``, normalized by the trace.

    The growth ratio ``t(L(v)) / t(v)`` (``t(v) = trace_weights . v``, the sum of every
    mode's trace) converges geometrically to the spectral radius; the iteration stops when
    ``delta q / (1 - q) <= tol * ratio``, with ``delta`` the last change of the ratio and
    ``q`` the last two changes' quotient (the error a geometric tail leaves), or when the
    ratio stops changing.

    Parameters
    ----------
    apply : callable
        The operator on flat vectors.
    start : numpy.ndarray
        The flat start, positive definite in every mode.
    trace_weights : numpy.ndarray
        1 on the flat positions of the diagonals, 0 elsewhere.
    tol : float
        Relative tolerance of the ratio.
    max_iterations : int
        Applications of the operator at most.
    memory_bytes : float
        Recorded in the result.
    into : callable, optional
        ``into(v, out)``: the operator writing into ``out`` (two vectors then suffice).
    """
    X = np.array(start, dtype=float)
    X /= float(trace_weights @ X)
    ratios: list[float] = []
    converged = False
    Y = X
    spare: np.ndarray | None = None
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        Y = apply(X) if into is None else into(X, spare if spare is not None else np.empty_like(X))
        ratio = float(trace_weights @ Y)  # t(X) = 1
        ratios.append(ratio)
        if ratio <= 0.0:  # the operator maps the start to 0: nilpotent, radius 0
            converged = True
            break
        if _settled(ratios, tol) and _residual(Y, X, ratio) <= tol:
            converged = True
            break
        if iterations < max_iterations:
            Y /= ratio
            X, spare = Y, X  # the old iterate's memory takes the next image
    value = max(ratios[-1], 0.0) if ratios else 0.0
    return SpectralRadius(
        value,
        "power",
        converged,
        iterations,
        _residual(Y, X, value),
        tuple(ratios[-5:]),
        tol,
        X.size,
        memory_bytes,
    )


#: Power iteration judges its convergence on this many consecutive changes of the ratio.
WINDOW = 6


def _settled(ratios: list[float], tol: float) -> bool:
    """Whether the ratios have settled to ``tol``: over the last :data:`WINDOW` changes,
    the largest change times ``q / (1 - q)``, with ``q`` their geometric mean rate, is
    below ``tol`` times the ratio (a geometric tail's remaining error; a window, so that
    one small change of an oscillating sequence does not pass)."""
    if len(ratios) < WINDOW + 2:
        return False
    changes = np.abs(np.diff(ratios[-(WINDOW + 2) :]))
    if changes[-1] == 0.0:
        return True
    if changes[0] == 0.0:
        return False
    rate = float((changes[-1] / changes[0]) ** (1.0 / (changes.size - 1)))
    return rate < 1.0 and float(changes[1:].max()) * rate / (1.0 - rate) <= tol * ratios[-1]


def _residual(image: np.ndarray, X: np.ndarray, value: float) -> float:
    """``||image - value X|| / ||image||``."""
    norm = float(np.linalg.norm(image))
    return float(np.linalg.norm(image - value * X) / norm) if norm > 0 else 0.0
