"""Build generated C with the system compiler and call it through ctypes.

A build is cached by the SHA-256 of its source, compiler and flags, in
``$CPSMC_CACHE`` or ``$XDG_CACHE_HOME/cpsmc`` (``~/.cache/cpsmc``), so a scenario is
compiled once per machine. The shared library is written under a temporary name and
renamed into place, so two processes building the same code at once never load half a
file.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..errors import BackendNotFound, ProblemError
from .c_loop import GeneratedCode

__all__ = ["CompiledLoop", "build", "compiler", "cache_dir", "FLAGS"]

#: Flags of the engine's build: no -ffast-math, which would reorder the arithmetic.
FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-pedantic")

_TRACE_ERRORS = {1: "a delay is negative", 2: "a delay d(k) exceeds k (no sequence before time 0)",
                 3: "a delay grows by more than one step (the logic ZOH never goes back)",
                 4: "steps and runs must be >= 1"}


def compiler() -> str:
    """The C compiler: ``$CC``, else ``cc`` or ``gcc`` on the PATH."""
    name = os.environ.get("CC")
    found = shutil.which(name) if name else (shutil.which("cc") or shutil.which("gcc"))
    if not found:
        raise BackendNotFound("the compiled engine needs a C compiler and none was found"
                              + (f" (CC = {name!r})" if name else "")
                              + ": install gcc (Debian/Ubuntu: apt install gcc; macOS: xcode-select --install) "
                              "or set CC, or use engine='numpy'")
    return found


def cache_dir() -> Path:
    """Where builds are kept (created on first use)."""
    base = os.environ.get("CPSMC_CACHE")
    if base:
        return Path(base)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cpsmc"


class CompiledLoop:
    """The compiled batch entry point of one generated loop."""

    def __init__(self, library: ctypes.CDLL, code: GeneratedCode, n: int, m: int) -> None:
        self._library = library
        self.code = code
        self.n, self.m = n, m
        batch = getattr(library, f"{code.prefix}_batch")
        double_p = ctypes.POINTER(ctypes.c_double)
        batch.argtypes = [ctypes.c_int, ctypes.c_int, double_p, ctypes.POINTER(ctypes.c_int32), double_p,
                          double_p, double_p, double_p, double_p, ctypes.POINTER(ctypes.c_int64)]
        batch.restype = ctypes.c_int
        self._batch = batch

    def run(self, x0: np.ndarray, delays: np.ndarray, w: np.ndarray | None = None,
            u_min: np.ndarray | None = None,
            u_max: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``runs`` closed loops on applied-delay traces ``delays`` ``(R, steps)`` from
        ``x0`` ``(R, n)``: returns ``x`` ``(R, steps + 1, n)``, ``u`` ``(R, steps, m)``
        and the events ``(R, 5)`` (hold_last, zero_input, sequences_used, diverged_at,
        clipped)."""
        runs, steps = delays.shape
        n, m = self.n, self.m
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        d = np.ascontiguousarray(delays, dtype=np.int32)
        if x0.shape != (runs, n):
            raise ProblemError(f"x0 has shape {x0.shape} but must be ({runs}, {n})")
        x = np.empty((runs, steps + 1, n))
        u = np.full((runs, steps, m), np.nan)
        events = np.zeros((runs, 5), dtype=np.int64)
        pointer = lambda a: None if a is None else a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
        w_c = None if w is None else np.ascontiguousarray(w, dtype=np.float64)
        if w_c is not None and w_c.shape != (runs, steps, n):
            raise ProblemError(f"w has shape {w_c.shape} but must be ({runs}, {steps}, {n})")
        bounds = [None if b is None else np.ascontiguousarray(b, dtype=np.float64) for b in (u_min, u_max)]
        code = self._batch(runs, steps, pointer(x0), d.ctypes.data_as(ctypes.POINTER(ctypes.c_int32)), pointer(w_c),
                           pointer(bounds[0]), pointer(bounds[1]), pointer(x), pointer(u),
                           events.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)))
        if code != 0:
            raise ProblemError(f"the compiled loop rejected the delay traces: {_TRACE_ERRORS.get(code, code)}")
        return x, u, events


_LOADED: dict[str, CompiledLoop] = {}


def build(code: GeneratedCode, n: int, m: int) -> CompiledLoop:
    """Compile ``code`` (or reuse the cached build) and load it."""
    cc = compiler()
    digest = hashlib.sha256("\0".join([code.header, code.source, cc, *FLAGS]).encode()).hexdigest()[:24]
    if digest in _LOADED:
        return _LOADED[digest]
    folder = cache_dir() / digest
    library = folder / f"lib{code.prefix}.so"
    if not library.exists():
        folder.mkdir(parents=True, exist_ok=True)
        # each build in its own scratch folder: two processes building the same code at
        # once (campaign workers) never read each other's half-written files
        with tempfile.TemporaryDirectory(dir=folder) as scratch:
            work = Path(scratch)
            (work / f"{code.prefix}.h").write_text(code.header, encoding="utf-8")
            (work / f"{code.prefix}.c").write_text(code.source, encoding="utf-8")
            done = subprocess.run([cc, *FLAGS, "-o", str(work / "lib.so"), str(work / f"{code.prefix}.c"), "-lm"],
                                  capture_output=True, text=True, timeout=120)
            if done.returncode != 0:
                raise ProblemError(f"{cc} could not build the generated code:\n{done.stderr.strip()}")
            os.replace(work / "lib.so", library)
    loaded = CompiledLoop(ctypes.CDLL(str(library)), code, n, m)
    _LOADED[digest] = loaded
    return loaded
