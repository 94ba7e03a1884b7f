"""Exceptions and warnings raised by cpsmc.

Every error derives from :class:`CPSMCError` and from the builtin exception a caller
would naturally catch, so ``except ValueError`` keeps working for code that does not
know cpsmc.
"""

from __future__ import annotations

__all__ = [
    "CPSMCError",
    "ProblemError",
    "ChannelError",
    "TraceError",
    "ScenarioError",
    "BackendNotFound",
    "CPSMCWarning",
]


class CPSMCError(Exception):
    """Base class of every error raised by cpsmc.

    Parameters
    ----------
    *args
        The message (as for any exception).
    parameter : str, optional
        The argument of the library call the message is about (``"out"``, ``"dask"``,
        ..); the message then starts with it. The command line puts its own flag there
        (``--out``), so the library speaks of parameters and the CLI of flags.
    """

    def __init__(self, *args: object, parameter: str | None = None) -> None:
        super().__init__(*args)
        self.parameter = parameter


class ProblemError(CPSMCError, ValueError):
    """Problem data (plant, surface, weights, horizons) are inconsistent or invalid."""


class ChannelError(ProblemError):
    """A transition matrix or channel bound breaks the structure of paper (2)-(7)."""


class TraceError(ProblemError):
    """A delay trace is not admissible (negative, beyond causality, or grows too fast)."""


class ScenarioError(ProblemError):
    """A scenario file has an unknown key, a missing key or a value of the wrong shape."""


class BackendNotFound(CPSMCError, ImportError):
    """An optional package needed for the requested feature is not installed."""


class CPSMCWarning(UserWarning):
    """Warnings emitted by cpsmc (e.g. a compensator running out of entries)."""
