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

The registry (:mod:`~cpsmc.qp.backends.registry`) holds one record per family: how to
build it, its pip extra, whether it takes a solver name, needs a strictly convex QP,
takes hooks or warm starts, its status map, and the tolerances its answers are held to
(the largest primal and KKT residuals, computed by cpsmc, for a "solved" answer to
count as solved, and the agreement with an exact solution that the tests require).
:func:`register_backend` adds a backend of your own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ...errors import CPSMCError, ProblemError
from ..problem import SequenceQP
from .base import Backend, QPStep, RawSolution, first_line
from .registry import (
    BackendRecord,
    BackendTraits,
    SolverTraits,
    Tolerance,
    backend_record,
    backend_traits,
    mapped_status,
    parse_backend,
    register_backend,
    registered_backends,
    tolerance,
    unregister_backend,
)

__all__ = [
    "Backend",
    "BackendRecord",
    "BackendTraits",
    "QPStep",
    "RawSolution",
    "SolverTraits",
    "Tolerance",
    "backend_record",
    "backend_traits",
    "make_backend",
    "parse_backend",
    "mapped_status",
    "register_backend",
    "registered_backends",
    "tolerance",
    "unregister_backend",
]


def make_backend(
    name: str,
    qp: SequenceQP,
    options: dict[str, Any] | None = None,
    *,
    hook: Callable[..., None] | None = None,
) -> Backend:
    """Set up the backend called ``name`` for ``qp``.

    Parameters
    ----------
    name : str
        A registered backend name (``"osqp"``, ``"qpsolvers:daqp"``, ..).
    qp : SequenceQP
        The fixed problem data.
    options : dict, optional
        Solver options, passed through.
    hook : callable, optional
        See :class:`~cpsmc.qp.SolverConfig`; only for a family that takes hooks.

    Returns
    -------
    Backend
        The backend, set up once for ``qp``.

    Raises
    ------
    ProblemError
        For an unknown name, a hook the family does not take, or a solver's own error at
        set-up.
    BackendNotFound
        If the solver package is not installed, naming the pip extra.
    """
    traits = backend_traits(name)
    record = traits.record
    if hook is not None and not record.hooks:
        raise ProblemError(
            f"backend {name!r} takes no hook; hooks go with: "
            f"{', '.join(r.family for r in registered_backends() if r.hooks)}"
        )
    keywords: dict[str, Any] = {record.argument: traits.solver} if record.takes_solver else {}
    if record.hooks:
        keywords["hook"] = hook
    factory = record.load()
    try:
        backend = factory(qp, options, **keywords)
    except CPSMCError:
        raise
    except Exception as exc:  # a solver's own error at set-up, reported before any solve
        raise ProblemError(
            f"backend {name!r} failed to set up with options {options or {}}: "
            f"{type(exc).__name__}: {first_line(exc)}"
        ) from exc
    if not isinstance(backend, Backend):
        raise ProblemError(
            f"backend {name!r}: its factory returned a {type(backend).__name__}, not a Backend"
        )
    return backend
