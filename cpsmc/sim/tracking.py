"""How well a run follows its reference: one record per reference row and tracked output.

For the row in force from ``t_i`` to ``t_{i+1}`` (or the end of the run) and output ``j``,
with ``e(k) = y_j(k) - r_j`` and the step ``Delta = r_j - y_j(t_i)`` the output has to
make:

- ``iae``: ``T sum |e(k)|`` over the row's steps; ``rms``: the root mean square of ``e``;
- ``overshoot``: how far ``y_j`` goes past ``r_j`` in the direction of the step, in per
  cent of ``|Delta|`` (0 when it never passes);
- ``settling_time``: seconds from ``t_i`` until ``|e|`` stays within ``settle`` of
  ``|Delta|`` (2 % by default; ``1e-9 max(1, |r_j|)`` at least, so that a row the output
  already holds settles at once) up to the end of the row, NaN if it does not;
- ``final_error``: ``e`` at the row's last step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .._records import Record
from ..model.reference import Reference

__all__ = ["StepResponse", "tracking_metrics", "SETTLE_BAND"]

#: The settling band, a fraction of the step.
SETTLE_BAND = 0.02


@dataclass(frozen=True)
class StepResponse(Record):
    """The response of one tracked output to one reference row (see the module docstring).

    Attributes
    ----------
    row, output : int
        The schedule's row and the tracked output's index.
    start : float
        ``t_i`` in seconds.
    value, step : float
        ``r_j`` and ``Delta``.
    iae, rms, overshoot, settling_time, final_error : float
    """

    row: int
    output: int
    start: float
    value: float
    step: float
    iae: float
    rms: float
    overshoot: float
    settling_time: float
    final_error: float

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON and CSV."""
        return asdict(self)


def tracking_metrics(
    reference: Reference, x: np.ndarray, settle: float = SETTLE_BAND
) -> tuple[StepResponse, ...]:
    """One :class:`StepResponse` per row that starts within the run and tracked output.

    Parameters
    ----------
    reference : Reference
        The schedule the run followed.
    x : numpy.ndarray
        ``(steps + 1, n)`` states of the run (NaN after a divergence).
    settle : float
        The settling band as a fraction of the step.
    """
    T = reference.plant.T
    y = reference.outputs(x)
    count = x.shape[0]
    rows = reference.row_at(count)
    out = []
    for i in range(reference.changes):
        where = np.flatnonzero(rows == i)
        if not where.size:
            continue  # the row starts after the run ends
        first, last = int(where[0]), int(where[-1])
        for j in range(reference.n_outputs):
            r = float(reference.values[i, j])
            segment = y[first : last + 1, j]
            e = segment - r
            step = r - float(segment[0])
            direction = np.sign(step) if step != 0 else 1.0
            past = float(np.max(direction * e)) if np.all(np.isfinite(e)) else np.nan
            overshoot = 100.0 * max(past, 0.0) / abs(step) if step != 0 and np.isfinite(past) else 0.0
            band = max(settle * abs(step), 1e-9 * max(1.0, abs(r)))
            outside = np.flatnonzero(~(np.abs(e) <= band))
            if not outside.size:
                settling = 0.0
            elif outside[-1] == e.size - 1:
                settling = np.nan
            else:
                settling = (outside[-1] + 1) * T
            out.append(
                StepResponse(
                    row=i,
                    output=j,
                    start=float(reference.times[i]),
                    value=r,
                    step=step,
                    iae=float(T * np.sum(np.abs(e))),
                    rms=float(np.sqrt(np.mean(e**2))),
                    overshoot=float(overshoot) if np.isfinite(past) else np.nan,
                    settling_time=float(settling),
                    final_error=float(e[-1]),
                )
            )
    return tuple(out)
