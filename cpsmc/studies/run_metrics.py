"""Each run's metrics, and their estimates with 95 % intervals: what the comparison
studies (``tuned-baselines``, ``input-latency``) report per loop on common runs."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..analysis.objective import stage_costs
from ..sim.metrics import Z95, wilson_interval
from .equivalence import median_interval

__all__ = ["per_run_metrics", "mean_interval", "metric_intervals"]


def per_run_metrics(
    result: Any, weights: tuple[np.ndarray, np.ndarray], horizon: float
) -> dict[str, np.ndarray]:
    """Each run's cost, settling time, IAE, TV(u), peak ``|u|`` and whether it settled.

    Parameters
    ----------
    result : BatchResult
        The runs, with their metrics.
    weights : tuple of numpy.ndarray
        ``(Q_x, R_u)``; the cost weighs the first ``Q_x.shape[0]`` states (``x``, not an
        actuator's state).
    horizon : float
        The runs' length (s): the settling time of a run that never settles.

    Returns
    -------
    dict of numpy.ndarray
        Per metric, ``(runs,)``; ``p_not_settling`` is 1.0 for a run that never settles.
    """
    settling = np.array([m.settling_time for m in result.metrics], dtype=float)
    return {
        "cost": stage_costs(result.x[..., : weights[0].shape[0]], result.u, weights),
        "settling_time": np.where(np.isfinite(settling), settling, horizon),
        "iae_x": np.array([m.iae_x for m in result.metrics], dtype=float),
        "tv_u": np.array([m.tv_u for m in result.metrics], dtype=float),
        "max_abs_u": np.array([m.max_abs_u for m in result.metrics], dtype=float),
        "p_not_settling": (~np.isfinite(settling)).astype(float),
    }


def mean_interval(values: np.ndarray) -> list[float]:
    """``[mean, low, high]``: the mean with its normal 95 % interval; all ``inf`` when a
    value is not finite (a diverged run has no finite mean).

    Parameters
    ----------
    values : numpy.ndarray
        One value per run.
    """
    if not np.all(np.isfinite(values)):
        return [math.inf, math.inf, math.inf]
    mean = float(np.mean(values))
    half = Z95 * float(np.std(values, ddof=1)) / math.sqrt(values.size)
    return [mean, mean - half, mean + half]


def metric_intervals(values: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """Per metric of :func:`per_run_metrics` ``[estimate, low, high]`` (95 %): the mean cost
    (normal interval), the medians (order-statistic interval), P(not settling) (Wilson).

    Parameters
    ----------
    values : dict of numpy.ndarray
        What :func:`per_run_metrics` returns.
    """
    out: dict[str, list[float]] = {"cost": mean_interval(values["cost"])}
    for metric in ("settling_time", "iae_x", "tv_u", "max_abs_u"):
        out[metric] = list(median_interval(values[metric]))
    k, n = int(values["p_not_settling"].sum()), values["p_not_settling"].size
    out["p_not_settling"] = [k / n, *wilson_interval(k, n)]
    return out
