"""A mean-square stability certificate of the linearized loop: coupled Lyapunov matrices.

For the jump system ``xi(k+1) = F_i xi(k)`` in mode ``i`` (transition matrix ``P``),
matrices ``P_i > 0`` with

    F_i' (sum_j P[i, j] P_j) F_i <= delta P_i   for every mode i

prove that ``V(k) = sum_i tr(P_i X_i(k))`` falls by ``delta`` per step, so the spectral
radius of the second-moment operator is at most ``delta``: with ``delta < 1`` the loop is
mean-square stable. The smallest such ``delta`` for given matrices is their **proven
decay**, ``max_i lambda_max(F_i' E_i F_i, P_i)`` (generalized eigenvalues, ``E_i = sum_j
P[i, j] P_j``): every certificate here is checked by computing it, mode by mode, in code
apart from the construction (:func:`proven_decay`), and is verified when every ``P_i`` is
positive definite and the proven decay is below 1.

For ``gamma`` above the radius the matrices are built, not searched for: ``P = I + L*(P) /
gamma`` (``L*`` the adjoint of the second-moment operator) has a solution ``P >= I`` by a
convergent fixed-point iteration, and then ``gamma P_i - F_i' E_i F_i = gamma I``, so the
proven decay is below ``gamma`` (:func:`certify`).

Over a polytope of plants (:func:`certify_robust`) every ``F_i`` is affine in the plant
and ``F' E F`` is matrix-convex in ``F``: matrices whose proven decay is below 1 at every
vertex hold for every plant in between. They are built by the same convergent iteration
on the centre's operator and on each vertex's, and checked jointly at every vertex
(cheap at any size), with a semidefinite program (cvxpy) as the fallback for small loops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from .._files import atomic_write_bytes
from .._records import Record
from .._validation import check_memory, memory_limit
from ..errors import ProblemError
from ..model.plant import Plant
from ..network.channel import Composition
from .mjls import DelayLine, MarkovJumpSystem
from .spectral import power_radius

__all__ = [
    "Certificate",
    "LinkCertificate",
    "certify",
    "certify_links",
    "certify_robust",
    "check",
    "plant_box",
    "proven_decay",
    "sdp_inequalities",
    "row_vertices",
    "sdp_size",
    "robust_memory",
]

#: Robust certificates try the semidefinite program only up to this many unknowns.
SDP_UNKNOWNS = 20_000
#: Bytes the conic solver allocates per nonzero coefficient of the program's matrix
#: inequalities: Clarabel asked for 10.3 GB at once on 122 million (bench/certificate.json).
SDP_BYTES_PER_NONZERO = 100.0


def sdp_size(systems: list[MarkovJumpSystem]) -> dict[str, int]:
    """The robust program's size without building it: unknowns ``S d (d + 1) / 2``, the
    rows of its matrix inequalities (lower triangles), and the nonzeros of their
    coefficients (every entry of ``F_i' P_j F_i`` depends on every unknown of ``P_j``).

    Parameters
    ----------
    systems : list of MarkovJumpSystem
        The vertices.
    """
    S, d = systems[0].modes, systems[0].dimension
    tri = d * (d + 1) // 2
    successors = sum(len(s.successors(i)[0]) for s in systems for i in range(S))
    return {
        "unknowns": S * tri,
        "inequality_rows": (len(systems) + 1) * S * tri,
        "coefficient_nonzeros": successors * tri * tri + len(systems) * S * tri,
    }


def _sdp_memory(systems: list[MarkovJumpSystem]) -> float:
    return SDP_BYTES_PER_NONZERO * sdp_size(systems)["coefficient_nonzeros"]


def robust_memory(systems: list[MarkovJumpSystem], method: str = "iteration") -> float:
    """Bytes :func:`certify_robust` holds at its peak beside the vertices themselves: one
    vertex's spectral radius at a time, the iteration's candidates and the vertices'
    images (about ``2 V + 10`` arrays of mode-wise moments), and with ``"sdp"`` (or
    ``"auto"`` on a program small enough to be tried) the conic solver's matrices.

    Parameters
    ----------
    systems : list of MarkovJumpSystem
        The vertices.
    method : {"iteration", "auto", "sdp"}
        As :func:`certify_robust`.
    """
    first = systems[0]
    iteration = first.radius_memory(first.choose_method()) + (2 * len(systems) + 10) * first.moment_bytes
    if method == "iteration":
        return iteration
    S, d = first.modes, first.dimension
    if method == "auto" and S * d * (d + 1) // 2 > SDP_UNKNOWNS:
        return iteration
    return iteration + _sdp_memory(systems)


@dataclass(frozen=True, eq=False)
class Certificate(Record):
    """Coupled Lyapunov matrices that prove mean-square stability.

    Parameters
    ----------
    P : numpy.ndarray
        ``(S, d, d)`` the matrices ``P_i``, one per mode.
    gamma : float
        The decay the matrices were built for.
    smallest_P : float
        The smallest eigenvalue over every ``P_i`` (at least 1 for built matrices).
    smallest_decrease : float
        The smallest eigenvalue over every ``gamma P_i - F_i' E_i F_i`` divided by the
        largest of ``P_i`` (over every vertex): nonnegative when ``gamma`` holds.
    verified : bool
        Every ``P_i`` is positive definite and the proven decay is below 1.
    vertices : int
        The jump systems it holds for at once (1, or the vertices of a polytope of
        plants: :func:`certify_robust`).
    proven_decay : float
        ``max_i lambda_max(F_i' E_i F_i, P_i)`` over every mode and vertex: the decay of
        ``V`` per step these matrices prove (:func:`proven_decay`), at most ``gamma``
        when ``gamma`` holds.
    method : str
        How the matrices were found: ``"fixed point"`` (nominal), ``"iteration"``
        (robust: the fixed points of the centre and of the vertices, checked jointly) or
        ``"sdp"``.
    """

    P: np.ndarray
    gamma: float
    smallest_P: float
    smallest_decrease: float
    verified: bool
    vertices: int = 1
    proven_decay: float = math.nan
    method: str = "fixed point"

    @property
    def margin(self) -> float:
        """``1 - proven_decay``: how far the proven decay is from instability."""
        return 1.0 - self.proven_decay

    def to_dict(self) -> dict[str, Any]:
        """What ``analysis.json`` records of it (the matrices go to ``certificate.npz``)."""
        return {
            "gamma": self.gamma,
            "proven_decay": self.proven_decay,
            "margin": self.margin,
            "verified": self.verified,
            "method": self.method,
            "smallest_P_eigenvalue": self.smallest_P,
            "smallest_decrease_eigenvalue": self.smallest_decrease,
            "modes": int(self.P.shape[0]),
            "dimension": int(self.P.shape[1]),
            "vertices": self.vertices,
        }

    def write(self, path: Path) -> Path:
        """Write ``P``, ``gamma`` and the proven decay to ``path`` (``.npz``), atomically.

        Parameters
        ----------
        path : pathlib.Path
            The file.
        """
        import io

        buffer = io.BytesIO()
        np.savez_compressed(
            buffer, P=self.P, gamma=np.array(self.gamma), proven_decay=np.array(self.proven_decay)
        )
        return atomic_write_bytes(Path(path), buffer.getvalue())


def _expected(system: MarkovJumpSystem, symmetric: list[np.ndarray], i: int) -> np.ndarray:
    """``E_i = sum_j P[i, j] P_j``, transition by transition."""
    out = np.zeros_like(symmetric[i])
    for j, probability in zip(*system.successors(i), strict=True):
        out += probability * symmetric[j]
    return out


def proven_decay(system: MarkovJumpSystem, Pm: np.ndarray) -> float:
    """The decay per step that ``Pm`` proves for ``system``: ``max_i lambda_max(F_i' E_i
    F_i, P_i)``, the generalized eigenvalues mode by mode (``inf`` when a ``P_i`` is not
    positive definite). Written apart from every construction: the mode matrices one by
    one, the successors transition by transition.

    Parameters
    ----------
    system : MarkovJumpSystem
        The jump system.
    Pm : numpy.ndarray
        ``(S, d, d)`` candidate matrices.
    """
    symmetric = [(p + p.T) / 2 for p in np.asarray(Pm, dtype=float)]
    worst = 0.0
    for i, F in enumerate(system.F):
        image = F.T @ _expected(system, symmetric, i) @ F
        try:
            values = scipy.linalg.eigh((image + image.T) / 2, symmetric[i], eigvals_only=True)
        except np.linalg.LinAlgError:  # P_i is not positive definite
            return math.inf
        worst = max(worst, float(values.max()))
    return worst


def check(system: MarkovJumpSystem, Pm: np.ndarray, gamma: float) -> tuple[float, float]:
    """``(smallest eigenvalue of every P_i, smallest of every gamma P_i - F_i' E_i F_i
    relative to the largest P_i)``: ``gamma`` holds when the first is > 0 and the second
    >= 0 (to rounding). :func:`proven_decay` gives the smallest ``gamma`` that holds.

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
        decrease = gamma * symmetric[i] - F.T @ _expected(system, symmetric, i) @ F
        smallest_decrease = min(
            smallest_decrease, float(np.linalg.eigvalsh((decrease + decrease.T) / 2).min())
        )
    return smallest_P, smallest_decrease / scale


def _fixed_point(system: MarkovJumpSystem, gamma: float, max_steps: int = 100_000) -> np.ndarray:
    """``P = I + L*(P) / gamma`` by iteration from ``I``: it converges at the rate
    ``radius / gamma`` when ``gamma`` is above the radius."""
    S, d = system.modes, system.dimension
    identity = np.broadcast_to(np.eye(d), (S, d, d))
    Pm = identity.copy()
    for _ in range(max_steps):
        nxt = identity + system.adjoint_step(Pm) / gamma
        done = np.max(np.abs(nxt - Pm)) <= 1e-15 * np.max(np.abs(nxt))
        Pm = nxt
        if done:
            break
    return Pm


def _certificate(systems: list[MarkovJumpSystem], Pm: np.ndarray, gamma: float, method: str) -> Certificate:
    """The certificate of ``Pm`` for every system, checked at each (:func:`proven_decay`)."""
    checks = [check(system, Pm, gamma) for system in systems]
    smallest_P = min(c[0] for c in checks)
    decay = max(proven_decay(system, Pm) for system in systems)
    return Certificate(
        Pm,
        gamma,
        smallest_P,
        min(c[1] for c in checks),
        bool(smallest_P > 0.0 and decay < 1.0),
        len(systems),
        decay,
        method,
    )


def certify(system: MarkovJumpSystem, gamma: float | None = None, radius: float | None = None) -> Certificate:
    """The certificate of ``system`` for decay ``gamma`` (by default half-way between its
    spectral radius and 1), built by the fixed point ``P = I + L*(P) / gamma``.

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
    return _certificate([system], _fixed_point(system, gamma), gamma, "fixed point")


def plant_box(plant: Plant, a: float, b: float | None = None) -> list[Plant]:
    """The four vertex plants ``A (1 + s a)``, ``B (1 + t b)`` with ``s, t`` in ``{-1, 1}``:
    independent relative errors of ``A`` up to ``a`` and of ``B`` up to ``b`` (``a`` by
    default).

    Parameters
    ----------
    plant : Plant
        The centre.
    a : float
        Largest relative error of ``A``, ``>= 0``.
    b : float, optional
        Largest relative error of ``B``, ``>= 0``.
    """
    b = a if b is None else b
    for name, value in (("a", a), ("b", b)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value < 1.0):
            raise ProblemError(f"{name} = {value!r} but a relative error must lie in [0, 1)", parameter=name)
    return [
        Plant(plant.A * (1.0 + s * a), plant.B * (1.0 + t * b), plant.T)
        for s in (-1.0, 1.0)
        for t in (-1.0, 1.0)
    ]


def _centre(systems: list[MarkovJumpSystem]) -> MarkovJumpSystem:
    """The jump system at the polytope's centre: every ``F_i`` is affine in the plant, so
    the mean of the vertices' matrices."""
    first = systems[0]
    if all(isinstance(system.F, DelayLine) for system in systems):
        top = np.mean([system.F.top for system in systems if isinstance(system.F, DelayLine)], axis=0)
        return MarkovJumpSystem(DelayLine(top), first.P)
    F = [np.mean([np.asarray(system.F[i]) for system in systems], axis=0) for i in range(first.modes)]
    return MarkovJumpSystem(F, first.P, shift=first.shift)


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


def _bound(systems: list[MarkovJumpSystem], centre: MarkovJumpSystem, mu: float) -> Any:
    """``U(P)_i = (1 + mu) F_c' E_i F_c + (1 + 1/mu) sum_v D_v' E_i D_v`` with ``D_v = F_v -
    F_c``: an upper bound, in the Loewner order, of ``F' E_i F`` for every ``F`` of the
    polytope (``(F_c + D)' E (F_c + D) <= (1 + mu) F_c' E F_c + (1 + 1/mu) D' E D``, and
    ``D' E D`` is convex in ``D``, so at most its sum over the vertices). A positive linear
    map: matrices with ``P = I + U(P) / gamma`` prove the decay ``gamma`` at every plant."""
    delay_line = all(isinstance(system.F, DelayLine) for system in (centre, *systems))
    if delay_line:  # D_v is zero below the top rows: D' E D = dR' E_11 dR
        r = centre.shift
        top = np.asarray(centre.F.top)  # type: ignore[attr-defined]
        deltas = [np.asarray(system.F.top) - top for system in systems]  # type: ignore[attr-defined]
    else:
        F_c = np.stack([np.asarray(f) for f in centre.F])
        deltas = [np.stack([np.asarray(f) for f in system.F]) - F_c for system in systems]

    def apply(Pm: np.ndarray) -> np.ndarray:
        out = (1.0 + mu) * centre.adjoint_step(Pm)
        S, d = centre.modes, centre.dimension
        expected = np.asarray(centre._forward @ Pm.reshape(S, d * d)).reshape(S, d, d)
        block = expected[:, :r, :r] if delay_line else expected
        for D in deltas:
            out += (1.0 + 1.0 / mu) * (D.transpose(0, 2, 1) @ block @ D)
        return out

    return apply


def _upper(images: list[np.ndarray]) -> np.ndarray:
    """An upper bound in the Loewner order of every ``images[v]_i``, mode by mode: the
    spectral maximum ``max(A, B) = (A + B + |A - B|) / 2`` (``|X|`` the matrix absolute
    value, so ``max(A, B) - A = (|A - B| - (A - B)) / 2 >= 0``), folded over the vertices."""
    out = images[0]
    for image in images[1:]:
        gap = out - image
        values, vectors = np.linalg.eigh((gap + gap.transpose(0, 2, 1)) / 2)
        out = (out + image + (vectors * np.abs(values)[:, None, :]) @ vectors.transpose(0, 2, 1)) / 2
    return out


def _worst_case_fixed_point(
    systems: list[MarkovJumpSystem], gamma: float, max_steps: int, consider: Any
) -> bool:
    """``P = I + W(P) / gamma`` by iteration from ``I``, with ``W(P)`` the spectral maximum of
    the vertices' ``F_v' E(P) F_v`` (:func:`_upper`): at a fixed point ``gamma P - F_v' E F_v
    >= gamma I`` at every vertex. ``W`` is not linear, so convergence is not guaranteed:
    the iterates are offered to ``consider`` now and then (their proven decay is what
    counts), and the iteration stops when it settles (True) or grows without bound."""
    S, d = systems[0].modes, systems[0].dimension
    identity = np.broadcast_to(np.eye(d), (S, d, d))
    Pm = identity.copy()
    for step in range(1, max_steps + 1):
        nxt = identity + _upper([system.adjoint_step(Pm) for system in systems]) / gamma
        change = float(np.max(np.abs(nxt - Pm)) / np.max(np.abs(nxt)))
        Pm = nxt
        if not np.isfinite(change) or np.max(np.abs(Pm)) > 1e12:
            return False
        if change <= 1e-9:  # settled: the check, not the iteration, decides what it proves
            consider(Pm, gamma)
            return True
        if step % 200 == 0:
            consider(Pm, gamma)
    consider(Pm, gamma)
    return False


def _by_iteration(systems: list[MarkovJumpSystem], radii: list[float], max_steps: int = 1500) -> Certificate:
    """Candidate matrices by fixed-point iterations, checked jointly at every vertex; the
    one of least proven decay (what counts is the check, :func:`proven_decay`).

    - ``P = I + U(P) / gamma`` for the linear upper bound ``U`` of :func:`_bound` at a few
      ``mu``: each proves ``gamma`` at every plant of the polytope by construction when
      ``U``'s radius is below ``gamma``; cheap, conservative for wide polytopes;
    - ``P = I + W(P) / gamma`` with the spectral maximum ``W`` over the vertices
      (:func:`_worst_case_fixed_point`), ``gamma`` found by bisection between the largest
      vertex radius and 1: near the least decay common matrices can prove;
    - ``P = I + L*(P) / gamma`` of the centre's operator (no guarantee off its plant)."""
    centre = _centre(systems)
    S, d = centre.modes, centre.dimension
    identity = np.broadcast_to(np.eye(d), (S, d, d))
    trace = identity.reshape(-1)
    best: Certificate | None = None

    def consider(Pm: np.ndarray, gamma: float) -> None:
        nonlocal best
        candidate = _certificate(systems, Pm, gamma, "iteration")
        if best is None or candidate.proven_decay < best.proven_decay:
            best = candidate

    for mu in (0.01, 0.03, 0.1, 0.3, 1.0):
        bound = _bound(systems, centre, mu)

        def flat(v: np.ndarray, bound: Any = bound) -> np.ndarray:
            return np.asarray(bound(v.reshape(S, d, d))).reshape(-1)

        radius = power_radius(flat, identity.reshape(-1).copy(), trace, 1e-6, 5000).value
        if radius < 1.0:
            gamma = radius + 0.5 * (1.0 - radius)
            Pm = identity.copy()
            for _ in range(100_000):  # converges at radius / gamma
                nxt = identity + bound(Pm) / gamma
                done = np.max(np.abs(nxt - Pm)) <= 1e-13 * np.max(np.abs(nxt))
                Pm = nxt
                if done:
                    break
            consider(Pm, gamma)
    radius = centre.spectral_radius()
    consider(_fixed_point(centre, radius + 0.5 * (1.0 - radius)), radius + 0.5 * (1.0 - radius))
    low, high = max(radii), 1.0
    for _ in range(4):  # bisection on the decay the worst-case iteration reaches
        gamma = (low + high) / 2
        if _worst_case_fixed_point(systems, gamma, max_steps, consider):
            high = gamma
        else:
            low = gamma
    assert best is not None
    return _certificate(systems, best.P, best.proven_decay, "iteration")  # gamma: what it proves


def sdp_inequalities(cp: Any, systems: list[MarkovJumpSystem], gamma: float) -> tuple[list[Any], list[Any]]:
    """The semidefinite program's unknowns ``P_i`` (cvxpy variables) and its inequalities:
    ``P_i >= I`` and ``gamma P_i - F_{v,i}' E_i F_{v,i} >= 1e-6 I`` at every vertex ``v``.

    Parameters
    ----------
    cp : module
        cvxpy.
    systems : list of MarkovJumpSystem
        The vertices (one system for a nominal certificate), with the same modes.
    gamma : float
        The decay to prove.
    """
    S, d = systems[0].modes, systems[0].dimension
    X = [cp.Variable((d, d), symmetric=True) for _ in range(S)]
    constraints = [x >> np.eye(d) for x in X]
    for system in systems:
        for i, F in enumerate(system.F):
            expected = sum(probability * X[j] for j, probability in zip(*system.successors(i), strict=True))
            decrease = gamma * X[i] - F.T @ expected @ F
            constraints.append((decrease + decrease.T) / 2 >> 1e-6 * np.eye(d))  # the solver's tolerance
    return X, constraints


def _by_sdp(systems: list[MarkovJumpSystem], gamma: float, solver: str) -> Certificate:
    """Matrices ``P_i >= I`` with ``gamma P_i - F_{v,i}' E_i F_{v,i} >= 1e-6 I`` at every
    vertex, by a semidefinite program (cvxpy)."""
    from ..qp.backends.base import require

    cp = require("cvxpy", "analysis")
    X, constraints = sdp_inequalities(cp, systems, gamma)
    status = _solve(cp, X, constraints, solver)
    if status is None:
        raise ProblemError(f"the semidefinite program failed in {solver} (with either objective)")
    if status not in ("optimal", "optimal_inaccurate") or X[0].value is None:
        raise ProblemError(
            f"no common coupled Lyapunov matrices for gamma = {gamma:g} ({solver}: {status}); "
            "a larger gamma or a smaller polytope may have them"
        )
    return _certificate(systems, np.stack([(x.value + x.value.T) / 2 for x in X]), gamma, "sdp")


def certify_robust(
    systems: list[MarkovJumpSystem],
    gamma: float | None = None,
    *,
    solver: str = "CLARABEL",
    method: str = "auto",
) -> Certificate:
    """One certificate for every jump system of a polytope: robust mean-square stability.

    ``systems`` are the loop at the vertices of a polytope of plants (the same modes and
    transition matrix, mode matrices ``F_{v,i}``). Each ``F_i`` is affine in the plant,
    and ``F' E F`` is matrix-convex in ``F``, so matrices ``P_i > 0`` whose proven decay
    (:func:`proven_decay`) is below 1 at every vertex hold for every plant of the polytope:
    the second moment decays at least as ``delta^k`` for all of them, ``delta`` the
    largest proven decay.

    ``method="iteration"`` builds candidates by the convergent fixed point ``P = I +
    L*(P) / gamma`` of the centre's operator and of each vertex's and keeps the one of
    least proven decay over the vertices: a few operator applications per candidate, at
    any size, and conservative when the polytope is wide. ``method="sdp"`` searches by a
    semidefinite program (cvxpy; Clarabel by default) at ``gamma``, with a margin of
    ``1e-6`` so that the solver's tolerance cannot break the matrices: the least
    conservative, for loops of at most :data:`SDP_UNKNOWNS` unknowns. ``"auto"`` iterates,
    and if that proves no decay below 1, tries the program where it is small enough.

    Parameters
    ----------
    systems : list of MarkovJumpSystem
        The vertices (:func:`~cpsmc.analysis.loop.loop_system` of each vertex plant).
    gamma : float, optional
        The decay the program asks for; half-way between the largest vertex radius and 1
        by default.
    solver : str
        A cvxpy solver name (``"CLARABEL"`` or ``"SCS"``).
    method : {"auto", "iteration", "sdp"}
        How the matrices are found.

    Raises
    ------
    ProblemError
        For vertices with other modes, a vertex that is not mean-square stable, a
        ``gamma`` not above every vertex radius, or an infeasible program.
    BackendNotFound
        For the program without cvxpy: ``pip install "cpsmc[analysis]"``.
    """
    if method not in ("auto", "iteration", "sdp"):
        raise ProblemError(
            f"method = {method!r} but must be 'auto', 'iteration' or 'sdp'", parameter="method"
        )
    if not systems:
        raise ProblemError("systems is empty: give the jump system of every vertex", parameter="systems")
    first = systems[0]
    S, d = first.modes, first.dimension
    for v, system in enumerate(systems):
        if system.modes != S or system.dimension != d or not system.same_chain(first):
            raise ProblemError(
                f"systems[{v}] has other modes than systems[0]: the vertices must share the links",
                parameter="systems",
            )
    if method == "sdp":  # before any radius: the solver's matrices must fit
        check_memory(
            _sdp_memory(systems),
            f"the semidefinite program of {S} modes of dimension {d} ({len(systems)} vertices)",
            'use method="iteration"',
            "method",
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
    if method != "sdp":
        found = _by_iteration(systems, radii)
        # the program only where it is small and its solver's matrices fit in memory
        small = S * d * (d + 1) // 2 <= SDP_UNKNOWNS and _sdp_memory(systems) <= memory_limit()
        if method == "iteration" or found.verified or not small:
            return found
    return _by_sdp(systems, gamma, solver)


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
class LinkCertificate(Record):
    """Coupled Lyapunov matrices for every pair of transition matrices within a joint
    credible set of the two fitted links: robust mean-square stability over it.

    Parameters
    ----------
    certificate : Certificate
        The matrices and decay (``vertices``: the number of matrix inequalities).
    level : float
        The joint credible level of the set: both chains lie in it at once with at least
        this posterior probability.
    sampled_radius : float
        The largest spectral radius over the sampled matrices of the boxes (below the
        proven decay for a valid certificate).
    samples : int
        How many pairs of matrices were sampled.
    entry_level : float
        The level of each free entry's interval (Bonferroni: ``1 - (1 - level) / K``).
    free_entries : int
        ``K``, the free entries of both chains.
    joint_mass : float
        The set's posterior probability, estimated from posterior draws of both chains
        (at least ``level`` by construction, up to the estimate's error).
    """

    certificate: Certificate
    level: float
    sampled_radius: float
    samples: int
    entry_level: float = math.nan
    free_entries: int = 0
    joint_mass: float = math.nan

    @property
    def verified(self) -> bool:
        """The matrices prove a decay below 1, and no sampled pair has a radius above it."""
        return self.certificate.verified and self.sampled_radius <= self.certificate.proven_decay

    def to_dict(self) -> dict[str, Any]:
        """What ``analysis.json`` records of it."""
        return {
            **self.certificate.to_dict(),
            "verified": self.verified,
            "level": self.level,
            "joint_level": {
                "level": self.level,
                "method": "Bonferroni over the free entries of both chains: each entry's central "
                "interval of the Dirichlet posterior at 1 - (1 - level) / K",
                "free_entries": self.free_entries,
                "entry_level": self.entry_level,
                "posterior_mass_of_the_set": self.joint_mass,
            },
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
    from ..network.channel import DelayChain, Network, allowed_transitions, joint_boxes
    from ..qp.backends.base import require
    from .loop import linearized_loop, mode_transitions

    level = float(fits["ca"].level)
    joint = joint_boxes({"ca": fits["ca"], "sc": fits["sc"]}, level)
    chains, boxes = {}, {}
    for link in ("ca", "sc"):
        fit = fits[link]
        tau_max, rho_max = fit.chain.tau_max, fit.chain.rho_max
        mask = allowed_transitions(tau_max, rho_max)
        lower, upper = np.where(mask, joint[link][0], 0.0), np.where(mask, joint[link][1], 0.0)
        support = mask & (upper > 0)
        chains[link] = DelayChain(tau_max, rho_max, support / support.sum(axis=1, keepdims=True))
        boxes[link] = [row_vertices(lower[i], upper[i]) for i in range(mask.shape[0])]
    # every mode any matrix of the boxes reaches: the support's modes
    support_network = Network(chains["ca"], chains["sc"], compose)
    loop = linearized_loop(controller, support_network, plant, lumped=False)  # its modes vary apart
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
            f"no common coupled Lyapunov matrices over the links' joint {level:.0%} credible set for gamma = "
            f"{g:g} ({solver}); the confidence set may hold an unstable pair of chains (more data narrows it)"
        )
    # the check: every inequality by eigenvalues, written apart from the program above, and
    # the decay the matrices prove (generalized eigenvalues) at every vertex pair
    scale = max(float(np.linalg.eigvalsh(p).max()) for p in Pm)
    smallest_P = min(float(np.linalg.eigvalsh(p).min()) for p in Pm)
    smallest_decrease, count, decay = np.inf, 0, 0.0
    for i in range(S):
        a, b = modes[i][0], modes[i][1]
        for v in boxes["ca"][a]:
            for w in boxes["sc"][b]:
                expected = np.zeros((d, d))
                for j, c, e in successors[i]:
                    expected += v[c] * w[e] * Pm[j]
                image = F[i].T @ expected @ F[i]
                decrease = g * Pm[i] - image
                smallest_decrease = min(
                    smallest_decrease, float(np.linalg.eigvalsh((decrease + decrease.T) / 2).min())
                )
                try:
                    values = scipy.linalg.eigh((image + image.T) / 2, Pm[i], eigvals_only=True)
                    decay = max(decay, float(values.max()))
                except np.linalg.LinAlgError:
                    decay = math.inf
                count += 1
    certificate = Certificate(
        Pm,
        g,
        smallest_P,
        smallest_decrease / scale,
        bool(smallest_P > 0 and decay < 1.0),
        count,
        decay,
        "sdp",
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
    count_free = fits["ca"].free_entries + fits["sc"].free_entries
    return LinkCertificate(
        certificate,
        level,
        worst,
        samples,
        1.0 - (1.0 - level) / max(count_free, 1),
        count_free,
        # the two chains' posteriors are independent: the set's mass is the product
        fits["ca"].joint_mass(*joint["ca"], draws=4000, rng=rng)
        * fits["sc"].joint_mass(*joint["sc"], draws=4000, rng=rng + 1),
    )
