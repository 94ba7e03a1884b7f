"""Build C with the system compiler into a per-machine cache: one helper for every
compiled artifact (the loop's engine, the embedded QP).

A build is keyed by the SHA-256 of everything that determines it (sources, compiler,
flags, and whatever the caller adds), in ``$CPSMC_CACHE`` or ``$XDG_CACHE_HOME/cpsmc``
(``~/.cache/cpsmc``), so the same code is compiled once per machine. Each build runs in
its own scratch folder and the library is renamed into place, so two processes building
the same code at once (campaign workers) never load half a file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from .._progress import working
from ..errors import BackendNotFound, ProblemError

__all__ = [
    "compiler",
    "find_compiler",
    "cache_dir",
    "cache_key",
    "build_library",
    "GCC_STRICT",
    "CLANG_STRICT",
    "CLANG_EXCEPTIONS",
]

#: The strict gcc build every generated file passes without a warning.
GCC_STRICT = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")

#: What ``clang -Weverything`` checks that the generated C does not follow, and why:
#: ``-Wpadded`` reports the compiler's own alignment of the C nodes' structs (there is
#: nothing to fix, and reordering the fields for it would hide the packet layout).
CLANG_EXCEPTIONS = ("-Wno-padded",)

#: The clang build every generated file passes without a warning.
CLANG_STRICT = ("-std=c99", "-Weverything", *CLANG_EXCEPTIONS)


def compiler() -> str:
    """The C compiler: ``$CC``, else ``cc`` or ``gcc`` on the PATH.

    Returns
    -------
    str
        The compiler's path.

    Raises
    ------
    BackendNotFound
        If none is found, saying how to install one.
    """
    return find_compiler(
        "CC",
        ("cc", "gcc"),
        "the compiled engine needs a C compiler",
        "install gcc (Debian/Ubuntu: apt install gcc; macOS: xcode-select --install) or set CC, "
        "or use engine='numpy'",
    )


def find_compiler(variable: str, names: Sequence[str], needed: str, fix: str) -> str:
    """``$variable``, else the first of ``names`` on the PATH.

    Parameters
    ----------
    variable : str
        The environment variable that names the compiler (``CC``, ``CXX``).
    names : sequence of str
        The programs to look for without it.
    needed : str
        Who needs it, for the message (``"the compiled engine needs a C compiler"``).
    fix : str
        How to install one.

    Raises
    ------
    BackendNotFound
        If none is found, with ``needed`` and ``fix``.
    """
    name = os.environ.get(variable)
    found = shutil.which(name) if name else next(filter(None, map(shutil.which, names)), None)
    if not found:
        raise BackendNotFound(
            f"{needed} and none was found" + (f" ({variable} = {name!r})" if name else "") + f": {fix}"
        )
    return found


def cache_dir() -> Path:
    """Where builds are kept (created on first use).

    Returns
    -------
    pathlib.Path
        ``$CPSMC_CACHE``, else ``$XDG_CACHE_HOME/cpsmc`` or ``~/.cache/cpsmc``.
    """
    base = os.environ.get("CPSMC_CACHE")
    if base:
        return Path(base)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cpsmc"


def cache_key(*parts: str | bytes) -> str:
    """A short SHA-256 of ``parts`` (each one separated from the next).

    Parameters
    ----------
    *parts : str or bytes
        What determines the build.

    Returns
    -------
    str
        24 hexadecimal digits.
    """
    digest = hashlib.sha256()
    for part in parts:
        digest.update(part if isinstance(part, bytes) else part.encode("utf-8"))
        digest.update(b"\0")
    return digest.hexdigest()[:24]


def build_library(
    name: str,
    key: str,
    write_sources: Callable[[Path], Sequence[str]],
    flags: Sequence[str],
    *,
    what: str = "the generated code",
    timeout: float = 300.0,
    cc: str | None = None,
) -> Path:
    """Compile a shared library once per ``key``, or return the cached one.

    Parameters
    ----------
    name : str
        File name of the library in its cache folder (``libpsmc.so``).
    key : str
        The build's key (:func:`cache_key` of everything that determines it).
    write_sources : callable
        ``write_sources(folder) -> [arguments]``: writes the sources into a scratch
        folder and returns the compiler arguments that name them (sources, ``-I``).
    flags : sequence of str
        Compiler flags (``-shared`` and ``-fPIC`` among them).
    what : str
        What is built, for the error message.
    timeout : float
        Seconds the compiler may take.
    cc : str, optional
        The compiler; :func:`compiler` (C) by default. The output is named by ``name``
        whatever it is (a library, or a program when ``flags`` hold no ``-shared``).

    Returns
    -------
    pathlib.Path
        The library in the cache.

    Raises
    ------
    ProblemError
        If the compiler fails, with its message.
    """
    cc = cc or compiler()
    folder = cache_dir() / key
    library = folder / name
    if library.exists():
        return library
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as scratch:
        work = Path(scratch)
        arguments = list(write_sources(work))
        with working(f"compiling {what} (first use, cached in {folder})"):
            done = subprocess.run(
                [cc, *flags, "-o", str(work / "output"), *arguments, "-lm"],
                capture_output=True,
                text=True,
                timeout=timeout,
            )
        if done.returncode != 0:
            raise ProblemError(f"{cc} could not build {what}:\n{done.stderr.strip()[:2000]}")
        os.replace(work / "output", library)
    return library
