"""The solver comparison, the control-loop timings and the peers: ``cpsmc bench solvers``.

Run from the repository root (the full run takes several minutes):

    python benchmarks/bench_solvers.py --out docs/bench          # what docs/benchmarks.md shows
    python benchmarks/bench_solvers.py --quick --out /tmp/bench  # a smoke test
"""

import sys

from cpsmc.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", "solvers", *sys.argv[1:]]))
