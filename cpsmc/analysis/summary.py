"""What ``cpsmc check`` prints: a scenario's design, validated, without running the loop."""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import CPSMCWarning, ProblemError
from ..io.scenario import Scenario
from .invariance import invariance_residuals
from .loop import analyze

__all__ = ["design_summary"]


def design_summary(scenario: Scenario) -> dict[str, Any]:
    """The design of ``scenario`` as plain data: sliding poles, reaching law, gains, the
    invariance residuals for its ``N`` and ``M``, the mean-square radii under its channel
    (of the unconstrained law, in and outside the boundary layer) and the QP's size.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario.

    Returns
    -------
    dict
        JSON-able; see docs/cli.md (``cpsmc check``).
    """
    controller = scenario.controller()
    law = controller.law
    model = law.prediction
    poles = scenario.surface.sliding_poles()
    reaching = law.reaching
    out: dict[str, Any] = {
        "source": scenario.source,
        "plant": {"n": scenario.plant.n_states, "m": scenario.plant.n_inputs, "T": scenario.plant.T},
        "sliding_poles": [[float(p.real), float(p.imag)] for p in poles],
        "sliding_pole_radius": float(np.max(np.abs(poles))) if poles.size else 0.0,
        "reaching": {
            "law": scenario.law,
            "q": scenario.q,
            "eps": scenario.eps,
            "1 - qT": 1.0 - scenario.q * scenario.plant.T,
            "band": float(reaching.eta)
            if scenario.law == "chattering-free"
            else float(reaching.classic_band),
        },
        "horizons": {"N": model.N, "M": model.M},
        "gains": {
            "K_norm": float(np.linalg.norm(law.gain, 2)),
            "K_Phi_norm": float(np.linalg.norm(law.gain @ model.Phi, 2)),
            "G0_norm": float(np.linalg.norm((law.gain @ model.Phi)[: model.m], 2)),
        },
    }
    if scenario.reference is not None:
        ref = scenario.reference
        out["reference"] = {
            "tracked_outputs": ref.n_outputs,
            "rows": [
                {"t": float(t), "r": r.tolist(), "x_s": xs.tolist(), "u_s": us.tolist()}
                for t, r, xs, us in zip(ref.times, ref.values, ref.x_s, ref.u_s, strict=True)
            ],
        }
    unconstrained = (
        replace(controller, constraints=None, solver=None) if controller.constraints else controller
    )
    if scenario.network is not None:
        bound = scenario.network.bound
        delays = list(range(min(bound, 10_000) + 1))
        out["channel"] = {"largest_lumped_delay": bound, "compose": scenario.network.compose}
        try:
            residuals = invariance_residuals(unconstrained, delays, scenario.true_plant)
        except ProblemError as exc:  # too long or too big to compute exactly: say so, keep the rest
            out["invariance_not_computed"] = str(exc)
        else:
            out["invariance_residuals"] = {str(a): r for a, r in residuals.items()}
            out["invariance_exact"] = all(r == 0.0 for r in residuals.values())
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CPSMCWarning)
                result = analyze(
                    unconstrained,
                    scenario.network,
                    scenario.x0,
                    1,
                    plant=scenario.true_plant,
                    disturbance=scenario.disturbance
                    if not law.uses_error_feedback
                    and scenario.disturbance is not None
                    and scenario.disturbance.kind != "constant"
                    else None,
                )
            out["mean_square"] = {
                "of": "the law without its limits" if controller.constraints is not None else "the law",
                "spectral_radius": result.spectral_radius,
                "reachable_spectral_radius": result.reachable_spectral_radius,
                "reaching_phase_spectral_radius": result.reaching_phase["spectral_radius"],
                "decides": result.reaching_phase["decides"],
                "modes": result.modes,
            }
        except Exception as exc:  # a design the analysis does not cover: say why, keep the rest
            out["mean_square"] = {"not_analyzed": str(exc)}
    if controller.constraints is not None:
        planner = controller.planner()
        qp = planner.qp if planner is not None else None
        out["qp"] = {
            "backend": controller.solver.backend if controller.solver is not None else "closed-form",
            "variables": int(qp.n_variables) if qp is not None else None,
            "rows": int(qp.A.shape[0]) if qp is not None else None,
            "soft_slacks": int(qp.n_soft) if qp is not None else None,
        }
    return out
