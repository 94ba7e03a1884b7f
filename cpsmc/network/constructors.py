"""Channel matrices that studies sweep: a one-parameter lossy link and dropout scaling.

Both return matrices with the structure of paper (5), so that a swept point is always
an admissible chain (:class:`~cpsmc.network.DelayChain` checks it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["lossy_link", "scale_dropouts", "scaled_network"]


def lossy_link(tau_max: int, rho_max: int, p_arrive: float) -> list[list[float]]:
    """A one-parameter link for sweeps over the bounds: each step a fresh packet arrives on
    time with probability ``p_arrive`` (state 0); otherwise the held packet ages by one
    (``i + 1``), and from the last state a delayed packet arrives (``tau_max``).

    The matrix has the structure of paper (5) for any bounds.

    Parameters
    ----------
    tau_max, rho_max : int
        The link's bounds.
    p_arrive : float
        Probability that a fresh packet arrives on time.
    """
    n = tau_max + rho_max + 1
    P = np.zeros((n, n))
    for i in range(n):
        P[i, 0] = p_arrive
        P[i, i + 1 if i + 1 < n else tau_max] += 1.0 - p_arrive
    return P.tolist()


def scale_dropouts(P: list[list[float]], tau_max: int, factor: float) -> list[list[float]]:
    """Multiply the probabilities of entering a dropout state (``i -> i+1 > tau_max``) by
    ``factor`` (capped at 1) and rescale the rest of each row to keep it stochastic.

    Parameters
    ----------
    P : list of list of float
        A transition matrix of paper (5).
    tau_max : int
        Its delay bound (states above it are dropouts).
    factor : float
        The factor, ``>= 0``.
    """
    M = np.array(P, dtype=float)
    for i in range(M.shape[0] - 1):
        if i + 1 > tau_max and M[i, i + 1] > 0:
            new = min(1.0, M[i, i + 1] * factor)
            rest = 1.0 - M[i, i + 1]
            others = np.arange(M.shape[0]) != i + 1
            M[i, others] *= (1.0 - new) / rest if rest > 0 else 0.0
            M[i, i + 1] = new
    return M.tolist()


def scaled_network(network: Any, factor: float) -> Any:
    """``network`` with both links' dropout entries scaled by ``factor``
    (:func:`scale_dropouts` on each link; bounds, names and composition kept).

    Parameters
    ----------
    network : Network
        The two links.
    factor : float
        As for :func:`scale_dropouts`.
    """
    from .channel import DelayChain, Network  # channel is the heavier module: on use only

    links = [
        DelayChain(
            c.tau_max, c.rho_max, np.array(scale_dropouts(c.P.tolist(), c.tau_max, factor)), name=c.name
        )
        for c in (network.ca, network.sc)
    ]
    return Network(links[0], links[1], network.compose)
