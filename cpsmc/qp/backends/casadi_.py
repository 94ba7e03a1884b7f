"""``casadi:<plugin>`` and ``casadi-opti:<plugin>``: the QP through CasADi.

``casadi:<plugin>`` builds a ``casadi.conic`` once per controller (Hessian and
constraint sparsity fixed; the input limits are simple bounds, the rate limits linear
constraints) and calls it every step with the new ``g``, bounds and a warm start.

``casadi-opti:<plugin>`` writes the same problem with ``casadi.Opti`` (decision variable
``U``, parameters ``q`` and ``u_prev``) and compiles it once with ``Opti.to_function``:
the form to start from when adding constraints of one's own. The compiled function
exposes no solver status, so cpsmc derives it from its own checks (a non-finite answer
is ``ERROR``; residuals and the exact feasibility test do the rest).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ...errors import BackendNotFound, ProblemError
from ..problem import SequenceQP, Status
from .base import Backend, QPStep, RawSolution, require, silenced_stdout, status_from_text
from .registry import mapped_status

__all__ = ["CasadiConic", "CasadiOpti", "PLUGINS", "quiet_options"]

#: Conic plugins listed by ``cpsmc backends``. CasADi's own ``qrqp`` and ``ipqp`` can be
#: named explicitly but are not listed: on the paper's constrained problem qrqp fails to
#: find a search direction and ipqp stops at KKT residuals ~1e-4 (measured).
PLUGINS: tuple[str, ...] = ("qpoases", "osqp", "daqp", "proxqp", "highs")


def quiet_options(plugin: str) -> dict[str, Any]:
    """Options that silence a plugin and make it accurate (overridable).

    Parameters
    ----------
    plugin : str
        The plugin.
    """
    table: dict[str, dict[str, Any]] = {
        "qpoases": {"printLevel": "none"},
        # without tight infeasibility tolerances CasADi's bundled OSQP calls the
        # unconstrained problem "dual infeasible" (measured)
        "osqp": {
            "osqp": {
                "verbose": False,
                "eps_abs": 1e-11,
                "eps_rel": 1e-11,
                "eps_prim_inf": 1e-12,
                "eps_dual_inf": 1e-12,
                "polish": True,
                "polish_refine_iter": 20,
                "max_iter": 50_000,
            }
        },
        "proxqp": {"proxqp": {"eps_abs": 1e-10}},
        # HiGHS regularizes QPs by 1e-7 by default: KKT residuals ~1e-6
        "highs": {"highs": {"output_flag": False, "qp_regularization_value": 0.0}},
        "ipqp": {"print_iter": False, "print_header": False, "print_info": False},
        "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    }
    if plugin == "ipopt":  # the NLP solver of casadi-opti:ipopt (hooks with nonlinear terms)
        # IPOPT relaxes bounds by 1e-8 by default: its answers then miss the rows by ~1e-7
        return {
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": 1e-10,
                "acceptable_tol": 1e-9,
                "constr_viol_tol": 1e-10,
                "bound_relax_factor": 0.0,
            },
        }
    return dict(table.get(plugin, {}))


def _options(plugin: str, options: dict[str, Any]) -> dict[str, Any]:
    merged = quiet_options(plugin)
    for key, value in options.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    merged.setdefault("error_on_fail", False)  # a failed solve is a status, not an exception
    return merged


class CasadiConic(Backend):
    """``casadi:<plugin>``: the QP as a ``casadi.conic`` solver built once per controller.

    Parameters
    ----------
    qp : SequenceQP
        The fixed problem data.
    options : dict, optional
        Plugin options (they override cpsmc's quiet defaults).
    plugin : str
        The ``casadi.conic`` plugin.
    """

    def __init__(self, qp: SequenceQP, options: dict[str, Any] | None = None, *, plugin: str = "") -> None:
        super().__init__(qp, options)
        ca = require("casadi", "casadi")
        self.name = f"casadi:{plugin}"
        self._plugin = plugin
        self._chatty = plugin == "osqp"
        n = qp.n_variables
        self._H = ca.DM(np.array(qp.P))
        self._A = ca.DM(np.array(qp.A[n:]))
        _require_plugin(ca, plugin)
        try:
            with silenced_stdout():
                self._solver = ca.conic(
                    "cpsmc_qp",
                    plugin,
                    {"h": self._H.sparsity(), "a": self._A.sparsity()},
                    _options(plugin, self.options),
                )
        except RuntimeError as exc:
            raise _set_up_error(plugin, self.options, exc) from None

    def solve(self, step: QPStep) -> RawSolution:
        n = self.qp.n_variables
        arguments = dict(
            h=self._H,
            a=self._A,
            g=step.q,
            lbx=step.lower[:n],
            ubx=step.upper[:n],
            lba=step.lower[n:],
            uba=step.upper[n:],
        )
        if step.warm_start is not None:
            arguments["x0"] = step.warm_start
        if self._chatty:  # CasADi's bundled OSQP prints a polishing note on every solve
            with silenced_stdout():
                result = self._solver(**arguments)
        else:
            result = self._solver(**arguments)
        stats = self._solver.stats()
        raw = stats.get("return_status")
        status = mapped_status("casadi", str(stats.get("unified_return_status")))
        if status is Status.ERROR:
            # not every plugin fills the unified status: read the plugin's own
            if self._plugin == "daqp" and isinstance(raw, int):
                status = mapped_status("daqp", raw)
            else:
                status = status_from_text(raw) or (Status.SOLVED if stats.get("success") else Status.ERROR)
        iterations = stats.get("iter_count")
        x = np.array(result["x"], dtype=float).reshape(-1)
        return RawSolution(
            None if status is Status.INFEASIBLE else x,
            status,
            raw,
            int(iterations) if isinstance(iterations, int) and iterations >= 0 else None,
        )


class CasadiOpti(Backend):
    """``casadi-opti:<plugin>``: the QP written with ``casadi.Opti`` and compiled once with
    ``to_function``; ``<plugin>`` is a conic plugin (qpoases, osqp, ..) or an NLP solver
    (``ipopt``, for a hook that adds nonlinear constraints or costs).

    Parameters
    ----------
    qp : SequenceQP
        The fixed problem data.
    options : dict, optional
        Plugin options.
    plugin : str
        The plugin (``ipopt`` for hooks with nonlinear terms).
    hook : callable, optional
        See :class:`~cpsmc.qp.SolverConfig`.
    """

    def __init__(
        self,
        qp: SequenceQP,
        options: dict[str, Any] | None = None,
        *,
        plugin: str = "",
        hook: Callable[..., None] | None = None,
    ) -> None:
        super().__init__(qp, options)
        ca = require("casadi", "casadi")
        nonlinear = not ca.has_conic(plugin) and ca.has_nlpsol(plugin)
        if not nonlinear:
            _require_plugin(ca, plugin)
        self.name = f"casadi-opti:{plugin}"
        self._chatty = plugin == "osqp"
        n_z, m = qp.n_variables, qp.m
        lower0, upper0 = qp.bounds(np.zeros(m), np.zeros(qp.state_dimension))
        finite_lower, finite_upper = np.isfinite(lower0), np.isfinite(upper0)
        simple = np.arange(lower0.size) < n_z  # the identity block of A: bounds on the variables
        # one constraint per kind of row (simple or general; bounded on both sides, below
        # or above): HiGHS misreads the problem when simple bounds come as general rows
        groups = []
        for is_simple in (True, False):
            for has_lower, has_upper in ((True, True), (True, False), (False, True)):
                rows = np.flatnonzero(
                    (simple == is_simple) & (finite_lower == has_lower) & (finite_upper == has_upper)
                )
                if rows.size:
                    groups.append((rows, is_simple, has_lower, has_upper))
        self._lower_rows = np.concatenate([g[0] for g in groups if g[2]] or [np.zeros(0, dtype=int)])
        self._upper_rows = np.concatenate([g[0] for g in groups if g[3]] or [np.zeros(0, dtype=int)])
        opti = ca.Opti() if nonlinear else ca.Opti("conic")
        z = opti.variable(n_z)
        q = opti.parameter(n_z)
        lower = opti.parameter(self._lower_rows.size)
        upper = opti.parameter(self._upper_rows.size)
        x = opti.parameter(qp.state_dimension)
        u_prev = opti.parameter(m)
        opti.minimize(0.5 * ca.mtimes([z.T, ca.DM(np.array(qp.P)), z]) + ca.dot(q, z))
        at_lower = at_upper = 0
        for rows, is_simple, has_lower, has_upper in groups:
            expression = z[rows.tolist()] if is_simple else ca.mtimes(ca.DM(np.array(qp.A[rows])), z)
            lo = lower[at_lower : at_lower + rows.size] if has_lower else None
            hi = upper[at_upper : at_upper + rows.size] if has_upper else None
            at_lower += rows.size if has_lower else 0
            at_upper += rows.size if has_upper else 0
            if lo is not None and hi is not None:
                opti.subject_to(opti.bounded(lo, expression, hi))
            elif lo is not None:
                opti.subject_to(expression >= lo)
            else:
                opti.subject_to(expression <= hi)
        if hook is not None:
            U = z[: qp.n_inputs]
            if qp.state_prediction is None:
                raise ProblemError("a hook needs the state prediction (Phi_x, Psi_x) of the law")
            Phi_x, Psi_x = qp.state_prediction
            X = ca.mtimes(ca.DM(np.array(Phi_x)), x) + ca.mtimes(ca.DM(np.array(Psi_x)), U)
            hook(opti, U, X, x, u_prev)
        try:
            with silenced_stdout():
                opti.solver(plugin, _options(plugin, self.options))
                self._function = opti.to_function("cpsmc_opti", [q, lower, upper, x, u_prev, z], [z])
                # the solver is created at the first call: make it here, banner and all
                try:
                    self._function(
                        np.zeros(n_z),
                        lower0[self._lower_rows],
                        upper0[self._upper_rows],
                        np.zeros(qp.state_dimension),
                        np.zeros(m),
                        np.zeros(n_z),
                    )
                except RuntimeError as exc:
                    if _option_problem(exc) is not None:
                        raise
                    # any other failure on this dummy problem is reported by the real solves
        except RuntimeError as exc:
            raise _set_up_error(plugin, self.options, exc) from None
        self._nonlinear = nonlinear

    def solve(self, step: QPStep) -> RawSolution:
        start = step.closed_form if step.warm_start is None else step.warm_start
        state = np.zeros(self.qp.state_dimension) if step.x is None else step.x
        arguments = (
            step.q,
            step.lower[self._lower_rows],
            step.upper[self._upper_rows],
            state,
            step.u_prev,
            start,
        )
        try:
            if self._chatty or self._nonlinear:
                with silenced_stdout():
                    x = np.array(self._function(*arguments), dtype=float).reshape(-1)
            else:
                x = np.array(self._function(*arguments), dtype=float).reshape(-1)
        except RuntimeError as exc:
            return RawSolution(None, Status.ERROR, str(exc).splitlines()[-1])
        status = Status.SOLVED if np.all(np.isfinite(x)) else Status.ERROR
        return RawSolution(x, status, "derived by cpsmc")


def _require_plugin(ca: Any, plugin: str) -> None:
    if not ca.has_conic(plugin):
        raise BackendNotFound(
            f"CasADi has no conic plugin {plugin!r} in this build (known: "
            f"{', '.join(p for p in PLUGINS if ca.has_conic(p))})"
        )


def _option_problem(exc: RuntimeError) -> str | None:
    """The line of a CasADi error that says an option is unknown or of the wrong type."""
    for line in str(exc).splitlines():
        if any(
            word in line for word in ("Unknown option", "Illegal type", "Not recognised", "not recognized")
        ):
            return line.split(": ", 1)[-1].strip() if ".cpp:" in line else line.strip()
    return None


def _set_up_error(plugin: str, options: dict[str, Any], exc: RuntimeError) -> Exception:
    problem = _option_problem(exc)
    if problem is not None:
        return ProblemError(f"options: CasADi's {plugin} rejected {options}: {problem}")
    return BackendNotFound(f"CasADi cannot set up the conic plugin {plugin!r}: {str(exc).splitlines()[-1]}")
