"""The speed of two source trees of cpsmc, measured in one run (a refactoring's check).

Each measurement runs in a fresh interpreter with ``PYTHONPATH`` set to one tree, the
two trees alternating, so that both see the same machine. Reported: medians over the
rounds and the per-round ratios ``new / base``. With ``--callgrind`` the measure is
instead the instructions counted by valgrind (repeatable on a noisy machine): each case
minus the same interpreter doing nothing but the set-up.

    git worktree add ../cpsmc-base <commit>
    python benchmarks/compare_trees.py ../cpsmc-base . [--rounds 5] [--callgrind]

Cases: the closed-form step ``PSMCLaw.sequence`` on the paper's example, ``simulate`` of
300 steps (with the delay-free rerun), and ``simulate_batch`` of 1000 x 300 on the numpy
and the C engine (100 x 300 under callgrind).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
import numpy as np
import cpsmc
try:
    from cpsmc.sim import simulate_batch
except ImportError:  # trees before the layered package
    from cpsmc.batch import simulate_batch
mode, count = sys.argv[1], int(sys.argv[2])
scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
controller = scenario.paper_controllers()["PSMC"]
law, x0, network = controller.law, scenario.x0, scenario.network
trace = network.sample(300, rng=2019)
seeds = np.random.SeedSequence(2019).spawn(1000)
simulate_batch(controller, x0, seeds=seeds[:4], network=network, steps=20, engine="c")  # build once
cases = {
    "sequence_us": (lambda: law.sequence(x0), 1e6),
    "simulate_300_ms": (lambda: cpsmc.simulate(controller, x0, trace=trace), 1e3),
    "batch_numpy_1000x300_s": (lambda: simulate_batch(controller, x0, seeds=seeds, network=network, steps=300,
                                                      metrics=False), 1.0),
    "batch_c_1000x300_s": (lambda: simulate_batch(controller, x0, seeds=seeds, network=network, steps=300,
                                                  metrics=False, engine="c"), 1.0),
}
if mode == "time":
    repeats = {"sequence_us": (200, 50), "simulate_300_ms": (15, 1), "batch_numpy_1000x300_s": (3, 1),
               "batch_c_1000x300_s": (5, 1)}
    out = {}
    for name, (function, unit) in cases.items():
        rounds, inner = repeats[name]
        times = []
        for _ in range(rounds):
            start = time.perf_counter()
            for _ in range(inner):
                function()
            times.append((time.perf_counter() - start) / inner)
        out[name] = float(np.median(times)) * unit
    print(json.dumps(out))
elif mode != "idle":
    small = seeds[:100]
    function = {"sequence": lambda: law.sequence(x0), "simulate": lambda: cpsmc.simulate(controller, x0, trace=trace),
                "batch": lambda: simulate_batch(controller, x0, seeds=small, network=network, steps=300,
                                                metrics=False)}[mode]
    for _ in range(count):
        function()
"""


def run(tree: Path, args: list[str], callgrind: bool) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    command = [sys.executable, CHILD_PATH, *args]
    if callgrind:
        command = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", *command]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=3600, check=True)
    if callgrind:
        line = next(line for line in done.stderr.splitlines() if "Collected" in line)
        return line.split()[-1]
    return done.stdout.strip().splitlines()[-1]


def main() -> None:
    global CHILD_PATH
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the tree to compare against")
    parser.add_argument("new", type=Path, help="the tree being measured")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--callgrind", action="store_true", help="count instructions instead of timing")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        CHILD_PATH = str(Path(scratch) / "child.py")
        Path(CHILD_PATH).write_text(CHILD)
        os.environ.setdefault("CPSMC_CACHE", str(Path(scratch) / "cache"))
        trees = {"base": args.base.resolve(), "new": args.new.resolve()}
        if args.callgrind:
            counts = {"sequence": 20000, "simulate": 20, "batch": 2}
            result = {}
            for name, tree in trees.items():
                idle = int(run(tree, ["idle", "0"], True))
                result[name] = {
                    case: (int(run(tree, [case, str(n)], True)) - idle) / n for case, n in counts.items()
                }
            for case in counts:
                base, new = result["base"][case], result["new"][case]
                print(
                    f"{case}: base {base:,.0f}, new {new:,.0f} instructions per call; new/base {new / base:.3f}"
                )
            return
        rows: dict[str, list[dict[str, float]]] = {"base": [], "new": []}
        for _ in range(args.rounds):
            for name, tree in trees.items():
                rows[name].append(json.loads(run(tree, ["time", "0"], False)))
        for case in rows["base"][0]:
            base = [r[case] for r in rows["base"]]
            new = [r[case] for r in rows["new"]]
            ratios = [n / b for b, n in zip(base, new, strict=True)]
            print(
                f"{case}: base median {statistics.median(base):.4g}, new median {statistics.median(new):.4g}, "
                f"new/base per round: median {statistics.median(ratios):.3f} "
                f"({', '.join(f'{r:.2f}' for r in ratios)})"
            )


CHILD_PATH = ""

if __name__ == "__main__":
    main()
