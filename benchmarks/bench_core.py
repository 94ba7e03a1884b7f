"""Per-step cost of the closed-form PSMC controller on the paper's example.

Medians over repeated timings, with ratios to a baseline measured in the same run: the
bare matrix-vector product ``K @ v`` that law (23) cannot avoid. Run from the repository
root:

    python benchmarks/bench_core.py [--repeats 2000] [--out docs/bench/core.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import cpsmc
from cpsmc.io.output import versions


def timings(function, repeats: int, inner: int = 1) -> np.ndarray:
    """Seconds per call of ``function`` (``inner`` calls per timing)."""
    out = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            function()
        out[i] = (time.perf_counter() - start) / inner
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--out", default="docs/bench/core.json")
    args = parser.parse_args()

    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    controllers = scenario.paper_controllers()
    law = controllers["PSMC"].law
    x0 = scenario.x0
    trace = scenario.network.sample(300, rng=2019)
    vector = np.random.default_rng(0).normal(size=law.gain.shape[1])
    gain = law.gain

    cases = {
        "baseline: K @ v (numpy matvec, 18x24)": (lambda: gain @ vector, args.repeats, 100),
        "law.sequence(x): reference (15) + law (23)": (lambda: law.sequence(x0), args.repeats, 20),
        "simulate 300 steps, PSMC, no delay-free rerun": (
            lambda: cpsmc.sim.simulate(
                controllers["PSMC"], x0, trace=trace, options=cpsmc.LoopOptions(delay_free_reference=False)
            ),
            max(20, args.repeats // 100),
            1,
        ),
        "simulate 300 steps, PSMC + #1 + #2 (with delay-free reruns)": (
            lambda: [cpsmc.sim.simulate(c, x0, trace=trace) for c in controllers.values()],
            max(10, args.repeats // 200),
            1,
        ),
    }
    rows = []
    baseline = None
    for name, (function, repeats, inner) in cases.items():
        t = timings(function, repeats, inner)
        median = float(np.median(t))
        baseline = baseline or median
        rows.append(
            {
                "case": name,
                "median_s": median,
                "p90_s": float(np.percentile(t, 90)),
                "repeats": repeats,
                "ratio_to_baseline": median / baseline,
            }
        )
    result = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
        "versions": versions(),
        "rows": rows,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print("| case | median | p90 | ratio to baseline |\n|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['case']} | {row['median_s'] * 1e6:.2f} us | {row['p90_s'] * 1e6:.2f} us | "
            f"{row['ratio_to_baseline']:.1f} |"
        )


if __name__ == "__main__":
    main()
