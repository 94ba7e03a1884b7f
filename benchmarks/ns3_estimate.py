"""How close ``cpsmc network``'s time estimate is to the ns-3 runs it guards.

``simulate_network`` refuses a run whose estimate (:func:`cpsmc.realloop.ns3.estimate_seconds`)
passes one hour, before ns-3 is built or run. This runs each network below once and
writes the measured wall-clock seconds beside the estimate, and their ratio: a ratio
below 1 is an estimate that lets a run take longer than it says. Run from the repository
root::

    python benchmarks/ns3_estimate.py --out docs/bench
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cpsmc import load_scenario, paper_scenario_path
from cpsmc.io.scenario import parse_scenario
from cpsmc.realloop.ns3 import estimate_seconds, simulate_network
from cpsmc.realloop.ns3.spec import parse_netspec

# (kind, T, steps, the kind's table): each kind, loaded and light, its stations or nodes
# and its background traffic varied
CASES = [
    ("p2p", 0.01, 5000, {}),
    ("p2p", 0.01, 500, {"cross_load": 0.9, "rate_bps": 1e8}),
    ("csma", 0.01, 500, {"nodes": 10, "cross_load": 0.9, "rate_bps": 1e7}),
    ("wifi", 0.01, 100, {"stations": 5, "background_pps": 100}),
    ("wifi", 0.01, 100, {"stations": 40, "background_pps": 100}),
    ("wifi", 0.01, 100, {"stations": 2, "background_pps": 1e5}),
    ("lte", 0.01, 100, {"stations": 1, "background_pps": 20}),
    ("lte", 0.01, 100, {"stations": 30, "background_pps": 100}),
    ("lte", 0.01, 100, {"stations": 2, "background_pps": 1e4}),
    ("lrwpan", 0.1, 30, {"nodes": 5, "background_pps": 1}),
    ("lrwpan", 0.1, 30, {"nodes": 80, "background_pps": 1}),
    ("lrwpan", 0.1, 10, {"nodes": 4, "background_pps": 1e4}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder for ns3_estimate.json")
    args = parser.parse_args()
    base = load_scenario(paper_scenario_path()).to_dict()
    rows = []
    for kind, T, steps, options in CASES:
        scenario = parse_scenario({**base, "plant": {**base["plant"], "T": T}})
        spec = parse_netspec({"kind": kind, kind: options})
        estimate = estimate_seconds(spec, steps, T)
        run = simulate_network(scenario, spec, steps=steps)
        rows.append(
            {
                "kind": kind,
                "T": T,
                "steps": steps,
                "options": options,
                "measured_s": run.ns3_seconds,
                "estimate_s": estimate,
                "ratio": estimate / run.ns3_seconds,
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    ratios = [row["ratio"] for row in rows]
    data = {
        "runs": rows,
        "runs_count": len(rows),
        "smallest_ratio": min(ratios),
        "largest_ratio": max(ratios),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ns3_estimate.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {out / 'ns3_estimate.json'}")


if __name__ == "__main__":
    main()
