"""``qpsolvers:<name>``: any solver qpsolvers has installed.

The problem is rebuilt for qpsolvers at every step (``P`` and ``G`` are fixed arrays,
only ``q`` and ``h`` change), in the matrix format the solver prefers; the previous
solution shifted by one step is passed as ``initvals``. Options go to the solver as
keyword arguments; cpsmc's tight defaults for the first-order and interior-point
solvers (:data:`DEFAULT_OPTIONS`) can be overridden one by one.

qpsolvers reports success as a flag (``Solution.found``); the solver's own status, when
qpsolvers passes it through in ``Solution.extras``, refines it (OSQP's numeric code by
the ``osqp`` record's status map, other solvers' status words by
:data:`cpsmc.qp.backends.base.KEYWORDS`).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse

from ...errors import BackendNotFound, ProblemError
from ..problem import SequenceQP, Status
from .base import Backend, QPStep, RawSolution, first_line, require, silenced_stdout, status_from_text
from .registry import mapped_status

__all__ = ["QpsolversBackend", "DEFAULT_OPTIONS", "status_from_extras"]

#: Accurate defaults per solver (their own defaults stop far from the optimum here).
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "osqp": {
        "eps_abs": 1e-11,
        "eps_rel": 1e-11,
        "polishing": True,
        "polish_refine_iter": 20,
        "max_iter": 50_000,
    },
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "eps_duality_gap_abs": 1e-12, "eps_duality_gap_rel": 1e-12},
    "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 500},
    # HiGHS regularizes QPs by 1e-7 by default: KKT residuals ~1e-6, inputs off by ~1e-2
    "highs": {"output_flag": False, "qp_regularization_value": 0.0},
}


def status_from_extras(found: bool, extras: Any) -> tuple[Status, Any]:
    """Map ``Solution.found`` and the solver's status in ``extras`` to a Status.

    Parameters
    ----------
    found : bool
        ``Solution.found``.
    extras : object
        ``Solution.extras``.
    """
    raw: Any = None
    if isinstance(extras, dict):
        info = extras.get("info")
        code = getattr(info, "status_val", None)
        if isinstance(code, (int, np.integer)):  # OSQP: its numeric table is exact
            return mapped_status("osqp", int(code)), getattr(info, "status", code)
        raw = extras.get("status", getattr(info, "status", None))
    status = status_from_text(raw)
    if status is not None and not (status is Status.SOLVED and not found):
        return status, raw
    return (Status.SOLVED if found else Status.ERROR), raw


class QpsolversBackend(Backend):
    """``qpsolvers:<solver>``: any solver qpsolvers has installed, called every step.

    Parameters
    ----------
    qp : SequenceQP
        The fixed problem data.
    options : dict, optional
        Passed to ``qpsolvers.solve_qp``.
    solver : str
        The qpsolvers solver.
    """

    def __init__(self, qp: SequenceQP, options: dict[str, Any] | None = None, *, solver: str = "") -> None:
        super().__init__(qp, options)
        qpsolvers = require("qpsolvers", "qpsolvers")
        if solver not in qpsolvers.available_solvers:
            raise BackendNotFound(
                f"qpsolvers has no solver {solver!r} installed (installed: "
                f'{", ".join(qpsolvers.available_solvers) or "none"}); pip install "cpsmc[solvers]"'
            )
        self.name = f"qpsolvers:{solver}"
        self._solver = solver
        self._qpsolvers = qpsolvers
        lower, upper = qp.bounds(np.zeros(qp.m))
        # one row per finite bound: G x <= h
        self._upper_rows = np.isfinite(upper)
        self._lower_rows = np.isfinite(lower)
        G = np.vstack([qp.A[self._upper_rows], -qp.A[self._lower_rows]])
        self._padded = G.shape[0] == 0
        if self._padded:
            # qpsolvers hands constraint-free problems to LSQR, which fails on this
            # Hessian's conditioning: a row 0 <= 1 keeps the problem with the solver
            G = np.zeros((1, qp.n_variables))
        sparse = solver in qpsolvers.sparse_solvers and solver not in qpsolvers.dense_solvers
        self._P = scipy.sparse.csc_matrix(qp.P) if sparse else np.array(qp.P)
        self._G = scipy.sparse.csc_matrix(G) if sparse else G
        self._settings = {**DEFAULT_OPTIONS.get(solver, {}), **self.options}
        if self.options:
            # qpsolvers hands options to the solver as keywords: a name or type it does not
            # take raises on the first solve, so make that solve now, on this problem
            lower, upper = qp.bounds(np.zeros(qp.m))
            zero = np.zeros(qp.n_variables)
            try:
                self.solve(QPStep(zero, lower, upper, np.zeros(qp.m), zero))
            except (TypeError, ValueError, AttributeError) as exc:
                raise ProblemError(
                    f"options: qpsolvers' {solver} rejected {self.options}: {first_line(exc)}"
                ) from None

    def solve(self, step: QPStep) -> RawSolution:
        qpsolvers = self._qpsolvers
        if self._padded:
            h = np.ones(1)
        else:
            h = np.concatenate([step.upper[self._upper_rows], -step.lower[self._lower_rows]])
        problem = qpsolvers.Problem(self._P, step.q.copy(), self._G, h)
        initvals = None if step.warm_start is None else step.warm_start.copy()
        with warnings.catch_warnings():
            # qpsolvers warns on every unsuccessful solve: cpsmc reports it as a status
            warnings.simplefilter("ignore")
            if self._solver in ("highs", "osqp"):  # banners and notes printed whatever the options
                with silenced_stdout():
                    solution = qpsolvers.solve_problem(
                        problem, solver=self._solver, initvals=initvals, **self._settings
                    )
            else:
                solution = qpsolvers.solve_problem(
                    problem, solver=self._solver, initvals=initvals, **self._settings
                )
        status, raw = status_from_extras(bool(solution.found), solution.extras)
        x = None if solution.x is None else np.array(solution.x, dtype=float)
        iterations = None
        if isinstance(solution.extras, dict):
            info = solution.extras.get("info")
            for key in ("iter", "iterations", "iter_count"):
                value = getattr(info, key, None) if info is not None else solution.extras.get(key)
                if isinstance(value, (int, np.integer)):
                    iterations = int(value)
                    break
        return RawSolution(x, status, raw, iterations)
