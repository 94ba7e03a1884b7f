"""What every QP backend provides: set up once per controller, solve once per step."""

from __future__ import annotations

import io
import os
import sys
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import BackendNotFound, ProblemError
from ..problem import SequenceQP, Status

__all__ = [
    "Backend",
    "QPStep",
    "RawSolution",
    "require",
    "silenced_stdout",
    "status_from_text",
    "KEYWORDS",
    "check_options",
    "first_line",
]


@dataclass(eq=False, slots=True)
class QPStep:
    """The data of one step's QP.

    Attributes
    ----------
    q : numpy.ndarray
        ``(m M,)`` linear term, ``-P U_cf``.
    lower, upper : numpy.ndarray
        ``(2 m M,)`` bounds of ``lower <= A x <= upper``.
    u_prev : numpy.ndarray
        ``(m,)`` input applied at the previous step.
    closed_form : numpy.ndarray
        ``(m M,)`` unconstrained minimizer ``U_cf`` of law (23).
    warm_start : numpy.ndarray or None
        ``(m M,)`` previous solution shifted by one step, for backends that use it.
    x : numpy.ndarray or None
        ``(n,)`` state the controller holds (for backends with constraints of their own
        on the prediction).

    The vectors have ``n_variables`` entries (``m M`` plus one slack per soft row).
    """

    q: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    u_prev: np.ndarray
    closed_form: np.ndarray
    warm_start: np.ndarray | None = None
    x: np.ndarray | None = None


@dataclass(slots=True)
class RawSolution:
    """A backend's answer before cpsmc checks it.

    Attributes
    ----------
    x : numpy.ndarray or None
        ``(m M,)`` stacked sequence, or None when the solver gave none.
    status : Status
        The solver's code mapped through the backend's ``STATUS_MAP``.
    raw_status : Any
        The solver's own code.
    iterations : int or None
    """

    x: np.ndarray | None
    status: Status
    raw_status: Any = None
    iterations: int | None = None


class Backend(ABC):
    """A QP solver set up for one :class:`~cpsmc.qp.SequenceQP`.

    Subclasses set the problem up in ``__init__`` (once per controller) and solve it in
    :meth:`solve` with the step's :class:`QPStep` (linear term and bounds of ``l <= A x <=
    u``, see :class:`~cpsmc.qp.SequenceQP`). What cpsmc needs to know about a backend
    besides that (warm starts, strict convexity, its status map, its tolerance) is in
    its :class:`~cpsmc.qp.backends.BackendRecord`.

    Parameters
    ----------
    qp : SequenceQP
        The fixed problem data.
    options : dict
        Solver options, passed through to the solver (they override cpsmc's defaults).
    """

    #: Name as selected in scenarios and on the command line.
    name: str = ""

    def __init__(self, qp: SequenceQP, options: dict[str, Any] | None = None) -> None:
        self.qp = qp
        self.options = dict(options or {})

    @abstractmethod
    def solve(self, step: QPStep) -> RawSolution:
        """Solve ``min 1/2 x' P x + q' x`` s.t. ``lower <= A x <= upper``."""


#: Words of a solver's status string -> Status, tried in this order.
KEYWORDS: tuple[tuple[str, Status], ...] = (
    ("inaccurate", Status.INACCURATE),
    ("almost", Status.INACCURATE),
    ("infeas", Status.INFEASIBLE),
    ("max_iter", Status.MAX_ITER),
    ("maxiter", Status.MAX_ITER),
    ("max iter", Status.MAX_ITER),
    ("iteration", Status.MAX_ITER),
    ("time", Status.MAX_ITER),
    ("solved", Status.SOLVED),
    ("optimal", Status.SOLVED),
)


def status_from_text(raw: Any) -> Status | None:
    """Map a solver's status word (``"MaxIterations"``, ``"PROXQP_PRIMAL_INFEASIBLE"``,
    ``"Solved"``, ..) to a Status by :data:`KEYWORDS`; None if no word matches.

    Parameters
    ----------
    raw : object
        A solver's status word (or None).
    """
    if raw is None:
        return None
    text = str(raw).lower()
    for word, status in KEYWORDS:
        if word in text:
            return status
    return None


def first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message (solver errors run long).

    Parameters
    ----------
    exc : BaseException
        The error.
    """
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


def check_options(options: dict[str, Any], defaults: dict[str, Any], solver: str) -> None:
    """Check solver options against the solver's own settings and their defaults' types:
    an unknown name (with the closest known ones) or a value of the wrong type is a
    :class:`ProblemError` naming the option, raised before any solve.

    Parameters
    ----------
    options : dict
        The user's options.
    defaults : dict
        The solver's own settings with their defaults.
    solver : str
        The solver's name in error messages.
    """
    import difflib

    for key, value in options.items():
        if key not in defaults:
            close = difflib.get_close_matches(key, list(defaults), n=3)
            hint = f"did you mean {', '.join(repr(c) for c in close)}? " if close else ""
            raise ProblemError(
                f"options: {solver} has no setting {key!r}; {hint}its settings are "
                f"{', '.join(sorted(defaults))}"
            )
        default = defaults[key]
        if isinstance(default, (bool, int, np.integer)) and not isinstance(default, float):
            ok = isinstance(value, (bool, int, np.integer))
            kind = "an integer (or true/false)"
        elif isinstance(default, (float, np.floating)):
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            kind = "a number"
        else:  # enumerations and strings: the solver checks the word
            ok = isinstance(value, (str, int)) and not isinstance(value, bool)
            kind = "a name or a code"
        if not ok:
            raise ProblemError(f"options: {solver} setting {key} = {value!r} must be {kind}")


def require(module: str, extra: str) -> Any:
    """Import an optional solver package or raise :class:`BackendNotFound` naming the
    pip extra that installs it.

    Parameters
    ----------
    module : str
        The package to import.
    extra : str
        The pip extra that installs it.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise BackendNotFound(f'the {module} package is not installed: pip install "cpsmc[{extra}]"') from exc


@contextmanager
def silenced_stdout() -> Iterator[None]:
    """Silence solver banners and notes printed whatever the options (qpOASES at set-up,
    OSQP's polishing note, HiGHS' banner): C-level writes to file descriptor 1, and
    Python-level ones (CasADi routes its C++ output through ``sys.stdout``)."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 (embedded interpreters): Python level only
        with redirect_stdout(io.StringIO()):
            yield
        return
    try:
        with open(os.devnull, "w") as devnull, redirect_stdout(io.StringIO()):
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        _flush_c_stdout()  # C++ streams buffer: flush them while fd 1 is still /dev/null
        os.dup2(saved, 1)
        os.close(saved)


def _flush_c_stdout() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass
