"""``osqp``: OSQP used directly, set up once per controller and updated every step.

Only ``q``, ``l`` and ``u`` change between steps (the Hessian and ``A`` are fixed), so
the factorization is reused; each solve is warm-started from the previous solution
shifted by one step.

The defaults are tight: at OSQP's own ``eps_abs = eps_rel = 1e-3`` the first input of
the paper's constrained problem (Hessian condition number ~1.5e5) is off by several
units. Any OSQP setting passed in ``options`` overrides them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse

from ...errors import ProblemError
from ..problem import SequenceQP, Status
from .base import Backend, QPStep, RawSolution, check_options, first_line, require, silenced_stdout
from .registry import mapped_status

__all__ = ["OSQPBackend", "DEFAULT_SETTINGS", "osqp_settings"]

DEFAULT_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "eps_prim_inf": 1e-9,
    "eps_dual_inf": 1e-9,
    "polishing": True,
    "polish_refine_iter": 10,
    "max_iter": 50_000,
    "verbose": False,
}


def osqp_settings(osqp: Any) -> dict[str, Any]:
    """OSQP's own settings with their default values (from its C defaults).

    Parameters
    ----------
    osqp : module
        The imported ``osqp`` package.
    """
    settings = osqp.ext_builtin.OSQPSettings()
    osqp.ext_builtin.osqp_set_default_settings(settings)
    return {name: getattr(settings, name) for name in dir(settings) if not name.startswith("_")}


class OSQPBackend(Backend):
    name = "osqp"

    def __init__(self, qp: SequenceQP, options: dict[str, Any] | None = None) -> None:
        super().__init__(qp, options)
        osqp = require("osqp", "osqp")
        try:
            known = osqp_settings(osqp)
        except AttributeError:  # another build of osqp: its setup checks the names
            known = None
        if known is not None:
            check_options(self.options, known, "OSQP")
        self._solver = osqp.OSQP()
        n = qp.n_variables
        lower, upper = qp.bounds(np.zeros(qp.m))
        try:
            self._solver.setup(
                scipy.sparse.csc_matrix(np.triu(qp.P)),
                np.zeros(n),
                scipy.sparse.csc_matrix(qp.A),
                lower,
                upper,
                **{**DEFAULT_SETTINGS, **self.options},
            )
        except (ValueError, TypeError) as exc:
            raise ProblemError(
                f"options: OSQP rejected the settings {self.options}: {first_line(exc)}"
            ) from None

    def solve(self, step: QPStep) -> RawSolution:
        self._solver.update(q=step.q, l=step.lower, u=step.upper)
        if step.warm_start is not None:
            self._solver.warm_start(x=step.warm_start)
        with silenced_stdout():  # OSQP prints polishing notes even when not verbose
            result = self._solver.solve(raise_error=False)
        code = int(result.info.status_val)
        status = mapped_status("osqp", code)
        x = result.x if status in (Status.SOLVED, Status.INACCURATE, Status.MAX_ITER) else None
        return RawSolution(
            None if x is None else np.array(x), status, result.info.status, int(result.info.iter)
        )
