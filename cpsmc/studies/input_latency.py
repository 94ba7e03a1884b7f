"""What ignoring the actuator's input latency costs (``cpsmc study input-latency``).

The network runs (``cpsmc network``) read the actuator's sequences at ``kT + 0.7 T``:
``u(k)`` acts from there on, not from ``kT`` as the discrete plant (1) assumes. The
scenario option ``[plant] input_latency`` models it exactly (:mod:`cpsmc.model.latency`);
this study measures, on a plant that has a continuous-time model, what a controller that
ignores it loses.

Plant: the double integrator of ``cpsmc init --plant double-integrator`` given by its
continuous ``dx/dt = [[0, 1], [0, 0]] x + [0; 1] u`` (``T = 10 ms``, ``x0 = [1, 0]``, the
sliding pole 0.9, ``q = 8``, ``eps = 0.5``, ``N = 12``, ``M = 9``), the paper's two chains
composed by timestamp. For each latency ``tau = f T``, ``f`` in :data:`FRACTIONS`, the
simulated plant has the latency and two laws run on the same :data:`RUNS` realizations
of the links (common random numbers), with and without error feedback (``H = 1``, the
starter's, and ``H = 0``):

- *modelled*: the law predicts with the plant of ``z = [x; u(k-1)]``;
- *ignored*: the law predicts with the zero-order-hold plant, as if ``tau = 0``.

Per loop: the mean-square radius of the loop inside the boundary layer and in the
reaching phase (exact, :func:`~cpsmc.analysis.loop.loop_system`), ``J = E sum_k x'x +
1e-4 u'u`` over :data:`STEPS` steps with its 95 % interval, the medians of the settling
time, IAE and TV(u), and P(not settling); per latency and ``H`` the paired difference
``J(ignored) - J(modelled)`` with its interval.

The paper's own plant has no continuous-time model (its ``A`` has an eigenvalue near
``-0.86``, so no real ``A_c`` has ``e^{A_c T} = A``): there the latency cannot be modelled
from the data the paper gives, which is why this study uses another plant.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from .._progress import progress
from ..analysis.objective import CommonRuns
from ..io.output import versions, write_json, write_table
from ..io.plotting import check_format
from ..io.scenario import Scenario, parse_scenario
from ..io.starter import starter_scenario
from .run_metrics import mean_interval, metric_intervals, per_run_metrics

__all__ = ["FRACTIONS", "RUNS", "STEPS", "latency_scenario", "run_input_latency"]

#: The latencies, as fractions of the period ``T``.
FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
#: Steps of each run and of the cost (3 s).
STEPS = 300
#: Common runs per loop.
RUNS = 200
#: ``(Q_x, R_u)`` scalars of the cost.
WEIGHTS = (1.0, 1e-4)
#: The error-feedback gains compared.
GAINS = (1.0, 0.0)
#: The continuous-time double integrator.
A_C = [[0.0, 1.0], [0.0, 0.0]]
B_C = [[0.0], [1.0]]
#: The columns of results.csv.
COLUMNS = (
    "fraction",
    "latency_s",
    "H",
    "law",
    "spectral_radius",
    "reaching_radius",
    "cost",
    "cost_low",
    "cost_high",
    "diverged",
    "settling_time",
    "p_not_settling",
    "iae_x",
    "tv_u",
)


def latency_scenario(fraction: float, in_model: bool, H: float = 1.0, steps: int = STEPS) -> Scenario:
    """The study's loop with the input applied ``fraction T`` into each period.

    Parameters
    ----------
    fraction : float
        ``tau / T`` in ``[0, 1)``.
    in_model : bool
        Whether the law predicts with the latency.
    H : float
        The error-feedback gain ``H_p = H I``.
    steps : int
        Steps of a run.

    Returns
    -------
    Scenario
        At ``fraction = 0`` the plain zero-order-hold loop (both laws are the same).
    """
    data = tomllib.loads(starter_scenario("double-integrator"))
    T = data["plant"]["T"]
    data["plant"].update(A=A_C, B=B_C, continuous=True)
    if fraction > 0:
        data["plant"].update(input_latency=fraction * T, latency_in_model=in_model)
    data["channel"]["compose"] = "timestamp"
    data["controller"]["H"] = H
    data["simulation"]["steps"] = steps
    data["analysis"] = {"Q_x": WEIGHTS[0], "R_u": WEIGHTS[1]}
    label = "modelled" if in_model else "ignored"
    return parse_scenario(data, source=f"input-latency (tau = {fraction:g} T, {label}, H = {H:g})")


def _loop(scenario: Scenario, common: CommonRuns) -> dict[str, Any]:
    """One loop's radii, cost and metrics on the common runs."""
    from ..analysis.summary import scenario_system
    from ..sim.batch import simulate_batch
    from ..sim.records import LoopOptions

    assert scenario.network is not None and scenario.analysis_weights is not None
    radius = float(scenario_system(scenario).spectral_radius())
    reaching = float(scenario_system(scenario, "reaching").spectral_radius())
    with np.errstate(all="ignore"):
        result = simulate_batch(
            scenario.controller(),
            scenario.x0,
            seeds=common.seeds,
            network=scenario.network,
            steps=common.steps,
            options=LoopOptions(plant=scenario.true_plant, delay_free_reference=False),
        )
    values = per_run_metrics(result, scenario.analysis_weights, common.steps * scenario.plant.T)
    return {
        "spectral_radius": radius,
        "reaching_radius": reaching,
        "per_run": values,
        "summary": metric_intervals(values),
        "diverged": int(np.sum(~np.isfinite(values["cost"]))),
    }


def run_input_latency(
    out: Path,
    *,
    runs: int = RUNS,
    fractions: tuple[float, ...] = FRACTIONS,
    gains: tuple[float, ...] = GAINS,
    steps: int = STEPS,
    seed: int = 0,
    fmt: str = "png",
    say: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the study and write ``results.csv`` / ``.md`` (one row per loop, as they come),
    ``summary.json`` and ``cost.{fmt}`` into ``out``.

    Parameters
    ----------
    out : pathlib.Path
        The folder (created).
    runs : int
        Common runs per loop.
    fractions : tuple of float
        The latencies ``tau / T``.
    gains : tuple of float
        The error-feedback gains ``H``.
    steps : int
        Steps of a run.
    seed : int
        Root seed of the common runs.
    fmt : str
        The figure's format (png, pdf or svg).
    say : callable, optional
        Receives a line per loop.

    Returns
    -------
    dict
        The summary.
    """
    check_format(fmt)
    out.mkdir(parents=True, exist_ok=True)
    common = CommonRuns(seed, runs, steps)
    rows: list[list[Any]] = []
    loops: list[dict[str, Any]] = []
    cases = [(f, H) for H in gains for f in fractions]
    base = latency_scenario(0.0, True, steps=steps)
    T = base.plant.T
    for fraction, H in progress(cases, what="input-latency: latencies and gains"):
        per_law = {}
        for in_model in (True, False):
            label = "modelled" if in_model else "ignored"
            loop = _loop(latency_scenario(fraction, in_model, H, steps), common)
            per_law[label] = loop
            s = loop["summary"]
            rows.append(
                [fraction, fraction * T, H, label, loop["spectral_radius"], loop["reaching_radius"],
                 *s["cost"], loop["diverged"], s["settling_time"][0], s["p_not_settling"][0],
                 s["iae_x"][0], s["tv_u"][0]]
            )  # fmt: skip
            write_table(out, "results", COLUMNS, rows)  # as they come: nothing is lost to a stop
            if say is not None:
                say(
                    f"tau = {fraction:g} T, H = {H:g}, {label}: radius {loop['spectral_radius']:.4f}, "
                    f"J = {s['cost'][0]:.6g}, P(not settling) = {s['p_not_settling'][0]:.3f}"
                )
        modelled, ignored = per_law["modelled"], per_law["ignored"]
        loops.append(
            {
                "fraction": fraction,
                "H": H,
                **{
                    label: {
                        "spectral_radius": per_law[label]["spectral_radius"],
                        "reaching_radius": per_law[label]["reaching_radius"],
                        "diverged": per_law[label]["diverged"],
                        **per_law[label]["summary"],
                    }
                    for label in ("modelled", "ignored")
                },
                "cost_of_ignoring": mean_interval(ignored["per_run"]["cost"] - modelled["per_run"]["cost"]),
            }
        )
    summary = {
        "plant": {"A_c": A_C, "B_c": B_C, "T": T, "x0": base.x0.tolist()},
        "weights": {"Q_x": WEIGHTS[0], "R_u": WEIGHTS[1]},
        "runs": runs,
        "steps": steps,
        "seed": seed,
        "loops": loops,
        "by_key": {f"{loop['fraction']:g}/H={loop['H']:g}": loop for loop in loops},
        "versions": versions(()),
    }
    write_json(out / "summary.json", summary)
    _figure(out / f"cost.{fmt}", loops)
    return summary


def _figure(path: Path, loops: list[dict[str, Any]]) -> None:
    """The cost and the layer's radius against the latency, per law and gain."""
    from ..io.plotting import pyplot, save_figure

    plt = pyplot()
    fig, (ax_cost, ax_radius) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for H, style in zip(sorted({loop["H"] for loop in loops}, reverse=True), ("-", "--"), strict=False):
        chosen = [loop for loop in loops if loop["H"] == H]
        f = np.array([loop["fraction"] for loop in chosen])
        for label, color in (("modelled", "C0"), ("ignored", "C3")):
            cost = np.array([loop[label]["cost"] for loop in chosen])  # mean, low, high
            finite = np.isfinite(cost[:, 0])
            ax_cost.errorbar(
                f[finite],
                cost[finite, 0],
                yerr=np.abs(cost[finite, 1:].T - cost[finite, 0]),
                fmt=style,
                marker="o",
                color=color,
                capsize=3,
                label=f"{label}, H = {H:g}",
            )
            radius = [loop[label]["spectral_radius"] for loop in chosen]
            ax_radius.plot(f, radius, style, marker="o", color=color, label=f"{label}, H = {H:g}")
    ax_cost.set_yscale("log")
    ax_cost.set_xlabel("input latency tau / T")
    ax_cost.set_ylabel("J = E sum x'x + 1e-4 u'u")
    ax_cost.set_title("expected cost, 95 % intervals (a diverging loop: no point)")
    ax_radius.axhline(1.0, color="k", lw=0.8, ls=":")
    ax_radius.set_xlabel("input latency tau / T")
    ax_radius.set_ylabel("mean-square spectral radius (layer)")
    ax_radius.set_title("the loop's mean-square radius (>= 1: unstable)")
    for ax in (ax_cost, ax_radius):
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    save_figure(fig, path)
