"""Find ns-3 and compile the loop-traffic program against it, once per machine.

``pip install "cpsmc[ns3]"`` brings the ``ns3`` wheel, which ships ns-3's C++ headers
and shared libraries (``ns3/include``, ``ns3/lib64``). The program
(``loop_traffic.cc``, in this package) is compiled with the system C++ compiler into
the build cache of :mod:`cpsmc.codegen.build`, keyed by its source, the ns-3 version,
the compiler and the flags, with an rpath to the wheel's libraries; no Python bindings
are loaded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from importlib import metadata
from importlib.resources import files
from pathlib import Path

from ...codegen.build import build_library, cache_dir, cache_key, find_compiler
from ...errors import BackendNotFound

__all__ = ["Ns3", "find_ns3", "build_program", "program_digest", "SOURCE", "MODULES"]

#: The ns-3 modules the program links (the kinds' stacks and what they need).
MODULES: tuple[str, ...] = (
    "core", "network", "internet", "point-to-point", "csma", "wifi", "mobility", "propagation",
    "lr-wpan", "sixlowpan", "lte", "applications", "traffic-control", "spectrum", "antenna", "stats",
)  # fmt: skip

#: The program's file name in this package.
SOURCE = "loop_traffic.cc"

FLAGS: tuple[str, ...] = ("-std=c++20", "-O2")


@dataclass(frozen=True)
class Ns3:
    """An installed ns-3 wheel.

    Parameters
    ----------
    version : str
        The wheel's version (``3.44.post0``).
    root : pathlib.Path
        Its ``ns3`` folder, holding ``include`` and ``lib64``.
    prefix : str
        The libraries' name prefix (``ns3.44``).
    """

    version: str
    root: Path
    prefix: str


def find_ns3() -> Ns3:
    """The installed ns-3 wheel.

    Raises
    ------
    BackendNotFound
        If it is not installed, or holds no headers and libraries, saying what to install.
    """
    install = 'install it with: pip install "cpsmc[ns3]" (the ns3 wheel from PyPI)'
    try:
        dist = metadata.distribution("ns3")
    except metadata.PackageNotFoundError:
        raise BackendNotFound(f"cpsmc network needs ns-3, which is not installed; {install}") from None
    root = Path(str(dist.locate_file("ns3")))
    core = sorted((root / "lib64").glob("libns3.*-core.so"))
    if not (root / "include" / "ns3" / "core-module.h").exists() or not core:
        raise BackendNotFound(f"the ns3 wheel at {root} holds no C++ headers and libraries; {install}")
    prefix = core[-1].name[len("lib") : -len("-core.so")]
    return Ns3(version=dist.version, root=root, prefix=prefix)


def program_digest() -> dict[str, str]:
    """What decides the simulator a run used: the ns-3 wheel's version and a SHA-256 of the
    program's source (a campaign's fingerprint holds it, so a resume after an upgrade of
    either does not mix two simulators in one dataset)."""
    import hashlib

    source = files(__package__).joinpath(SOURCE).read_text()
    return {"ns3": find_ns3().version, "program_sha256": hashlib.sha256(source.encode("utf-8")).hexdigest()}


def build_program() -> tuple[Path, float]:
    """The compiled program, built on first use.

    Returns
    -------
    pathlib.Path
        The executable in the build cache.
    float
        Seconds spent compiling (0 when it was cached).
    """
    ns3 = find_ns3()
    cxx = find_compiler(
        "CXX",
        ("g++", "c++"),
        "cpsmc network compiles its ns-3 program with a C++ compiler",
        "install g++ (Debian/Ubuntu: apt install g++) or set CXX",
    )
    source = files(__package__).joinpath(SOURCE).read_text()
    lib = ns3.root / "lib64"
    # the wheel's config-store refers to GTK symbols it never calls here: allow them unresolved
    links = [f"-L{lib}", f"-Wl,-rpath,{lib}", "-Wl,--allow-shlib-undefined"]
    links += [f"-l{ns3.prefix}-{module}" for module in MODULES]
    key = cache_key("ns3 loop traffic", source, ns3.version, str(ns3.root), cxx, *FLAGS, *links)
    program = cache_dir() / key / "loop_traffic"
    if program.exists():
        return program, 0.0

    def write(folder: Path) -> list[str]:
        (folder / SOURCE).write_text(source)
        return [f"-I{ns3.root / 'include'}", str(folder / SOURCE), *links]

    start = time.perf_counter()
    built = build_library("loop_traffic", key, write, FLAGS, what="the ns-3 loop-traffic program", cc=cxx)
    return built, time.perf_counter() - start
