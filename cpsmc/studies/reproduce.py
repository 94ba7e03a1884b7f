"""``cpsmc reproduce``: the paper's Sec. IV study end to end.

The three controllers (PSMC, #1, #2) run on one delay realization of the paper's two
channels; the figures 3-10, a metrics table, a verdict on each claim of Sec. IV for
this seed and the delay-invariance error for ``N = 12, M = 9`` (the paper's setting)
and ``N = M = 9`` are written to the output folder as they are produced.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._progress import progress
from .._records import Record
from ..control.controller import PAPER_CONTROLLERS
from ..errors import ScenarioError
from ..io.output import SOLVER_PACKAGES, versions, write_json, write_table, write_trajectory
from ..io.plotting import check_format, plot_delays, plot_modes, plot_signal, signal_figures
from ..io.scenario import Scenario, load_scenario, paper_scenario_path, resolve_seed
from ..network.channel import DelayTrace
from ..qp.constrained import SolverConfig
from ..qp.constraints import ConstraintSet, StateBox, bound_violations
from ..sim.metrics import Metrics, format_time
from ..sim.records import Events
from ..sim.simulate import SimulationResult
from .campaign.data import METRIC_COLUMNS

__all__ = [
    "reproduce",
    "reproduce_constrained",
    "ReproductionSummary",
    "ConstrainedSummary",
    "Verdict",
    "judge_claims",
    "claims_over_seeds",
    "invariance_study",
    "sawtooth_trace",
    "METRIC_COLUMNS",
]

log = logging.getLogger(__name__)


#: "PSMC chatters far less than #2": total variation of u at most this fraction.
CHATTER_RATIO = 0.5
#: Delay invariance counts as exact below this (paper Sec. III-C, N = M).
INVARIANCE_EXACT = 1e-9


@dataclass(frozen=True)
class Verdict:
    """One claim of the paper, checked on one run.

    Parameters
    ----------
    claim : str
        The claim, in words.
    measured : str
        What was measured.
    holds : bool
        Whether it holds.
    """

    claim: str
    measured: str
    holds: bool

    def as_row(self) -> list[str]:
        return [self.claim, self.measured, "holds" if self.holds else "does not hold"]


@dataclass(frozen=True)
class ConstrainedSummary(Record):
    """``constrained_summary.json`` of ``cpsmc reproduce --constrained``.

    Attributes
    ----------
    seed : int
        The seed of the delay realization.
    steps : int
        The run's length.
    backend : str
        The QP backend of the constrained runs.
    first_input_PSMC : dict
        PSMC's first input per mode (unconstrained, clipped, QP, ..).
    metrics : dict
        Per controller and mode, its metrics.
    solver : dict
        Per controller, the QP runs' :class:`~cpsmc.sim.records.SolverSummary`.
    state_bound : str or None
        The state bound of the runs with one, in words (None without).
    scenario : dict
        The scenario as run.
    versions : dict
        Python, cpsmc and the solver packages.
    """

    seed: int
    steps: int
    backend: str
    first_input_PSMC: dict[str, Any]
    metrics: dict[str, dict[str, Any]]
    solver: dict[str, Any]
    state_bound: str | None
    scenario: dict[str, Any]
    versions: dict[str, str]


@dataclass(frozen=True)
class ReproductionSummary(Record):
    """``summary.json`` of ``cpsmc reproduce``.

    Attributes
    ----------
    seed : int
        The seed of the delay realization every controller runs on.
    steps : int
        The run's length.
    delays : dict
        That realization: histograms of the lumped and applied delays, the largest lumped
        delay and each link's dropout steps.
    metrics : dict
        Per controller, its :class:`~cpsmc.sim.metrics.Metrics`.
    events : dict
        Per controller, its :class:`~cpsmc.sim.records.Events`.
    delay_invariance : list of dict
        Per horizon pair and trace: ``N``, ``M``, the trace, its largest delay, the largest
        difference to the delay-free input and the largest input.
    verdicts : list of dict
        Per claim of the paper: what was measured and whether it holds.
    verdicts_over_seeds : list of dict or None
        With ``--seeds K``: per claim, whether it holds on every seed.
    delay_invariance_over_seeds : list of dict or None
        With ``--seeds K``: per horizon pair, the median, 90th percentile and largest error.
    scenario : dict
        The scenario as run.
    versions : dict
        Python, cpsmc and the packages that computed it.
    """

    seed: int
    steps: int
    delays: dict[str, Any]
    metrics: dict[str, Metrics]
    events: dict[str, Events]
    delay_invariance: list[dict[str, Any]]
    verdicts: list[dict[str, Any]]
    verdicts_over_seeds: list[dict[str, Any]] | None
    delay_invariance_over_seeds: list[dict[str, Any]] | None
    scenario: dict[str, Any]
    versions: dict[str, str]


def sawtooth_trace(steps: int, bound: int) -> DelayTrace:
    """A harsh admissible trace: the delay climbs ``0, 1, .., bound`` and restarts.

    Every delay the compensator can handle (``<= M - 1`` with ``M = bound + 1``) occurs,
    with the largest ones back to back.

    Parameters
    ----------
    steps : int
        Length.
    bound : int
        The largest delay.
    """
    return DelayTrace.from_lumped(np.arange(steps) % (bound + 1), name="sawtooth")


def draw_realization(scenario: Scenario, steps: int, seed: int) -> tuple[DelayTrace, np.ndarray | None]:
    """The delay trace and disturbance of one seed: the same draws, in the same order,
    as :func:`~cpsmc.sim.simulate.simulate` (and ``cpsmc simulate``) with that seed."""
    if scenario.network is None:
        raise ScenarioError(f"{scenario.source}: a delay realization needs a [channel] table")
    rng = np.random.default_rng(seed)
    trace = scenario.network.sample(steps, rng)
    disturbance = (
        scenario.disturbance.sample(steps, scenario.plant.n_states, rng)
        if scenario.disturbance is not None
        else None
    )
    return trace, disturbance


def invariance_study(
    scenario: Scenario, traces: dict[str, DelayTrace], horizons: tuple[tuple[int, int], ...] | None = None
) -> list[list[Any]]:
    """Delay-invariance error of PSMC for several ``(N, M)`` and traces: by default the
    scenario's own horizons and ``N = M`` (for the paper: ``(12, 9)`` and ``(9, 9)``).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    traces : dict of str to DelayTrace
        The traces, by name.
    horizons : tuple of (int, int), optional
        The ``(N, M)`` pairs.

    Returns
    -------
    list of rows
        ``[N, M, trace, max delay, max |u - u_free|, max |u|]``.
    """
    if horizons is None:
        horizons = tuple(dict.fromkeys(((scenario.N, scenario.M), (scenario.M, scenario.M))))
    rows = []
    for N, M in horizons:
        controller = scenario.with_overrides(N=N, M=M).controller("psmc", "chattering-free", name="PSMC")
        for label, trace in traces.items():
            result = scenario.simulate(controller, trace=trace)
            rows.append(
                [
                    N,
                    M,
                    label,
                    int(trace.applied.max()),
                    result.metrics.delay_invariance,
                    result.metrics.max_abs_u,
                ]
            )
    return rows


def _seconds(value: float) -> str:
    return format_time(value)


def judge_claims(
    results: dict[str, SimulationResult], scenario: Scenario, invariance: list[list[Any]]
) -> list[Verdict]:
    """Verdicts on the claims of Sec. IV for one run of the three controllers.

    Parameters
    ----------
    results : dict of str to SimulationResult
        The three controllers' runs.
    scenario : Scenario
        The scenario they ran.
    invariance : list of list
        The rows of :func:`invariance_study`.
    """
    tol = scenario.x_tolerance
    m = {name: r.metrics for name, r in results.items()}
    verdicts = []
    for name in ("PSMC", "#2"):
        verdicts.append(
            Verdict(
                f"{name} drives x to 0 (||x||_inf <= {tol:g} and stays)",
                f"settling time {_seconds(m[name].settling_time)}, final ||x||_inf {m[name].final_x_norm:.3g}",
                bool(np.isfinite(m[name].settling_time)),
            )
        )
    worse = (not np.isfinite(m["#1"].settling_time) or m["#1"].settling_time > m["PSMC"].settling_time) and m[
        "#1"
    ].iae_x > m["PSMC"].iae_x
    verdicts.append(
        Verdict(
            "#1 (input hold) converges worse than PSMC under delay",
            f"#1 settling {_seconds(m['#1'].settling_time)} vs PSMC {_seconds(m['PSMC'].settling_time)}; "
            f"IAE {m['#1'].iae_x:.4g} vs {m['PSMC'].iae_x:.4g}"
            + (
                f"; diverged at step {results['#1'].events.diverged_at}"
                if results["#1"].events.diverged_at >= 0
                else ""
            ),
            bool(worse),
        )
    )
    verdicts.append(
        Verdict(
            "#1 cannot guarantee convergence: it does not settle within the run",
            f"#1 final ||x||_inf {m['#1'].final_x_norm:.3g}, tail |s| {m['#1'].s_tail_amplitude:.3g}",
            not bool(np.isfinite(m["#1"].settling_time)),
        )
    )
    ratio = m["PSMC"].tv_u / m["#2"].tv_u
    verdicts.append(
        Verdict(
            f"PSMC chatters far less than #2 (total variation of u at most {CHATTER_RATIO:g}x)",
            f"TV(u) PSMC {m['PSMC'].tv_u:.4g} vs #2 {m['#2'].tv_u:.4g} (ratio {ratio:.3g})",
            bool(ratio <= CHATTER_RATIO),
        )
    )
    band = results["#2"].metrics.s_tail_amplitude
    classic_band = scenario.controller(law="classic").law.reaching.classic_band
    verdicts.append(
        Verdict(
            "#2 keeps a band of about eps T / (2 - qT) in s (within a factor 2)",
            f"#2 tail |s| {band:.4g} vs eps T/(2-qT) = {classic_band:.4g}; PSMC tail "
            f"{m['PSMC'].s_tail_amplitude:.3g}",
            bool(0.5 * classic_band <= band <= 2 * classic_band),
        )
    )
    for N, M, label, max_delay, error, _ in invariance:
        if N == M:
            claim = f"PSMC is free from the delay when N = M = {M} ({label} trace)"
        else:
            # the paper's own horizons only on the paper's example; a user's are the scenario's
            whose = (
                "the paper's"
                if Path(scenario.source).resolve() == paper_scenario_path().resolve()
                else "the scenario's"
            )
            claim = f"PSMC is free from the delay with {whose} N = {N}, M = {M} ({label} trace)"
        verdicts.append(
            Verdict(
                claim,
                f"max |u - u_free| = {error:.3g} (delays up to {max_delay})",
                bool(error <= INVARIANCE_EXACT),
            )
        )
    return verdicts


def claims_over_seeds(
    scenario: Scenario, seeds: Iterable[int], steps: int
) -> tuple[list[list[Any]], list[list[Any]]]:
    """How often each claim holds over several delay realizations (one per seed).

    The invariance claims are judged on each seed's own trace, for the scenario's
    ``(N, M)`` and for ``N = M``.

    Parameters
    ----------
    scenario : Scenario
        The paper's scenario (or another with a ``[channel]``).
    seeds : iterable of int
        The seeds of the realizations.
    steps : int
        Steps of each run.

    Returns
    -------
    claims : list of rows
        ``[claim, number of seeds where it holds, number of seeds]``.
    invariance : list of rows
        ``[N, M, median, 90th percentile, max]`` of the delay-invariance error.
    """
    tally: dict[str, int] = {}
    errors: dict[tuple[int, int], list[float]] = {}
    seeds = list(seeds)
    for seed in progress(seeds, what="delay realizations"):
        trace, disturbance = draw_realization(scenario, steps, seed)
        results = {
            name: scenario.simulate(c, trace=trace, disturbance=disturbance)
            for name, c in scenario.paper_controllers().items()
        }
        invariance = invariance_study(scenario, {"own": trace})
        for verdict in judge_claims(results, scenario, invariance):
            tally[verdict.claim] = tally.get(verdict.claim, 0) + int(verdict.holds)
        for N, M, _, _, error, _ in invariance:
            errors.setdefault((N, M), []).append(error)
    claims = [[claim, held, len(seeds)] for claim, held in tally.items()]
    spread = [
        [N, M, float(np.median(e)), float(np.percentile(e, 90)), float(np.max(e))]
        for (N, M), e in errors.items()
    ]
    return claims, spread


def reproduce(
    out: Path,
    seed: int | None = None,
    scenario: Scenario | None = None,
    steps: int | None = None,
    report: Callable[[str], None] = log.info,
    extra_seeds: int = 0,
    fmt: str = "png",
) -> dict[str, Any]:
    """Run the paper's study and write every artefact into ``out``.

    Parameters
    ----------
    out : pathlib.Path
        Output folder (created).
    seed : int, optional
        Seed of the delay realization; the scenario's seed by default.
    scenario : Scenario, optional
        The paper's example (shipped) by default.
    steps : int, optional
        Number of steps; the scenario's by default.
    report : callable, optional
        Receives one line per file written (progress).
    extra_seeds : int, optional
        Also judge the claims on this many further seeds (``seed + 1, ..``) and write
        ``verdicts_over_seeds``.
    fmt : {"png", "pdf", "svg"}, optional
        Format of the figures. There is one per state, input and sliding variable of
        the scenario (Figs. 4-10 for the paper's 3-state, 2-input example).

    Returns
    -------
    dict
        The content of ``summary.json``.
    """
    check_format(fmt)
    scenario = scenario or load_scenario(paper_scenario_path())
    if scenario.network is None:
        raise ScenarioError(f"{scenario.source}: reproduce needs a [channel] table")
    seed = resolve_seed(scenario.seed if seed is None else seed)
    steps = scenario.steps if steps is None else steps
    out.mkdir(parents=True, exist_ok=True)
    trace, disturbance = draw_realization(scenario, steps, seed)

    results: dict[str, SimulationResult] = {}
    for name, controller in scenario.paper_controllers().items():
        results[name] = scenario.simulate(controller, trace=trace, disturbance=disturbance)
        slug = {"PSMC": "psmc", "#1": "controller1", "#2": "controller2"}[name]
        for path in write_trajectory(results[name], out, f"trajectory_{slug}", names=scenario.signal_names):
            report(f"wrote {path}")

    report(f"wrote {plot_delays(results['PSMC'], scenario.network, out / f'fig03_delays.{fmt}')}")
    names = scenario.names  # a scenario's own names and units label its figures
    for figure, signal, component, _ in signal_figures(scenario.plant.n_states, scenario.plant.n_inputs):
        path = out / f"fig{figure:02d}_{signal}{component + 1}.{fmt}"
        label = None
        if names is not None and signal in ("x", "u"):
            label = names.state_label(component) if signal == "x" else names.input_label(component)
        drawn = plot_signal(results, figure, path, signal=signal, component=component, label=label)
        report(f"wrote {drawn}")

    rows = [[name] + [getattr(r.metrics, c) for c in METRIC_COLUMNS] for name, r in results.items()]
    for path in write_table(out, "metrics", ["controller", *METRIC_COLUMNS], rows):
        report(f"wrote {path}")

    traces = {
        f"sampled, seed {seed}": trace,
        f"sawtooth 0..{scenario.network.bound}": sawtooth_trace(steps, scenario.network.bound),
    }
    invariance = invariance_study(scenario, traces)
    for path in write_table(
        out, "delay_invariance", ["N", "M", "trace", "max delay", "max |u - u_free|", "max |u|"], invariance
    ):
        report(f"wrote {path}")

    verdicts = judge_claims(results, scenario, invariance)
    for path in write_table(
        out, "verdicts", ["claim (paper Sec. IV)", "measured", "verdict"], [v.as_row() for v in verdicts]
    ):
        report(f"wrote {path}")

    over_seeds = spread = None
    if extra_seeds:
        over_seeds, spread = claims_over_seeds(scenario, range(seed + 1, seed + 1 + extra_seeds), steps)
        for path in write_table(
            out, "verdicts_over_seeds", ["claim (paper Sec. IV)", "holds on", "of seeds"], over_seeds
        ):
            report(f"wrote {path}")
        for path in write_table(
            out, "delay_invariance_over_seeds", ["N", "M", "median |u - u_free|", "p90", "max"], spread
        ):
            report(f"wrote {path}")

    summary = ReproductionSummary(
        seed=seed,
        steps=steps,
        delays={
            "lumped_histogram": np.bincount(trace.lumped).tolist(),
            "applied_histogram": np.bincount(trace.applied).tolist(),
            "max_lumped": int(trace.lumped.max()),
            "dropouts_ca": trace.dropouts_ca,
            "dropouts_sc": trace.dropouts_sc,
        },
        metrics={name: r.metrics for name, r in results.items()},
        events={name: r.events for name, r in results.items()},
        delay_invariance=[
            dict(zip(["N", "M", "trace", "max_delay", "error", "max_abs_u"], row, strict=True))
            for row in invariance
        ],
        verdicts=[{"claim": v.claim, "measured": v.measured, "holds": v.holds} for v in verdicts],
        verdicts_over_seeds=(
            None if over_seeds is None else [{"claim": c, "holds": h, "seeds": n} for c, h, n in over_seeds]
        ),
        delay_invariance_over_seeds=(
            None
            if spread is None
            else [dict(zip(["N", "M", "median", "p90", "max"], row, strict=True)) for row in spread]
        ),
        scenario=scenario.to_dict(),
        versions=versions(),
    ).to_dict()
    report(f"wrote {write_json(out / 'summary.json', summary)}")
    return summary


#: Columns of the constrained comparison table.
CONSTRAINED_COLUMNS = (
    "settling_time",
    "reach_time",
    "iae_x",
    "tv_u",
    "s_tail_amplitude",
    "max_abs_u",
    "delay_invariance",
)


def _limits_text(c: Any) -> str:
    def side(lo: np.ndarray, hi: np.ndarray, name: str) -> str:
        if np.all(lo == -hi) and np.all(hi == hi[0]):
            return f"|{name}| <= {hi[0]:g}"
        return ", ".join(f"{name}{j + 1} in [{lo[j]:g}, {hi[j]:g}]" for j in range(lo.size))

    return f"{side(c.u_min, c.u_max, 'u')}, {side(c.du_min, c.du_max, 'du')}"


def reproduce_constrained(
    out: Path,
    seed: int | None = None,
    scenario: Scenario | None = None,
    steps: int | None = None,
    backend: str | None = None,
    report: Callable[[str], None] = log.info,
    fmt: str = "png",
    state_bound: tuple[int, float] | None = (2, 4.0),
    soft_weights: tuple[float, float] = (100.0, 1000.0),
) -> dict[str, Any]:
    """The paper's example with actuator limits: closed form vs clipped vs QP, and the QP
    with a bound on a state, hard and soft.

    For each of PSMC, #1 and #2 and the same delay realization, the ways of planning
    under ``|u| <= u_max``, ``|du| <= du_max``:

    - ``closed-form``: law (23) ignoring the limits (the actuator saturates);
    - ``closed-form-clip``: the sequence clipped entry by entry;
    - the QP with the scenario's backend (or ``backend``);
    - with ``state_bound = (i, value)`` (default: ``x3 <= 4``, which the example
      overshoots to about 11 under the input limits), the QP with the bound
      ``x_i(k+j|k) <= value`` hard, and soft with ``soft_weights = (soft_l1, soft_l2)``.

    The table reports how often and by how much the realized state broke the bound in
    each mode (under delay the applied input comes from an older plan, so even a hard
    predicted bound can be exceeded).

    Writes figures (``constrained_{x1,..,s2}.{fmt}``), ``constrained_metrics.{md,csv}`` and
    ``constrained_summary.json`` into ``out``, as they are produced.

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    seed : int, optional
        Seed of the delay realization (the scenario's by default).
    scenario : Scenario, optional
        A constrained scenario (the paper's by default).
    steps : int, optional
        Steps of each run.
    backend : str, optional
        The QP backend (the scenario's by default).
    report : callable
        Called with each progress line.
    fmt : {"png", "pdf", "svg"}
        Format of the figures.
    state_bound : (int, float), optional
        ``(state index, upper bound)`` of the state-bounded QP.
    soft_weights : (float, float)
        ``(soft_l1, soft_l2)`` of its soft variant.
    """
    check_format(fmt)
    scenario = scenario or load_scenario(paper_scenario_path(constrained=True))
    constraints = scenario.constraints
    if constraints is None:
        raise ScenarioError(
            f"{scenario.source}: constrained=True needs a [constraints] table", parameter="constrained"
        )
    if backend is not None:
        scenario = scenario.with_backend(backend)
    qp_backend = (scenario.solver or SolverConfig()).backend
    seed = resolve_seed(scenario.seed if seed is None else seed)
    steps = scenario.steps if steps is None else steps
    out.mkdir(parents=True, exist_ok=True)
    trace, disturbance = draw_realization(scenario, steps, seed)

    modes = {
        "closed-form": scenario.with_backend("closed-form"),
        "closed-form-clip": scenario.with_backend("closed-form-clip"),
        qp_backend: scenario,
    }
    bound_label = None
    measure: ConstraintSet | None = None  # the hard bound: every mode is measured against it
    if state_bound is not None and state_bound[0] < scenario.plant.n_states:
        index, value = state_bound
        upper = np.full(scenario.plant.n_states, np.inf)
        upper[index] = value
        bound_label = f"x{index + 1} <= {value:g}"
        c = constraints
        for soft in (False, True):
            bounded = ConstraintSet(
                c.m,
                c.u_min,
                c.u_max,
                c.du_min,
                c.du_max,
                bounds=(StateBox(x_max=upper, soft=soft),),
                soft_l1=soft_weights[0] if soft else 0.0,
                soft_l2=soft_weights[1] if soft else 0.0,
            )
            modes[f"{qp_backend}, {bound_label} {'soft' if soft else 'hard'}"] = scenario.with_overrides(
                constraints=bounded
            )
            if not soft:
                measure = bounded
    results: dict[str, dict[str, SimulationResult]] = {}
    rows = []
    for name in PAPER_CONTROLLERS:
        results[name] = {}
        for mode, variant in modes.items():
            controller = variant.paper_controllers()[name]
            result = variant.simulate(controller, trace=trace, disturbance=disturbance)
            results[name][mode] = result
            solver = result.solver
            violations = bound_violations(result.x, measure) if measure is not None else {}
            rows.append(
                [name, mode]
                + [getattr(result.metrics, c) for c in CONSTRAINED_COLUMNS]
                + [
                    result.events.actuator_clipped,
                    result.events.rate_violations,
                    solver.fallbacks if solver else 0,
                    solver.fast_path if solver else 0,
                    (solver.solve_time_median if solver else 0.0) * 1e6,
                ]
                + (
                    [
                        max(result.x[:, state_bound[0]]),
                        max((v.steps for v in violations.values()), default=0),
                        max((v.max for v in violations.values()), default=0.0),
                    ]
                    if measure is not None and state_bound is not None
                    else []
                )
            )
        report(f"simulated {name} in the {len(modes)} modes")
    header = [
        "controller",
        "planning",
        *CONSTRAINED_COLUMNS,
        "clipped steps",
        "rate violations",
        "fallbacks",
        "fast path",
        "median solve (us)",
    ]
    if bound_label is not None and state_bound is not None:
        header += [f"max x{state_bound[0] + 1}", f"steps breaking {bound_label}", "largest excess"]
    for path in write_table(out, "constrained_metrics", header, rows):
        report(f"wrote {path}")
    c = constraints
    for signal, count in (
        ("x", scenario.plant.n_states),
        ("u", scenario.plant.n_inputs),
        ("s", scenario.plant.n_inputs),
    ):
        for i in range(count):
            limits = (float(c.u_min[i]), float(c.u_max[i])) if signal == "u" else None
            path = out / f"constrained_{signal}{i + 1}.{fmt}"
            bound = (
                state_bound[1]
                if (
                    state_bound is not None
                    and bound_label is not None
                    and signal == "x"
                    and i == state_bound[0]
                )
                else None
            )
            plot_modes(
                results,
                signal,
                i,
                path,
                limits,
                bound=bound,
                title=f"${signal}_{i + 1}(k)$: closed form, clipped closed form and QP under {_limits_text(c)}"
                + (f"; QP with {bound_label}, hard and soft" if bound_label else ""),
            )
            report(f"wrote {path}")
    first = {mode: results["PSMC"][mode].u[0].tolist() for mode in modes}
    summary = ConstrainedSummary(
        seed=seed,
        steps=steps,
        backend=qp_backend,
        first_input_PSMC=first,
        metrics={f"{row[0]} / {row[1]}": dict(zip(header[2:], row[2:], strict=True)) for row in rows},
        solver={name: results[name][qp_backend].solver for name in results},
        state_bound=bound_label,
        scenario=scenario.to_dict(),
        versions=versions(SOLVER_PACKAGES),
    ).to_dict()
    report(f"wrote {write_json(out / 'constrained_summary.json', summary)}")
    return summary
