"""The compiled engine: the generated loop built once (:mod:`cpsmc.codegen.build`) and
called through ctypes by ``simulate_batch(engine="c")``."""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import numpy as np

from .._threads import over_runs
from ..errors import ProblemError
from .build import build_library, cache_key, compiler
from .c_loop import GeneratedCode

__all__ = ["CompiledLoop", "build", "FLAGS"]

#: Flags of the engine's build: no -ffast-math, which would reorder the arithmetic.
FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-pedantic")

_TRACE_ERRORS = {
    1: "a delay is negative",
    2: "a delay d(k) exceeds k (no sequence before time 0)",
    3: "a delay grows by more than one step (the logic ZOH never goes back)",
    4: "steps and runs must be >= 1",
    5: "u_min > u_max, or a NaN limit",
    6: "the steady state: xs and us both NULL or both given, every entry finite",
}


class CompiledLoop:
    """The compiled batch entry point of one generated loop.

    Parameters
    ----------
    library : ctypes.CDLL
        The loaded shared library.
    code : GeneratedCode
        The code it was built from.
    n, m : int
        States and inputs.
    """

    def __init__(self, library: ctypes.CDLL, code: GeneratedCode, n: int, m: int) -> None:
        self._library = library
        self.code = code
        self.n, self.m = n, m
        batch = getattr(library, f"{code.prefix}_batch_about")
        double_p = ctypes.POINTER(ctypes.c_double)
        batch.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            double_p,
            ctypes.POINTER(ctypes.c_int32),
            double_p,
            double_p,
            double_p,
            double_p,
            double_p,
            double_p,
            double_p,
            ctypes.POINTER(ctypes.c_int64),
        ]
        batch.restype = ctypes.c_int
        self._batch = batch
        self._sampled = getattr(library, f"{code.prefix}_batch_sampled", None)
        if self._sampled is not None:
            int64_p = ctypes.POINTER(ctypes.c_int64)
            self._sampled.argtypes = [
                ctypes.c_int,
                ctypes.c_int,
                double_p,
                ctypes.POINTER(ctypes.c_uint64),
                *[double_p] * 6,
                *[int64_p] * 4,
                ctypes.POINTER(ctypes.c_int64),
            ]
            self._sampled.restype = ctypes.c_int

    def run(
        self,
        x0: np.ndarray,
        delays: np.ndarray,
        w: np.ndarray | None = None,
        u_min: np.ndarray | None = None,
        u_max: np.ndarray | None = None,
        equilibria: tuple[np.ndarray, np.ndarray] | None = None,
        threads: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``runs`` closed loops on applied-delay traces ``delays`` ``(R, steps)`` from
        ``x0`` ``(R, n)``: returns ``x`` ``(R, steps + 1, n)``, ``u`` ``(R, steps, m)``
        and the events ``(R, 5)`` (hold_last, zero_input, sequences_used, diverged_at,
        clipped). ``equilibria`` ``(x_s, u_s)``, ``(steps, n)`` and ``(steps, m)``: the
        steady state of the reference in force at each stamp (the origin when None).
        ``threads``: see :func:`~cpsmc._threads.run_threads` (the runs are split, the
        numbers are not)."""
        runs, steps = delays.shape
        n, m = self.n, self.m
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        d = np.ascontiguousarray(delays, dtype=np.int32)
        if x0.shape != (runs, n):
            raise ProblemError(f"x0 has shape {x0.shape} but must be ({runs}, {n})")
        x = np.empty((runs, steps + 1, n))
        u = np.full((runs, steps, m), np.nan)
        events = np.zeros((runs, 5), dtype=np.int64)
        w_c = None if w is None else np.ascontiguousarray(w, dtype=np.float64)
        if w_c is not None and w_c.shape != (runs, steps, n):
            raise ProblemError(f"w has shape {w_c.shape} but must be ({runs}, {steps}, {n})")
        bounds = _limits(u_min, u_max)
        about = _equilibria(equilibria, steps, n, m)

        shared = [_Shared(a) for a in (*bounds, *about)]  # the limits and steady states
        _check_code(_in_threads(self._batch, runs, steps, [x0, d, w_c, *shared, x, u, events], threads))
        return x, u, events

    def run_sampled(
        self,
        x0: np.ndarray,
        seeds: np.ndarray,
        steps: int,
        u_min: np.ndarray | None = None,
        u_max: np.ndarray | None = None,
        equilibria: tuple[np.ndarray, np.ndarray] | None = None,
        threads: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """``runs`` closed loops whose links the C draws (``{prefix}_batch_sampled``; the
        code must be generated with the network): ``seeds`` ``(R,)`` uint64, one per run.
        Returns ``x``, ``u``, the events ``(R, 7)`` (those of :meth:`run`, then the C-A and
        S-C dropouts) and the delays ``(lumped, applied, tau_ca, tau_sc)``, each ``(R,
        steps)`` int64. Each run draws from its own seed, so splitting the runs over
        ``threads`` changes no number."""
        if self._sampled is None:
            raise ProblemError("this loop was generated without a network: no sampled batch")
        runs, n, m = len(seeds), self.n, self.m
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        keys = np.ascontiguousarray(seeds, dtype=np.uint64)
        if x0.shape != (runs, n):
            raise ProblemError(f"x0 has shape {x0.shape} but must be ({runs}, {n})")
        x = np.empty((runs, steps + 1, n))
        u = np.full((runs, steps, m), np.nan)
        events = np.zeros((runs, 7), dtype=np.int64)
        delays = [np.empty((runs, steps), dtype=np.int64) for _ in range(4)]
        about = _equilibria(equilibria, steps, n, m)
        bounds = _limits(u_min, u_max)
        shared = [_Shared(a) for a in (*bounds, *about)]
        arguments = [x0, keys, *shared, x, u, *delays, events]
        _check_code(_in_threads(self._sampled, runs, steps, arguments, threads))
        return x, u, events, tuple(delays)


class _Shared:
    """An argument of a batch entry point that every slice of the runs shares (not cut)."""

    def __init__(self, array: np.ndarray | None) -> None:
        self.array = array


def _in_threads(function: Any, runs: int, steps: int, arguments: list[Any], threads: int | None) -> int:
    """``function(b - a, steps, *arguments)`` on consecutive slices ``[a, b)`` of the runs,
    in threads (ctypes releases the GIL during the call): each array has one row per run
    and is cut to the slice, a :class:`_Shared` one is passed whole; each goes as a pointer
    to its dtype (None as NULL). The first non-zero return code, or 0."""

    def pointer(array: np.ndarray | None) -> Any:
        if array is None:
            return None
        return array.ctypes.data_as(ctypes.POINTER(np.ctypeslib.as_ctypes_type(array.dtype)))

    def part(a: int, b: int) -> int:
        cut = [
            arg.array if isinstance(arg, _Shared) else None if arg is None else arg[a:b] for arg in arguments
        ]
        return int(function(b - a, steps, *map(pointer, cut)))

    return next((code for code in over_runs(part, runs, threads) if code), 0)


def _limits(u_min: np.ndarray | None, u_max: np.ndarray | None) -> list[np.ndarray | None]:
    """The actuator's limits as contiguous float64 arrays (None: that side is unbounded)."""
    return [None if b is None else np.ascontiguousarray(b, dtype=np.float64) for b in (u_min, u_max)]


def _check_code(code: int) -> None:
    """Raise for a return code of the batch entry points other than ``PSMC_OK``."""
    if code != 0:
        raise ProblemError(f"the compiled loop rejected its input: {_TRACE_ERRORS.get(code, code)}")


def _equilibria(
    equilibria: tuple[np.ndarray, np.ndarray] | None, steps: int, n: int, m: int
) -> list[np.ndarray | None]:
    """``(x_s, u_s)`` as contiguous ``(steps, n)``, ``(steps, m)`` arrays, or two None."""
    if equilibria is None:
        return [None, None]
    x_s, u_s = (np.ascontiguousarray(a, dtype=np.float64) for a in equilibria)
    if x_s.shape != (steps, n) or u_s.shape != (steps, m):
        raise ProblemError(f"equilibria must be ({steps}, {n}) and ({steps}, {m}) arrays")
    return [x_s, u_s]


_LOADED: dict[str, CompiledLoop] = {}


def build(code: GeneratedCode, n: int, m: int) -> CompiledLoop:
    """Compile ``code`` (or reuse the cached build) and load it.

    Parameters
    ----------
    code : GeneratedCode
        The generated loop.
    n, m : int
        States and inputs.

    Returns
    -------
    CompiledLoop
        Its batch entry point.
    """
    key = cache_key(code.header, code.source, compiler(), *FLAGS)
    if key in _LOADED:
        return _LOADED[key]

    def sources(work: Path) -> list[str]:
        (work / f"{code.prefix}.h").write_text(code.header, encoding="utf-8")
        (work / f"{code.prefix}.c").write_text(code.source, encoding="utf-8")
        return [str(work / f"{code.prefix}.c")]

    library = build_library(f"lib{code.prefix}.so", key, sources, FLAGS, timeout=120)
    loaded = CompiledLoop(ctypes.CDLL(str(library)), code, n, m)
    _LOADED[key] = loaded
    return loaded
