"""The constrained PSMC law in the loop: backend, fast path, checks and fallback.

:class:`ConstrainedLaw` wraps a :class:`~cpsmc.control.controller.PSMCLaw` and a backend. Each
call to :meth:`ConstrainedLaw.solve`:

1. computes the closed-form sequence ``U_cf`` of law (23);
2. **fast path** (on by default): if ``U_cf`` already meets every limit it is the QP
   optimum (the QP is convex and ``U_cf`` its unconstrained minimizer) and is returned
   without calling the solver; counted;
3. otherwise calls the backend with ``q = -P U_cf``, the step's bounds and a warm start
   (the previous solution shifted by one step);
4. checks the answer itself: primal and KKT residuals against the backend's
   its registry record (:mod:`cpsmc.qp.backends.registry`) (a "solved" answer above them is ``INACCURATE``),
   and the exact feasibility test of the limits (``INFEASIBLE`` exactly when no sequence
   can meet them, whatever the solver claimed).

:meth:`ConstrainedLaw.plan` adds the fallback used in the loop when a solve does not
succeed (only ``SOLVED`` counts, unless ``accept_inaccurate``):

- ``"previous"``: send nothing; the actuator keeps executing the sequence it holds
  (packetized control makes this natural);
- ``"clip"``: send the clipped closed form (``closed-form-clip``);
- ``"hold"``: send ``u_prev`` repeated ``M`` times.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..model.law import PSMCLaw
from .backends import Backend, QPStep, RawSolution, backend_traits, make_backend, parse_backend
from .constraints import ConstraintSet
from .problem import InputConstraints, QPResult, RowBlock, SequenceQP, Status

__all__ = ["SolverConfig", "ConstrainedLaw", "FALLBACKS", "check_strict_convexity"]

FALLBACKS: tuple[str, ...] = ("previous", "clip", "hold")


def check_strict_convexity(backend: str, has_soft: bool, soft_l2: float) -> None:
    """Refuse soft rows without ``soft_l2`` for a backend that needs a strictly convex QP.

    Parameters
    ----------
    backend : str
        The backend's name (its registry record says whether it needs strict convexity).
    has_soft : bool
        Whether the QP has soft rows (slack variables).
    soft_l2 : float
        The weight of ``e' e``: with 0 the QP is only semidefinite in the slacks.

    Raises
    ------
    ProblemError
        Naming ``soft_l2`` and the backend, and what to change.
    """
    if has_soft and soft_l2 == 0 and backend_traits(backend).strictly_convex:
        raise ProblemError(
            f"soft_l2 = 0 but backend {backend!r} needs a strictly convex QP: set soft_l2 > 0 "
            "(e.g. 1000), or choose osqp"
        )


@dataclass(frozen=True)
class SolverConfig:
    """How the constrained law is solved (the ``[solver]`` table of a scenario).

    Parameters
    ----------
    backend : str
        A backend name (see :mod:`cpsmc.qp.backends`).
    options : dict
        Passed through to the solver.
    fallback : {"previous", "clip", "hold"}
        What the loop does when a solve does not succeed.
    fast_path : bool
        Return ``U_cf`` without solving when it already meets every limit.
    kkt_check : bool
        Compute the KKT residual of every answer (the primal residual is always
        computed); switch off only for timing studies.
    accept_inaccurate : bool
        Count ``INACCURATE`` answers as success.
    hook : callable, optional
        ``hook(opti, U, X, x, u_prev) -> None`` adds constraints or cost terms (nonlinear
        ones included) to the ``casadi.Opti`` problem of a ``casadi-opti:<plugin>``
        backend, once, when it is compiled. ``U`` is the stacked sequence (``m M``; block
        ``j`` is ``u(k+j)``), ``X`` the stacked predicted states (``n N``; block ``j`` is
        ``x(k+j+1|k)``), ``x`` and ``u_prev`` the parameters of the step. With a hook the
        fast path is off (the closed form may break the hook's constraints) and the KKT
        check is not made (the cost may have changed); the answer must still meet every
        QP row. Not stored in scenario files.
    """

    backend: str = "closed-form"
    options: dict[str, Any] = field(default_factory=dict)
    fallback: str = "previous"
    fast_path: bool = True
    kkt_check: bool = True
    accept_inaccurate: bool = False
    hook: Callable[..., None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        parse_backend(self.backend)
        if self.hook is not None and not callable(self.hook):
            raise ProblemError(f"hook must be a function (opti, U, X, x, u_prev) -> None; got {self.hook!r}")
        if self.fallback not in FALLBACKS:
            raise ProblemError(f"fallback = {self.fallback!r} but must be one of {FALLBACKS}")
        if not isinstance(self.options, dict):
            raise ProblemError(f"options must be a table of solver settings; got {self.options!r}")
        for name in ("fast_path", "kkt_check", "accept_inaccurate"):
            if not isinstance(getattr(self, name), bool):
                raise ProblemError(f"{name} must be true or false; got {getattr(self, name)!r}")


class ConstrainedLaw:
    """The QP of cost (21)-(22) with input and rate limits (and any bounds on the
    prediction), solved at every call.

    Holds a live solver workspace and the previous solution (for warm starts), so each
    closed-loop run uses its own instance.

    Parameters
    ----------
    law : PSMCLaw
        The closed-form law whose cost is minimized.
    constraints : InputConstraints or ConstraintSet
        Input and rate limits, and with a :class:`~cpsmc.qp.constraints.ConstraintSet`
        bounds on the predicted states and outputs, hard or soft.
    config : SolverConfig, optional
    """

    def __init__(
        self, law: PSMCLaw, constraints: InputConstraints, config: SolverConfig | None = None
    ) -> None:
        if constraints.m != law.prediction.m:
            raise ProblemError(f"constraints have m = {constraints.m} but the law has m = {law.prediction.m}")
        self.law = law
        self.constraints = constraints
        self.config = config or SolverConfig()
        rows: tuple[RowBlock, ...] = ()
        soft_l1 = soft_l2 = 0.0
        if isinstance(constraints, ConstraintSet):
            rows = constraints.rows(law.prediction)
            soft_l1, soft_l2 = constraints.soft_l1, constraints.soft_l2
        self.qp = SequenceQP(
            law.hessian,
            constraints,
            law.prediction.M,
            rows,
            soft_l1,
            soft_l2,
            state_prediction=(law.prediction.Phi_x, law.prediction.Psi_x),
        )
        check_strict_convexity(self.config.backend, bool(self.qp.n_soft), soft_l2)
        traits = backend_traits(self.config.backend)
        if self.config.hook is not None and not traits.record.hooks:
            raise ProblemError(
                f"a hook needs a casadi-opti backend (e.g. 'casadi-opti:ipopt'); got {self.config.backend!r}"
            )
        self.backend: Backend = make_backend(
            self.config.backend, self.qp, self.config.options, hook=self.config.hook
        )
        self.tolerance = traits.tolerance
        self._warm_starts = traits.warm_start
        self._solves_qp = traits.record.solves_qp
        # a hook adds constraints cpsmc cannot see: the closed form may break them
        self._fast_path = self.config.fast_path and self.config.hook is None
        self._previous: np.ndarray | None = None
        self._closed_form = np.zeros(self.qp.n_variables)
        self.counts: dict[str, int] = {"calls": 0, "fast_path": 0, "fallbacks": 0}
        self.counts.update({status.value: 0 for status in Status})

    def prepare(self) -> None:
        """Pay now the one-time costs a solve may meet later: the import of
        :mod:`scipy.optimize` (the KKT check of an answer with active rows, the
        feasibility LP of a failed solve) and the first calls into it. In a real-time loop
        the first solve with an active limit would otherwise stall a step for a quarter
        of a second or more. Changes no state of the solver and no count."""
        import scipy.optimize

        scipy.optimize.nnls(np.eye(2), np.ones(2))
        if self.qp.has_state_rows:
            scipy.optimize.linprog(
                np.zeros(1), A_ub=np.ones((1, 1)), b_ub=[1.0], bounds=[(0, 1)], method="highs"
            )

    def reset(self) -> None:
        """Forget the warm start and the counts (a new run)."""
        self._previous = None
        for key in self.counts:
            self.counts[key] = 0

    def solve(
        self,
        x: np.ndarray,
        E: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
        equilibrium: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> QPResult:
        """Solve the constrained problem at state ``x``.

        Parameters
        ----------
        x : numpy.ndarray
            ``(n,)`` state the controller holds.
        E : numpy.ndarray, optional
            ``(N, m)`` prediction errors.
        u_prev : numpy.ndarray, optional
            ``(m,)`` input applied at the previous step (carried by the state packet);
            0 when omitted.
        equilibrium : tuple of numpy.ndarray, optional
            ``(x_s, u_s)`` of a reference: the cost is centred on the closed form about
            it, ``u_s + U(x - x_s)``, while every bound stays in absolute units (the
            model's prediction of the absolute state is the same matrices' product).

        Returns
        -------
        QPResult
        """
        qp, m, M = self.qp, self.qp.m, self.qp.M
        n_u = qp.n_inputs
        u_prev = np.zeros(m) if u_prev is None else np.asarray(u_prev, dtype=float)
        sequence = self.law.sequence(x, E, equilibrium).reshape(-1)
        self._closed_form = sequence  # for the "clip" fallback of plan()
        closed_form = qp.lift(sequence)  # every slack zero
        lower, upper = qp.bounds(u_prev, np.asarray(x, dtype=float) if qp.has_state_rows else None)
        q = qp.linear_term(closed_form)
        self.counts["calls"] += 1
        if self._fast_path and self._solves_qp:
            Ax = qp.A @ closed_form
            if (Ax >= lower).all() and (Ax <= upper).all():
                self.counts["fast_path"] += 1
                self.counts[Status.SOLVED.value] += 1
                self._previous = closed_form
                return QPResult(
                    sequence.reshape(M, m),
                    Status.SOLVED,
                    self.backend.name,
                    iterations=0,
                    primal_residual=0.0,
                    kkt_residual=0.0,
                    fast_path=True,
                    slack=closed_form[n_u:],
                )
        warm = None
        if self._warm_starts and self._previous is not None:
            previous = self._previous
            warm = np.concatenate([previous[m:n_u], previous[n_u - m : n_u], previous[n_u:]])
        start = time.perf_counter()
        try:
            answer: object = self.backend.solve(QPStep(q, lower, upper, u_prev, closed_form, warm, x))
        except Exception as exc:  # a solver that raises is a failed solve, not a crash
            answer = RawSolution(None, Status.ERROR, f"{type(exc).__name__}: {exc}")
        elapsed = time.perf_counter() - start
        raw = _well_formed(answer, qp.n_variables)
        status = raw.status
        primal = kkt = np.nan
        x_solution = raw.x
        if x_solution is not None and math.isfinite(x_solution.sum()):
            primal, kkt = qp.residuals(
                x_solution,
                q,
                lower,
                upper,
                kkt=self.config.kkt_check and self._solves_qp and self.config.hook is None,
                active=self.tolerance.active,
            )
            if (
                self._solves_qp
                and status is Status.SOLVED
                and (primal > self.tolerance.primal or (np.isfinite(kkt) and kkt > self.tolerance.kkt))
            ):
                status = Status.INACCURATE
        else:
            x_solution = None
            if status is Status.SOLVED:
                status = Status.ERROR
        if self._solves_qp and status is not Status.SOLVED:
            feasible = qp.feasible(u_prev, np.asarray(x, dtype=float))
            if not feasible:
                status = Status.INFEASIBLE
            elif status is Status.INFEASIBLE:
                status = Status.ERROR  # the solver claims infeasible; cpsmc proved otherwise
        self.counts[status.value] += 1
        U = np.full((M, m), np.nan) if x_solution is None else x_solution[:n_u].reshape(M, m)
        slack = np.full(qp.n_soft, np.nan) if x_solution is None else x_solution[n_u:]
        if status is Status.SOLVED:
            self._previous = x_solution
        return QPResult(
            U,
            status,
            self.backend.name,
            iterations=raw.iterations,
            solve_time=elapsed,
            primal_residual=primal,
            kkt_residual=kkt,
            raw_status=raw.raw_status,
            slack=slack,
        )

    def sequence(
        self,
        x: np.ndarray,
        E: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
        equilibrium: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray | None:
        """Terse call: the ``(M, m)`` sequence, or None when the solve did not succeed."""
        result = self.solve(x, E, u_prev, equilibrium)
        return result.U if self._succeeded(result) else None

    def _succeeded(self, result: QPResult) -> bool:
        return result.status is Status.SOLVED or (
            self.config.accept_inaccurate and result.status is Status.INACCURATE
        )

    def plan(
        self,
        x: np.ndarray,
        E: np.ndarray | None,
        u_prev: np.ndarray,
        equilibrium: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray | None, QPResult, bool]:
        """The sequence to send, after the fallback; None means "send nothing" (the
        arguments as :meth:`solve`).

        Returns
        -------
        sequence : numpy.ndarray or None
            ``(M, m)``.
        result : QPResult
            The solve, whatever the fallback did.
        fell_back : bool
            True when the fallback replaced the solver's answer.
        """
        result = self.solve(x, E, u_prev, equilibrium)
        if self._succeeded(result):
            return result.U, result, False
        self.counts["fallbacks"] += 1
        fallback = self.config.fallback
        if fallback == "previous":
            return None, result, True
        if fallback == "clip":
            closed_form = self._closed_form.reshape(self.qp.M, self.qp.m)
            return self.constraints.clip_sequence(closed_form, u_prev), result, True
        return np.tile(u_prev, (self.qp.M, 1)), result, True


def _well_formed(raw: object, n_variables: int) -> RawSolution:
    """A backend's answer as a RawSolution with a float vector of the right length, or
    status ERROR saying what was wrong with it (a plug-in backend can return anything)."""
    if (
        type(raw) is RawSolution
        and type(raw.status) is Status
        and (
            raw.x is None
            or (type(raw.x) is np.ndarray and raw.x.dtype == np.float64 and raw.x.shape == (n_variables,))
        )
    ):
        return raw  # the well-formed answer of every shipped backend: no copy
    if not isinstance(raw, RawSolution):
        return RawSolution(None, Status.ERROR, f"malformed answer: {type(raw).__name__}, not a RawSolution")
    if not isinstance(raw.status, Status):
        return RawSolution(None, Status.ERROR, f"malformed answer: status {raw.status!r} is not a Status")
    if raw.x is None:
        return raw
    try:
        x = np.asarray(raw.x, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return RawSolution(None, Status.ERROR, f"malformed answer: x = {raw.x!r} is not a vector of numbers")
    if x.size != n_variables:
        return RawSolution(
            None,
            Status.ERROR,
            f"malformed answer: x has {x.size} entries but the QP has {n_variables} variables",
        )
    return RawSolution(
        x, raw.status, raw.raw_status, raw.iterations if isinstance(raw.iterations, int) else None
    )
