"""Which QP backends are installed, and whether each solves a test problem: ``cpsmc backends``.

Each backend is probed on its own: the reference answer of the test problem is computed
here exactly (:func:`exact_small_qp`, by enumerating active sets), so no backend's
presence or absence changes what another is reported as.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..errors import BackendNotFound
from ..model.law import PSMCLaw
from ..model.plant import Plant
from ..model.prediction import PredictionModel
from ..model.reaching import make_reaching_law
from ..model.sliding import SlidingSurface
from .backends import backend_record, backend_traits, registered_backends, tolerance
from .constrained import ConstrainedLaw, SolverConfig
from .problem import InputConstraints, Status

__all__ = ["BackendInfo", "installed_backends", "probe_backend", "exact_small_qp"]


@dataclass(frozen=True)
class BackendInfo:
    """One line of ``cpsmc backends``.

    Parameters
    ----------
    name : str
        The backend's name.
    usable : bool
        Whether it solved the probe's problem to its tolerance.
    detail : str
        ``ok``, or what went wrong.
    """

    name: str
    usable: bool
    detail: str


def exact_small_qp(
    P: np.ndarray, q: np.ndarray, A: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """The minimizer of ``1/2 x' P x + q' x`` s.t. ``lower <= A x <= upper``, ``P > 0``,
    by enumerating every active set (each row inactive, at its lower or at its upper
    bound): exact, and only for a handful of variables and rows.

    The optimum of a strictly convex QP is the equality-constrained minimizer of its own
    active set, and it is feasible; every other feasible candidate costs at least as
    much, so the feasible candidate of least cost is the optimum.

    Parameters
    ----------
    P : numpy.ndarray
        Positive definite Hessian.
    q : numpy.ndarray
        Linear term.
    A : numpy.ndarray
        Constraint matrix.
    lower, upper : numpy.ndarray
        Bounds of ``A x``.
    """
    n, rows = P.shape[0], A.shape[0]
    best, best_cost = None, np.inf
    for choice in itertools.product((0, -1, 1), repeat=rows):
        active = [r for r in range(rows) if choice[r]]
        if len(active) > n:
            continue
        bounds = [lower[r] if choice[r] < 0 else upper[r] for r in active]
        if not np.all(np.isfinite(bounds)):
            continue
        G = A[active]
        kkt = np.block([[P, G.T], [G, np.zeros((len(active), len(active)))]])
        try:
            x = np.linalg.solve(kkt, np.concatenate([-q, bounds]))[:n]
        except np.linalg.LinAlgError:
            continue
        Ax = A @ x
        if np.all(Ax >= lower - 1e-12) and np.all(Ax <= upper + 1e-12):
            cost = 0.5 * x @ P @ x + q @ x
            if cost < best_cost:
                best, best_cost = x, cost
    if best is None:
        raise ValueError("the test QP is infeasible")
    return best


def _test_problem() -> tuple[PSMCLaw, InputConstraints, np.ndarray]:
    plant = Plant(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), 0.1)
    law = PSMCLaw(
        PredictionModel(SlidingSurface(np.array([[1.0, 1.0]]), plant), 4, 3),
        make_reaching_law("chattering-free", 2.0, 0.5, 0.1),
        R=1e-3,
    )
    return law, InputConstraints(1, -1.0, 1.0, -0.5, 0.5), np.array([3.0, 1.0])


def probe_backend(name: str) -> str | None:
    """Solve a small constrained problem with backend ``name``; None if it meets its
    tolerance against the exact answer, else what went wrong.

    Parameters
    ----------
    name : str
        A backend name.

    Raises
    ------
    BackendNotFound
        If the backend's package is not installed.
    """
    law, constraints, x = _test_problem()
    planner = ConstrainedLaw(law, constraints, SolverConfig(backend=name, fast_path=False))
    try:
        result = planner.solve(x)
    except Exception as exc:  # a broken plugin must not break the listing
        return f"failed: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if not backend_traits(name).record.solves_qp:
        return None
    if result.status is not Status.SOLVED:
        return f"status {result.status.value} on a test problem (solver said {result.raw_status!r})"
    qp = planner.qp
    lower, upper = qp.bounds(np.zeros(1))
    reference = exact_small_qp(qp.P, qp.linear_term(law.sequence(x)), qp.A, lower, upper)
    error = float(np.max(np.abs(result.U.reshape(-1) - reference)))
    if error > tolerance(name).exact:
        return f"off by {error:.2g} on a test problem"
    return None


def _candidates() -> list[str]:
    names = ["closed-form", "closed-form-clip", "osqp", "daqp"]
    try:
        import qpsolvers

        names += [f"qpsolvers:{solver}" for solver in sorted(qpsolvers.available_solvers)]
    except ImportError:
        names.append("qpsolvers:*")
    try:
        import casadi

        from .backends.casadi_ import PLUGINS

        for plugin in PLUGINS:
            if casadi.has_conic(plugin):
                names += [f"casadi:{plugin}", f"casadi-opti:{plugin}"]
    except ImportError:
        names += ["casadi:*", "casadi-opti:*"]
    # backends registered besides the built-in ones, with the solver names they list
    builtin = {"closed-form", "closed-form-clip", "osqp", "daqp", "qpsolvers", "casadi", "casadi-opti"}
    for record in registered_backends():
        if record.family not in builtin:
            names += (
                [f"{record.family}:{s}" for s in record.solvers] if record.takes_solver else [record.family]
            )
    return names


def installed_backends() -> list[BackendInfo]:
    """Every backend cpsmc knows, with whether it is installed and solves a small
    constrained test problem to its tolerance (each probed independently)."""
    out = []
    for name in _candidates():
        if name.endswith(":*"):
            extra = backend_record(name.split(":")[0]).extra
            out.append(BackendInfo(name, False, f'not installed: pip install "cpsmc[{extra}]"'))
            continue
        try:
            error = probe_backend(name)
        except BackendNotFound as exc:
            out.append(BackendInfo(name, False, str(exc)))
            continue
        out.append(BackendInfo(name, error is None, "ok" if error is None else error))
    return out
