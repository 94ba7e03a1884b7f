"""The actuator side: logic ZOH and delay compensator, paper (24)-(27).

The logic ZOH keeps the sequence with the newest stamp (an older one arriving late is
discarded). The compensator then applies, at time ``k``, the entry of that sequence
meant for ``k``: entry ``d(k) = k - stamp`` (0-based) of ``Ubar(k - d(k))``, paper (25).

Edge cases the paper leaves open, fixed here:

- before any sequence has arrived the input is 0 (the paper starts time when the first
  sequence arrives, so with its delay model this never happens);
- if ``d(k) > M - 1`` the sequence has no entry for ``k``: its last entry is held and
  the event is counted (with ``M = tau_bar + 1`` it never happens).

With ``mode="hold"`` (the "#1" controller, (63)) entry 0 is applied whatever the delay.
"""

from __future__ import annotations

from enum import Enum
from typing import Literal, get_args

import numpy as np

from ..errors import ProblemError

__all__ = ["Compensator", "Selection", "Compensation", "COMPENSATIONS"]

#: How the actuator uses a sequence: ``"psmc"`` picks the entry matching the delay,
#: ``"hold"`` applies entry 0 (input hold).
Compensation = Literal["psmc", "hold"]
COMPENSATIONS: tuple[Compensation, ...] = get_args(Compensation)


class Selection(Enum):
    """What the compensator did at one step."""

    ENTRY = "entry"  #: the entry matching the delay (or entry 0 in hold mode)
    HOLD_LAST = "hold-last"  #: delay beyond M - 1: the last entry was held
    ZERO = "zero"  #: no sequence had arrived yet: zero input


class Compensator:
    """Logic ZOH plus entry selection at the actuator.

    Parameters
    ----------
    M : int
        Control horizon: length of the sequences.
    m : int
        Number of inputs.
    mode : {"psmc", "hold"}
        ``"psmc"``: select entry ``k - stamp``; ``"hold"``: entry 0 (input hold).

    Examples
    --------
    >>> comp = Compensator(M=3, m=1)
    >>> comp.receive(0, np.array([[1.0], [2.0], [3.0]]))
    True
    >>> comp.output(2)
    (array([3.]), <Selection.ENTRY: 'entry'>)
    """

    def __init__(self, M: int, m: int, mode: Compensation = "psmc") -> None:
        if mode not in COMPENSATIONS:
            raise ProblemError(f"mode = {mode!r} but must be 'psmc' or 'hold'")
        self.M, self.m, self.mode = M, m, mode
        self.stamp = -1
        self._sequence = np.zeros((M, m))
        self._zero_input = np.zeros(m)
        self._counts = [0, 0, 0]  # ENTRY, HOLD_LAST, ZERO: plain ints on the hot path

    def receive(self, stamp: int, sequence: np.ndarray) -> bool:
        """Offer a sequence stamped ``stamp``; keep it only if it is the newest.

        Returns
        -------
        bool
            True if the sequence replaced the one held.
        """
        if stamp <= self.stamp:
            return False
        if sequence.shape != (self.M, self.m):
            raise ProblemError(f"sequence has shape {sequence.shape} but must be ({self.M}, {self.m})")
        self.stamp = stamp
        self._sequence = sequence
        return True

    def output(self, k: int) -> tuple[np.ndarray, Selection]:
        """The input applied at time ``k`` (paper (25)) and what was done.

        Returns
        -------
        u : numpy.ndarray
            ``(m,)`` input.
        selection : Selection
        """
        if self.stamp < 0:
            self._counts[2] += 1
            return self._zero_input.copy(), Selection.ZERO
        if self.mode == "hold":
            self._counts[0] += 1
            return self._sequence[0], Selection.ENTRY
        index = k - self.stamp
        if index < 0:
            raise ProblemError(f"time k = {k} is before the stamp {self.stamp} of the held sequence")
        if index > self.M - 1:
            self._counts[1] += 1
            return self._sequence[-1], Selection.HOLD_LAST
        self._counts[0] += 1
        return self._sequence[index], Selection.ENTRY

    def entry(self, age: int) -> int:
        """Entry applied from a sequence ``age = k - stamp`` steps old (paper (25)).

        Parameters
        ----------
        age : int
            Steps since the sequence's stamp, ``>= 0``.

        Returns
        -------
        int
            ``min(age, M - 1)`` (``M - 1`` is the last entry, held past the horizon), or 0
            in hold mode. The linearized analysis reads its modes' entries here.
        """
        return 0 if self.mode == "hold" else min(int(age), self.M - 1)

    def select(self, k: int, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rule of :meth:`output` for many actuators at once (the batched engine).

        Parameters
        ----------
        k : int
            Time step.
        stamps : numpy.ndarray
            ``(R,)`` stamp of the sequence each actuator holds (``<= k``), -1 where none
            arrived.

        Returns
        -------
        index : numpy.ndarray
            ``(R,)`` entry of the held sequence applied at ``k``: ``min(k - stamp, M - 1)``,
            or 0 in hold mode (meaningless where none arrived).
        hold_last : numpy.ndarray
            ``(R,)`` bool: :attr:`Selection.HOLD_LAST`, the delay is beyond ``M - 1``.
        zero : numpy.ndarray
            ``(R,)`` bool: :attr:`Selection.ZERO`, no sequence yet (the input is 0).
        """
        zero = stamps < 0
        if self.mode == "hold":
            return np.zeros(stamps.shape, dtype=np.int64), np.zeros(stamps.shape, dtype=bool), zero
        age = k - stamps
        # no stamp lies ahead of k: the batched engine only holds sequences of past stamps
        return np.minimum(age, self.M - 1), (age > self.M - 1) & ~zero, zero

    @property
    def counts(self) -> dict[Selection, int]:
        """How often each selection was made."""
        entry, hold_last, zero = self._counts
        return {Selection.ENTRY: entry, Selection.HOLD_LAST: hold_last, Selection.ZERO: zero}
