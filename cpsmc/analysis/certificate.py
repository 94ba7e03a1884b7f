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
from ..network.channel import Composition
from .mjls import MarkovJumpSystem

__all__ = ["Certificate", "LinkCertificate", "certify", "certify_robust", "certify_links", "row_vertices"]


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


def _solve(cp: Any, X: list[Any], constraints: list[Any], solver: str) -> str | None:
    """Solve for matrices meeting ``constraints``: least total trace first (the best
    conditioned certificate), then, if the solver fails on that, any feasible point (a
    long delay line can make the trace's scale defeat the interior-point method while
    the feasibility problem solves). The status, or None when both fail."""
    for objective in (cp.Minimize(sum(cp.trace(x) for x in X)), cp.Minimize(0)):
        try:
            problem = cp.Problem(objective, constraints)
            problem.solve(solver=solver)
        except cp.error.SolverError:
            continue  # a numerical failure, not a verdict: try the other objective
        return str(problem.status)
    return None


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
    status = _solve(cp, X, constraints, solver)
    if status is None:
        raise ProblemError(f"the semidefinite program failed in {solver} (with either objective)")
    if status not in ("optimal", "optimal_inaccurate") or X[0].value is None:
        raise ProblemError(
            f"no common coupled Lyapunov matrices for gamma = {gamma:g} ({solver}: {status}); "
            "a larger gamma or a smaller polytope may have them"
        )
    Pm = np.stack([(x.value + x.value.T) / 2 for x in X])
    checks = [check(system, Pm, gamma) for system in systems]
    smallest_P = min(c[0] for c in checks)
    smallest_decrease = min(c[1] for c in checks)
    verified = smallest_P > 0.0 and smallest_decrease >= -1e-9
    return Certificate(Pm, gamma, smallest_P, smallest_decrease, verified, len(systems))


def row_vertices(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The vertices of ``{p : lower <= p <= upper, sum(p) = 1}`` (one row of a transition
    matrix known within a box), one per row of the result.

    A vertex has every coordinate but at most one at a bound; the free one is then fixed
    by the sum. Coordinates with ``lower = upper`` are fixed.

    Parameters
    ----------
    lower, upper : numpy.ndarray
        ``(n,)`` bounds of each entry.
    """
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    free = np.flatnonzero(upper > lower)
    fixed = np.where(upper > lower, 0.0, lower)
    found: list[np.ndarray] = []
    if free.size == 0:
        return fixed[None, :] if np.isclose(fixed.sum(), 1.0) else np.zeros((0, lower.size))
    for k in free:
        others = free[free != k]
        for bits in range(1 << others.size):
            p = fixed.copy()
            for b, j in enumerate(others):
                p[j] = upper[j] if bits >> b & 1 else lower[j]
            p[k] = 1.0 - p.sum()
            if lower[k] - 1e-12 <= p[k] <= upper[k] + 1e-12:
                p[k] = min(max(p[k], lower[k]), upper[k])
                if not any(np.allclose(p, q, atol=1e-12) for q in found):
                    found.append(p)
    return np.array(found) if found else np.zeros((0, lower.size))


@dataclass(frozen=True, eq=False)
class LinkCertificate:
    """Coupled Lyapunov matrices for every pair of transition matrices within the links'
    boxes: robust mean-square stability over the confidence set of a fit.

    Parameters
    ----------
    certificate : Certificate
        The matrices and decay (``vertices``: the number of matrix inequalities).
    level : float
        The credible level of the boxes.
    sampled_radius : float
        The largest spectral radius over the sampled matrices of the boxes (below
        ``gamma`` for a valid certificate).
    samples : int
        How many pairs of matrices were sampled.
    """

    certificate: Certificate
    level: float
    sampled_radius: float
    samples: int

    @property
    def verified(self) -> bool:
        """The inequalities hold to rounding and no sampled pair has a radius above ``gamma``."""
        return self.certificate.verified and self.sampled_radius < self.certificate.gamma

    def as_dict(self) -> dict[str, Any]:
        """What ``analysis.json`` records of it."""
        return {
            **self.certificate.as_dict(),
            "verified": self.verified,
            "level": self.level,
            "sampled_radius": self.sampled_radius,
            "samples": self.samples,
        }


def certify_links(
    controller: Any,
    fits: dict[str, Any],
    compose: Composition = "timestamp",
    plant: Any = None,
    gamma: float | None = None,
    *,
    samples: int = 20,
    rng: int = 0,
    solver: str = "CLARABEL",
) -> LinkCertificate:
    """One certificate for every pair of transition matrices within the credible boxes of
    two fitted links: mean-square stability over the confidence set, not only at the fit.

    Each row ``a`` of the C-A matrix lies in the polytope ``{p : lower <= p <= upper,
    sum p = 1}`` of its box (``ChainEstimate.lower``, ``.upper``), and so does each row
    ``b`` of the S-C matrix. In mode ``i`` (link states ``a``, ``b``) the row of the jump
    system is the product ``Pi[a, .] Delta[b, .]``, and the decrease condition
    ``gamma X_i - F_i' (sum_j p_ij X_j) F_i >= 0`` is affine in each factor, so it holds
    for every pair of rows when it holds for every pair of their polytopes' vertices
    (:func:`row_vertices`). Matrices ``X_i >= I`` meeting it at every vertex pair of every
    mode are found by a semidefinite program (cvxpy, Clarabel by default). The rows of
    different modes are allowed to vary independently, so the certificate covers more
    than the physical matrices (it is sufficient, and may be conservative). It is checked
    afterwards inequality by inequality by eigenvalues, and against the spectral radius
    of ``samples`` pairs of matrices drawn inside the boxes (random convex combinations of
    each row's vertices), which must all be below ``gamma``.

    Parameters
    ----------
    controller : Controller
        The closed-form controller.
    fits : dict
        ``{"ca": ChainEstimate, "sc": ChainEstimate}``; their ``level`` sets the boxes.
    compose : {"timestamp", "sum"}
        How the links compose.
    plant : Plant, optional
        The simulated plant.
    gamma : float, optional
        The decay to certify; by default half-way between the radius at the fit and 1,
        then, if that fails, ``1 - 1e-4`` (stability alone).
    samples : int
        Pairs of matrices sampled for the check.
    rng : int
        Seed of the samples.
    solver : str
        A cvxpy solver name.

    Raises
    ------
    ProblemError
        When the loop at the fit is not mean-square stable, or no matrices are found.
    BackendNotFound
        Without cvxpy: ``pip install "cpsmc[analysis]"``.
    """
    from ..network.channel import DelayChain, Network, allowed_transitions
    from ..qp.backends.base import require
    from .loop import linearized_loop, mode_transitions

    chains, boxes = {}, {}
    for link in ("ca", "sc"):
        fit = fits[link]
        tau_max, rho_max = fit.chain.tau_max, fit.chain.rho_max
        mask = allowed_transitions(tau_max, rho_max)
        lower, upper = np.where(mask, fit.lower, 0.0), np.where(mask, fit.upper, 0.0)
        support = mask & (upper > 0)
        chains[link] = DelayChain(tau_max, rho_max, support / support.sum(axis=1, keepdims=True))
        boxes[link] = [row_vertices(lower[i], upper[i]) for i in range(mask.shape[0])]
    # every mode any matrix of the boxes reaches: the support's modes
    support_network = Network(chains["ca"], chains["sc"], compose)
    loop = linearized_loop(controller, support_network, plant)
    modes, moves = mode_transitions(support_network)
    F = loop.system.F
    S, d = len(modes), loop.system.dimension
    successors: list[list[tuple[int, int, int]]] = [[] for _ in range(S)]
    for i, j, _, ca_next, _, sc_next in moves:
        successors[i].append((j, ca_next, sc_next))
    fitted = Network(fits["ca"].chain, fits["sc"].chain, compose)
    radius = linearized_loop(controller, fitted, plant).system.spectral_radius()
    if radius >= 1.0:
        raise ProblemError(
            f"the loop at the fitted chains is not mean-square stable (spectral radius {radius:.6g} >= 1): "
            "no certificate exists over their confidence set"
        )
    cp = require("cvxpy", "analysis")

    def attempt(g: float) -> np.ndarray | None:
        X = [cp.Variable((d, d), symmetric=True) for _ in range(S)]
        constraints = [x >> np.eye(d) for x in X]
        for i in range(S):
            a, b = modes[i][0], modes[i][1]
            for v in boxes["ca"][a]:
                for w in boxes["sc"][b]:
                    expected = sum(v[c] * w[e] * X[j] for j, c, e in successors[i] if v[c] * w[e] > 0)
                    decrease = g * X[i] - F[i].T @ expected @ F[i]
                    constraints.append((decrease + decrease.T) / 2 >> 1e-6 * np.eye(d))
        status = _solve(cp, X, constraints, solver)
        if status not in ("optimal", "optimal_inaccurate") or X[0].value is None:
            return None
        return np.stack([(x.value + x.value.T) / 2 for x in X])

    tries = [float(gamma)] if gamma is not None else [(radius + 1.0) / 2.0, 1.0 - 1e-4]
    Pm, g = None, tries[-1]
    for g in tries:
        Pm = attempt(g)
        if Pm is not None:
            break
    if Pm is None:
        raise ProblemError(
            f"no common coupled Lyapunov matrices over the links' {fits['ca'].level:.0%} boxes for gamma = "
            f"{g:g} ({solver}); the confidence set may hold an unstable pair of chains (more data narrows it)"
        )
    # the check: every inequality by eigenvalues, written apart from the program above
    scale = max(float(np.linalg.eigvalsh(p).max()) for p in Pm)
    smallest_P = min(float(np.linalg.eigvalsh(p).min()) for p in Pm)
    smallest_decrease, count = np.inf, 0
    for i in range(S):
        a, b = modes[i][0], modes[i][1]
        for v in boxes["ca"][a]:
            for w in boxes["sc"][b]:
                expected = np.zeros((d, d))
                for j, c, e in successors[i]:
                    expected += v[c] * w[e] * Pm[j]
                decrease = g * Pm[i] - F[i].T @ expected @ F[i]
                smallest_decrease = min(
                    smallest_decrease, float(np.linalg.eigvalsh((decrease + decrease.T) / 2).min())
                )
                count += 1
    certificate = Certificate(
        Pm,
        g,
        smallest_P,
        smallest_decrease / scale,
        smallest_P > 0 and smallest_decrease / scale >= -1e-9,
        count,
    )
    draws = np.random.default_rng(rng)
    worst = 0.0
    for _ in range(samples):
        sampled = {}
        for link in ("ca", "sc"):
            rows = []
            for vertices in boxes[link]:
                weights = draws.dirichlet(np.ones(len(vertices)))
                rows.append(weights @ vertices)
            fit = fits[link]
            sampled[link] = DelayChain(fit.chain.tau_max, fit.chain.rho_max, np.array(rows))
        network = Network(sampled["ca"], sampled["sc"], compose)
        worst = max(worst, linearized_loop(controller, network, plant).system.spectral_radius())
    return LinkCertificate(certificate, float(fits["ca"].level), worst, samples)
