"""``closed-form`` and ``closed-form-clip``: law (23) without a solver.

``closed-form`` returns the unconstrained sequence (the limits are ignored: the paper's
controller). ``closed-form-clip`` clips it entry by entry to the rate limits around the
previous entry and then to the input limits (:meth:`~cpsmc.qp.InputConstraints.clip_sequence`):
the naive baseline every constrained study needs. Neither solves the QP, so neither is
optimal when a limit is active.
"""

from __future__ import annotations

from ..problem import Status
from .base import Backend, QPStep, RawSolution

__all__ = ["ClosedForm", "ClosedFormClip"]


class ClosedForm(Backend):
    name = "closed-form"

    def solve(self, step: QPStep) -> RawSolution:
        return RawSolution(step.closed_form, Status.SOLVED, "closed form")


class ClosedFormClip(Backend):
    name = "closed-form-clip"

    def solve(self, step: QPStep) -> RawSolution:
        qp = self.qp
        U = step.closed_form[: qp.n_inputs].reshape(qp.M, qp.m)
        clipped = qp.constraints.clip_sequence(U, step.u_prev)
        # bounds on the prediction are not looked at: the naive baseline clips inputs only
        return RawSolution(qp.lift(clipped), Status.SOLVED, "clipped closed form")
