"""What ``cpsmc check`` prints: a scenario's design, validated, without running the loop."""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Any

import numpy as np

from ..control.controller import Controller
from ..errors import CPSMCWarning, ProblemError
from ..io.scenario import Scenario
from ..qp.constraints import StateBox
from .invariance import invariance_residuals
from .loop import analyze, loop_system
from .mjls import MarkovJumpSystem

__all__ = [
    "design_summary",
    "design_findings",
    "without_limits",
    "scenario_system",
    "FINDINGS",
    "LAW",
    "LAW_WITHOUT_LIMITS",
]

#: The findings of :func:`design_findings`: what makes a well-formed scenario's design unsound.
FINDINGS = {
    "sliding-motion-unstable": "a sliding pole on or outside the unit circle: the sliding motion diverges",
    "mean-square-unstable": "a mean-square spectral radius >= 1 in the boundary layer or the reaching phase",
    "horizon-shorter-than-control": "N < M: inputs past the prediction horizon act on no predicted output",
    "limits-cannot-hold-steady-state": "the steady state's input (or state) lies outside the limits",
}

#: What an analysis is of (``of`` in ``cpsmc check --json``, ``analysed`` in analysis.json).
LAW = "the law"
LAW_WITHOUT_LIMITS = "the law without its limits"


def without_limits(controller: Controller) -> tuple[Controller, str]:
    """The controller the mean-square analysis takes, and what it is of: the law itself
    (:data:`LAW`), or for a controller with limits or a QP the law without them
    (:data:`LAW_WITHOUT_LIMITS`: under a QP the loop is not a linear jump system).

    Parameters
    ----------
    controller : Controller
        The scenario's controller.
    """
    if controller.constraints is None:
        return controller, LAW
    return replace(controller, constraints=None, solver=None), LAW_WITHOUT_LIMITS


def scenario_system(scenario: Scenario, phase: str = "layer") -> MarkovJumpSystem:
    """The scenario's loop, without its limits (:func:`without_limits`), as the jump system
    of the mean-square analysis (:func:`~cpsmc.analysis.loop.loop_system`).

    Parameters
    ----------
    scenario : Scenario
        With a ``[channel]``.
    phase : {"layer", "reaching"}
        Inside the boundary layer, or in the reaching phase.
    """
    if scenario.network is None:
        raise ProblemError("the scenario has no [channel]: its loop has no jump system", parameter="scenario")
    controller, _ = without_limits(scenario.controller())
    return loop_system(controller, scenario.network, scenario.true_plant, phase)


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
    unconstrained, analysed = without_limits(controller)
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
                "of": analysed,
                "spectral_radius": result.spectral_radius,
                "reachable_spectral_radius": result.reachable_spectral_radius,
                "reaching_phase_spectral_radius": result.reaching_phase["spectral_radius"],
                "decides": result.reaching_phase["decides"],
                "modes": result.modes,
            }
        except Exception as exc:  # a design the analysis does not cover: say why, keep the rest
            out["mean_square"] = {"not_analyzed": str(exc)}
    out["findings"] = design_findings(scenario, out)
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


def design_findings(scenario: Scenario, design: dict[str, Any]) -> list[dict[str, str]]:
    """What makes the design of a well-formed scenario unsound, each as ``{"code",
    "message"}`` (codes: :data:`FINDINGS`); empty when none is found.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    design : dict
        Its :func:`design_summary` so far (poles, horizons, mean square).
    """
    found = []
    radius = design["sliding_pole_radius"]
    if radius >= 1.0:
        found.append(
            {
                "code": "sliding-motion-unstable",
                "message": f"the largest sliding pole has |z| = {radius:.6g} >= 1: on the surface s = 0 "
                "the state diverges; choose [surface] poles inside the unit circle",
            }
        )
    ms = design.get("mean_square", {})
    for phase, key in (
        ("boundary layer", "spectral_radius"),
        ("reaching phase", "reaching_phase_spectral_radius"),
    ):
        if key in ms and not ms[key] < 1.0:
            found.append(
                {
                    "code": "mean-square-unstable",
                    "message": f"the mean-square spectral radius in the {phase} is {ms[key]:.6g} >= 1 under "
                    "the channel: E|x(k)|^2 grows; `cpsmc design` searches the poles, q and eps for a "
                    "stable design",
                }
            )
    N, M = design["horizons"]["N"], design["horizons"]["M"]
    if N < M:
        found.append(
            {
                "code": "horizon-shorter-than-control",
                "message": f"N = {N} < M = {M}: the entries of the sequence past step N act on no predicted "
                "output, so only R chooses them; give N >= M",
            }
        )
    limits = scenario.constraints
    if limits is not None:
        n, m = scenario.plant.n_states, scenario.plant.n_inputs
        ref = scenario.reference
        rows = (
            [(float(t), xs, us) for t, xs, us in zip(ref.times, ref.x_s, ref.u_s, strict=True)]
            if ref is not None
            else [(0.0, np.zeros(n), np.zeros(m))]
        )
        tol = 1e-9
        for t, xs, us in rows:
            bad = [i for i in range(m) if not limits.u_min[i] - tol <= us[i] <= limits.u_max[i] + tol]
            for box in getattr(limits, "bounds", ()):
                if isinstance(box, StateBox):  # x_s must lie in it
                    lo, hi = box.limits(n)
                    bad_x = [i for i in range(n) if not lo[i] - tol <= xs[i] <= hi[i] + tol]
                    if bad_x:
                        found.append(
                            {
                                "code": "limits-cannot-hold-steady-state",
                                "message": f"the steady state from t = {t:g} s has x_s = "
                                f"{[round(float(v), 6) for v in xs]} outside the state bounds at "
                                f"x{bad_x[0] + 1}: the loop cannot settle there",
                            }
                        )
            if bad:
                found.append(
                    {
                        "code": "limits-cannot-hold-steady-state",
                        "message": f"the steady state from t = {t:g} s needs u_s = "
                        f"{[round(float(v), 6) for v in us]}, outside [u_min, u_max] at u{bad[0] + 1}: the "
                        "actuator cannot hold it; widen the limits or change the reference",
                    }
                )
    return found
