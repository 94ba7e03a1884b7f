"""Time of the mean-square analysis as the number of modes and the state grow.

For each case: the whole ``analyze`` (build, reachable subspaces, both spectral radii,
300 steps of the second-moment recursion); medians over repeats, with the ratio to the
paper's example measured in the same run (the baseline); and 300 steps of the recursion
with the delay-line step against the dense step on the same operator. The cases: the
paper's example (PSMC, #1, the timestamp composition), its plant over lossy links with
growing bounds (more modes, a longer history), and a 12-state, 4-input plant.
Run from the repository root:

    python benchmarks/bench_analysis.py [--repeats 3] --out docs/bench
"""

from __future__ import annotations

import argparse
import time
import warnings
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
from cpsmc.analysis import MarkovJumpSystem, analyze, linearized_loop
from cpsmc.errors import CPSMCWarning
from cpsmc.network import lossy_link


def measure(controller, network, x0, repeats):
    """Median seconds of the whole analysis (build, reachable subspaces, both spectral
    radii, 300 steps), and of 300 steps of the recursion with the delay-line step against
    the dense ``F X F'`` step on the same operator."""
    times, structured, dense, result, loop = [], [], [], None, None
    for _ in range(repeats):
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CPSMCWarning)
            result = analyze(controller, network, x0, 300)
        times.append(time.perf_counter() - start)
        loop = linearized_loop(controller, network)
        X0 = loop.initial_moments(x0)
        for system, store in (
            (loop.system, structured),
            (MarkovJumpSystem(loop.system.F, loop.system.P), dense),
        ):
            start = time.perf_counter()
            system.second_moments(X0, 300)
            store.append(time.perf_counter() - start)
    return (
        float(np.median(times)),
        float(np.median(structured)),
        float(np.median(dense)),
        len(loop.modes),
        loop.system.dimension,
        result,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--out", required=True, help="folder to write analysis.md into (docs/bench for the docs' figures)"
    )
    args = parser.parse_args()
    scenario = load_scenario(paper_scenario_path())
    psmc = scenario.controller()
    cases = [
        ("paper's channels (baseline)", psmc, scenario.network, scenario.x0),
        ("paper's channels, #1", scenario.controller("hold"), scenario.network, scenario.x0),
        (
            "paper's channels, timestamp composition",
            psmc,
            Network(scenario.network.ca, scenario.network.sc, "timestamp"),
            scenario.x0,
        ),
    ]
    for bound in (1, 2, 3, 4):
        link = DelayChain(bound, bound, lossy_link(bound, bound, 0.6))
        cases.append((f"lossy links, tau_max = rho_max = {bound}", psmc, Network(link, link), scenario.x0))
    from cpsmc.studies.bench import _large_plant

    plant, x0 = _large_plant()  # the solver benchmark's 12-state, 4-input plant
    surface: SlidingSurface = design_surface(plant, np.linspace(0.5, 0.8, plant.n_states - plant.n_inputs))
    law = PSMCLaw(PredictionModel(surface, 12, 9), make_reaching_law("chattering-free", 8.0, 0.5, 0.01))
    cases.append(("12-state, 4-input plant, paper's channels", Controller(law), scenario.network, x0))
    rows, base = [], None
    for name, controller, network, x0 in cases:
        seconds, structured, dense, modes, dimension, result = measure(controller, network, x0, args.repeats)
        base = base or seconds
        rows.append(
            f"| {name} | {modes} | {dimension} | {modes * dimension**2} | {result.spectral_radius:.4f} | "
            f"{result.reachable_spectral_radius:.4f} | {seconds:.3f} | {seconds / base:.1f}x | "
            f"{structured:.3f} | {dense:.3f} | {dense / structured:.1f}x |"
        )
        print(rows[-1], flush=True)
    text = [
        "# Mean-square analysis: time as modes and states grow",
        "",
        f"`python benchmarks/bench_analysis.py --repeats {args.repeats} --out docs/bench`: `analyze` (build "
        "the linearized loop, the exact invariance residuals, the subspaces inputs on x reach, the spectral "
        "radius of the full and of the restricted operator and of the reaching phase's by ARPACK, "
        "matrix-free, and 300 steps of the moments from the real start); median of "
        f"{args.repeats} repeats, ratio to the first row measured in the same run. The last three columns "
        "time 300 steps of the recursion alone with the delay-line step (`O(S n d^2)`) and with the dense "
        "`F X F'` step (`O(S d^3)`) on the same operator, in the same run.",
        "",
        "| case | modes | state (n (D+1)) | operator size | spectral radius | reachable | seconds | ratio | "
        "300 steps, delay line | dense | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "analysis.md").write_text("\n".join(text), encoding="utf-8")


if __name__ == "__main__":
    main()
