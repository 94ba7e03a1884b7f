"""Speed of ``cpsmc network``: ns-3 wall-clock seconds per simulated second of the loop's
traffic for each network of ``cpsmc study markov-validity``, against a point-to-point
link without cross traffic measured in the same run (the baseline), and the time to
compile the ns-3 program into an empty cache.

Each network simulates ``--steps`` steps of the paper's loop (T = 10 ms; 50 ms for
802.15.4), ``--repeats`` times with seeds 0, 1, ..; the medians are reported. Run from
the repository root:

    python benchmarks/bench_network.py [--repeats 3] [--steps 1000] --out docs/bench
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

from cpsmc import load_scenario, paper_scenario_path
from cpsmc.realloop.ns3 import build_program, parse_netspec, simulate_network
from cpsmc.studies.markov_validity import NETWORKS, network_scenario

BASELINE = {"kind": "p2p", "p2p": {"rate_bps": 1e6, "delay_s": 0.002}}


def compile_seconds() -> float:
    """Seconds to build the program into an empty cache."""
    previous = os.environ.get("CPSMC_CACHE")
    with tempfile.TemporaryDirectory() as scratch:
        os.environ["CPSMC_CACHE"] = scratch
        try:
            _, seconds = build_program()
        finally:
            if previous is None:
                os.environ.pop("CPSMC_CACHE")
            else:
                os.environ["CPSMC_CACHE"] = previous
    return seconds


def measure(name: str, spec_data: dict, steps: int, repeats: int) -> dict:
    scenario = network_scenario(name, load_scenario(paper_scenario_path()))
    spec = parse_netspec(spec_data, name)
    seconds = []
    for seed in range(repeats):
        run = simulate_network(scenario, spec.with_seed(seed), steps)
        seconds.append(run.ns3_seconds)
    # what ns-3 simulates: the settling time, the warm-up, the steps and the drain
    top = spec.top
    simulated = top["settle_s"] + (top["warmup_steps"] + steps) * scenario.plant.T + top["drain_s"]
    median = statistics.median(seconds)
    return {
        "network": name,
        "T": scenario.plant.T,
        "steps": steps,
        "simulated_s": simulated,
        "ns3_s_median": median,
        "ns3_s_all": seconds,
        "per_simulated_second": median / simulated,
        "per_loop_second": median / (steps * scenario.plant.T),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = parser.parse_args()
    build_program()  # the timed runs use the cached program
    rows = [measure("p2p baseline", BASELINE, args.steps, args.repeats)]
    for name, data in NETWORKS.items():
        rows.append(measure(name, data, args.steps, args.repeats))
    base = rows[0]["per_simulated_second"]
    for row in rows:
        row["ratio_to_baseline"] = row["per_simulated_second"] / base
    compiled = compile_seconds()
    result = {"repeats": args.repeats, "steps": args.steps, "compile_s": compiled, "networks": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "network.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        f"ns-3 time per simulated second, median of {args.repeats} runs of {args.steps} steps "
        f"(`python benchmarks/bench_network.py --repeats {args.repeats} --steps {args.steps}`); "
        f"compiling the program into an empty cache took {compiled:.1f} s.",
        "",
        "| network | T (s) | simulated (s) | ns-3 (s, median) | per simulated s | per loop s | x baseline |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['network']} | {row['T']:g} | {row['simulated_s']:.2f} | {row['ns3_s_median']:.3f} | "
            f"{row['per_simulated_second']:.4f} | {row['per_loop_second']:.4f} | {row['ratio_to_baseline']:.1f} |"
        )
    (args.out / "network.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
