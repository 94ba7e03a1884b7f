"""``cpsmc campaign report DIR``: statistics and plots of a campaign's dataset.

Per sweep point, controller and backend: for every metric the number of finite values,
mean, median, 5/25/75/95% quantiles and the 95% confidence interval of the mean (normal
approximation, ``mean +- 1.96 sd / sqrt(n)``, over the finite values: a metric that is
never reached is NaN and counted apart); and the probability of non-convergence (the
state never settles within the run) with its 95% Wilson score interval.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..._files import atomic_write_text
from ...analysis.loop import analyze
from ...errors import CPSMCError, CPSMCWarning
from ...io.output import write_table
from ...io.plotting import check_format, save_figure
from ...sim.metrics import Z95, wilson_interval
from .data import METRIC_COLUMNS, load_table

__all__ = ["aggregate", "wilson_interval", "write_report", "series_label", "SUMMARY_METRICS"]

#: The metrics the Markdown summary shows (the CSV has all).
SUMMARY_METRICS = ("settling_time", "tv_u", "s_tail_amplitude", "delay_invariance")


def _statistics(values: np.ndarray) -> dict[str, float]:
    finite = values[np.isfinite(values)]
    n = finite.size
    if n == 0:
        return {
            "n": 0,
            "mean": math.nan,
            "median": math.nan,
            "q05": math.nan,
            "q25": math.nan,
            "q75": math.nan,
            "q95": math.nan,
            "ci_low": math.nan,
            "ci_high": math.nan,
        }
    mean = float(finite.mean())
    half = Z95 * float(finite.std(ddof=1)) / math.sqrt(n) if n > 1 else math.nan
    q05, q25, median, q75, q95 = (float(v) for v in np.quantile(finite, [0.05, 0.25, 0.5, 0.75, 0.95]))
    return {
        "n": n,
        "mean": mean,
        "median": median,
        "q05": q05,
        "q25": q25,
        "q75": q75,
        "q95": q95,
        # the mean of values that are all >= 0 (times, variations, errors) is >= 0: so is its
        # interval's lower end (the normal approximation would reach below 0 for a skewed sample)
        "ci_low": max(mean - half, 0.0) if float(finite.min()) >= 0 else mean - half,
        "ci_high": mean + half,
    }


def aggregate(table: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """One record per (point, controller, backend) with the statistics above.

    Parameters
    ----------
    table : dict
        The dataset's columns (:func:`~cpsmc.studies.campaign.load_table`).
    """
    axes = [name for name in table if name.startswith("axis:")]
    keys = sorted(
        {
            (int(p), str(c), str(b))
            for p, c, b in zip(table["point"], table["controller"], table["backend"], strict=True)
        }
    )
    out = []
    for point, controller, backend in keys:
        mask = (table["point"] == point) & (table["controller"] == controller) & (table["backend"] == backend)
        n = int(mask.sum())
        failures = int(np.sum(~table["converged"][mask].astype(bool)))
        low, high = wilson_interval(failures, n)
        record: dict[str, Any] = {"point": point, "controller": controller, "backend": backend, "runs": n}
        for axis in axes:
            record[axis[5:]] = table[axis][mask][0]
        record.update(
            {"p_nonconvergence": failures / n, "p_nonconvergence_low": low, "p_nonconvergence_high": high}
        )
        for metric in METRIC_COLUMNS:
            for stat, value in _statistics(table[metric][mask].astype(float)).items():
                record[f"{metric}:{stat}"] = value
        for column in (
            "hold_last",
            "fallbacks",
            "actuator_clipped",
            "rate_violations",
            "solve_time_median",
            "violation_steps",
        ):
            if column in table:
                record[f"{column}:mean"] = float(np.mean(table[column][mask]))
        if "violation_steps" in table:  # how often a run leaves a bound at all, with its interval
            violated = int(np.sum(table["violation_steps"][mask] > 0))
            low, high = wilson_interval(violated, n)
            record.update({"p_violation": violated / n, "p_violation_low": low, "p_violation_high": high})
            for stat, value in _statistics(table["violation_max"][mask].astype(float)).items():
                record[f"violation_max:{stat}"] = value
        out.append(record)
    return out


_MARKERS = ("o", "s", "D", "^", "v", "<", ">", "p", "h", "*")


def series_label(key: tuple[Any, ...], others: list[str]) -> str:
    """Legend entry of one line of ``metrics_vs_axis``: controller, backend, and every other
    sweep axis by name and value (``PSMC, closed-form, controller.N = 12``).

    Parameters
    ----------
    key : tuple
        ``(controller, backend, axis values..)``.
    others : list of str
        The names of the other axes.
    """
    return ", ".join(
        [str(key[0]), str(key[1])] + [f"{o} = {v}" for o, v in zip(others, key[2:], strict=True)]
    )


def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def write_report(out: str | os.PathLike[str], fmt: str = "png") -> list[Path]:
    """Write ``summary.csv``, ``summary.md`` and the plots (in format ``fmt``: png, pdf
    or svg) of a campaign folder.

    Parameters
    ----------
    out : path-like
        The campaign folder.
    fmt : {"png", "pdf", "svg"}
        Format of the plots.
    """
    check_format(fmt)
    out = Path(out)
    table = load_table(out)
    records = aggregate(table)
    axes = [name[5:] for name in table if name.startswith("axis:")]
    header = list(records[0])
    written = write_table(out, "summary_full", header, [[r[h] for h in header] for r in records])
    md_header = ["point", *axes, "controller", "backend", "runs", "P(non-conv.) [95% CI]"]
    md_header += [f"{m} median [q05, q95]" for m in SUMMARY_METRICS]
    bounded = "p_violation" in records[0]
    if bounded:  # the state and output bounds: how often a run breaks one, and by how much
        md_header += ["P(bound broken) [95% CI]", "largest excess median [q05, q95]"]
    rows = []
    for r in records:
        row = [
            r["point"],
            *(r[a] for a in axes),
            r["controller"],
            r["backend"],
            r["runs"],
            f"{r['p_nonconvergence']:.3f} [{r['p_nonconvergence_low']:.3f}, {r['p_nonconvergence_high']:.3f}]",
        ]
        for m in SUMMARY_METRICS:
            row.append(
                f"{_fmt(r[m + ':median'])} [{_fmt(r[m + ':q05'])}, {_fmt(r[m + ':q95'])}]"
                + ("" if r[m + ":n"] == r["runs"] else f" (finite in {r[m + ':n']})")
            )
        if bounded:
            row.append(f"{r['p_violation']:.3f} [{r['p_violation_low']:.3f}, {r['p_violation_high']:.3f}]")
            row.append(
                f"{_fmt(r['violation_max:median'])} [{_fmt(r['violation_max:q05'])}, "
                f"{_fmt(r['violation_max:q95'])}]"
            )
        rows.append(row)
    written += write_table(out, "summary", md_header, rows)
    written += _plots(out, records, axes, table, fmt)
    atomic_write_text(
        out / "report.json",
        json.dumps({"records": len(records), "files": [p.name for p in written]}, indent=2) + "\n",
    )
    return written


def _plots(
    out: Path, records: list[dict[str, Any]], axes: list[str], table: dict[str, np.ndarray], fmt: str
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    paths = []
    numeric = [
        a for a in axes if all(isinstance(r[a], (int, float, np.integer, np.floating)) for r in records)
    ]
    if numeric:
        x_axis = numeric[0]
        others = [a for a in axes if a != x_axis]
        panels = [
            ("p_nonconvergence", "P(non-convergence)"),
            ("settling_time", "settling time (s)"),
            ("tv_u", "total variation of u"),
            ("delay_invariance", "max |u - u_free|"),
        ]
        if "p_violation" in records[0]:
            panels.append(("p_violation", "P(a state/output bound broken)"))
        fig, axs = plt.subplots(len(panels), 1, figsize=(8, 2.6 * len(panels)), sharex=True)
        groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for r in records:
            groups.setdefault((r["controller"], r["backend"], *(r[o] for o in others)), []).append(r)
        for index, (key, group) in enumerate(groups.items()):
            # the color cycle repeats after 10 lines: markers and dashes keep them apart
            style = {"marker": _MARKERS[index % len(_MARKERS)], "ls": "-" if index < 10 else "--"}
            group = sorted(group, key=lambda r: r[x_axis])
            xs = np.array([float(r[x_axis]) for r in group])
            label = series_label(key, others)
            for ax, (metric, title) in zip(axs, panels, strict=True):
                if metric.startswith("p_"):  # a probability, with its Wilson interval
                    y = np.array([r[metric] for r in group])
                    low = y - np.array([r[metric + "_low"] for r in group])
                    high = np.array([r[metric + "_high"] for r in group]) - y
                else:
                    y = np.array([r[metric + ":mean"] for r in group])
                    low = y - np.array([r[metric + ":ci_low"] for r in group])
                    high = np.array([r[metric + ":ci_high"] for r in group]) - y
                # clip rounding (a Wilson bound of 1 - 1e-16 under p = 1) and missing intervals
                yerr = [np.maximum(np.nan_to_num(low), 0.0), np.maximum(np.nan_to_num(high), 0.0)]
                ax.errorbar(xs, y, yerr=yerr, capsize=3, label=label, ms=4, **style)
                ax.set_ylabel(title, fontsize=8)
        for ax, (metric, _) in zip(axs[1:], panels[1:], strict=True):
            if metric.startswith("p_"):
                continue
            means = np.array([r[metric + ":mean"] for r in records], dtype=float)
            means = means[np.isfinite(means)]
            # the invariance error spans 1e-11 (exact) to O(1), and a diverging point can
            # put the total variation 1e6 above the others: only a log axis shows both
            if metric == "delay_invariance" or (
                means.size and np.all(means > 0) and means.max() > 1e3 * means.min()
            ):
                if means.size and np.all(means > 0):
                    ax.set_yscale("log")
                elif means.size:
                    ax.set_yscale("symlog", linthresh=1e-12)
        axs[0].legend(fontsize=6, ncol=2, title=f"x axis: {x_axis}", title_fontsize=6)
        axs[-1].set_xlabel(x_axis)
        if all(isinstance(r[x_axis], (int, np.integer)) and not isinstance(r[x_axis], bool) for r in records):
            axs[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
        fig.suptitle("mean with 95% CI (Wilson for the probability)", fontsize=9)
        fig.tight_layout()
        paths.append(save_figure(fig, out / f"metrics_vs_axis.{fmt}"))
    # distributions per point and controller
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    labels, tv, settle = [], [], []
    for r in records:
        mask = (
            (table["point"] == r["point"])
            & (table["controller"] == r["controller"])
            & (table["backend"] == r["backend"])
        )
        where = ", ".join(f"{a} = {r[a]}" for a in axes) or "base"
        labels.append(f"{where}: {r['controller']} {r['backend']}")
        tv.append(table["tv_u"][mask].astype(float))
        values = table["settling_time"][mask].astype(float)
        settle.append(values[np.isfinite(values)])
    _horizontal_boxes(axs[0], tv, labels)
    axs[0].set_xlabel("total variation of u")
    _horizontal_boxes(axs[1], [s if s.size else np.array([np.nan]) for s in settle], labels)
    axs[1].set_xlabel("settling time of the runs that settle (s)")
    for ax in axs:
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    paths.append(save_figure(fig, out / f"distributions.{fmt}"))
    return paths


def _horizontal_boxes(ax: Any, data: list[np.ndarray], labels: list[str]) -> None:
    try:  # matplotlib >= 3.10
        ax.boxplot(data, orientation="horizontal")
    except TypeError:
        ax.boxplot(data, vert=False)
    ax.set_yticks(range(1, len(labels) + 1), labels)


def write_analysis_table(spec: Any, out: str | os.PathLike[str]) -> list[Path]:
    """Write ``analysis.csv``: for every point and controller of the campaign, the
    mean-square spectral radius of its linearized loop in the boundary layer and in the
    reaching phase (:func:`~cpsmc.analysis.loop.analyze`, exact, on the point's simulated
    plant), with the method of each, or why the loop is not analysed (the classic law, a
    QP, error feedback under mismatch with the "sum" composition).

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    out : path-like
        The campaign folder.
    """
    header = ["point", *spec.axes, "controller", "spectral_radius", "reaching_radius", "method", "why_not"]
    rows = []
    for point in range(len(spec.points)):
        scenario = spec.scenario(point)
        controllers = scenario.named_controllers()
        for name in spec.controllers:
            row: list[Any] = [point, *spec.points[point], name]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", CPSMCWarning)
                    result = analyze(
                        controllers[name], scenario.network, scenario.x0, 1, plant=scenario.true_plant
                    )
            except CPSMCError as exc:
                rows.append([*row, "", "", "", str(exc)])
                continue
            rows.append(
                [
                    *row,
                    result.spectral_radius,
                    result.reaching_phase["spectral_radius"],
                    f"{result.methods['layer']['method']}, {result.methods['reaching']['method']}",
                    "",
                ]
            )
    return write_table(Path(out), "analysis", header, rows)
