"""``cpsmc stability-map SCENARIO --out DIR``: where the linearized loop stops being
mean-square stable as the model mismatch and the dropout probability grow, for PSMC
and #1, with Monte Carlo of the real loop at points of the grid, and how the delay
invariance behaves as ``N - M`` grows.

Everything is written as it is computed (CSV rows are flushed one by one), so an
interrupted run keeps what it did.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .._progress import progress
from .._records import Record
from .._validation import positive_int
from ..control.compensator import Compensation
from ..control.controller import Controller
from ..errors import CPSMCWarning, ProblemError
from ..io.output import versions, write_json
from ..io.plotting import check_format
from ..io.scenario import Scenario
from ..model.law import PSMCLaw
from ..model.plant import Plant
from ..model.prediction import PredictionModel
from ..model.reaching import make_reaching_law
from ..network.channel import DelayChain, Network
from ..network.constructors import lossy_link
from ..sim.batch import simulate_batch
from ..sim.metrics import Z95
from ..sim.records import LoopOptions
from ..sim.simulate import simulate
from .loop import analyze, layer_scale

__all__ = [
    "mismatched_plant",
    "stability_map",
    "write_stability_study",
    "StabilityPoint",
    "GrowthPoint",
    "StabilitySummary",
]

CONTROLLERS: dict[str, Compensation] = {"PSMC": "psmc", "#1": "hold"}


def mismatched_plant(plant: Plant, mismatch: float) -> Plant:
    """The simulated plant of the robustness study: ``A (1 + m)``, ``B (1 - m)``.

    Parameters
    ----------
    plant : Plant
        The nominal plant.
    mismatch : float
        ``m``: ``A (1 + m)``, ``B (1 - m)``.
    """
    return Plant(plant.A * (1.0 + mismatch), plant.B * (1.0 - mismatch), plant.T)


def lossy_network(dropout: float, tau_max: int = 2, rho_max: int = 2) -> Network:
    """Both links lossy: a fresh packet arrives with probability ``1 - dropout``."""
    P = np.asarray(lossy_link(tau_max, rho_max, 1.0 - dropout))
    return Network(
        DelayChain(tau_max, rho_max, P, "channel.ca.P"), DelayChain(tau_max, rho_max, P, "channel.sc.P")
    )


def _law(scenario: Scenario, N: int | None = None, M: int | None = None, H: Any = 0.0) -> PSMCLaw:
    reaching = make_reaching_law(
        scenario.law if scenario.law != "classic" else "chattering-free",
        scenario.q,
        scenario.eps,
        scenario.plant.T,
    )
    return PSMCLaw(
        PredictionModel(scenario.surface, scenario.N if N is None else N, scenario.M if M is None else M),
        reaching,
        Q=scenario.Q,
        R=scenario.R,
        H=H,
    )


@contextmanager
def _rows(path: Path, fields: Sequence[str]) -> Iterator[Any]:
    handle: TextIO
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(fields))
        writer.writeheader()

        def write(row: dict[str, Any]) -> None:
            writer.writerow(row)
            handle.flush()

        yield write


@dataclass(frozen=True)
class StabilityPoint(Record):
    """One point of the stability map (a row of ``stability.csv``).

    Attributes
    ----------
    controller : str
        PSMC or #1.
    mismatch : float
        The plant's relative error ``m``: ``A (1 + m)``, ``B (1 - m)``.
    dropout : float
        The dropout probability of each link.
    spectral_radius : float
        Of the second-moment operator of the linearized loop.
    reachable_spectral_radius : float
        The same on the states reached from the start.
    modes : int
        The reachable modes.
    """

    controller: str
    mismatch: float
    dropout: float
    spectral_radius: float
    reachable_spectral_radius: float
    modes: int


@dataclass(frozen=True)
class GrowthPoint(Record):
    """The Monte Carlo growth of ``E|x|^2`` at one point (a row of ``monte_carlo.csv``).

    Attributes
    ----------
    controller : str
        PSMC or #1.
    mismatch : float
        The plant's relative error.
    dropout : float
        The dropout probability of each link.
    runs : int
        Monte Carlo runs.
    steps : int
        Steps of each run.
    growth_per_step : float
        ``(mean |x(K)|^2 / |x(0)|^2)^(1/K)``.
    growth_low, growth_high : float
        The same at the ends of the mean's 95 % interval.
    median_growth_per_step : float
        The same for the median run.
    """

    controller: str
    mismatch: float
    dropout: float
    runs: int
    steps: int
    growth_per_step: float
    growth_low: float
    growth_high: float
    median_growth_per_step: float


@dataclass(frozen=True)
class StabilitySummary(Record):
    """``summary.json`` of ``cpsmc stability-map``.

    Attributes
    ----------
    mismatches : list of float
        The grid's model mismatches.
    dropouts : list of float
        The grid's dropout probabilities.
    monte_carlo : dict
        Runs, steps and seed of the Monte Carlo points.
    horizons : list of dict
        The horizon sweep: per ``(N, M)``, the invariance residual and the radii.
    scenario : dict
        The scenario.
    versions : dict
        Python, cpsmc and the packages that computed it.
    reaching_phase : dict
        PSMC without error feedback at a mismatch: the delay-free radii in the layer and
        the reaching phase, and the real loop from ``x0`` and from deep inside the layer.
    """

    mismatches: list[float]
    dropouts: list[float]
    monte_carlo: dict[str, int]
    horizons: list[dict[str, Any]]
    scenario: dict[str, Any]
    versions: dict[str, str]
    reaching_phase: dict[str, float]


def stability_map(
    scenario: Scenario, mismatches: Sequence[float], dropouts: Sequence[float], write: Any = None
) -> list[StabilityPoint]:
    """Spectral radii of the linearized loop (``H = 0``) of PSMC and #1 on the grid.

    ``write`` (optional) receives each point's row (a dict) as it is computed.

    Parameters
    ----------
    scenario : Scenario
        The plant, surface, law, ``x0`` and links.
    mismatches : sequence of float
        The mismatch values ``m``.
    dropouts : sequence of float
        The dropout probabilities of both links.
    write : callable, optional
        Called with each row as it is computed (so that a long map is written as it goes).
    """
    law = _law(scenario)
    rows = []
    grid = [(name, kind, dropout) for name, kind in CONTROLLERS.items() for dropout in dropouts]
    for name, kind, dropout in progress(grid, what="stability map (rows of the grid)"):
        controller = Controller(law, kind, name)
        network = lossy_network(dropout)
        for mismatch in mismatches:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CPSMCWarning)  # an unstable point is an answer here
                result = analyze(
                    controller, network, scenario.x0, 1, plant=mismatched_plant(scenario.plant, mismatch)
                )
            point = StabilityPoint(
                controller=name,
                mismatch=float(mismatch),
                dropout=float(dropout),
                spectral_radius=result.spectral_radius,
                reachable_spectral_radius=result.reachable_spectral_radius,
                modes=result.modes,
            )
            rows.append(point)
            if write is not None:
                write(point.to_dict())
    return rows


def monte_carlo_growth(
    controller: Controller, network: Network, plant: Plant, x0: np.ndarray, runs: int, steps: int, seed: int
) -> dict[str, float]:
    """``E|x(K)|^2 / |x(0)|^2`` per step, ``(.)^(1/K)``, from ``runs`` runs of the real
    loop started deep inside the boundary layer, with its 95% interval (normal on the
    mean). Rare long delays dominate the second moment, so the estimate is low-biased
    where the loop is unstable: it shows the trend, not the boundary."""
    scale = layer_scale(controller.law, x0, 1e-6)
    with np.errstate(over="ignore", invalid="ignore"):
        batch = simulate_batch(
            controller,
            x0 * scale,
            seeds=np.random.SeedSequence(seed).spawn(runs),
            network=network,
            steps=steps,
            metrics=False,
            options=LoopOptions(plant=plant, delay_free_reference=False),
        )
        ratio = np.sum(batch.x[:, -1] ** 2, axis=1) / np.sum((x0 * scale) ** 2)
    ratio = np.where(np.isfinite(ratio), ratio, np.inf)
    mean = float(np.mean(ratio))
    half = float(Z95 * np.std(ratio, ddof=1) / np.sqrt(runs)) if np.all(np.isfinite(ratio)) else np.inf
    root = 1.0 / steps
    return {
        "growth_per_step": mean**root,
        "growth_low": max(mean - half, 0.0) ** root,
        "growth_high": (mean + half) ** root,
        "median_growth_per_step": float(np.median(ratio)) ** root,
    }


def horizon_sweep(
    scenario: Scenario, horizons: Sequence[tuple[int, int]], write: Any = None
) -> list[dict[str, Any]]:
    """The delay invariance as ``N - M`` grows, perfect model, scenario's channels.

    ``invariance_residual`` is ``max_a max|G_a - G_0 (A - B G_0)^a| / max|G_0|`` over the
    applied delays ``a`` of the channels, in exact rational arithmetic: zero exactly when
    entry ``a`` of a sequence is the input the delay-free loop applies ``a`` steps later.
    """
    if scenario.network is None:
        raise ProblemError(f"{scenario.source}: the horizon sweep needs a [channel] table")
    rows = []
    plant = scenario.plant
    for N, M in horizons:
        law = _law(scenario, N, M, H=scenario.H)
        controller = Controller(law, "psmc")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CPSMCWarning)
            result = analyze(controller, scenario.network, scenario.x0, 60)
        gain, m = law.gain @ law.prediction.Phi, law.prediction.m
        closed = plant.A - plant.B @ gain[:m]
        # exact (rational) residuals, relative to |G_0|: 0 exactly where the invariance holds
        residual = max(result.invariance_residuals.values()) / float(np.abs(gain[:m]).max())
        row = {
            "N": N,
            "M": M,
            "largest_applied_delay": result.history,
            "invariance_residual": residual,
            "spectral_radius": result.spectral_radius,
            "reachable_spectral_radius": result.reachable_spectral_radius,
            "nominal_radius": float(np.max(np.abs(np.linalg.eigvals(closed)))) ** 2,
            "E_x2_at_30": float(result.second_moment[30]),
        }
        rows.append(row)
        if write is not None:
            write(row)
    return rows


def write_stability_study(
    scenario: Scenario,
    out: Path,
    mismatches: Sequence[float],
    dropouts: Sequence[float],
    runs: int = 300,
    steps: int = 100,
    seed: int = 2019,
    fmt: str = "png",
    horizons: Sequence[tuple[int, int]] = (
        (12, 12),
        (12, 9),
        (12, 6),
        (12, 3),
        (9, 9),
        (9, 6),
        (9, 3),
        (6, 6),
        (6, 3),
    ),
) -> dict[str, Any]:
    """Run the study and write ``stability.csv``, ``monte_carlo.csv``,
    ``horizons.csv``, ``summary.json`` and the figures ``boundary.{fmt}`` and
    ``reaching_phase.{fmt}`` into ``out``.

    Parameters
    ----------
    scenario : Scenario
        The plant, surface, law, ``x0`` and links.
    out : pathlib.Path
        The output folder.
    mismatches : sequence of float
        The mismatch values ``m``.
    dropouts : sequence of float
        The dropout probabilities of both links.
    runs : int
        Monte Carlo runs per point.
    steps : int
        Steps of each run.
    seed : int
        Master seed of the Monte Carlo runs.
    fmt : {"png", "pdf", "svg"}
        Format of the figures.
    horizons : sequence of (int, int)
        The ``(N, M)`` pairs of the invariance sweep.
    """
    check_format(fmt)
    runs = positive_int(runs, "runs", minimum=2)
    steps = positive_int(steps, "steps")
    if scenario.network is None:
        raise ProblemError(
            f"{scenario.source}: the study needs a [channel] table (the horizon sweep's channels)"
        )
    grid_m, grid_q = np.asarray(mismatches, dtype=float), np.asarray(dropouts, dtype=float)
    if grid_m.ndim != 1 or grid_m.size < 2 or np.any(grid_m <= -1) or np.any(grid_m >= 1):
        raise ProblemError("mismatches must hold at least two values in (-1, 1)")
    if grid_q.ndim != 1 or grid_q.size < 2 or np.any(grid_q < 0) or np.any(grid_q >= 1):
        raise ProblemError("dropouts must hold at least two probabilities in [0, 1)")
    out.mkdir(parents=True, exist_ok=True)
    fields = [f.name for f in dataclass_fields(StabilityPoint)]
    with _rows(out / "stability.csv", fields) as write:
        grid = stability_map(scenario, grid_m.tolist(), grid_q.tolist(), write)
    law = _law(scenario)
    points = [
        (m, q) for q in grid_q[:: max(1, grid_q.size // 3)] for m in grid_m[:: max(1, grid_m.size // 4)]
    ]
    mc_rows = []
    mc_fields = [f.name for f in dataclass_fields(GrowthPoint)]
    with _rows(out / "monte_carlo.csv", mc_fields) as write:
        for name, kind in CONTROLLERS.items():
            for mismatch, dropout in progress(points, what=f"Monte Carlo near the boundary ({name})"):
                point = GrowthPoint(
                    controller=name,
                    mismatch=float(mismatch),
                    dropout=float(dropout),
                    runs=runs,
                    steps=steps,
                    **monte_carlo_growth(
                        Controller(law, kind, name),
                        lossy_network(dropout),
                        mismatched_plant(scenario.plant, mismatch),
                        scenario.x0,
                        runs,
                        steps,
                        seed,
                    ),
                )
                mc_rows.append(point)
                write(point.to_dict())
    horizon_fields = [
        "N",
        "M",
        "largest_applied_delay",
        "invariance_residual",
        "spectral_radius",
        "reachable_spectral_radius",
        "nominal_radius",
        "E_x2_at_30",
    ]
    with _rows(out / "horizons.csv", horizon_fields) as write:
        sweep = horizon_sweep(scenario, horizons, write)
    from .figures import plot_stability_map

    boundary = plot_stability_map(grid, mc_rows, out / f"boundary.{fmt}")
    reaching = _reaching_phase_figure(scenario, out / f"reaching_phase.{fmt}", seed)
    summary = StabilitySummary(
        mismatches=grid_m.tolist(),
        dropouts=grid_q.tolist(),
        monte_carlo={"runs": runs, "steps": steps, "seed": seed},
        horizons=sweep,
        scenario=scenario.to_dict(),
        versions=versions(),
        reaching_phase=reaching["summary"]["reaching_phase"],
    )
    write_json(out / "summary.json", summary.to_dict())
    return {
        "grid": grid,
        "monte_carlo": mc_rows,
        "horizons": sweep,
        "figures": [boundary, reaching["figure"]],
    }


def _reaching_phase_figure(
    scenario: Scenario, path: Path, seed: int, mismatch: float = 0.1, steps: int = 300
) -> dict[str, Any]:
    """PSMC without error feedback at ``mismatch``: the real loop from ``x0`` and from
    ``1e-6 x0`` on one channel realization, and the delay-free linear loop of the
    reaching phase (exponential reference, linear in ``s``) beside the layer's."""
    from .figures import plot_reaching_phase

    law = _law(scenario)
    controller = Controller(law, "psmc")
    plant = mismatched_plant(scenario.plant, mismatch)
    runs = {}
    for label, factor in (("x0", 1.0), ("1e-6 x0", 1e-6)):
        with np.errstate(over="ignore", invalid="ignore"):
            result = simulate(
                controller,
                scenario.x0 * factor,
                steps=steps,
                network=scenario.network,
                rng=seed,
                options=LoopOptions(plant=plant, delay_free_reference=False),
            )
        runs[label] = {
            "x_inf": np.max(np.abs(result.x), axis=1) / factor,
            "s_over_eta": np.max(np.abs(result.s), axis=1) / law.reaching.eta,
        }
    model = law.prediction
    N, p = model.N, model.C.shape[0]
    decay = 1.0 - law.reaching.q * scenario.plant.T
    Lam = np.vstack([decay ** (i + 1) * np.eye(p) for i in range(N)])
    m = model.m
    layer_gain = (law.gain @ model.Phi)[:m]
    reaching_gain = (law.gain @ (model.Phi - Lam @ model.C))[:m]
    radii = {
        name: float(np.max(np.abs(np.linalg.eigvals(plant.A - plant.B @ g))))
        for name, g in (("layer", layer_gain), ("reaching_phase", reaching_gain))
    }
    figure = plot_reaching_phase(scenario.plant.T * np.arange(steps + 1), runs, radii, mismatch, path)
    return {
        "figure": figure,
        "summary": {
            "reaching_phase": {
                "mismatch": mismatch,
                "delay_free_radius_in_the_layer": radii["layer"],
                "delay_free_radius_of_the_reaching_phase": radii["reaching_phase"],
                "x_inf_at_end_from_x0": float(runs["x0"]["x_inf"][-1]),
                "x_inf_at_end_from_1e-6_x0": float(runs["1e-6 x0"]["x_inf"][-1]),
                "smallest_s_over_eta_from_x0": float(np.min(runs["x0"]["s_over_eta"])),
            }
        },
    }
