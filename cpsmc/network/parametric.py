"""The parametric link model: a delay with jitter in seconds and Gilbert-Elliott burst loss.

The real loop's relays (:mod:`cpsmc.realloop`) draw each datagram's fate from it; the
per-step equivalent delay it produces is fitted with :func:`~cpsmc.network.fit_delay_chain`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._records import Record
from ..errors import ProblemError

__all__ = ["GilbertElliott", "ParametricLink", "ParametricSampler"]


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst loss: Good -> Bad with ``p_gb``, Bad -> Good with ``p_bg`` per
    packet; a packet is lost with ``loss_good`` or ``loss_bad`` in each state. With
    ``loss_good = 0`` and ``loss_bad = 1`` a loss run has a geometric length of mean
    ``1 / p_bg``.

    Parameters
    ----------
    p_gb : float
        Good -> Bad probability per packet.
    p_bg : float
        Bad -> Good probability per packet.
    loss_good, loss_bad : float
        Loss probability in each state.
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 <= value <= 1.0:
                raise ProblemError(f"{name} = {value!r} but must be a probability in [0, 1]")
        if self.p_bg == 0.0 and self.p_gb > 0.0:
            raise ProblemError(
                "p_bg = 0 makes the Bad state absorbing: every packet after the first burst is lost"
            )


@dataclass(frozen=True)
class ParametricLink(Record):
    """A link of the parametric model: delay ``delay + U(-jitter, jitter)`` seconds
    (clipped at 0), and Gilbert-Elliott loss.

    Parameters
    ----------
    delay : float
        Mean delay in seconds.
    jitter : float
        Half-width of the uniform jitter in seconds.
    loss : GilbertElliott
        The burst-loss model.
    """

    delay: float
    jitter: float
    loss: GilbertElliott

    def __post_init__(self) -> None:
        for name in ("delay", "jitter"):
            value = getattr(self, name)
            if (
                not isinstance(value, (int, float))
                or isinstance(value, bool)
                or not 0.0 <= value < float("inf")
            ):
                raise ProblemError(f"{name} = {value!r} seconds but must be a finite number >= 0")

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> ParametricLink:
        allowed = {"delay", "jitter", "p_gb", "p_bg", "loss_good", "loss_bad"}
        extra = sorted(set(data) - allowed)
        if extra:
            raise ProblemError(f"{where}: unknown key {extra[0]!r}; allowed: {', '.join(sorted(allowed))}")
        try:
            return cls(
                float(data.get("delay", 0.0)),
                float(data.get("jitter", 0.0)),
                GilbertElliott(
                    float(data.get("p_gb", 0.0)),
                    float(data.get("p_bg", 1.0)),
                    float(data.get("loss_good", 0.0)),
                    float(data.get("loss_bad", 1.0)),
                ),
            )
        except (ProblemError, TypeError, ValueError) as exc:
            raise ProblemError(f"{where}: {exc}") from None

    def to_dict(self) -> dict[str, float]:
        return {
            "delay": self.delay,
            "jitter": self.jitter,
            "p_gb": self.loss.p_gb,
            "p_bg": self.loss.p_bg,
            "loss_good": self.loss.loss_good,
            "loss_bad": self.loss.loss_bad,
        }


class ParametricSampler:
    """The per-packet draws of a :class:`ParametricLink` (state of the loss chain kept).

    Parameters
    ----------
    link : ParametricLink
        The model.
    rng : numpy.random.Generator
        The generator of the draws.
    """

    def __init__(self, link: ParametricLink, rng: np.random.Generator) -> None:
        self.link, self.rng, self.bad = link, rng, False

    def draw(self) -> float | None:
        """Seconds of delay for the next packet, or None when it is lost."""
        loss = self.link.loss
        lost = self.rng.random() < (loss.loss_bad if self.bad else loss.loss_good)
        self.bad = self.rng.random() < ((1.0 - loss.p_bg) if self.bad else loss.p_gb)
        if lost:
            return None
        return max(0.0, self.link.delay + self.link.jitter * (2.0 * self.rng.random() - 1.0))
