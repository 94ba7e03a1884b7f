"""``daqp``: the DAQP dual active-set solver with a reused workspace.

The input limits are DAQP's simple bounds and the rate limits its general
constraints; the workspace (``daqp.Model``) is set up once per controller and only the
linear term and the bounds are updated each step. DAQP warm-starts from the working set
of its previous solve.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..problem import SequenceQP, Status
from .base import Backend, QPStep, RawSolution, check_options, require
from .registry import mapped_status

__all__ = ["DAQPBackend"]


class DAQPBackend(Backend):
    name = "daqp"

    def __init__(self, qp: SequenceQP, options: dict[str, Any] | None = None) -> None:
        super().__init__(qp, options)
        daqp = require("daqp", "daqp")
        n = qp.n_variables
        self._model = daqp.Model()
        # DAQP ignores settings it does not know: check them against its own list
        check_options(self.options, dict(self._model.settings), "DAQP")
        lower, upper = qp.bounds(np.zeros(qp.m))
        # DAQP works on views of the buffers it is given: keep every one alive here
        self._buffers: tuple[np.ndarray, ...] = (
            np.array(qp.P),
            np.zeros(n),
            np.array(qp.A[n:]),
            upper,
            lower,
            np.zeros(qp.A.shape[0], dtype=np.int32),
        )
        self._model.setup(*self._buffers)
        if self.options:
            self._model.settings = dict(self.options)

    def solve(self, step: QPStep) -> RawSolution:
        # the step's arrays are fresh and never written to again: no copies needed
        self._model.update(f=step.q, bupper=step.upper, blower=step.lower)
        x, _, flag, info = self._model.solve()
        status = mapped_status("daqp", int(flag))
        solution = np.array(x) if status is not Status.INFEASIBLE else None
        return RawSolution(solution, status, int(flag), int(info["iterations"]))
