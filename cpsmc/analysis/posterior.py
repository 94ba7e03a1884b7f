"""Mean-square stability over the chains a measured trace admits: the spectral radius of
the loop for transition matrices drawn from the posterior of their fit, so that the
verdict is stated over the confidence set and not only at the point estimate."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._records import Record
from .._validation import check_memory, positive_int
from ..control.controller import Controller
from ..errors import CPSMCWarning
from ..model.plant import Plant
from ..network.channel import ChainEstimate, Composition, Network
from ..sim.metrics import wilson_interval
from .loop import linearized_loop

__all__ = ["PosteriorRadii", "posterior_radii"]


@dataclass(frozen=True, eq=False)
class PosteriorRadii(Record):
    """The loop's mean-square spectral radius at the fit and over posterior draws.

    Attributes
    ----------
    point : float
        At the point estimate of both chains.
    radii : numpy.ndarray
        ``(draws,)``, one per pair of drawn chains (in the boundary layer, the full
        second-moment operator of :func:`~cpsmc.analysis.loop.analyze`).
    reaching : numpy.ndarray
        ``(draws,)``, the reaching phase's radius for the same draws.
    level : float
        The credible level of the fits.
    """

    point: float
    radii: np.ndarray
    reaching: np.ndarray
    level: float

    @property
    def stable_fraction(self) -> float:
        """Share of the draws under which both phases are mean-square stable."""
        return float(np.mean((self.radii < 1.0) & (self.reaching < 1.0)))

    def to_dict(self) -> dict[str, Any]:
        """Plain data for ``analysis.json``."""
        draws = self.radii.size
        stable = int(round(self.stable_fraction * draws))
        low, high = wilson_interval(stable, draws)
        return {
            "draws": draws,
            "method": "Dirichlet posterior of each row of both fitted chains (Jeffreys prior)",
            "joint_level": {
                "level": 0.95,
                "method": "each draw is a whole pair of chains from the joint posterior (rows independent "
                "Dirichlet), so the 2.5 and 97.5 % quantiles of a radius over the draws are a 95 % credible "
                "interval of that radius itself, with no correction for many entries",
            },
            "spectral_radius_at_fit": self.point,
            "spectral_radius_quantiles": {
                q: float(np.quantile(self.radii, float(q))) for q in ("0.025", "0.5", "0.975")
            },
            "reaching_radius_quantiles": {
                q: float(np.quantile(self.reaching, float(q))) for q in ("0.025", "0.5", "0.975")
            },
            "stable_fraction": self.stable_fraction,
            "stable_fraction_interval": [low, high],
        }


def _radii(controller: Controller, network: Network, plant: Plant | None) -> tuple[float, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CPSMCWarning)  # an unstable draw is an answer here
        layer = linearized_loop(controller, network, plant).system.spectral_radius()
        reaching = linearized_loop(controller, network, plant, phase="reaching").system.spectral_radius()
    return layer, reaching


def check_posterior_memory(fits: dict[str, ChainEstimate], draws: int) -> None:
    """Refuse, before any work, ``draws`` posterior draws that would not fit in memory:
    every draw's two chains are held (their matrices and the objects, measured at about
    ``16 S^2 + 600`` bytes a chain of ``S`` states) and its two radii.

    Parameters
    ----------
    fits : dict
        ``{"ca": ChainEstimate, "sc": ChainEstimate}``.
    draws : int
        How many pairs of chains.
    """
    sizes = [fits[link].chain.n_states for link in ("ca", "sc")]
    check_memory(
        float(draws) * (sum(24.0 * size**2 + 1024 for size in sizes) + 16),
        f"{draws} posterior draws of chains with {sizes[0]} and {sizes[1]} states",
        "use fewer draws (--draws)",
        "draws",
    )


def posterior_radii(
    controller: Controller,
    fits: dict[str, ChainEstimate],
    draws: int = 100,
    rng: np.random.Generator | int | None = None,
    *,
    compose: Composition = "timestamp",
    plant: Plant | None = None,
    progress: Any = None,
) -> PosteriorRadii:
    """The loop's mean-square spectral radii for chains drawn from their fits' posterior.

    Parameters
    ----------
    controller : Controller
        The closed-form controller.
    fits : dict
        ``{"ca": ChainEstimate, "sc": ChainEstimate}`` (:func:`~cpsmc.network.channel.fit_delay_chain`).
    draws : int
        How many pairs of chains to draw.
    rng : numpy.random.Generator, int or None
        Random generator or seed (SPEC 7).
    compose : {"timestamp", "sum"}
        How the links compose.
    plant : Plant, optional
        The simulated plant (the controller's model by default).
    progress : callable, optional
        Wraps the iteration over draws (a progress bar).

    Returns
    -------
    PosteriorRadii
    """
    draws = positive_int(draws, "draws")
    check_posterior_memory(fits, draws)
    rng = np.random.default_rng(rng)
    point, _ = _radii(controller, Network(fits["ca"].chain, fits["sc"].chain, compose), plant)
    ca = fits["ca"].sample_posterior(draws, rng)
    sc = fits["sc"].sample_posterior(draws, rng)
    pairs = list(zip(ca, sc, strict=True))
    layer, reaching = [], []
    for a, b in progress(pairs) if progress is not None else pairs:
        r, q = _radii(controller, Network(a, b, compose), plant)
        layer.append(r)
        reaching.append(q)
    return PosteriorRadii(point, np.array(layer), np.array(reaching), fits["ca"].level)
