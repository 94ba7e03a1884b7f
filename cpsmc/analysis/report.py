"""``cpsmc analyze SCENARIO --out DIR``: the analysis of a scenario's loop, written out
(``analysis.json``) with the exact second moment against Monte Carlo of the real loop."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._progress import progress, working
from .._records import OMIT_EMPTY, Record
from .._validation import check_memory, check_run_memory, positive_int
from ..control.compensator import Compensation
from ..errors import ProblemError
from ..io.output import versions, write_json, write_table
from ..io.plotting import check_format
from ..io.scenario import Scenario
from ..model.plant import Plant
from ..model.reference import Reference
from ..sim.batch import simulate_batch
from ..sim.records import LoopOptions
from .figures import MonteCarloMoment, plot_second_moment
from .loop import MeanSquareAnalysis, analyze, layer_scale
from .mjls import MarkovJumpSystem
from .summary import without_limits

if TYPE_CHECKING:
    from .certificate import Certificate

__all__ = ["AnalysisOptions", "AnalysisReport", "write_analysis"]

#: Runs per call of the batched engine in the Monte Carlo (one step of the progress bar).
MONTE_CARLO_BLOCK = 500


@dataclass(frozen=True)
class AnalysisReport(Record):
    """``analysis.json`` of ``cpsmc analyze``: the fields of
    :class:`~cpsmc.analysis.loop.MeanSquareAnalysis` (``analysis``, flattened at the top),
    then these.

    Attributes
    ----------
    analysis : MeanSquareAnalysis
        The exact moments, the radii of both phases, the expected cost and the methods.
    certificate : Certificate or None
        The coupled Lyapunov certificate (``--certificate``); omitted without.
    robust_certificate : dict or None
        Per phase, the certificate over a box or a list of plants, or why none was found;
        omitted without.
    posterior : dict or None
        The radii over draws of the fitted chains' posterior (``--posterior``); omitted
        without.
    robust_links_certificate : dict or None
        The certificate over the fits' credible boxes (``--robust-links``); omitted without.
    controller : str
        The analysed controller's label.
    analysed : str
        What the exact analysis and the runs are of: ``"the law"``, or for a scenario
        with ``[constraints]`` ``"the law without its limits"`` (the loop under a QP is not
        a linear jump system; :func:`~cpsmc.sim.simulate.simulate` runs it with them).
    steps : int
        The transient's length.
    monte_carlo : MonteCarloMoment
        The runs of the real loop from inside the layer: runs, seed, start scale, mean and
        95 % half width of ``|x(k)|^2`` per step, and where they agree with the exact curve.
    scenario : dict
        The scenario as analysed.
    versions : dict
        Python, cpsmc and the packages that computed it.
    """

    analysis: MeanSquareAnalysis
    certificate: Certificate | None = field(metadata=OMIT_EMPTY)
    robust_certificate: dict[str, Any] | None = field(metadata=OMIT_EMPTY)
    posterior: dict[str, Any] | None = field(metadata=OMIT_EMPTY)
    robust_links_certificate: dict[str, Any] | None = field(metadata=OMIT_EMPTY)
    controller: str
    analysed: str
    steps: int
    monte_carlo: MonteCarloMoment
    scenario: dict[str, Any]
    versions: dict[str, str]

    def to_dict(self) -> dict[str, Any]:
        """The content of ``analysis.json``: the analysis's fields first, then the rest."""
        rest = super().to_dict()
        return {**rest.pop("analysis"), **rest}


@dataclass(frozen=True)
class AnalysisOptions:
    """What :func:`write_analysis` computes besides the exact moments and radii (the
    options of ``cpsmc analyze``).

    Parameters
    ----------
    kind : {"psmc", "hold"}, optional
        The compensation (the scenario's by default).
    steps : int, optional
        Steps of the transient (the scenario's by default).
    runs : int
        Monte Carlo runs for the figure.
    seed : int
        Seed of the Monte Carlo runs.
    fmt : {"png", "pdf", "svg"}
        Format of the figure.
    certificate : bool
        Also build and check the coupled Lyapunov certificate
        (:func:`~cpsmc.analysis.certificate.certify`): ``certificate.npz`` and a
        ``certificate`` entry in ``analysis.json``.
    robust_mismatch : float or (float, float), optional
        ``m`` or ``(a, b)``: also one certificate per phase (the boundary layer and the
        reaching phase) for every plant ``A (1 + s)``, ``B (1 + t)`` with ``|s| <= a``,
        ``|t| <= b`` about the simulated plant (``a = b = m``), by
        :func:`~cpsmc.analysis.certificate.certify_robust` at the four vertices:
        ``robust_certificate_{layer,reaching}.npz`` and ``robust_certificate`` in
        ``analysis.json``, or why none was found.
    robust_plants : bool
        The same over the scenario's ``[[analysis.plants]]`` instead of a box.
    posterior : pathlib.Path, optional
        A folder of measured traces (``cpsmc network`` writes one): the spectral radii for
        ``draws`` pairs of chains from the posterior of their fit
        (:func:`~cpsmc.analysis.posterior.posterior_radii`), in ``posterior.csv`` and as
        ``posterior`` in ``analysis.json``.
    draws : int
        Posterior draws.
    robust_links : bool
        With ``posterior``: also one certificate for every pair of transition matrices
        within the fits' 95 % credible boxes (:func:`~cpsmc.analysis.certificate.certify_links`):
        ``robust_links_certificate.npz`` and ``robust_links_certificate`` in
        ``analysis.json``, or why none was found.
    baseline : {"PPC", "NPC"}, optional
        Analyze that NCS baseline (:meth:`~cpsmc.io.scenario.Scenario.baseline_controllers`)
        instead of the scenario's controller.
    """

    kind: Compensation | None = None
    baseline: str | None = None
    steps: int | None = None
    runs: int = 1000
    seed: int = 2019
    fmt: str = "png"
    certificate: bool = False
    robust_mismatch: float | tuple[float, float] | None = None
    robust_plants: bool = False
    posterior: Path | None = None
    draws: int = 100
    robust_links: bool = False
    #: ``robust_mismatch`` as ``(a, b)``, checked once here (None without it).
    relative_errors: tuple[float, float] | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.baseline is not None and self.kind is not None:
            raise ProblemError("baseline replaces the controller: give it without kind", parameter="baseline")
        errors = None if self.robust_mismatch is None else _relative_errors(self.robust_mismatch)
        object.__setattr__(self, "relative_errors", errors)
        if self.robust_plants and errors is not None:
            raise ProblemError(
                "robust_plants and robust_mismatch are two polytopes: give one of them",
                parameter="robust_plants",
            )


def write_analysis(scenario: Scenario, out: Path, options: AnalysisOptions | None = None) -> dict[str, Any]:
    """Analyze the scenario's loop and write ``analysis.json`` and ``second_moment.{fmt}``.

    A scenario with ``[constraints]`` is analysed without them (the limits make the loop
    nonlinear), and the report says so (``analysed``); the runs then drop them too.

    The Monte Carlo runs start from ``x0`` scaled so that ``||C x0||_inf = 1e-3 eta``,
    deep inside the boundary layer, where the real loop and the linearized one agree to
    about ``|s| / eta``; the figure shows both, rescaled back to ``x0``.

    Parameters
    ----------
    scenario : Scenario
        A scenario with a ``[channel]`` table.
    out : pathlib.Path
        The output folder.
    options : AnalysisOptions, optional
        The compensation or baseline, the horizon, the Monte Carlo runs, the figure's
        format and the certificates and posterior to add (:class:`AnalysisOptions`).
    """
    options = AnalysisOptions() if options is None else options
    if not isinstance(options, AnalysisOptions):
        raise ProblemError(f"options must be an AnalysisOptions; got {type(options).__name__}")
    kind, baseline, steps, runs, seed = (
        options.kind,
        options.baseline,
        options.steps,
        options.runs,
        options.seed,
    )
    fmt, certificate = options.fmt, options.certificate
    robust_plants, posterior, draws, robust_links = (
        options.robust_plants,
        options.posterior,
        options.draws,
        options.robust_links,
    )
    errors = options.relative_errors
    if robust_plants and not scenario.analysis_plants:
        raise ProblemError(
            f"{scenario.source}: robust_plants needs [[analysis.plants]] tables (each with A and B) in the "
            "scenario, the vertices of the polytope to certify",
            parameter="robust_plants",
        )
    fits = None
    if posterior is not None:  # read and fitted before any work
        from ..io.channel_table import load_fits

        draws = positive_int(draws, "draws")
        fits, _ = load_fits(Path(posterior), "posterior")
        from .posterior import check_posterior_memory

        check_posterior_memory(fits, draws)
    if robust_links and fits is None:
        raise ProblemError(
            "robust_links certifies the confidence set of fitted chains: give posterior, the folder "
            "of the traces they are fitted to",
            parameter="robust_links",
        )
    check_format(fmt)
    if scenario.network is None:
        raise ProblemError(f"{scenario.source}: the analysis needs a [channel] table")
    if baseline is not None:
        baselines = scenario.baseline_controllers()
        if baseline not in baselines:
            raise ProblemError(
                f"baseline = {baseline!r} but must be one of {sorted(baselines)}", parameter="baseline"
            )
        controller = baselines[baseline]
    else:
        controller = scenario.controller(kind)
    controller, analysed = without_limits(controller)  # as `cpsmc check` does, and said in both
    steps = scenario.steps if steps is None else steps
    check_run_memory(steps, scenario.plant.n_states, scenario.plant.n_inputs, runs=runs, parameter="runs")
    if errors is not None or robust_plants:  # measured before the analysis and the runs
        _check_robust_memory(controller, scenario, errors)
    with working("exact mean-square analysis (moments, radii of both phases, cost)"):
        result = analyze(
            controller,
            scenario.network,
            scenario.x0,
            steps,
            plant=scenario.true_plant,
            disturbance=scenario.disturbance,
            weights=scenario.analysis_weights,
        )
    law = controller.law
    x_s = np.zeros(scenario.plant.n_states)
    if controller.reference is not None:  # the runs follow the analysed row only
        reference = controller.reference
        x_s = reference.x_s[0]
        controller = replace(
            controller, reference=Reference(reference.plant, reference.values[0], C_r=reference.C_r)
        )
    scale = layer_scale(law, scenario.x0 - x_s, 1e-3)
    seeds = np.random.SeedSequence(seed).spawn(runs)
    blocks = [seeds[i : i + MONTE_CARLO_BLOCK] for i in range(0, runs, MONTE_CARLO_BLOCK)]
    squares = np.empty((runs, steps + 1))
    done = 0
    # in blocks of runs, each run from its own seed: the same numbers as one call, with a bar
    for block in progress(blocks, what=f"Monte Carlo ({runs} runs)"):
        batch = simulate_batch(
            controller,
            x_s + (scenario.x0 - x_s) * scale,
            seeds=block,
            network=scenario.network,
            steps=steps,
            metrics=False,
            options=LoopOptions(plant=scenario.true_plant, delay_free_reference=False),
        )
        squares[done : done + len(block)] = np.sum((batch.x - x_s) ** 2, axis=2) / scale**2
        done += len(block)
    monte_carlo = MonteCarloMoment.of(result.second_moment, squares, seed, scale)
    out.mkdir(parents=True, exist_ok=True)
    figure = plot_second_moment(
        result,
        monte_carlo,
        scenario.plant.T,
        out / f"second_moment.{fmt}",
        title=f"{controller.name}: E|x(k)|^2, exact (linearized loop) and {runs} runs "
        f"of the real loop; spectral radius {result.spectral_radius:.4g}",
    )
    proof = None
    if certificate:
        from .certificate import certify
        from .loop import loop_system

        # the loop the moments were computed on: with error feedback under a mismatch, E(k) is in it
        system = loop_system(controller, scenario.network, scenario.true_plant)
        with working("certificate: coupled Lyapunov matrices"):
            proof = certify(system, radius=result.spectral_radius)
        proof.write(out / "certificate.npz")
    robust: dict[str, Any] | None = None
    if errors is not None or robust_plants:
        with working("robust certificate over the plants (both phases)"):
            robust = _robust_certificate(controller, scenario, errors, out)
    over_posterior: dict[str, Any] | None = None
    if fits is not None:
        from .posterior import posterior_radii

        radii = posterior_radii(
            controller,
            fits,
            draws,
            seed,
            compose=scenario.network.compose,
            plant=scenario.true_plant,
            progress=lambda items: progress(items, what=f"posterior draws ({draws})"),
        )
        rows = [[i, r, q] for i, (r, q) in enumerate(zip(radii.radii, radii.reaching, strict=True))]
        write_table(out, "posterior", ["draw", "spectral_radius", "reaching_radius"], rows)
        over_posterior = {**radii.to_dict(), "traces": str(posterior), "seed": seed}
    over_box: dict[str, Any] | None = None
    if robust_links and fits is not None:
        from .certificate import certify_links

        assert scenario.network is not None
        try:  # none found is an answer too: said, with the rest kept
            with working("robust certificate over the chains' credible set"):
                proof_links = certify_links(controller, fits, scenario.network.compose, scenario.true_plant)
        except ProblemError as exc:
            over_box = {"certified": False, "why": str(exc)}
        else:
            proof_links.certificate.write(out / "robust_links_certificate.npz")
            over_box = {"certified": proof_links.verified, **proof_links.to_dict()}
    report = AnalysisReport(
        analysis=result,
        certificate=proof,
        robust_certificate=robust,
        posterior=over_posterior,
        robust_links_certificate=over_box,
        controller=controller.name,
        analysed=analysed,
        steps=steps,
        monte_carlo=monte_carlo,
        scenario=scenario.to_dict(),
        versions=versions(),
    )
    summary = report.to_dict()
    write_json(out / "analysis.json", summary)
    return {"summary": summary, "figure": figure}


def _relative_errors(value: float | tuple[float, float]) -> tuple[float, float]:
    """``(a, b)`` from ``m`` or ``(a, b)``, each a relative error in ``[0, 1)``, not both 0."""
    pair = (value, value) if isinstance(value, (int, float)) else tuple(value)
    if (
        len(pair) != 2
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.0 <= v < 1.0
            for v in pair
        )
        or not any(pair)
    ):
        raise ProblemError(
            f"robust_mismatch = {value!r} but must be a relative error m, or (a, b) for A and B, each in [0, 1) "
            "and not both 0 (0.05 is 5 %)",
            parameter="robust_mismatch",
        )
    return float(pair[0]), float(pair[1])


def _robust_vertices(
    controller: Any, scenario: Scenario, errors: tuple[float, float] | None
) -> tuple[list[Plant], dict[str, Any], Callable[[Plant, str], MarkovJumpSystem]]:
    """The polytope's plants, its record, and the jump system of a vertex plant in a phase."""
    from .certificate import plant_box
    from .feedback import feedback_loop
    from .loop import linearized_loop, mismatched

    centre = scenario.true_plant or scenario.plant
    assert scenario.network is not None  # write_analysis refuses a scenario without one
    network = scenario.network
    if errors is not None:
        plants = plant_box(centre, *errors)
        polytope: dict[str, Any] = {"kind": "box", "A_error": errors[0], "B_error": errors[1]}
    else:
        plants = list(scenario.analysis_plants)
        polytope = {"kind": "plants", "source": "[[analysis.plants]]"}
    polytope["vertices"] = len(plants)
    # with error feedback a mismatch makes E(k) nonzero: every vertex on the augmented loop
    # (its modes do not depend on the plant, so the vertices share them)
    augmented = controller.law.uses_error_feedback and any(mismatched(controller, plant) for plant in plants)

    def vertex(plant: Plant, phase: str) -> MarkovJumpSystem:
        if augmented:
            return feedback_loop(controller, network, plant, phase).system
        return linearized_loop(controller, network, plant, phase).system

    return plants, polytope, vertex


def _check_robust_memory(controller: Any, scenario: Scenario, errors: tuple[float, float] | None) -> None:
    """Refuse, before the analysis and its Monte Carlo, a robust certificate whose vertices
    and computation (:func:`~cpsmc.analysis.certificate.robust_memory`) would not fit in
    memory. The vertices share their modes: one is built to measure them."""
    from .certificate import robust_memory

    plants, polytope, vertex = _robust_vertices(controller, scenario, errors)
    first = vertex(plants[0], "layer")
    systems = [first] * len(plants)
    check_memory(
        len(plants) * first.moment_bytes + robust_memory(systems, "auto"),
        f"the robust certificate over {len(plants)} plants of {first.modes} modes of dimension {first.dimension}",
        "use a smaller N or M, or fewer [[analysis.plants]]",
        "robust_mismatch" if errors is not None else "robust_plants",
    )


def _robust_certificate(
    controller: Any, scenario: Scenario, errors: tuple[float, float] | None, out: Path
) -> dict[str, Any]:
    """One certificate per phase (the boundary layer and the reaching phase) for every
    plant of a polytope, written to disk, or why there is none: the box of relative errors
    ``errors = (a, b)`` of ``A`` and ``B`` about the simulated plant
    (:func:`~cpsmc.analysis.certificate.plant_box`), or the scenario's
    ``[[analysis.plants]]`` when ``errors`` is None."""
    from .certificate import certify_robust

    plants, polytope, vertex = _robust_vertices(controller, scenario, errors)
    record: dict[str, Any] = {"polytope": polytope}
    if errors is not None:
        record["mismatch"] = max(errors)
    for phase in ("layer", "reaching"):
        try:  # a loop the analysis does not cover is a result too: said, with the rest kept
            systems = [vertex(plant, phase) for plant in plants]
            proof = certify_robust(systems)
        except ProblemError as exc:
            record[phase] = {"certified": False, "why": str(exc)}
            continue
        proof.write(out / f"robust_certificate_{phase}.npz")
        record[phase] = {"certified": proof.verified, **proof.to_dict()}
    record["certified"] = all(record[phase]["certified"] for phase in ("layer", "reaching"))
    return record
