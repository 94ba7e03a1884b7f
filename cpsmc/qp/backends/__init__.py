"""QP backends, one small module per solver family, selected by name.

=====================  ==========================================  =================
name                   what                                        pip extra
=====================  ==========================================  =================
``closed-form``        law (23), limits ignored                    (none)
``closed-form-clip``   law (23) clipped entry by entry             (none)
``osqp``               OSQP directly, set up once, warm-started    ``osqp``
``daqp``               DAQP directly, reused workspace             ``daqp``
``qpsolvers:<name>``   any solver qpsolvers has installed          ``qpsolvers``
``casadi:<plugin>``    ``casadi.conic`` built once                 ``casadi``
``casadi-opti:<p>``    ``casadi.Opti`` compiled with to_function   ``casadi``
=====================  ==========================================  =================

:data:`TOLERANCES` holds, in one table, what each backend is checked against: the
largest primal and KKT residuals (computed by cpsmc) for a "solved" answer to count as
solved, and the agreement with an exact solution that the tests require.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import CPSMCError, ProblemError
from ..problem import SequenceQP
from .base import Backend, QPStep, RawSolution, first_line

__all__ = ["Backend", "QPStep", "RawSolution", "Tolerance", "TOLERANCES", "FAMILIES", "STRICTLY_CONVEX",
           "make_backend", "parse_backend", "tolerance"]

#: family -> (module, class, pip extra, needs an argument after ":")
FAMILIES: dict[str, tuple[str, str, str | None, bool]] = {
    "closed-form": ("closed_form", "ClosedForm", None, False),
    "closed-form-clip": ("closed_form", "ClosedFormClip", None, False),
    "osqp": ("osqp_", "OSQPBackend", "osqp", False),
    "daqp": ("daqp_", "DAQPBackend", "daqp", False),
    "qpsolvers": ("qpsolvers_", "QpsolversBackend", "qpsolvers", True),
    "casadi": ("casadi_", "CasadiConic", "casadi", True),
    "casadi-opti": ("casadi_", "CasadiOpti", "casadi", True),
}


@dataclass(frozen=True)
class Tolerance:
    """Acceptance thresholds of a backend.

    Attributes
    ----------
    primal : float
        Largest constraint violation of a solved answer.
    kkt : float
        Largest relative stationarity residual of a solved answer.
    exact : float
        Largest ``max |U - U_exact|`` the tests accept (against the closed form when no
        limit is active, and against the stored active-set reference otherwise).
    active : float
        Relative distance to a bound within which a constraint counts as active in the
        KKT check (interior-point answers sit slightly inside their bounds).
    """

    primal: float
    kkt: float
    exact: float
    active: float = 1e-7


_ACTIVE_SET = Tolerance(primal=1e-9, kkt=1e-9, exact=1e-8)
_ITERATIVE = Tolerance(primal=1e-7, kkt=1e-6, exact=1e-4, active=1e-5)

#: Per backend (exact name first, then family). ``exact`` is set about 10x above the
#: largest error measured on the paper's problems (stored reference and unconstrained
#: cases; ``docs/constrained.md`` lists the measurements).
TOLERANCES: dict[str, Tolerance] = {
    "closed-form": Tolerance(primal=np.inf, kkt=np.inf, exact=0.0),
    "closed-form-clip": Tolerance(primal=np.inf, kkt=np.inf, exact=0.0),
    "daqp": _ACTIVE_SET,
    "qpsolvers:daqp": _ACTIVE_SET,
    "qpsolvers:quadprog": _ACTIVE_SET,
    "casadi:qpoases": _ACTIVE_SET,
    "casadi:daqp": _ACTIVE_SET,
    "casadi-opti:qpoases": _ACTIVE_SET,
    "casadi-opti:daqp": _ACTIVE_SET,
    "osqp": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-7, active=1e-5),  # polished: measured 1.5e-9
    "qpsolvers:highs": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-7, active=1e-5),
    "casadi:highs": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-7, active=1e-5),
    "casadi-opti:highs": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-7, active=1e-5),
    "qpsolvers:proxqp": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-5, active=1e-5),
    "casadi:proxqp": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-5, active=1e-5),
    "casadi-opti:proxqp": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-5, active=1e-5),
    "qpsolvers:clarabel": Tolerance(primal=1e-7, kkt=1e-6, exact=1e-5, active=1e-5),
    "qpsolvers": _ITERATIVE,
    "casadi": _ITERATIVE,
    "casadi-opti": _ITERATIVE,
}


#: Backends that need a strictly convex QP (soft rows then need ``soft_l2 > 0``).
STRICTLY_CONVEX = frozenset({"daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "casadi:daqp", "casadi-opti:daqp"})


def parse_backend(name: str) -> tuple[str, str]:
    """Split ``"family:argument"`` and check the family; returns ``(family, argument)``."""
    if not isinstance(name, str) or not name:
        raise ProblemError(f"backend must be a name such as 'osqp'; got {name!r}")
    family, _, argument = name.partition(":")
    if family not in FAMILIES:
        raise ProblemError(f"backend = {name!r}: unknown family {family!r}; known: {', '.join(FAMILIES)}")
    needs_argument = FAMILIES[family][3]
    if needs_argument and not argument:
        example = "qpsolvers:daqp" if family == "qpsolvers" else f"{family}:qpoases"
        raise ProblemError(f"backend = {name!r} needs a solver after the colon, e.g. {example!r}")
    if argument and not needs_argument:
        raise ProblemError(f"backend = {name!r}: {family!r} takes no ':{argument}'")
    return family, argument


def tolerance(name: str) -> Tolerance:
    """The :class:`Tolerance` of a backend name."""
    family, _ = parse_backend(name)
    return TOLERANCES.get(name, TOLERANCES[family])


def make_backend(name: str, qp: SequenceQP, options: dict[str, Any] | None = None, *,
                 hook: Callable[..., None] | None = None) -> Backend:
    """Set up the backend called ``name`` for ``qp`` (``hook``: see
    :class:`~cpsmc.constrained.SolverConfig`; ``casadi-opti`` only).

    Raises
    ------
    ProblemError
        For an unknown name.
    BackendNotFound
        If the solver package is not installed, naming the pip extra.
    """
    family, argument = parse_backend(name)
    module_name, class_name, _, needs_argument = FAMILIES[family]
    module = importlib.import_module(f"{__name__}.{module_name}")
    cls = getattr(module, class_name)
    if not needs_argument:
        argument_keywords: dict[str, str] = {}
    else:
        argument_keywords = {"solver" if family == "qpsolvers" else "plugin": argument}
    extra: dict[str, Any] = {"hook": hook} if family == "casadi-opti" else {}
    try:
        return cls(qp, options, **argument_keywords, **extra)
    except CPSMCError:
        raise
    except Exception as exc:  # a solver's own error at set-up, reported before any solve
        raise ProblemError(f"backend {name!r} failed to set up with options {options or {}}: "
                           f"{type(exc).__name__}: {first_line(exc)}") from exc
