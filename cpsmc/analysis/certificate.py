"""A mean-square stability certificate of the linearized loop: coupled Lyapunov matrices.

For the jump system ``xi(k+1) = F_i xi(k)`` in mode ``i`` (transition matrix ``P``),
matrices ``P_i >= I`` with

    F_i' (sum_j P[i, j] P_j) F_i <= gamma P_i   for every mode i

prove that ``V(k) = sum_i tr(P_i X_i(k))`` falls by ``gamma`` per step, so the spectral
radius of the second-moment operator is at most ``gamma``: with ``gamma < 1`` the loop is
mean-square stable. For ``gamma`` above the radius the matrices are built, not searched
for: ``P = I + L*(P) / gamma`` (``L*`` the adjoint of the second-moment operator) has a
solution ``P >= I`` by a convergent fixed-point iteration, and then ``gamma P_i - F_i'
E_i F_i = gamma I`` exactly. The certificate is checked afterwards by eigenvalues alone,
independently of the spectral radius that chose ``gamma``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._files import atomic_write_bytes
from ..errors import ProblemError
from .mjls import MarkovJumpSystem

__all__ = ["Certificate", "certify", "certify_robust"]


@dataclass(frozen=True, eq=False)
class Certificate:
    """Coupled Lyapunov matrices that prove mean-square stability with decay ``gamma``.

    Parameters
    ----------
    P : numpy.ndarray
        ``(S, d, d)`` the matrices ``P_i``, one per mode.
    gamma : float
        The certified decay of ``V`` per step (an upper bound of the spectral radius).
    smallest_P : float
        The smallest eigenvalue over every ``P_i`` (at least 1 by construction).
    smallest_decrease : float
        The smallest eigenvalue over every ``gamma P_i - F_i' E_i F_i`` divided by the
        largest of ``P_i``: nonnegative for a valid certificate.
    verified : bool
        Both checks hold (``smallest_P > 0`` and ``smallest_decrease >= -1e-9``).
    vertices : int
        The jump systems it holds for at once (1, or the vertices of a polytope of
        plants: :func:`certify_robust`).
    """

    P: np.ndarray
    gamma: float
    smallest_P: float
    smallest_decrease: float
    verified: bool
    vertices: int = 1

    @property
    def margin(self) -> float:
        """``1 - gamma``: how far the certified decay is from instability."""
        return 1.0 - self.gamma

    def as_dict(self) -> dict[str, Any]:
        """What ``analysis.json`` records of it (the matrices go to ``certificate.npz``)."""
        return {
            "gamma": self.gamma,
            "margin": self.margin,
            "verified": self.verified,
            "smallest_P_eigenvalue": self.smallest_P,
            "smallest_decrease_eigenvalue": self.smallest_decrease,
            "modes": int(self.P.shape[0]),
            "dimension": int(self.P.shape[1]),
            "vertices": self.vertices,
        }

    def write(self, path: Path) -> Path:
        """Write ``P`` and ``gamma`` to ``path`` (``.npz``), atomically."""
        import io

        buffer = io.BytesIO()
        np.savez_compressed(buffer, P=self.P, gamma=np.array(self.gamma))
        return atomic_write_bytes(Path(path), buffer.getvalue())


def _adjoint(system: MarkovJumpSystem, Pm: np.ndarray) -> np.ndarray:
    """``L*(P)_i = F_i' (sum_j P[i, j] P_j) F_i`` on ``(S, d, d)``."""
    F = np.stack(system.F)
    expected = np.einsum("ij,jab->iab", system.P, Pm)
    return F.transpose(0, 2, 1) @ expected @ F


def check(system: MarkovJumpSystem, Pm: np.ndarray, gamma: float) -> tuple[float, float]:
    """``(smallest eigenvalue of every P_i, smallest of every gamma P_i - F_i' E_i F_i
    relative to the largest P_i)``: the certificate holds when the first is > 0 and the
    second >= 0 (to rounding).

    Parameters
    ----------
    system : MarkovJumpSystem
        The jump system.
    Pm : numpy.ndarray
        ``(S, d, d)`` candidate matrices.
    gamma : float
        The decay to check.
    """
    # mode by mode and transition by transition, not through the construction's batched
    # products: the check must not share the code that built the matrices
    symmetric = [(p + p.T) / 2 for p in np.asarray(Pm, dtype=float)]
    scale = max(float(np.linalg.eigvalsh(p).max()) for p in symmetric)
    smallest_P = min(float(np.linalg.eigvalsh(p).min()) for p in symmetric)
    smallest_decrease = np.inf
    for i, F in enumerate(system.F):
        expected = np.zeros_like(symmetric[i])
        for j in np.flatnonzero(system.P[i]):
            expected += system.P[i, j] * symmetric[j]
        decrease = gamma * symmetric[i] - F.T @ expected @ F
        smallest_decrease = min(
            smallest_decrease, float(np.linalg.eigvalsh((decrease + decrease.T) / 2).min())
        )
    return smallest_P, smallest_decrease / scale


def certify(system: MarkovJumpSystem, gamma: float | None = None, radius: float | None = None) -> Certificate:
    """The certificate of ``system`` for decay ``gamma`` (by default half-way between its
    spectral radius and 1).

    Parameters
    ----------
    system : MarkovJumpSystem
        The jump system (the loop's, :func:`~cpsmc.analysis.loop.linearized_loop`).
    gamma : float, optional
        The decay to certify: above the spectral radius and below 1.
    radius : float, optional
        The spectral radius, if already computed.

    Raises
    ------
    ProblemError
        When the system is not mean-square stable (no certificate exists), or ``gamma``
        is not above its radius.
    """
    radius = system.spectral_radius() if radius is None else float(radius)
    if radius >= 1.0:
        raise ProblemError(
            f"the loop is not mean-square stable (spectral radius {radius:.6g} >= 1): no certificate exists"
        )
    gamma = (radius + 1.0) / 2.0 if gamma is None else float(gamma)
    if not radius < gamma < 1.0:
        raise ProblemError(
            f"gamma = {gamma:g} but must lie between the spectral radius {radius:.6g} and 1",
            parameter="gamma",
        )
    S, d = system.modes, system.dimension
    identity = np.broadcast_to(np.eye(d), (S, d, d))
    Pm = identity.copy()
    # P = I + L*(P) / gamma: converges at the rate radius / gamma < 1
    for _ in range(100_000):
        nxt = identity + _adjoint(system, Pm) / gamma
        if np.max(np.abs(nxt - Pm)) <= 1e-15 * np.max(np.abs(nxt)):
            Pm = nxt
            break
        Pm = nxt
    smallest_P, smallest_decrease = check(system, Pm, gamma)
    verified = smallest_P > 0.0 and smallest_decrease >= -1e-9
    return Certificate(Pm, gamma, smallest_P, smallest_decrease, verified)


def certify_robust(
    systems: list[MarkovJumpSystem], gamma: float | None = None, *, solver: str = "CLARABEL"
) -> Certificate:
    """One certificate for every jump system of a polytope: robust mean-square stability.

    ``systems`` are the loop at the vertices of a polytope of plants (the same modes and
    transition matrix, mode matrices ``F_{v,i}``). Each ``F_i`` is affine in the plant,
    and ``F' E F`` is matrix-convex in ``F``, so matrices ``P_i >= I`` with
    ``gamma P_i - F_{v,i}' E_i F_{v,i} >= 0`` at every vertex ``v`` hold for every plant
    of the polytope: the second moment decays at least as ``gamma^k`` for all of them.
    The matrices are found by a semidefinite program (cvxpy; Clarabel by default), with a
    margin of ``1e-6`` so that the solver's tolerance cannot break them, and checked
    afterwards vertex by vertex by eigenvalues alone (:func:`check`).

    Parameters
    ----------
    systems : list of MarkovJumpSystem
        The vertices (:func:`~cpsmc.analysis.loop.linearized_loop` of each vertex plant).
    gamma : float, optional
        The decay to certify; half-way between the largest vertex radius and 1 by default.
    solver : str
        A cvxpy solver name (``"CLARABEL"`` or ``"SCS"``).

    Raises
    ------
    ProblemError
        For vertices with other modes, a vertex that is not mean-square stable, a
        ``gamma`` not above every vertex radius, or an infeasible program.
    BackendNotFound
        Without cvxpy: ``pip install "cpsmc[analysis]"``.
    """
    from ..qp.backends.base import require

    if not systems:
        raise ProblemError("systems is empty: give the jump system of every vertex", parameter="systems")
    first = systems[0]
    S, d = first.modes, first.dimension
    for v, system in enumerate(systems):
        if system.modes != S or system.dimension != d or not np.array_equal(system.P, first.P):
            raise ProblemError(
                f"systems[{v}] has other modes than systems[0]: the vertices must share the links",
                parameter="systems",
            )
    radii = [system.spectral_radius() for system in systems]
    worst = max(radii)
    if worst >= 1.0:
        raise ProblemError(
            f"vertex {int(np.argmax(radii))} is not mean-square stable (spectral radius {worst:.6g} >= 1): "
            "no certificate exists for the polytope"
        )
    gamma = (worst + 1.0) / 2.0 if gamma is None else float(gamma)
    if not worst < gamma < 1.0:
        raise ProblemError(
            f"gamma = {gamma:g} but must lie between the largest vertex radius {worst:.6g} and 1",
            parameter="gamma",
        )
    cp = require("cvxpy", "analysis")
    X = [cp.Variable((d, d), symmetric=True) for _ in range(S)]
    margin = 1e-6
    constraints = [x >> np.eye(d) for x in X]
    for system in systems:
        for i, F in enumerate(system.F):
            expected = sum(system.P[i, j] * X[j] for j in np.flatnonzero(system.P[i]))
            decrease = gamma * X[i] - F.T @ expected @ F
            constraints.append((decrease + decrease.T) / 2 >> margin * np.eye(d))
    problem = cp.Problem(cp.Minimize(sum(cp.trace(x) for x in X)), constraints)
    try:
        problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        raise ProblemError(f"the semidefinite program failed in {solver}: {exc}") from None
    if problem.status not in ("optimal", "optimal_inaccurate") or X[0].value is None:
        raise ProblemError(
            f"no common coupled Lyapunov matrices for gamma = {gamma:g} ({solver}: {problem.status}); "
            "a larger gamma or a smaller polytope may have them"
        )
    Pm = np.stack([(x.value + x.value.T) / 2 for x in X])
    checks = [check(system, Pm, gamma) for system in systems]
    smallest_P = min(c[0] for c in checks)
    smallest_decrease = min(c[1] for c in checks)
    verified = smallest_P > 0.0 and smallest_decrease >= -1e-9
    return Certificate(Pm, gamma, smallest_P, smallest_decrease, verified, len(systems))
