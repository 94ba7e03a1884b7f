"""How many reachable modes an analysis can hold, so that a large chain is refused while
its modes are enumerated, before they fill the memory."""

from __future__ import annotations

from .._validation import memory_limit
from ..errors import ProblemError
from ..network.channel import Network

__all__ = ["mode_budget", "too_many_modes"]


def mode_budget(network: Network, per_step: int) -> int:
    """How many reachable modes an analysis can hold: three moment arrays of the largest
    state (``per_step (tau_bar + 1)`` wide, ``tau_bar`` the channels' bound) per mode
    within :func:`~cpsmc._validation.memory_limit`. The enumeration stops past it, so that
    a large chain is refused before its modes fill the memory.

    Parameters
    ----------
    network : Network
        The two links.
    per_step : int
        The state's width per step of history (``n``, or ``n + m`` with error feedback).
    """
    d = per_step * (network.bound + 1)
    return max(1, int(memory_limit() // (3 * 8 * d * d)))


def too_many_modes(count: int, network: Network, per_step: int) -> ProblemError:
    """The error for a loop with more than ``count`` reachable modes (:func:`mode_budget`).

    Parameters
    ----------
    count : int
        The budget of modes the loop exceeded.
    network : Network
        The two links; their ``bound`` (``tau_bar``) sets the largest mode's dimension.
    per_step : int
        The state's width per step of history: the largest mode has ``per_step * (tau_bar + 1)``
        entries.
    """
    d = per_step * (network.bound + 1)
    return ProblemError(
        f"the loop has more than {count} reachable modes of dimension up to {d} (channels with "
        f"tau_bar = {network.bound}): their second moments would take more than {count * 24.0 * d * d / 2**30:.3g} "
        "GiB; analyze shorter delay and dropout bounds (a fitted chain's tau_max and rho_max)",
        parameter="network",
    )
