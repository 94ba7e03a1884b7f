"""The analysis's figures: the exact second moment against Monte Carlo, the stability
map, the reaching phase and the design's trade-offs, drawn from the analysis's typed
results (matplotlib is imported only when one is drawn)."""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._records import Record
from ..io.plotting import pyplot, save_figure
from ..sim.metrics import Z95
from .loop import MeanSquareAnalysis

if TYPE_CHECKING:
    from .study import GrowthPoint, StabilityPoint

__all__ = [
    "MonteCarloMoment",
    "plot_second_moment",
    "plot_stability_map",
    "plot_reaching_phase",
    "plot_cost_curves",
    "FLOOR",
]


#: The smallest value a double holds to its full 53 bits (``tiny / eps``, about 1e-292):
#: below it ``|x|^2`` loses precision into the subnormal numbers, so neither curve of the
#: second moment is drawn or compared there.
FLOOR = float(np.finfo(float).tiny / np.finfo(float).eps)


@dataclass(frozen=True)
class MonteCarloMoment(Record):
    """``E|x(k)|^2`` of the real loop over Monte Carlo runs (``monte_carlo`` in
    ``analysis.json``).

    Attributes
    ----------
    runs : int
        The number of runs.
    seed : int
        The seed their SeedSequence spawns from.
    x0_scale : float
        The factor the start was scaled by (deep inside the boundary layer); the curves
        are scaled back to ``x0``.
    mean : numpy.ndarray
        ``(K + 1,)`` the runs' mean of ``|x(k)|^2``.
    ci95_half_width : numpy.ndarray
        ``(K + 1,)`` the half width of its 95 % confidence interval.
    departs_at_step : int or None
        The first step at which the mean is off the exact curve by more than a factor 10.
    max_log10_gap : float or None
        The largest gap, in orders of magnitude, over the steps where both are comparable.
    departs_above : bool or None
        Whether the mean lies above the exact curve where it departs (None: it does not).
    comparable_until_step : int or None
        The last step at which both curves are above :data:`FLOOR`, the smallest value a
        double holds to full precision; past it they are not compared (None: every step
        is comparable).
    """

    runs: int
    seed: int
    x0_scale: float
    mean: np.ndarray
    ci95_half_width: np.ndarray
    departs_at_step: int | None
    max_log10_gap: float | None
    departs_above: bool | None
    comparable_until_step: int | None

    @classmethod
    def of(cls, exact: np.ndarray, squares: np.ndarray, seed: int, x0_scale: float) -> MonteCarloMoment:
        """The mean, band and agreement of ``squares`` (``(runs, K + 1)``) with ``exact``."""
        runs = squares.shape[0]
        mean = np.nanmean(squares, axis=0)
        half = Z95 * np.nanstd(squares, axis=0, ddof=1) / np.sqrt(runs)
        both = (exact > FLOOR) & (mean > FLOOR) & np.isfinite(mean)
        gap = np.full(exact.shape, np.nan)
        gap[both] = np.log10(mean[both] / exact[both])
        off = np.flatnonzero(np.abs(np.nan_to_num(gap)) > 1.0)
        lost = np.flatnonzero(~both)
        return cls(
            runs=runs,
            seed=seed,
            x0_scale=x0_scale,
            mean=mean,
            ci95_half_width=half,
            departs_at_step=int(off[0]) if off.size else None,
            max_log10_gap=float(np.nanmax(np.abs(gap))) if both.any() else None,
            departs_above=bool(gap[off[0]] > 0) if off.size else None,
            comparable_until_step=int(lost[0]) - 1 if lost.size else None,
        )

    def to_dict(self) -> dict[str, Any]:
        """The record with its arrays as lists."""
        data = super().to_dict()
        data["mean"], data["ci95_half_width"] = self.mean.tolist(), self.ci95_half_width.tolist()
        return data


def plot_second_moment(
    analysis: MeanSquareAnalysis, monte_carlo: MonteCarloMoment, T: float, path: Path, title: str = ""
) -> Path:
    """``E|x(k)|^2``: the exact curve of ``analysis``, and the Monte Carlo mean of the real
    loop with its 95% band (log axis), the step where they part marked.

    Parameters
    ----------
    analysis : MeanSquareAnalysis
        Its ``second_moment`` is the exact curve.
    monte_carlo : MonteCarloMoment
        The runs' mean, band and agreement.
    T : float
        Sampling period (s).
    path : pathlib.Path
        The figure file.
    title : str
        Figure title.
    """
    plt = pyplot()
    exact, mean, half = analysis.second_moment, monte_carlo.mean, monte_carlo.ci95_half_width
    t = T * np.arange(exact.size)
    fig, ax = plt.subplots(figsize=(8, 4))

    def shown(values: np.ndarray) -> np.ndarray:  # a log axis, clipped at the precision floor
        return np.where(values > FLOOR, values, np.nan)

    lower = mean - half
    # on a log axis a band that reaches 0 has no lower edge: there only its top is drawn
    ax.fill_between(
        t,
        shown(lower),
        shown(mean + half),
        where=lower > FLOOR,
        color="C1",
        alpha=0.3,
        label="Monte Carlo, 95% band",
    )
    ax.plot(t, shown(mean + half), color="C1", lw=0.6, ls="--", label="top of the 95% band")
    ax.plot(t, shown(mean), color="C1", lw=1.0, label="Monte Carlo mean")
    ax.plot(t, shown(exact), color="C0", lw=1.8, label="exact")
    ax.set_yscale("log")
    _decade_ticks(ax, [shown(exact), shown(mean), shown(mean + half)])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("E|x(k)|^2")
    notes = []
    if monte_carlo.departs_at_step is not None:
        k = monte_carlo.departs_at_step
        ax.axvline(k * T, color="0.4", lw=0.8, ls=":")
        where = "above" if monte_carlo.departs_above else "below"
        why = (
            "the sample holds long-delay paths more often than they occur"
            if monte_carlo.departs_above
            else "a finite sample does not draw the rare long-delay paths that carry the mean"
        )
        notes.append(
            f"Monte Carlo within a factor 10 of the exact curve up to step {k - 1}; from there {where} it, "
            f"by a factor up to 1e{monte_carlo.max_log10_gap:.0f}: {why} (docs/analysis.md)"
        )
    if monte_carlo.comparable_until_step is not None:
        k = monte_carlo.comparable_until_step
        ax.axvline((k + 1) * T, color="0.6", lw=0.8, ls="-.")
        notes.append(
            f"after step {k} a curve is below {FLOOR:.0e}, where a double loses precision: not drawn, not compared"
        )
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=8)
    # the notes as a caption under the axes, wrapped to the figure's width
    caption = "\n".join(textwrap.fill(note, 150) for note in notes)
    lines = caption.count("\n") + 1 if caption else 0
    fig.set_size_inches(8, 4 + 0.16 * lines)
    bottom = 0.16 * lines / (4 + 0.16 * lines)
    if caption:
        fig.text(0.01, 0.01, caption, ha="left", va="bottom", fontsize=7)
    fig.tight_layout(rect=(0, bottom + 0.01 if caption else 0, 1, 1))
    return save_figure(fig, path)


def _decade_ticks(ax: Any, curves: Sequence[np.ndarray]) -> None:
    """Major ticks of a log axis at whole decades, a round number of decades apart
    (1, 2, 5, 10, 20, 50 or 100) so that there are at most 8, over the curves' range."""
    from matplotlib.ticker import FixedLocator, LogFormatterSciNotation, NullLocator

    values = np.concatenate([c[np.isfinite(c) & (c > 0)] for c in curves] or [np.ones(1)])
    if values.size == 0:
        return
    low, high = math.floor(np.log10(values.min())), math.ceil(np.log10(values.max()))
    step = next((s for s in (1, 2, 5, 10, 20, 50, 100) if (high - low) / s <= 8), 100)
    first = math.floor(low / step) * step
    ax.set_ylim(10.0**first, 10.0 ** max(high, first + 1))
    ax.yaxis.set_major_locator(FixedLocator([10.0**e for e in range(first, high + step, step)]))
    ax.yaxis.set_major_formatter(LogFormatterSciNotation())
    if step > 1:
        ax.yaxis.set_minor_locator(NullLocator())


def plot_stability_map(
    grid: Sequence[StabilityPoint], monte_carlo: Sequence[GrowthPoint], path: Path
) -> Path:
    """One panel per controller: the spectral radius of the linearized loop over model
    mismatch and dropout probability, its level 1 (the mean-square stability
    boundary), and at Monte Carlo points of the real loop its sampled growth of
    ``E|x|^2`` per step on the same colour scale.

    Parameters
    ----------
    grid : sequence of StabilityPoint
        The map (:func:`~cpsmc.analysis.study.stability_map`).
    monte_carlo : sequence of GrowthPoint
        The sampled growth at some of its points.
    path : pathlib.Path
        The figure file.
    """
    plt = pyplot()
    names = list(dict.fromkeys(point.controller for point in grid))
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        rows = [point for point in grid if point.controller == name]
        mismatch = np.unique([point.mismatch for point in rows])
        dropout = np.unique([point.dropout for point in rows])
        radius = np.full((dropout.size, mismatch.size), np.nan)
        for point in rows:
            radius[np.searchsorted(dropout, point.dropout), np.searchsorted(mismatch, point.mismatch)] = (
                point.reachable_spectral_radius
            )
        filled = ax.contourf(
            mismatch,
            dropout,
            radius,
            levels=np.linspace(0.0, max(1.6, np.nanmax(radius)), 17),
            cmap="viridis",
        )
        ax.contour(mismatch, dropout, radius, levels=[1.0], colors="red", linewidths=2.0)
        fig.colorbar(filled, ax=ax, label="spectral radius (reachable)")
        points = [point for point in monte_carlo if point.controller == name]
        if points:  # the sampled growth per step on the same colour scale, edged to stand out
            ax.scatter(
                [point.mismatch for point in points],
                [point.dropout for point in points],
                c=[point.growth_per_step for point in points],
                cmap="viridis",
                norm=filled.norm,
                s=70,
                edgecolors="white",
                linewidths=1.5,
                clip_on=False,
                zorder=3,
            )
        ax.margins(0.03)
        ax.set_xlabel("model mismatch m (A (1 + m), B (1 - m))")
        ax.set_ylabel("dropout probability per link")
        ax.set_title(f"{name}, H = 0: red = mean-square stability boundary", fontsize=9)
    fig.suptitle(
        "dots: (mean |x(K)|^2 / |x0|^2)^(1/K) over Monte Carlo runs of the real loop, same colour scale",
        fontsize=8,
    )
    fig.tight_layout()
    return save_figure(fig, path)


def plot_reaching_phase(
    t: np.ndarray,
    runs: Mapping[str, Mapping[str, np.ndarray]],
    radii: Mapping[str, float],
    mismatch: float,
    path: Path,
) -> Path:
    """``||x||_inf`` (scaled back to ``x0``) and ``||s||_inf / eta`` of one realization
    started at ``x0`` and deep inside the boundary layer.

    Parameters
    ----------
    t : numpy.ndarray
        ``(K + 1,)`` time in seconds.
    runs : mapping
        Per start's label, ``x_inf`` and ``s_over_eta``, ``(K + 1,)`` each.
    radii : mapping
        The delay-free spectral radii ``layer`` and ``reaching_phase``.
    mismatch : float
        The plant's relative error, for the title.
    path : pathlib.Path
        The figure file.
    """
    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i, (label, run) in enumerate(runs.items()):
        top.semilogy(t, run["x_inf"], color=f"C{i}", label=f"from {label} (rescaled to x0)")
        bottom.semilogy(t, run["s_over_eta"], color=f"C{i}", label=f"from {label}")
    bottom.axhline(1.0, color="k", lw=0.8, ls="--", label="boundary layer |s| = eta")
    top.set_ylabel("||x(k)||_inf")
    bottom.set_ylabel("||s(k)||_inf / eta")
    bottom.set_xlabel("t (s)")
    top.legend(fontsize=8)
    bottom.legend(fontsize=8)
    top.set_title(
        f"PSMC, H = 0, mismatch {mismatch:g}: delay-free spectral radius {radii['layer']:.3f} in the "
        f"layer, {radii['reaching_phase']:.3f} in the reaching phase",
        fontsize=9,
    )
    fig.tight_layout()
    return save_figure(fig, path)


def plot_cost_curves(
    panels: Sequence[tuple[Sequence[tuple[Any, ...]], str, float]],
    path: Path,
    title: str = "",
    ylabel: str = "exact expected cost",
) -> Path:
    """Side-by-side panels of a cost against a parameter, each with its chosen value
    dotted (``cpsmc design``'s trade-offs).

    Parameters
    ----------
    panels : sequence of (points, x label, chosen x)
        ``points`` are ``(x, cost)`` pairs, or ``(x, cost, half-width)`` triples drawn
        with their intervals, or ``(x, cost, half-width, admissible)``: a point that is
        not admissible is drawn as an open grey marker and left out of the line.
    path : pathlib.Path
        The figure file.
    title : str
        Figure title.
    ylabel : str
        What the cost is.
    """
    from matplotlib.ticker import ScalarFormatter

    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.6), squeeze=False)
    for ax, (points, label, chosen) in zip(axes[0], panels, strict=True):
        ax.axvline(chosen, color="C3", lw=0.8, ls=":")
        ax.set_xlabel(label)
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", lw=0.3)
        kept = [p for p in points if len(p) < 4 or p[3]]
        rejected = [p for p in points if len(p) >= 4 and not p[3] and math.isfinite(p[1])]
        costs = np.array([p[1] for p in kept], dtype=float)
        halves = np.array([p[2] if len(p) > 2 else 0.0 for p in kept], dtype=float)
        finite = np.r_[costs[np.isfinite(costs)], [p[1] for p in rejected]]
        if not finite.size:
            continue
        xs = [p[0] for p in kept]
        if rejected:
            ax.plot([p[0] for p in rejected], [p[1] for p in rejected], "o", mfc="none", color="0.5", ms=4,
                    label="rejected (a radius or the runs)")  # fmt: skip
            ax.legend(fontsize=6, loc="best")
        if len(finite) > 1 and finite.max() - finite.min() <= EQUAL_COSTS * abs(finite.max()):
            # differences at the rounding level are no trade-off: one flat line, said so
            value = float(np.median(finite))
            ax.plot(xs, np.full(len(xs), value), "o-", ms=3)
            ax.set_ylim(value * 0.99, value * 1.01)
            ax.text(0.5, 0.9, f"the same cost, {value:.6g}, at every point\n(equal to rounding)",
                    transform=ax.transAxes, ha="center", va="top", fontsize=7)  # fmt: skip
        else:
            ax.plot(xs, costs, "o-", ms=3)
            if np.any(halves > 0):
                ax.errorbar(xs, costs, yerr=halves, fmt="none", ecolor="C0", elinewidth=0.8, capsize=2)
            if finite.min() > 0 and finite.max() / finite.min() > 10:  # a log axis across decades
                ax.set_yscale("log")
        formatter = ScalarFormatter(useOffset=False)
        if ax.get_yscale() == "linear":
            ax.yaxis.set_major_formatter(formatter)  # every panel labelled, no offset
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


#: Relative spread of a panel's costs at or below which they are the same cost (rounding).
EQUAL_COSTS = 1e-9
