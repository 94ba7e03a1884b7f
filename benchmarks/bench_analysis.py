"""Time and memory of the mean-square analysis as the number of modes and the state grow.

Two parts, both measured in the same run as their baseline:

- ``plain``: the whole ``analyze`` (build, exact residuals, reachable subspaces, both
  spectral radii, 300 steps of the moments) on the paper's example (PSMC, #1, the
  timestamp composition), its plant over lossy links with growing bounds, and a 12-state,
  4-input plant; medians over repeats, with the ratio to the paper's example. Beside it,
  300 steps of the recursion with the delay-line step against the dense ``F X F'`` step.
- ``feedback``: the paper's example with error feedback (``H = I``) under 5 % and 10 %
  mismatch, "timestamp" composition: the loop (8268 modes of dimension 105 before exact
  lumping), 30 steps of exact moments and expected cost, the layer's and the reaching
  phase's spectral radius (with the method, iterations and residual of each), and the
  peak memory of the whole analysis, each case in its own process. Then one step of the
  recursion on the full operator of every reachable mode, on the lumped modes, and on
  the lumped modes' relevant prefixes, in the same process.

Run from the repository root (the feedback part takes a few minutes)::

    python benchmarks/bench_analysis.py --repeats 3 --out docs/bench
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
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
from cpsmc.analysis.feedback import feedback_loop
from cpsmc.analysis.study import mismatched_plant
from cpsmc.errors import CPSMCWarning
from cpsmc.network import lossy_link

#: The targets of the analysis issue for the paper's loop with error feedback.
TARGETS = {"moments_s": 30.0, "radius_s": 120.0, "radius_tolerance": 1e-6, "peak_GiB": 4.0}


def _plain_case(controller, network, x0, repeats):
    """Median seconds of the whole analysis, and of 300 steps of the recursion with the
    delay-line step against the dense ``F X F'`` step on the same operator."""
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
            (MarkovJumpSystem([np.array(f) for f in loop.system.F], loop.system.P), dense),
        ):
            start = time.perf_counter()
            system.second_moments(X0, 300)
            store.append(time.perf_counter() - start)
    return {
        "seconds": float(np.median(times)),
        "delay_line_300_steps_s": float(np.median(structured)),
        "dense_300_steps_s": float(np.median(dense)),
        "modes": result.modes,
        "lumped_modes": result.lumped_modes,
        "dimension": loop.system.dimension,
        "operator_size": loop.system.modes * loop.system.dimension**2,
        "spectral_radius": result.spectral_radius,
        "reachable_spectral_radius": result.reachable_spectral_radius,
        "radius_method": result.methods["layer"]["method"],
    }


def plain(repeats: int) -> list[dict]:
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
        row = {"case": name, **_plain_case(controller, network, x0, repeats)}
        base = base or row["seconds"]
        row["ratio"] = row["seconds"] / base
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _feedback_scenario():
    scenario = load_scenario(paper_scenario_path())  # H = I
    return scenario, Network(scenario.network.ca, scenario.network.sc, "timestamp")


def feedback_analysis(mismatch: float) -> dict:
    """One process: the whole analysis of the paper's loop with error feedback at
    ``mismatch``, part by part, and its peak memory."""
    scenario, network = _feedback_scenario()
    plant = mismatched_plant(scenario.plant, mismatch)
    controller = scenario.controller()
    out: dict = {"mismatch": mismatch}
    start = time.perf_counter()
    loop = feedback_loop(controller, network, plant)
    out["build_s"] = time.perf_counter() - start
    system = loop.system
    out.update(
        modes=loop.reachable_modes,
        lumped_modes=system.modes,
        dimension=system.dimension,
        operator_size_full=system.modes * system.dimension**2,
        operator_size_prefix=system.operator_size(),
        method=system.choose_method(),
        memory_estimate_bytes=loop.memory_bytes(system.choose_method()),
    )
    n, m = scenario.plant.n_states, scenario.plant.n_inputs
    start = time.perf_counter()
    second, stage = loop.moments(scenario.x0, 30, (np.eye(n), np.zeros((m, m))))
    out["moments_s"] = time.perf_counter() - start
    out["second_moment_30"] = float(second[30])
    out["expected_cost_30"] = float(stage.sum())
    start = time.perf_counter()
    out["layer"] = system.radius().to_dict()
    out["layer_s"] = time.perf_counter() - start
    start = time.perf_counter()
    reaching = feedback_loop(controller, network, plant, phase="reaching").system
    out["reaching"] = reaching.radius().to_dict()
    out["reaching_s"] = time.perf_counter() - start
    out["peak_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
    return out


def feedback_steps(mismatch: float, repeats: int) -> dict:
    """One process: the median time of one step on every reachable mode (the full
    operator), on the lumped modes, and on their prefixes."""
    scenario, network = _feedback_scenario()
    plant = mismatched_plant(scenario.plant, mismatch)
    out = {}
    for name, lumped in (("every_mode", False), ("lumped", True)):
        system = feedback_loop(scenario.controller(), network, plant, lumped=lumped).system
        X = np.zeros((system.modes, system.dimension, system.dimension))
        X[:] = np.eye(system.dimension)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            system.step(X)
            times.append(time.perf_counter() - start)
        out[name] = float(np.median(times))
        if lumped:
            prefix = system.prefix_operator()
            flat, spare = prefix.identity(), np.empty(prefix.size)
            prefix.step(flat, spare)  # the first step allocates its buffer
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                prefix.step(flat, spare)
                times.append(time.perf_counter() - start)
            out["lumped_prefix"] = float(np.median(times))
        del X
    return out


def _child(arguments: list[str]) -> dict:
    done = subprocess.run([sys.executable, __file__, *arguments], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _markdown(data: dict) -> str:
    repeats = data["repeats"]
    text = [
        "# Mean-square analysis: time and memory as modes and states grow",
        "",
        "Written by `python benchmarks/bench_analysis.py --repeats "
        f"{repeats} --out docs/bench` (numbers: [analysis.json](analysis.json)).",
        "",
        "## The paper's loop with error feedback",
        "",
        '`H = I`, the "timestamp" composition, mismatch `A (1 + m)`, `B (1 - m)`; each case in its own '
        "process: building the loop (exact lumping included), 30 steps of exact moments and expected cost, "
        "the layer's and the reaching phase's spectral radius, and the process's peak memory (targets: "
        f"moments <= {TARGETS['moments_s']:g} s, each radius <= {TARGETS['radius_s']:g} s to "
        f"{TARGETS['radius_tolerance']:g}, peak <= {TARGETS['peak_GiB']:g} GiB).",
        "",
        "| m | modes | lumped | dimension | prefix / full | build s | 30 steps s | layer radius | method, "
        "iterations, residual | s | reaching radius | method, iterations, residual | s | peak GiB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case in data["feedback"]:
        layer, reaching = case["layer"], case["reaching"]
        text.append(
            f"| {case['mismatch']:g} | {case['modes']} | {case['lumped_modes']} | {case['dimension']} | "
            f"{case['operator_size_prefix'] / case['operator_size_full']:.2f} | {case['build_s']:.1f} | "
            f"{case['moments_s']:.1f} | {layer['value']:.6f} | {layer['method']}, {layer['iterations']}, "
            f"{layer['residual']:.1e} | {case['layer_s']:.1f} | {reaching['value']:.6f} | {reaching['method']}, "
            f"{reaching['iterations']}, {reaching['residual']:.1e} | {case['reaching_s']:.1f} | "
            f"{case['peak_bytes'] / 2**30:.2f} |"
        )
    steps = data["feedback_steps"]
    text += [
        "",
        f"One step of the recursion at `m = {steps['mismatch']:g}` (median of {repeats}): every reachable "
        f"mode {steps['every_mode']:.3f} s, the lumped modes {steps['lumped']:.3f} s "
        f"({steps['every_mode'] / steps['lumped']:.1f}x), their relevant prefixes {steps['lumped_prefix']:.3f} s "
        f"({steps['every_mode'] / steps['lumped_prefix']:.1f}x).",
        "",
        "## The plain loop",
        "",
        "The whole `analyze` (build the linearized loop, the exact invariance residuals, the subspaces inputs "
        "on x reach, the spectral radius of the full and of the restricted operator and of the reaching "
        f"phase's, and 300 steps of the moments from the real start); median of {repeats} repeats, ratio to "
        "the first row measured in the same run. The last three columns time 300 steps of the recursion "
        "alone with the delay-line step (`O(S n d^2)`) and with the dense `F X F'` step (`O(S d^3)`) on the "
        "same operator, in the same run.",
        "",
        "| case | modes | lumped | state (n (D+1)) | operator size | spectral radius | reachable | method | "
        "seconds | ratio | 300 steps, delay line | dense | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in data["plain"]:
        text.append(
            f"| {row['case']} | {row['modes']} | {row['lumped_modes']} | {row['dimension']} | "
            f"{row['operator_size']} | {row['spectral_radius']:.4f} | {row['reachable_spectral_radius']:.4f} | "
            f"{row['radius_method']} | {row['seconds']:.3f} | {row['ratio']:.1f}x | "
            f"{row['delay_line_300_steps_s']:.3f} | {row['dense_300_steps_s']:.3f} | "
            f"{row['dense_300_steps_s'] / row['delay_line_300_steps_s']:.1f}x |"
        )
    return "\n".join(text) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", help="folder to write analysis.json and analysis.md into (docs/bench)")
    parser.add_argument("--part", choices=["plain", "feedback", "all"], default="all")
    parser.add_argument("--feedback-analysis", type=float, help=argparse.SUPPRESS)  # one child process
    parser.add_argument("--feedback-steps", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.feedback_analysis is not None:
        print(json.dumps(feedback_analysis(args.feedback_analysis)))
        return
    if args.feedback_steps is not None:
        print(
            json.dumps({"mismatch": args.feedback_steps, **feedback_steps(args.feedback_steps, args.repeats)})
        )
        return
    if not args.out:
        parser.error("--out is required")
    out = Path(args.out)
    path = out / "analysis.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    data["repeats"] = args.repeats
    data["targets"] = TARGETS
    if args.part in ("plain", "all"):
        data["plain"] = plain(args.repeats)
    if args.part in ("feedback", "all"):
        data["feedback"] = []
        for mismatch in (0.05, 0.10):
            data["feedback"].append(_child(["--feedback-analysis", str(mismatch)]))
            print(json.dumps(data["feedback"][-1]), flush=True)
        data["feedback_steps"] = _child(["--feedback-steps", "0.05", "--repeats", str(args.repeats)])
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    if "plain" in data and "feedback" in data:
        (out / "analysis.md").write_text(_markdown(data), encoding="utf-8")


if __name__ == "__main__":
    main()
