"""Time of the mean-square analysis as the number of modes and the state grow.

For each case: build the linearized loop, run 300 steps of the second-moment recursion,
compute the spectral radius; medians over repeats, with the ratio to the paper's example
measured in the same run (the baseline). The cases: the paper's plant over lossy links
with growing bounds (more modes, a longer history), and a 12-state, 4-input plant.
Run from the repository root:

    python benchmarks/bench_analysis.py [--repeats 3] [--out docs/bench/analysis.md]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cpsmc import (
    Controller,
    DelayChain,
    Network,
    PredictionModel,
    PSMCLaw,
    SlidingSurface,
    design_surface,
    load_scenario,
    make_reaching_law,
    paper_scenario_path,
)
from cpsmc.analysis import linearized_loop
from cpsmc.campaign import lossy_link


def measure(controller, network, x0, repeats):
    times, loop = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        loop = linearized_loop(controller, network)
        loop.system.second_moments(loop.initial_moments(x0), 300)
        rho = loop.system.spectral_radius()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), len(loop.modes), loop.system.dimension, rho


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="docs/bench/analysis.md")
    args = parser.parse_args()
    scenario = load_scenario(paper_scenario_path())
    psmc = scenario.controller()
    cases = [("paper's channels (baseline)", psmc, scenario.network, scenario.x0)]
    for bound in (1, 2, 3, 4):
        link = DelayChain(bound, bound, lossy_link(bound, bound, 0.6))
        cases.append((f"lossy links, tau_max = rho_max = {bound}", psmc, Network(link, link), scenario.x0))
    from cpsmc.bench import _large_plant

    plant, x0 = _large_plant()  # the solver benchmark's 12-state, 4-input plant
    surface: SlidingSurface = design_surface(plant, np.linspace(0.5, 0.8, plant.n_states - plant.n_inputs))
    law = PSMCLaw(PredictionModel(surface, 12, 9), make_reaching_law("chattering-free", 8.0, 0.5, 0.01))
    cases.append(("12-state, 4-input plant, paper's channels", Controller(law), scenario.network, x0))
    rows, base = [], None
    for name, controller, network, x0 in cases:
        seconds, modes, dimension, rho = measure(controller, network, x0, args.repeats)
        base = base or seconds
        rows.append(f"| {name} | {modes} | {dimension} | {modes * dimension ** 2} | {rho:.4f} | {seconds:.3f} | "
                    f"{seconds / base:.1f}x |")
        print(rows[-1], flush=True)
    text = ["# Mean-square analysis: time as modes and states grow", "",
            f"`python benchmarks/bench_analysis.py --repeats {args.repeats}`: build the linearized loop, 300 steps "
            "of the second-moment recursion and the spectral radius (ARPACK, matrix-free); median of "
            f"{args.repeats} repeats, ratio to the first row measured in the same run.", "",
            "| case | modes | state (n (D+1)) | operator size | spectral radius | seconds | ratio |",
            "|---|---|---|---|---|---|---|", *rows, ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(text), encoding="utf-8")


if __name__ == "__main__":
    main()
