"""The closed-form PSMC law (23) and the controllers compared in the paper (Sec. IV).

``U(k) = -(Psi' Q Psi + R)^-1 Psi' Q [Phi x(k) + H_p E(k) - S_r(k+1)]``

The law itself is :class:`~cpsmc.model.law.PSMCLaw`; this module pairs it with the limits,
the solver and the compensation strategy.

A :class:`Controller` pairs the law with a compensation strategy:

============  ===================  =================================================
paper name    reaching law         compensation
============  ===================  =================================================
PSMC          chattering-free      ``"psmc"``: entry ``d(k)`` of the newest sequence
#1            chattering-free      ``"hold"``: entry 0 only, held by the ZOH, (63)
#2            classic (11)         ``"psmc"``
============  ===================  =================================================
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import ProblemError
from ..model.law import PSMCLaw
from ..model.reaching import ReachingLaw, ReachingLawName, make_reaching_law
from ..model.reference import Reference
from ..qp.constrained import ConstrainedLaw, SolverConfig
from ..qp.problem import InputConstraints
from .compensator import COMPENSATIONS, Compensation

__all__ = ["Controller", "paper_controllers", "Compensation", "COMPENSATIONS", "PAPER_CONTROLLERS"]


#: The paper's three controllers: name -> (reaching law, compensation).
PAPER_CONTROLLERS: dict[str, tuple[ReachingLawName, Compensation]] = {
    "PSMC": ("chattering-free", "psmc"),
    "#1": ("chattering-free", "hold"),
    "#2": ("classic", "psmc"),
}


@dataclass(frozen=True, eq=False)
class Controller:
    """A PSMC law with a compensation strategy, as compared in the paper's Sec. IV.

    Parameters
    ----------
    law : PSMCLaw
        The closed-form law.
    compensation : {"psmc", "hold"}
        ``"psmc"``: the compensator (24)-(27) applies entry ``d(k)`` of the newest
        sequence; ``"hold"``: only entry 0 is used and held while nothing newer arrives
        (the "#1" controller, (63)).
    name : str, optional
        Label in results and figures.
    constraints : InputConstraints, optional
        Input and rate limits the controller plans with (and, in :func:`~cpsmc.sim.simulate.simulate`,
        the actuator's physical limits unless another ``actuator`` is given).
    solver : SolverConfig, optional
        How the constrained problem is solved; the closed form (limits ignored when
        planning) by default.
    reference : Reference, optional
        A setpoint or schedule of the tracked outputs
        (:class:`~cpsmc.model.reference.Reference`, on this law's model): a sequence
        computed from the state stamped ``k`` regulates about the steady state of the
        reference in force at ``k T``. Regulation to the origin when omitted.
    """

    law: PSMCLaw
    compensation: Compensation = "psmc"
    name: str = "PSMC"
    constraints: InputConstraints | None = None
    solver: SolverConfig | None = None
    reference: Reference | None = None

    def __post_init__(self) -> None:
        if self.compensation not in COMPENSATIONS:
            raise ProblemError(f"compensation = {self.compensation!r} but must be one of {COMPENSATIONS}")
        if self.solver is not None and self.constraints is None:
            raise ProblemError("solver is set but constraints is None; give the limits to solve against")
        if self.reference is not None:
            model = self.law.prediction.plant
            if not isinstance(self.reference, Reference):
                raise ProblemError(
                    f"reference is a {type(self.reference).__name__} but must be a Reference",
                    parameter="reference",
                )
            plant = self.reference.plant
            if plant is not model and not (
                np.array_equal(plant.A, model.A) and np.array_equal(plant.B, model.B) and plant.T == model.T
            ):
                raise ProblemError(
                    "the reference's plant is not the law's model; build it with "
                    "Reference(law.prediction.plant, ...)",
                    parameter="reference",
                )

    def equilibria(self, steps: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(x_s, u_s)`` of every stamp ``0 .. steps - 1`` (``(steps, n)``, ``(steps, m)``),
        or None without a reference (regulation to the origin)."""
        if self.reference is None:
            return None
        _, x_s, u_s = self.reference.per_step(steps)
        return x_s, u_s

    def planner(self) -> ConstrainedLaw | None:
        """A fresh :class:`~cpsmc.qp.constrained.ConstrainedLaw` for one run, or None for
        the plain closed form (no constraints)."""
        if self.constraints is None:
            return None
        return ConstrainedLaw(self.law, self.constraints, self.solver)

    @property
    def M(self) -> int:
        """Control horizon."""
        return self.law.prediction.M

    def with_law(self, reaching: ReachingLawName) -> Controller:
        """The same controller with another built-in reaching law (same q, eps, T).

        Parameters
        ----------
        reaching : {"chattering-free", "classic"}
            The law's name.

        Returns
        -------
        Controller
            A copy with that law.
        """
        old = self.law.reaching
        law = replace(self.law, reaching=make_reaching_law(reaching, old.q, old.eps, old.T))
        return replace(self, law=law)


def paper_controllers(
    law: PSMCLaw, constraints: InputConstraints | None = None, solver: SolverConfig | None = None
) -> dict[str, Controller]:
    """The three controllers of the paper's Sec. IV built on one law's parameters.

    Parameters
    ----------
    law : PSMCLaw
        Model, horizons, weights and ``q, eps`` shared by the three.
    constraints, solver : optional
        Limits and solver configuration given to all three (see :class:`Controller`).

    Returns
    -------
    dict
        ``{"PSMC": .., "#1": .., "#2": ..}``; see the table in this module's docstring.
    """
    reaching: ReachingLaw = law.reaching
    out = {}
    for name, (law_name, compensation) in PAPER_CONTROLLERS.items():
        new_reaching = make_reaching_law(law_name, reaching.q, reaching.eps, reaching.T)
        out[name] = Controller(
            replace(law, reaching=new_reaching), compensation, name, constraints=constraints, solver=solver
        )
    return out
