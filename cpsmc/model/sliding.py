"""Linear sliding surface ``s(k) = C x(k)``, paper (10), its checks and its design."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .._typing import ArrayLike
from .._validation import as_matrix
from ..errors import ProblemError
from .plant import Plant

__all__ = ["SlidingSurface", "sliding_dynamics", "design_surface"]

#: CB is taken as singular above this condition number.
CB_CONDITION_LIMIT = 1e12


@dataclass(frozen=True, eq=False)
class SlidingSurface:
    """The sliding function ``s = C x`` of paper (10), checked against a plant.

    Parameters
    ----------
    C : array_like
        ``(m, n)`` surface matrix.
    plant : Plant
        The controller's model; ``C B`` must be invertible.

    Raises
    ------
    ProblemError
        If C has the wrong shape or ``C B`` is singular.
    """

    C: np.ndarray
    plant: Plant

    def __post_init__(self) -> None:
        n, m = self.plant.n_states, self.plant.n_inputs
        C = as_matrix(self.C, "C")
        if C.shape != (m, n):
            raise ProblemError(
                f"C has shape {C.shape} but must be (m, n) = ({m}, {n}) for B of shape {self.plant.B.shape}"
            )
        CB = C @ self.plant.B
        condition = np.linalg.cond(CB)
        if not np.isfinite(condition) or condition > CB_CONDITION_LIMIT:
            raise ProblemError(
                f"C B is singular (condition number {condition:.3g}); choose C so that C B "
                "is invertible (paper (10)), e.g. with design_surface(plant, poles)"
            )
        C.setflags(write=False)
        object.__setattr__(self, "C", C)

    @property
    def CB(self) -> np.ndarray:
        """The ``(m, m)`` matrix ``C B``."""
        return self.C @ self.plant.B

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Return ``s = C x`` for one state ``(n,)`` or a time-major ``(steps, n)`` array."""
        return np.asarray(x) @ self.C.T

    def sliding_poles(self) -> np.ndarray:
        """The ``n - m`` nonzero-structure eigenvalues of the sliding dynamics.

        Returns the eigenvalues of ``A - B (CB)^-1 C A`` after removing ``m`` of the
        eigenvalues closest to 0 (those belong to the surface itself).
        """
        eigenvalues = np.linalg.eigvals(sliding_dynamics(self.plant, self.C))
        order = np.argsort(np.abs(eigenvalues))
        return np.sort_complex(eigenvalues[order[self.plant.n_inputs :]])


def sliding_dynamics(plant: Plant, C: ArrayLike) -> np.ndarray:
    """Return ``A - B (CB)^-1 C A``: the closed loop under the equivalent control.

    Its spectrum is ``m`` zeros (``s`` is sent to 0 in one step) and the ``n - m`` poles
    of the motion on the surface.

    Parameters
    ----------
    plant : Plant
        The plant.
    C : array_like
        ``(m, n)`` surface matrix.
    """
    C = as_matrix(C, "C", (plant.n_inputs, plant.n_states))
    A, B = plant.A, plant.B
    return A - B @ np.linalg.solve(C @ B, C @ A)


def design_surface(plant: Plant, poles: ArrayLike) -> SlidingSurface:
    """Design ``C`` so that the motion on ``s = 0`` has the given poles.

    Parameters
    ----------
    plant : Plant
        ``(A, B)`` with B of full column rank ``m``.
    poles : array_like
        ``n - m`` desired poles of the sliding motion (inside the unit circle for a
        stable motion; complex poles in conjugate pairs).

    Returns
    -------
    SlidingSurface
        With ``sliding_poles()`` equal to ``poles``.

    Notes
    -----
    Regular form (Utkin): an orthogonal ``T`` from the QR factorization of ``B`` gives
    ``T B = [0; B2]`` with ``B2`` invertible. In ``z = T x`` the first ``n - m`` states
    obey ``z1(k+1) = A11 z1 + A12 z2``, independent of ``u``. On ``s = 0`` with ``C_z =
    [K, I]`` we have ``z2 = -K z1`` and the motion ``z1(k+1) = (A11 - A12 K) z1``, so
    ``K`` is a state-feedback gain for the pair ``(A11, A12)``, placed with
    :func:`scipy.signal.place_poles`. Then ``C = [K, I] T``, and
    ``A - B (CB)^-1 C A`` has the spectrum ``poles`` plus ``m`` zeros. (Partitioning
    ``x`` itself, as ``C = [K I]`` without the transformation, does not place the pole
    when the first block of ``B`` is nonzero: with the paper's ``C`` the sliding pole is
    0.087, not the -0.5 the paper asked for.)
    """
    from scipy.signal import place_poles

    n, m = plant.n_states, plant.n_inputs
    poles = np.atleast_1d(np.asarray(poles))
    if not np.issubdtype(poles.dtype, np.number) or not np.all(np.isfinite(poles)):
        raise ProblemError(f"poles must be finite numbers; got {poles.tolist()!r}")
    if poles.shape != (n - m,):
        raise ProblemError(f"poles has {poles.size} entries but the sliding motion has n - m = {n - m}")
    if n == m:
        return SlidingSurface(np.linalg.inv(plant.B), plant)
    if np.linalg.matrix_rank(plant.B) < m:
        raise ProblemError(
            f"B has rank {np.linalg.matrix_rank(plant.B)} < m = {m}; no surface with C B invertible exists"
        )
    Q, _ = np.linalg.qr(plant.B, mode="complete")
    # rows of T: first the n - m directions orthogonal to range(B), then range(B)
    T = np.vstack([Q[:, m:].T, Q[:, :m].T])
    Az = T @ plant.A @ T.T
    A11, A12 = Az[: n - m, : n - m], Az[: n - m, n - m :]
    if np.linalg.matrix_rank(A12) == 0:
        raise ProblemError("the sliding motion is not controllable through the surface (A12 = 0)")
    _check_placeable(poles, int(np.linalg.matrix_rank(A12)))
    with warnings.catch_warnings():
        # place_poles warns when its robustness iterations stop early; the poles are
        # still placed, which is checked below
        warnings.simplefilter("ignore", UserWarning)
        try:
            K = place_poles(A11, A12, poles).gain_matrix
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ProblemError(f"poles {poles.tolist()} cannot be placed: {exc}") from None
    C = np.hstack([K, np.eye(m)]) @ T
    surface = SlidingSurface(C, plant)
    placed = np.sort_complex(surface.sliding_poles())
    wanted = np.sort_complex(np.asarray(poles, dtype=complex))
    if not np.allclose(placed, wanted, atol=1e-6 * max(1.0, float(np.abs(wanted).max()))):
        worst = float(np.max(np.abs(placed - wanted)))
        raise ProblemError(
            f"pole placement is inaccurate for these {wanted.size} poles: the placed sliding poles differ "
            f"from them by up to {worst:.3g} (placing many poles through {m} input(s) is ill-conditioned); "
            "give fewer or more spread poles, or the matrix C itself"
        )
    return surface


def _check_placeable(poles: np.ndarray, rank: int) -> None:
    """What :func:`scipy.signal.place_poles` refuses, said in the surface's terms."""
    values = poles.astype(complex)
    for p in values:
        if p.imag != 0 and np.sum(np.isclose(values, np.conj(p))) != np.sum(np.isclose(values, p)):
            raise ProblemError(
                f"poles: {p} has no conjugate {np.conj(p)}; complex poles come in conjugate "
                "pairs (the surface C is real)"
            )
    for p in values:
        count = int(np.sum(values == p))
        if count > rank:
            raise ProblemError(
                f"poles: {p.real if p.imag == 0 else p} is repeated {count} times, but the sliding motion is "
                f"steered through rank(A12) = {rank} direction(s), so a pole can be placed at most {rank} "
                "time(s); give distinct poles (e.g. 0.5 and 0.51)"
            )
