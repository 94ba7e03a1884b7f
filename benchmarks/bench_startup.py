"""How fast the command line answers: ``cpsmc --help``, every ``cpsmc COMMAND --help`` and
``cpsmc check`` of the paper, beside ``python -c pass`` measured in the same run.

    python benchmarks/bench_startup.py --repeats 15 --out docs/bench

Each command is run as a new process (the installed ``cpsmc`` script), once to warm the
bytecode caches and then ``--repeats`` times; the median wall time is reported with its
ratio to the interpreter's own start. Bytecode caching is left on (as on a user's
machine) even when the calling shell sets ``PYTHONDONTWRITEBYTECODE``. The run also
records which heavy packages a ``--help`` imports (none, by design: the library is
imported lazily), and the floors nothing in cpsmc can go below: ``import numpy`` and
``import scipy.linalg``, which every controller needs. Writes ``startup.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: What a ``--help`` must not import.
HEAVY = ("numpy", "scipy", "matplotlib", "pyarrow", "flint", "tqdm")

#: The targets of the command line's start (seconds, on the 2-core machine).
TARGETS = {"help": 0.25, "check": 0.6}


def _cpsmc() -> list[str]:
    script = Path(sys.executable).with_name("cpsmc")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "cpsmc"]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["COLUMNS"] = "100"
    return env


def wall(command: list[str], repeats: int) -> dict[str, float]:
    """Median and spread of ``command``'s wall time over ``repeats`` runs after one warm run."""
    env = _env()
    subprocess.run(command, capture_output=True, env=env, timeout=120)  # warm the caches
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, env=env, timeout=120)
        times.append(time.perf_counter() - start)
        if done.returncode not in (0, 1):  # check exits 1 on findings: still an answer
            raise RuntimeError(f"{' '.join(command)} exited {done.returncode}: {done.stderr[-500:]!r}")
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times)}


def heavy_imports_at_help(command: str | None) -> list[str]:
    """The heavy packages that ``cpsmc [COMMAND] --help`` imports."""
    argv = [command, "--help"] if command else ["--help"]
    code = (
        "import sys\nfrom cpsmc.cli.main import main\n"
        f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=120
    )
    return json.loads(done.stdout.strip().splitlines()[-1].replace("'", '"'))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="timed runs per command (default 15)")
    parser.add_argument("--out", default="docs/bench", help="folder of startup.json")
    args = parser.parse_args(argv)
    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import build_parser

    commands = sorted(build_parser()._subparsers._group_actions[0].choices)  # type: ignore[union-attr]
    cpsmc = _cpsmc()
    load = os.getloadavg()[0]
    baseline = wall([sys.executable, "-c", "pass"], args.repeats)
    results: dict[str, object] = {
        "repeats": args.repeats,
        "cpus": os.cpu_count(),
        "load_average_at_start": load,
        "baseline_python_pass": baseline,
        "floor_import_numpy": wall([sys.executable, "-c", "import numpy"], args.repeats),
        "floor_import_scipy_linalg": wall([sys.executable, "-c", "import scipy.linalg"], args.repeats),
    }
    timings: dict[str, dict[str, float]] = {"--help": wall([*cpsmc, "--help"], args.repeats)}
    for name in commands:
        timings[f"{name} --help"] = wall([*cpsmc, name, "--help"], args.repeats)
    timings["check paper"] = wall([*cpsmc, "check", str(paper_scenario_path())], args.repeats)
    for timing in timings.values():
        timing["ratio_to_python"] = timing["median_s"] / baseline["median_s"]
    helps = [t["median_s"] for k, t in timings.items() if k.endswith("--help")]
    results["commands"] = timings
    results["slowest_help_s"] = max(helps)
    results["help_target_s"] = TARGETS["help"]
    results["help_target_met"] = max(helps) <= TARGETS["help"]
    results["check_target_s"] = TARGETS["check"]
    results["check_target_met"] = timings["check paper"]["median_s"] <= TARGETS["check"]
    results["heavy_imports_at_help"] = {
        name or "--help": heavy_imports_at_help(name) for name in (None, *commands)
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "startup.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    print(
        f"python -c pass {baseline['median_s']:.3f} s; cpsmc --help {timings['--help']['median_s']:.3f} s; "
        f"slowest COMMAND --help {max(helps):.3f} s (target {TARGETS['help']} s); check of the paper "
        f"{timings['check paper']['median_s']:.3f} s (target {TARGETS['check']} s); wrote {out / 'startup.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
