"""Names and units of a scenario's states and inputs (``[plant] state_names`` ..), used
by the figures and the CSV headers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .._records import Record
from ..errors import ProblemError

__all__ = ["SignalNames"]


def _strings(value: Any, name: str, size: int) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ProblemError(f"{name} must be a list of {size} strings; got {value!r}", parameter=name)
    if len(value) != size:
        raise ProblemError(f"{name} has {len(value)} entries but must have {size}", parameter=name)
    return tuple(value)


@dataclass(frozen=True)
class SignalNames(Record):
    """What the ``n`` states and ``m`` inputs are called, and their units.

    Parameters
    ----------
    states : tuple of str
        ``n`` names (``x1 .. xn`` by default).
    state_units : tuple of str
        ``n`` units (empty: none).
    inputs : tuple of str
        ``m`` names (``u1 .. um`` by default).
    input_units : tuple of str
        ``m`` units.
    """

    states: tuple[str, ...]
    state_units: tuple[str, ...]
    inputs: tuple[str, ...]
    input_units: tuple[str, ...]

    @classmethod
    def default(cls, n: int, m: int) -> SignalNames:
        """``x1 .. xn`` and ``u1 .. um``, without units."""
        return cls(
            tuple(f"x{i + 1}" for i in range(n)), ("",) * n, tuple(f"u{i + 1}" for i in range(m)), ("",) * m
        )

    @classmethod
    def from_table(cls, table: dict[str, Any], n: int, m: int) -> SignalNames:
        """From the ``[plant]`` keys ``state_names``, ``state_units``, ``input_names``,
        ``input_units`` (each optional), checked against ``n`` and ``m``.

        Parameters
        ----------
        table : dict
            The ``[plant]`` table.
        n, m : int
            The plant's dimensions.
        """
        base = cls.default(n, m)
        return cls(
            _strings(table["state_names"], "state_names", n) if "state_names" in table else base.states,
            _strings(table["state_units"], "state_units", n) if "state_units" in table else base.state_units,
            _strings(table["input_names"], "input_names", m) if "input_names" in table else base.inputs,
            _strings(table["input_units"], "input_units", m) if "input_units" in table else base.input_units,
        )

    def state_label(self, i: int) -> str:
        """``"name (unit)"`` of state ``i`` (the name alone without a unit)."""
        return f"{self.states[i]} ({self.state_units[i]})" if self.state_units[i] else self.states[i]

    def input_label(self, i: int) -> str:
        """``"name (unit)"`` of input ``i``."""
        return f"{self.inputs[i]} ({self.input_units[i]})" if self.input_units[i] else self.inputs[i]

    def to_dict(self) -> dict[str, list[str]]:
        """The ``[plant]`` keys that give these names back."""
        return {
            "state_names": list(self.states),
            "state_units": list(self.state_units),
            "input_names": list(self.inputs),
            "input_units": list(self.input_units),
        }
