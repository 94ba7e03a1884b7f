"""Small helpers that turn user input into validated float arrays with exact messages."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ProblemError


def float_array(
    value: Any, name: str, what: str = "an array of numbers", error: type[ProblemError] = ProblemError
) -> np.ndarray:
    """``value`` as a float array copy, refusing what only looks like numbers: strings
    (``"0.01"``, which numpy would convert), booleans and ragged lists."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be {what}; got {value!r}") from None
    if array.dtype.kind == "O":  # mixed Python objects: accept real numbers only
        flat = array.reshape(-1)
        if not all(
            isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
            for v in flat
        ):
            raise error(f"{name} must be {what}; got {value!r}")
    elif array.dtype.kind not in "iuf":
        raise error(f"{name} must be {what}; got {value!r}")
    return np.array(array, dtype=float)


def as_matrix(value: object, name: str, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a finite 2-D float copy, or raise :class:`ProblemError`.

    ``shape`` may hold ``None`` for a free dimension.
    """
    array = float_array(value, name, "a matrix of numbers")
    if array.ndim == 1 and shape is not None and shape[1] == 1:
        array = array.reshape(-1, 1)
    if array.ndim != 2:
        raise ProblemError(f"{name} must be 2-D but has shape {array.shape}")
    if shape is not None:
        for axis, (want, got) in enumerate(zip(shape, array.shape, strict=True)):
            if want is not None and want != got:
                expected = ", ".join("?" if s is None else str(s) for s in shape)
                raise ProblemError(
                    f"{name} has shape {array.shape} but must be ({expected})"
                    f" (axis {axis} must have length {want})"
                )
    check_finite(array, name)
    return array


def as_vector(value: object, name: str, length: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite 1-D float copy, or raise :class:`ProblemError`."""
    array = float_array(value, name, "a vector of numbers")
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1:
        raise ProblemError(f"{name} must be 1-D but has shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise ProblemError(f"{name} has length {array.shape[0]} but must have length {length}")
    check_finite(array, name)
    return array


def check_finite(array: np.ndarray, name: str) -> None:
    """Raise :class:`ProblemError` naming the first non-finite entry of ``array``."""
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        index = tuple(int(i) for i in bad[0])
        where = ", ".join(map(str, index))
        raise ProblemError(f"{name}[{where}] = {array[index]} is not finite")


def positive_int(value: object, name: str, minimum: int = 1, error: type[ProblemError] = ProblemError) -> int:
    """Return ``value`` as an int >= ``minimum`` (bools are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise error(f"{name} must be an integer >= {minimum}; got {value!r}", parameter=name)
    if value < minimum:
        raise error(f"{name} = {value} but must be >= {minimum}", parameter=name)
    return int(value)


def positive_float(value: object, name: str) -> float:
    """Return ``value`` as a finite float > 0 (a string such as ``"0.01"`` is refused)."""
    number = finite_float(value, name, "a positive number", "a finite number > 0")
    if number <= 0:
        raise ProblemError(f"{name} = {value} but must be a finite number > 0", parameter=name)
    return number


def finite_float(value: object, name: str, kind: str = "a number", finite: str = "a finite number") -> float:
    """Return ``value`` as a finite float (strings, bools and NaN are refused); ``kind`` and
    ``finite`` word the two messages."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ProblemError(f"{name} must be {kind}; got {value!r}", parameter=name)
    number = float(value)
    if not np.isfinite(number):
        raise ProblemError(f"{name} = {value} but must be {finite}", parameter=name)
    return number


#: The largest user file cpsmc reads (a scenario, a trace, a key): ``/dev/zero`` or a
#: runaway file is refused at this size instead of filling the memory.
MAX_FILE_BYTES = 64 * 2**20


def read_bytes(
    path: Path, what: str, error: type[ProblemError] = ProblemError, limit: int = MAX_FILE_BYTES
) -> bytes:
    """The bytes of a user's file, read with a size limit, or ``error`` naming ``what``, the
    path and the fix. Only a regular file is read: a named pipe nobody writes, a socket or
    a device (``/dev/zero``) would block or never end, so they are refused before reading
    (the pipe is opened without blocking to find out what it is)."""
    try:
        descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except IsADirectoryError:
        raise error(f"cannot read {what} {path}: it is a folder; give a file") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    with os.fdopen(descriptor, "rb") as handle:
        mode = os.fstat(descriptor).st_mode
        if stat.S_ISDIR(mode):
            raise error(f"cannot read {what} {path}: it is a folder; give a file")
        if not stat.S_ISREG(mode):
            raise error(
                f"cannot read {what} {path}: it is not a regular file (a pipe, a socket or a device); "
                "give a regular file"
            )
        os.set_blocking(descriptor, True)
        try:
            raw = handle.read(limit + 1)
        except OSError as exc:
            raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    if len(raw) > limit:
        raise error(f"{what} {path} is larger than {_size(limit)}; give a smaller file")
    return raw


def read_text(path: Path, what: str, error: type[ProblemError] = ProblemError) -> str:
    """The UTF-8 text of a user's file, or ``error`` naming ``what``, the path and the fix."""
    raw = read_bytes(path, what, error)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(
            f"{what} {path} is not UTF-8 text (byte {exc.start} is 0x{raw[exc.start]:02x}); give a text file"
        ) from None


def parse_toml(text: str, what: str, error: type[ProblemError] = ProblemError) -> dict[str, Any]:
    """The TOML document ``text``, or ``error`` naming ``what``: invalid TOML, or nesting
    so deep that the parser would exhaust Python's stack."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the same parser as a package
        import tomli as tomllib

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what}: invalid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{what}: its arrays or tables are nested too deeply to read; flatten them") from None


def memory_limit() -> int:
    """Bytes cpsmc lets one computation allocate: half this machine's physical memory."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (ValueError, OSError, AttributeError):  # not POSIX: assume 8 GiB
        return 4 * 2**30


def check_memory(nbytes: float, what: str, fix: str, parameter: str | None = None) -> None:
    """Refuse, before allocating, a computation whose arrays need more than
    :func:`memory_limit`: the message gives the estimate and the fix."""
    limit = memory_limit()
    if nbytes > limit:
        raise ProblemError(
            f"{what} would take about {_size(nbytes)} of memory, more than the {_size(limit)} "
            f"cpsmc allows itself here (half of this machine's); {fix}",
            parameter=parameter,
        )


def _size(nbytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if nbytes < 1024 or unit == "PiB":
            return f"{nbytes:.3g} {unit}"
        nbytes /= 1024
    return f"{nbytes:.3g} PiB"


def format_duration(seconds: float) -> str:
    """``seconds`` in the largest unit of days, h, min or s, to three digits."""
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def check_run_memory(steps: int, n: int, m: int, runs: int = 1, parameter: str = "steps") -> None:
    """Refuse ``runs`` closed loops of ``steps`` steps whose arrays (state, reference,
    sliding variable, input, disturbance, delay traces and channel draws) would not fit
    in memory (:func:`check_memory`)."""
    per_step = 8 * (6 * n + 3 * m + 16)
    check_memory(
        float(steps) * runs * per_step,
        f"{runs} run(s) of {steps} steps" if runs > 1 else f"a run of steps = {steps}",
        "use fewer steps" + (" or runs" if runs > 1 else ""),
        parameter,
    )


def check_rng(rng: object, name: str = "rng") -> None:
    """Refuse a seed numpy would reject with its own error: anything but None, an int >= 0,
    a SeedSequence or a Generator (bools and strings included)."""
    if rng is None or isinstance(rng, (np.random.Generator, np.random.SeedSequence)):
        return
    if isinstance(rng, (bool, np.bool_)) or not isinstance(rng, (int, np.integer)):
        raise ProblemError(
            f"{name} must be None, an integer >= 0, a SeedSequence or a numpy Generator; got {rng!r}",
            parameter=name,
        )
    if rng < 0:
        raise ProblemError(f"{name} = {rng} but a seed must be >= 0", parameter=name)
