"""``cpsmc design``: choose the sliding poles, the horizon ``N`` and ``q`` that minimise the
exact expected cost of the loop under a mean-square certificate with a margin.

The expected cost ``E sum_k x' Q_x x + u' R_u u`` from the scenario's ``x0`` is exact
(:func:`~cpsmc.analysis.loop.analyze`), so a design is a search over a few parameters:

- the sliding poles, ``n - m`` real poles at ``r, 0.9 r, 0.8 r, ..`` (``r`` the pole
  radius), first on a grid, then refined by a bounded scalar search around the best;
- ``N`` from ``M`` to ``M + 6``; ``M`` stays the channels' largest lumped delay plus one,
  so that the compensator has an entry for every delay;
- ``q``: for each candidate, the one among the scenario's times 1/4 .. 8 (with ``qT < 1``)
  whose reaching phase has the smallest radius (the layer's cost does not depend on ``q``).

A candidate is admissible when the full operator's spectral radius and the reaching
phase's are at most ``1 - margin``; the chosen one is certified
(:func:`~cpsmc.analysis.certificate.certify` at ``gamma = 1 - margin``).

Where the scenario declares a mismatch (a simulated plant other than the model), the
search runs without error feedback, and at the chosen point the error-feedback gain
``H_p = h I`` with ``h`` in 0, 0.5, 1 of least cost among the admissible ones is kept:
with the "timestamp" composition the loop with ``E(k)`` is analysed exactly
(:mod:`cpsmc.analysis.feedback`); with "sum" it is not, and ``H_p = 0`` stays.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._progress import progress
from .._records import Record
from .._validation import check_memory, positive_int
from ..errors import CPSMCWarning, ProblemError
from ..io.scenario import Scenario
from ..model.sliding import design_surface
from .certificate import certify
from .loop import analyze, loop_system

__all__ = ["Design", "design", "tradeoffs"]


@dataclass(frozen=True, eq=False)
class Design(Record):
    """The chosen design and the search that found it.

    Parameters
    ----------
    scenario : Scenario
        The designed scenario (``cpsmc simulate`` runs its ``design.toml``).
    pole_radius : float
        ``r``: the sliding poles are ``r, 0.9 r, ..``.
    N, M : int
        The horizons.
    q : float
        The reaching law's rate.
    cost : float
        The exact expected cost over the scenario's steps.
    spectral_radius, reaching_radius : float
        Of the layer's loop and of the reaching phase.
    certificate_margin : float
        ``1 - gamma`` of the certificate of the chosen design (``verified`` below).
    verified : bool
        The certificate passed its check.
    candidates : list of dict
        Every candidate evaluated: ``pole_radius``, ``N``, ``cost``, ``admissible``.
    H : float
        The error-feedback gain ``H_p = H I`` of the design.
    """

    scenario: Scenario
    pole_radius: float
    N: int
    M: int
    q: float
    cost: float
    spectral_radius: float
    reaching_radius: float
    certificate_margin: float
    verified: bool
    candidates: list[dict[str, Any]] = field(default_factory=list)
    H: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """What ``design.json`` records."""
        return {
            "pole_radius": self.pole_radius,
            "sliding_poles": _poles(
                self.pole_radius, self.scenario.plant.n_states - self.scenario.plant.n_inputs
            ),
            "N": self.N,
            "M": self.M,
            "q": self.q,
            "H": self.H,
            "expected_cost": self.cost,
            "spectral_radius": self.spectral_radius,
            "reaching_phase_spectral_radius": self.reaching_radius,
            "certificate": {"margin": self.certificate_margin, "verified": self.verified},
            "candidates": self.candidates,
        }


def _poles(radius: float, count: int) -> list[float]:
    return [radius * (1.0 - 0.1 * i) for i in range(count)]


def _system(scenario: Scenario, phase: str = "layer") -> Any:
    """The scenario's loop as a jump system (:func:`~cpsmc.analysis.loop.loop_system`)."""
    assert scenario.network is not None
    return loop_system(scenario.controller(), scenario.network, scenario.true_plant, phase)


def _candidate(base: Scenario, radius: float, N: int, steps: int) -> dict[str, Any]:
    """The candidate at ``(radius, N)``: its scenario, cost and radii (cost inf when it cannot
    be built or analyzed), with the ``q`` among the scenario's times 1/4 .. 8 (below ``1/T``)
    whose reaching phase has the smallest radius: the layer's cost does not depend on ``q``,
    so only that radius is computed for each, and the cost once."""

    def failed(q: float, why: object) -> dict[str, Any]:
        return {
            "pole_radius": radius,
            "N": N,
            "q": q,
            "cost": math.inf,
            "rho": math.inf,
            "reaching": math.inf,
            "why": str(why),
        }

    count = base.plant.n_states - base.plant.n_inputs
    try:
        surface = design_surface(base.plant, _poles(radius, count)) if count else base.surface
    except (ProblemError, np.linalg.LinAlgError) as exc:  # e.g. C B singular at this radius
        return failed(base.q, exc)
    trials = []
    for factor in (0.25, 0.5, 1.0, 2.0, 4.0, 8.0):
        q = base.q * factor
        if not 0.0 < q * base.plant.T < 1.0:
            continue
        try:
            trial = base.with_overrides(surface=surface, N=N, q=q)
            assert trial.network is not None
            trials.append((_system(trial, "reaching").spectral_radius(), q, trial))
        except (ProblemError, np.linalg.LinAlgError):
            continue
    if not trials:
        return failed(base.q, "no q gives a valid reaching law")
    _, q, scenario = min(trials, key=lambda t: t[0])
    assert scenario.network is not None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CPSMCWarning)
            result = analyze(
                scenario.controller(),
                scenario.network,
                scenario.x0,
                steps,
                plant=scenario.true_plant,
                weights=scenario.analysis_weights,
            )
    except (ProblemError, np.linalg.LinAlgError) as exc:
        return failed(q, exc)
    return {
        "pole_radius": radius,
        "N": N,
        "q": q,
        "cost": float(result.expected_cost["horizon"]),
        "rho": float(result.spectral_radius),
        "reaching": float(result.reaching_phase["spectral_radius"]),
        "scenario": scenario,
    }


def design(scenario: Scenario, margin: float = 0.1, steps: int | None = None) -> Design:
    """Choose the pole radius, ``N`` and ``q`` of ``scenario`` (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        The starting scenario: plant, channel, ``M``, weights (``[analysis]``), ``x0``.
    margin : float
        Required distance of both spectral radii from 1, in ``(0, 1)``.
    steps : int, optional
        Horizon of the expected cost (the scenario's steps by default).

    Raises
    ------
    ProblemError
        Without a channel, or when no candidate meets the margin.
    """
    if not (isinstance(margin, (int, float)) and 0.0 < margin < 1.0):
        raise ProblemError(f"margin = {margin!r} but must lie in (0, 1)", parameter="margin")
    if scenario.network is None:
        raise ProblemError(f"{scenario.source}: a design needs a [channel] table")
    steps = positive_int(scenario.steps if steps is None else steps, "steps")
    n = scenario.plant.n_states
    check_memory(  # what every candidate's analysis holds: refused once, before the search
        8.0 * 3 * (steps + 1) * n * n, f"the expected cost over steps = {steps}", "use fewer steps", "steps"
    )
    limit = 1.0 - margin
    M = scenario.network.bound + 1
    base = scenario.with_overrides(M=M)
    mismatched = base.true_plant is not None
    if mismatched:
        base = base.with_overrides(H=0.0)  # the search without error feedback; H is chosen last
    candidates: list[dict[str, Any]] = []
    radii = [0.1, 0.3, 0.5, 0.7, 0.85, 0.95]
    horizons = list(range(M, M + 7))
    grid = [(N, radius) for N in horizons for radius in radii]
    for N, radius in progress(grid, what="design: the grid of N and pole radii"):
        candidates.append(_candidate(base, radius, N, steps))

    def admissible(c: dict[str, Any]) -> bool:
        return math.isfinite(c["cost"]) and c["rho"] <= limit and c["reaching"] <= limit

    feasible = [c for c in candidates if admissible(c)]
    if not feasible:
        reasons = sorted({c["why"] for c in candidates if "why" in c})
        if len(reasons) == 1 and all("why" in c for c in candidates):  # one cause refused them all: it
            raise ProblemError(f"no candidate could be analysed: {reasons[0]}")
        raise ProblemError(
            f"no candidate has both spectral radii <= {limit:g} (margin {margin:g}); lower the margin, "
            "or change the channel or M"
            + (
                f" ({len(reasons)} other causes refused some candidates, e.g. {reasons[0]})"
                if reasons
                else ""
            )
        )
    best = min(feasible, key=lambda c: c["cost"])
    # refine the radius around the best grid point, at its N (golden-section search)
    index = radii.index(best["pole_radius"])
    low = radii[index - 1] if index > 0 else best["pole_radius"] / 2
    high = radii[index + 1] if index + 1 < len(radii) else (1.0 + best["pole_radius"]) / 2
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = low, high
    for _ in progress(range(12), what="design: refining the pole radius"):
        left, right = b - ratio * (b - a), a + ratio * (b - a)
        cl, cr = (
            _candidate(base, left, best["N"], steps),
            _candidate(base, right, best["N"], steps),
        )
        candidates += [cl, cr]
        value_l = cl["cost"] if admissible(cl) else math.inf
        value_r = cr["cost"] if admissible(cr) else math.inf
        if value_l <= value_r:
            b = right
        else:
            a = left
        for c in (cl, cr):
            if admissible(c) and c["cost"] < best["cost"]:
                best = c
    chosen: Scenario = best["scenario"]
    assert chosen.network is not None
    gain = 0.0
    if mismatched and chosen.network.compose == "timestamp":
        for h in (0.5, 1.0):  # error feedback at the chosen point: E(k) under the mismatch
            trial = chosen.with_overrides(H=h)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", CPSMCWarning)
                    result = analyze(
                        trial.controller(),
                        trial.network,  # type: ignore[arg-type]
                        trial.x0,
                        steps,
                        plant=trial.true_plant,
                        weights=trial.analysis_weights,
                    )
            except ProblemError as exc:
                candidates.append(
                    {
                        "pole_radius": best["pole_radius"],
                        "N": best["N"],
                        "H": h,
                        "cost": math.inf,
                        "why": str(exc),
                    }
                )
                continue
            entry = {
                "pole_radius": best["pole_radius"],
                "N": best["N"],
                "q": best["q"],
                "H": h,
                "cost": float(result.expected_cost["horizon"]),
                "rho": float(result.spectral_radius),
                "reaching": float(result.reaching_phase["spectral_radius"]),
                "scenario": trial,
            }
            candidates.append(entry)
            if admissible(entry) and entry["cost"] < best["cost"]:
                best, gain = entry, h
        chosen = best["scenario"]
    proof = certify(_system(chosen), gamma=limit)
    table = [
        {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in c.items()
            if k != "scenario"
        }
        | {"admissible": admissible(c)}
        for c in candidates
    ]
    return Design(
        scenario=chosen,
        pole_radius=float(best["pole_radius"]),
        N=int(best["N"]),
        M=M,
        q=float(best["q"]),
        cost=float(best["cost"]),
        spectral_radius=float(best["rho"]),
        reaching_radius=float(best["reaching"]),
        certificate_margin=proof.margin,
        verified=proof.verified,
        candidates=table,
        H=gain,
    )


def tradeoffs(chosen: Design, path: Any, steps: int | None = None) -> tuple[Any, list[dict[str, Any]]]:
    """The figure of the trade-offs around a design: the expected cost against the pole
    radius (at the chosen ``N``), against ``N`` (at the chosen radius), and against the
    dropout rate (both links' dropout entries scaled by 0.5 .. 2, at the chosen design).

    Parameters
    ----------
    chosen : Design
        A design (:func:`design`).
    path : pathlib.Path
        The figure file.
    steps : int, optional
        Horizon of the expected cost (the scenario's steps by default).

    Returns
    -------
    (pathlib.Path, list of dict)
        The figure, and the dropout rows (``scale``, ``cost``, ``spectral_radius``).
    """
    from ..network.channel import DelayChain, Network
    from ..network.constructors import scale_dropouts
    from .figures import plot_cost_curves

    scenario = chosen.scenario
    network = scenario.network
    assert network is not None
    steps = scenario.steps if steps is None else int(steps)
    rows = []
    for scale in progress((0.5, 1.0, 1.5, 2.0), what="design: sensitivity to the dropouts"):
        links = [
            DelayChain(
                c.tau_max, c.rho_max, np.array(scale_dropouts(c.P.tolist(), c.tau_max, scale)), name=c.name
            )
            for c in (network.ca, network.sc)
        ]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CPSMCWarning)
            result = analyze(
                scenario.controller(),
                Network(links[0], links[1], network.compose),
                scenario.x0,
                steps,
                plant=scenario.true_plant,
                weights=scenario.analysis_weights,
            )
        rows.append(
            {
                "scale": scale,
                "cost": float(result.expected_cost["horizon"]),
                "spectral_radius": result.spectral_radius,
            }
        )
    admissible = [c for c in chosen.candidates if c["admissible"]]
    at_N = sorted((c["pole_radius"], c["cost"]) for c in admissible if c["N"] == chosen.N)
    grid = sorted({c["pole_radius"] for c in admissible if c["N"] != chosen.N} or {chosen.pole_radius})
    nearest = min(grid, key=lambda r: abs(r - chosen.pole_radius))  # the N sweep ran on the grid
    at_r = sorted((c["N"], c["cost"]) for c in admissible if c["pole_radius"] == nearest)
    panels = [
        (at_N, f"sliding pole radius (N = {chosen.N})", chosen.pole_radius),
        (at_r, f"N (pole radius {nearest:.3g})", chosen.N),
        ([(r["scale"], r["cost"]) for r in rows], "dropout entry probabilities, times", 1.0),
    ]
    title = f"design: expected cost {chosen.cost:.4g} (dotted: the choice)"
    return plot_cost_curves(panels, path, title), rows
