"""When does PSMC win? PSMC and the NCS baselines, each tuned for the same cost, compared
on that cost and on the loop's metrics over what a perfect model hides
(``cpsmc study tuned-baselines``).

Every controller is tuned by a design step for one cost, the expected cost of the loop
that runs, ``J = E sum_k x' Q_x x + u' R_u u`` over :data:`STEPS` steps with
:data:`WEIGHTS` (:mod:`cpsmc.analysis.objective`, on the nominal plant and channels):

- ``PSMC (paper)``: the paper's example as published (no tuning);
- ``PSMC (designed)``: :func:`~cpsmc.analysis.design.design` (poles, ``q``, ``eps``,
  ``N``; margin 0.1);
- ``PSMC (designed, H = 0)``: the same without error feedback, so that it uses exactly
  the information the baselines use (the newest state and the applied input);
- ``PPC (tuned)``, ``NPC (tuned)``: their input weight ``R_u = w I`` (``Q_x = I``) of least
  ``J`` over :data:`BASELINE_WEIGHTS`, among those whose loop's mean-square radius is at
  most ``0.9`` (the margin PSMC's design has).

Then all of them run under each of :data:`CONDITIONS` (the designer knew none of them)
on the same ``runs`` realizations of the links and the disturbance (common random
numbers), with the closed forms (the actuator clips under input limits). Per condition
and controller: ``J`` with its 95 % interval, the medians of the settling time, IAE,
TV(u) and peak |u| with their order-statistic intervals, and P(not settling) with its
Wilson interval. Per condition and metric: the winner, the runner-up, and the 95 %
interval of their paired difference (a bootstrap over the common runs); the win is
*clear* when it excludes 0 and the two differ by more than :data:`PRACTICAL` (0.1 %).

Under "input limits" the closed forms run and the actuator clips; under "input and rate
limits, QP" every controller is the QP of its own cost under both limits (OSQP), as
:class:`~cpsmc.qp.constrained.ConstrainedLaw` solves it. Under "actuator lag" the input
reaches the plant through a first-order actuator of that time constant that no controller
models (:mod:`cpsmc.model.actuator_lag`): the simulated plant has the actuator's states,
and every controller runs on them unchanged (written on the larger state, it computes
what it computes from ``x``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .._progress import progress, working
from ..analysis.objective import stage_costs
from ..errors import ProblemError
from ..io.output import versions, write_json, write_table
from ..io.plotting import check_format
from ..io.scenario import Scenario, load_scenario, paper_scenario_path
from ..network.channel import Network
from ..network.constructors import scaled_network
from ..qp.problem import InputConstraints
from .run_metrics import metric_intervals, per_run_metrics

__all__ = ["CONDITIONS", "CONTROLLERS", "METRICS", "run_tuned_baselines", "tune"]

#: The horizon of the cost and of the runs (steps of 10 ms).
STEPS = 300
#: ``(Q_x, R_u)`` scalars of the cost every controller is tuned for.
WEIGHTS = (1.0, 1e-4)
#: The relative difference below which a win is no win (PPC and NPC differ by less).
PRACTICAL = 1e-3
#: The input weights the baselines' tuning tries.
BASELINE_WEIGHTS = tuple(10.0**e for e in range(-8, 1))
#: The controllers, in the tables' order.
CONTROLLERS = ("PSMC (paper)", "PSMC (designed)", "PSMC (designed, H = 0)", "PPC (tuned)", "NPC (tuned)")
#: The metrics compared: name -> what it is (every one is better lower).
METRICS: dict[str, str] = {
    "cost": "J, the cost the controllers are tuned for (mean)",
    "settling_time": "settling time, s (median; a run that never settles counts as the horizon)",
    "iae_x": "IAE of x (median)",
    "tv_u": "TV(u) (median)",
    "max_abs_u": "peak |u| (median)",
    "p_not_settling": "P(not settling)",
}

#: The conditions: name -> what changes from the nominal loop (the designer knew none).
CONDITIONS: dict[str, dict[str, Any]] = {
    "nominal": {},
    "mismatch 10 %": {"mismatch": 0.1},
    "mismatch 20 %": {"mismatch": 0.2},
    "mismatch 30 %": {"mismatch": 0.3},
    "matched constant disturbance": {"disturbance": "matched-constant"},
    "unmatched constant disturbance": {"disturbance": "unmatched-constant"},
    "random disturbance": {"disturbance": "random"},
    "matched random disturbance": {"disturbance": "matched-random"},
    "sinusoidal disturbance": {"disturbance": "sinusoidal"},
    "input limits abs(u) <= 20": {"u_max": 20.0},
    "input and rate limits, QP": {"u_max": 20.0, "du_max": 5.0, "qp": True, "runs": 50},
    "lossier channels (dropouts x3)": {"dropout_scale": 3.0},
    "actuator lag 10 ms": {"actuator_tau": 0.01},
    "actuator lag 30 ms": {"actuator_tau": 0.03},
    "unmatched random disturbance": {"disturbance": "unmatched-random"},
    "unmatched sinusoidal disturbance": {"disturbance": "unmatched-sinusoidal"},
}
#: The disturbances' sizes: a matched input offset ``d`` (``w = B d``; the standard
#: deviation of a matched random one), an unmatched vector's norm, a random one's standard
#: deviation on every state, the sinusoid's frequency (Hz).
DISTURBANCE = {"matched": 0.5, "unmatched": 0.002, "random": 0.002, "frequency": 2.0}


def _base(steps: int) -> Scenario:
    """The paper's example with the study's cost weights."""
    scenario = load_scenario(paper_scenario_path()).with_overrides(steps=steps)
    n, m = scenario.plant.n_states, scenario.plant.n_inputs
    return scenario.with_overrides(analysis_weights=(WEIGHTS[0] * np.eye(n), WEIGHTS[1] * np.eye(m)))


def tune(base: Scenario, *, runs: int = 64, seed: int = 0, space: Any = None) -> dict[str, Any]:
    """Tune every controller of :data:`CONTROLLERS` for ``J`` on ``base``.

    Parameters
    ----------
    base : Scenario
        The nominal loop with its ``[analysis]`` weights.
    runs : int
        Common runs of the Monte Carlo objective.
    seed : int
        Their root seed.
    space : DesignSpace, optional
        Where PSMC's design searches (its default space by default).

    Returns
    -------
    dict
        ``controllers`` (name -> :class:`~cpsmc.control.controller.Controller`) and
        ``record`` (what was tuned, with each objective and radius), plain data.
    """
    from ..analysis.design import design
    from ..analysis.loop import loop_system
    from ..analysis.objective import CommonRuns, estimate
    from ..analysis.summary import scenario_system

    common = CommonRuns(seed, runs, base.steps)
    weights = base.analysis_weights
    assert weights is not None and base.network is not None
    with working("tuned-baselines: designing PSMC"):
        designed = design(base, margin=0.1, runs=runs, seed=seed, space=space)
    scenario = designed.scenario
    plain = scenario.with_overrides(H=0.0)
    controllers = {
        "PSMC (paper)": base.controller(),
        "PSMC (designed)": scenario.controller(),
        "PSMC (designed, H = 0)": plain.controller(),
    }
    # each controller's scenario and law, to rebuild it on another state (the actuator lag)
    sources: dict[str, tuple[Scenario, str]] = {
        "PSMC (paper)": (base, "PSMC"),
        "PSMC (designed)": (scenario, "PSMC"),
        "PSMC (designed, H = 0)": (plain, "PSMC"),
    }
    record: dict[str, Any] = {
        "PSMC (paper)": {
            "objective": estimate(base, common, weights).to_dict(),
            "spectral_radius": float(scenario_system(base).spectral_radius()),
        },
        "PSMC (designed)": {
            **{k: designed.to_dict()[k] for k in ("pole_radius", "sliding_poles", "q", "eps", "N", "M", "H")},
            "objective": designed.to_dict()["objective"],
            "spectral_radius": designed.spectral_radius,
            "reaching_radius": designed.reaching_radius,
        },
        "PSMC (designed, H = 0)": {"objective": estimate(plain, common, weights).to_dict()},
    }
    for label in ("PPC", "NPC"):
        tried: list[dict[str, Any]] = []
        for w in progress(BASELINE_WEIGHTS, what=f"tuned-baselines: {label}'s input weight"):
            trial = base.with_overrides(
                analysis_weights=(np.eye(base.plant.n_states), w * np.eye(base.plant.n_inputs))
            )
            controller = trial.baseline_controllers()[label]
            radius = float(loop_system(controller, base.network, None, "layer").spectral_radius())
            value = _objective(controller, base, common, weights) if radius <= 0.9 else math.inf
            tried.append({"R_u": w, "spectral_radius": radius, "objective": value, "controller": controller})
        best = min(tried, key=lambda t: t["objective"])
        controllers[f"{label} (tuned)"] = best["controller"]
        sources[f"{label} (tuned)"] = (
            base.with_overrides(
                analysis_weights=(np.eye(base.plant.n_states), best["R_u"] * np.eye(base.plant.n_inputs))
            ),
            label,
        )
        record[f"{label} (tuned)"] = {
            "R_u": best["R_u"],
            "objective": best["objective"],
            "spectral_radius": best["spectral_radius"],
            "tried": [{k: v for k, v in t.items() if k != "controller"} for t in tried],
        }
    return {"controllers": controllers, "record": record, "design": designed, "sources": sources}


def _on_actuator_state(scenario: Scenario, law: str) -> Any:
    """The controller of ``scenario`` (``law``: ``"PSMC"``, ``"PPC"`` or ``"NPC"``) written on
    ``z = [x; a]``, the actuator's states it does not model: its model is
    :func:`~cpsmc.model.latency.held_input_model`, its surface ``[C, 0]`` and its weights
    zero on ``a``, so that it computes from ``z`` what it computes from ``x``."""
    from ..model.latency import held_input_model, held_input_surface
    from ..model.sliding import SlidingSurface

    m = scenario.plant.n_inputs
    model = held_input_model(scenario.plant)
    assert scenario.analysis_weights is not None
    Q_x, R_u = scenario.analysis_weights
    on_z = scenario.with_overrides(
        plant=model,
        x0=np.concatenate([scenario.x0, np.zeros(m)]),
        surface=SlidingSurface(held_input_surface(scenario.surface.C, m), model),
        analysis_weights=(np.pad(Q_x, (0, m)), R_u),
    )
    return on_z.controller() if law == "PSMC" else on_z.baseline_controllers()[law]


def _objective(controller: Any, base: Scenario, common: Any, weights: tuple[np.ndarray, np.ndarray]) -> float:
    """``J`` of another controller on ``base``'s loop and the common runs (its mean): the
    links drawn from the runs' seeds as :class:`~cpsmc.analysis.objective.CommonRuns` draws
    them for PSMC."""
    assert base.network is not None
    x, u = _runs(controller, base, _traces(base.network, base.steps, common.seeds), None, None, None)
    return float(np.mean(stage_costs(x, u, weights)))


def _traces(network: Network, steps: int, seeds: list[Any]) -> list[Any]:
    return [network.sample(steps, np.random.default_rng(seed)) for seed in seeds]


def _runs(
    controller: Any,
    base: Scenario,
    traces: list[Any],
    plant: Any,
    disturbance: np.ndarray | None,
    limits: InputConstraints | None,
    metrics: bool = False,
    x0: np.ndarray | None = None,
) -> Any:
    """The closed loops of ``controller`` on the given link realizations (from ``x0``,
    ``base``'s by default)."""
    from ..sim.batch import simulate_batch
    from ..sim.records import LoopOptions

    result = simulate_batch(
        controller,
        base.x0 if x0 is None else x0,
        traces=traces,
        metrics=metrics,
        options=LoopOptions(
            plant=plant, disturbance=disturbance, actuator=limits, delay_free_reference=False,
            x_tolerance=base.x_tolerance,
        ),
    )  # fmt: skip
    return result if metrics else (result.x, result.u)


def _qp_runs(controller: Any, base: Scenario, traces: list[Any], limits: InputConstraints) -> Any:
    """The loops of ``controller`` as the QP of its cost under ``limits`` (input and rate),
    solved at every step with OSQP, one workspace per run (the actuator clips too)."""
    from dataclasses import replace
    from types import SimpleNamespace

    from ..qp.constrained import SolverConfig
    from ..sim.records import LoopOptions
    from ..sim.simulate import simulate

    constrained = replace(controller, constraints=limits, solver=SolverConfig("osqp"))
    runs = [
        simulate(
            constrained,
            base.x0,
            trace=trace,
            options=LoopOptions(delay_free_reference=False, x_tolerance=base.x_tolerance),
        )  # fmt: skip
        for trace in traces
    ]
    return SimpleNamespace(
        x=np.stack([r.x for r in runs]), u=np.stack([r.u for r in runs]), metrics=[r.metrics for r in runs]
    )


def _condition(base: Scenario, spec: dict[str, Any], runs: int, seed: int) -> dict[str, Any]:
    """What a condition changes: the simulated plant, the channels, the disturbance array
    and the actuator's limits."""
    from ..model.plant import Plant

    n, m, steps = base.plant.n_states, base.plant.n_inputs, base.steps
    assert base.network is not None
    plant, network, w, limits = None, base.network, None, None
    if "mismatch" in spec:  # independent relative errors of every entry, one fixed draw
        rng = np.random.default_rng([seed, 1])
        delta = spec["mismatch"]
        A = base.plant.A * (1.0 + delta * rng.uniform(-1.0, 1.0, base.plant.A.shape))
        B = base.plant.B * (1.0 + delta * rng.uniform(-1.0, 1.0, base.plant.B.shape))
        plant = Plant(A, B, base.plant.T)
    if "actuator_tau" in spec:  # the plant of z = [x; a]: every controller runs on z
        from ..model.actuator_lag import actuator_lag_plant

        plant = actuator_lag_plant(base.plant, spec["actuator_tau"])
    if "dropout_scale" in spec:
        network = scaled_network(network, spec["dropout_scale"])
    if "u_max" in spec:
        rate = spec.get("du_max", math.inf)
        limits = InputConstraints(m, u_min=-spec["u_max"], u_max=spec["u_max"], du_min=-rate, du_max=rate)
    kind = spec.get("disturbance")
    if kind is not None:
        B = base.plant.B
        k = np.arange(steps)
        if kind == "matched-constant":
            w = np.broadcast_to(B @ np.full(m, DISTURBANCE["matched"]), (runs, steps, n)).copy()
        elif kind.startswith("unmatched"):
            unmatched = DISTURBANCE["unmatched"] * np.linalg.svd(B)[0][:, m]  # a direction B cannot act on
            if kind == "unmatched-constant":
                size = np.ones((runs, steps))
            elif kind == "unmatched-random":  # Gaussian, of the unmatched size as standard deviation
                size = np.random.default_rng([seed, 4]).standard_normal((runs, steps))
            else:  # unmatched-sinusoidal
                size = np.broadcast_to(
                    np.sin(2.0 * np.pi * DISTURBANCE["frequency"] * k * base.plant.T), (runs, steps)
                )
            w = size[:, :, None] * unmatched
        elif kind == "random":
            w = DISTURBANCE["random"] * np.random.default_rng([seed, 2]).standard_normal((runs, steps, n))
        elif kind == "matched-random":  # w = B d(k), d(k) Gaussian of the matched size
            d = DISTURBANCE["matched"] * np.random.default_rng([seed, 3]).standard_normal((runs, steps, m))
            w = np.einsum("ij,rkj->rki", B, d)
        else:  # sinusoidal, matched
            wave = np.sin(2.0 * np.pi * DISTURBANCE["frequency"] * k * base.plant.T)
            w = np.broadcast_to(
                wave[:, None] * (B @ np.full(m, DISTURBANCE["matched"]))[None, :], (runs, steps, n)
            ).copy()
    return {"plant": plant, "network": network, "disturbance": w, "limits": limits}


def _statistic(metric: str, values: np.ndarray, axis: int = -1) -> np.ndarray:
    if metric in ("cost", "p_not_settling"):
        return np.mean(values, axis=axis)
    return np.median(values, axis=axis)


def _winner(
    metric: str, per_controller: dict[str, np.ndarray], rng: np.random.Generator, resamples: int = 2000
) -> dict[str, Any]:
    """The best controller on ``metric``, the runner-up, and the 95 % bootstrap interval
    of their paired difference (the same runs resampled for both); the win is clear when
    that interval excludes 0 and the two differ by more than :data:`PRACTICAL`."""
    estimates = {name: float(_statistic(metric, v)) for name, v in per_controller.items()}
    ranked = sorted(estimates, key=lambda name: (estimates[name], CONTROLLERS.index(name)))
    first, second = ranked[0], ranked[1]
    a, b = per_controller[first], per_controller[second]
    index = rng.integers(0, a.size, size=(resamples, a.size))
    with np.errstate(all="ignore"):
        difference = _statistic(metric, a[index]) - _statistic(metric, b[index])
        low, high = (float(v) for v in np.quantile(difference, [0.025, 0.975]))
    difference_ = estimates[first] - estimates[second]
    small = abs(difference_) <= PRACTICAL * max(abs(estimates[first]), abs(estimates[second]))
    return {
        "winner": first,
        "estimate": estimates[first],
        "runner_up": second,
        "runner_up_estimate": estimates[second],
        "difference": difference_,
        "low": low,
        "high": high,
        "clear": bool(high < 0.0) and not small,  # within 0.1 %: no win worth the name
    }


def run_tuned_baselines(
    out: Path,
    *,
    runs: int = 200,
    seed: int = 2019,
    tuning_runs: int = 64,
    space: Any = None,
    conditions: tuple[str, ...] = tuple(CONDITIONS),
    fmt: str = "png",
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the study into ``out``: ``tuning.json`` first (the tuned controllers), then per
    condition ``CONDITION.json`` as it finishes, then ``results.csv``, ``winners.csv`` and
    ``winners.md``, ``summary.json`` and ``winners.{fmt}``.

    Parameters
    ----------
    out : pathlib.Path
        The folder.
    runs : int
        Runs per condition (the same realizations for every controller).
    seed : int
        Root seed of the runs.
    tuning_runs : int
        Common runs of the tuning's objective.
    space : DesignSpace, optional
        Where PSMC's design searches.
    conditions : tuple of str
        Which of :data:`CONDITIONS`.
    fmt : str
        The figure's format (png, pdf or svg).
    say : callable
        Receives a line as each condition finishes.
    """
    unknown = sorted(set(conditions) - set(CONDITIONS))
    if unknown:
        raise ProblemError(f"{unknown[0]!r} is not a condition; conditions: {', '.join(CONDITIONS)}")
    check_format(fmt)
    out.mkdir(parents=True, exist_ok=True)
    base = _base(STEPS)
    weights = base.analysis_weights
    assert weights is not None
    tuned = tune(base, runs=tuning_runs, seed=0, space=space)
    write_json(out / "tuning.json", {"weights": {"Q_x": WEIGHTS[0], "R_u": WEIGHTS[1]}, "steps": STEPS,
                                     "controllers": tuned["record"], "versions": versions()})  # fmt: skip
    seeds = [np.random.SeedSequence(seed, spawn_key=(i,)) for i in range(runs)]
    horizon = STEPS * base.plant.T
    rows, winners, results = [], [], {}
    rng = np.random.default_rng(seed)
    chosen = {name: CONDITIONS[name] for name in conditions}
    for name, spec in progress(chosen.items(), total=len(chosen), what="tuned-baselines: conditions"):
        change = _condition(base, spec, runs, seed)
        traces = _traces(change["network"], STEPS, seeds)  # the same runs for every controller
        per: dict[str, dict[str, np.ndarray]] = {}
        for label, controller in tuned["controllers"].items():
            if spec.get("qp"):  # a QP per step and run: the first runs only (the same for all)
                result = _qp_runs(controller, base, traces[: spec["runs"]], change["limits"])
            elif "actuator_tau" in spec:
                on_z = _on_actuator_state(*tuned["sources"][label])
                start = np.concatenate([base.x0, np.zeros(base.plant.n_inputs)])
                result = _runs(on_z, base, traces, change["plant"], None, None, metrics=True, x0=start)
            else:
                result = _runs(controller, base, traces, change["plant"], change["disturbance"], change["limits"],
                               metrics=True)  # fmt: skip
            per[label] = per_run_metrics(result, weights, horizon)
        summary = {label: metric_intervals(values) for label, values in per.items()}
        results[name] = summary
        for label in CONTROLLERS:
            for metric, (estimate, low, high) in summary[label].items():
                rows.append([name, label, metric, estimate, low, high])
        for metric in METRICS:
            entry = _winner(metric, {label: per[label][metric] for label in CONTROLLERS}, rng)
            winners.append({"condition": name, "metric": metric, **entry})
        write_json(out / f"{_slug(name)}.json", {"condition": name, "change": spec, "results": summary})
        say(
            f"{name}: cost won by {next(w['winner'] for w in winners if w['condition'] == name and w['metric'] == 'cost')}"
        )
    write_table(out, "results", ["condition", "controller", "metric", "estimate", "low", "high"], rows)
    header = ["condition", "metric", "winner", "estimate", "runner_up", "runner_up_estimate", "difference", "low", "high", "clear"]  # fmt: skip
    write_table(out, "winners", header, [[w[k] for k in header] for w in winners])
    (out / "winners.md").write_text(_map(winners, tuple(chosen)), encoding="utf-8")
    counts = _counts(winners)
    summary_record = {
        "runs": runs,
        "seed": seed,
        "steps": STEPS,
        "conditions": chosen,
        "disturbance": DISTURBANCE,
        "metrics": METRICS,
        "wins": counts,
        "versions": versions(),
    }
    write_json(out / "summary.json", summary_record)
    _plot(winners, tuple(chosen), out / f"winners.{fmt}")
    return summary_record


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-").replace("--", "-")


def _counts(winners: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Per controller: the clear wins and all wins, over every condition and metric."""
    out = {label: {"clear": 0, "all": 0} for label in CONTROLLERS}
    for w in winners:
        out[w["winner"]]["all"] += 1
        out[w["winner"]]["clear"] += int(w["clear"])
    return out


def _format(value: float) -> str:
    return "inf" if not math.isfinite(value) else f"{value:.4g}"


def _map(winners: list[dict[str, Any]], conditions: tuple[str, ...]) -> str:
    """The map as a Markdown table: a row per condition, a column per metric; a clear win
    is the winner with its value and the runner-up's, a win that is not clear is written
    ``A ≈ B`` (the two best, not told apart)."""
    lines = [
        "| condition | " + " | ".join(METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for condition in conditions:
        cells = []
        for metric in METRICS:
            w = next(w for w in winners if w["condition"] == condition and w["metric"] == metric)
            if w["clear"]:
                cells.append(
                    f"**{w['winner']}** {_format(w['estimate'])} (next: {w['runner_up']} {_format(w['runner_up_estimate'])})"
                )
            else:
                cells.append(f"{w['winner']} ≈ {w['runner_up']} {_format(w['estimate'])}")
        lines.append(f"| {condition} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(winners: list[dict[str, Any]], conditions: tuple[str, ...], path: Path) -> Path:
    from matplotlib.colors import ListedColormap

    from ..io.plotting import pyplot, save_figure

    plt = pyplot()
    grid = np.array([[CONTROLLERS.index(next(w["winner"] for w in winners if w["condition"] == c and w["metric"] == m))
                      for m in METRICS] for c in conditions])  # fmt: skip
    clear = np.array([[next(w["clear"] for w in winners if w["condition"] == c and w["metric"] == m) for m in METRICS]
                      for c in conditions])  # fmt: skip
    fig, ax = plt.subplots(figsize=(9, 5.2))
    colours = ListedColormap(["#4c72b0", "#55a868", "#8172b2", "#c44e52", "#dd8452", "#dddddd"])
    shown = np.where(clear, grid, len(CONTROLLERS))  # a win that is not clear: grey
    ax.imshow(shown, cmap=colours, vmin=-0.5, vmax=len(CONTROLLERS) + 0.5, aspect="auto", alpha=0.85)
    for i, condition in enumerate(conditions):
        for j, metric in enumerate(METRICS):
            w = next(w for w in winners if w["condition"] == condition and w["metric"] == metric)
            text = w["winner"].replace(" (", "\n(") if clear[i, j] else f"{w['winner']}\n≈ {w['runner_up']}"
            ax.text(j, i, text, ha="center", va="center", fontsize=5.5)
    ax.set_xticks(range(len(METRICS)), list(METRICS), fontsize=7)
    ax.set_yticks(range(len(conditions)), list(conditions), fontsize=7)
    ax.set_title(
        "the clear winner of each metric under each condition (grey: the two best not told apart)", fontsize=9
    )
    fig.tight_layout()
    return save_figure(fig, path)
