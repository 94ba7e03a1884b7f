"""How fast and how well ``cpsmc design`` designs the double integrator of ``cpsmc init``
(the paper's channels, 60 steps, margin 0.1), beside a fine grid of every parameter on the
same objective and common runs, measured in the same run.

    python benchmarks/bench_design.py --repeats 3 --fine 16 --out docs/bench

The design (a coarse grid, local searches, the comparison with the runner-up, the
certificate) is timed ``--repeats`` times, the median reported against the target of
30 s; the fine grid (``DesignSpace(grid=FINE)``, no local search) once. Both give their
least admissible cost; the gap says how far the search is from the grid (negative: the
search found less than the grid). A grid cannot come near an optimum on the radius
bounds, so the run also finds, for each ``N``, the corner on those bounds by bisection
(:func:`boundary_corners`) and the gap to the best of them. Writes ``design.json`` and the design's trade-offs
figure ``design_tradeoffs.png``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

#: The target of the design's time on the 2-core machine (seconds).
TARGET_SECONDS = 30.0
#: The largest gap of the design's cost above the fine grid's.
TARGET_GAP = 0.005


def boundary_corners(scenario, margin=0.1, steps=60, runs=64, seed=0):
    """For each ``N`` of the design's range: the largest pole radius the layer's radius
    admits (a scan of 0.80 .. 0.98, then bisection), the smallest ``q`` the reaching
    phase's radius admits there (a scan, then bisection in ``log qT``), and the ``eps`` of
    least cost there (a bounded scalar search in ``log epsT``: ``eps`` moves neither
    radius); with the cost at that corner, on the design's objective and common runs.

    Where the cost falls with ``r`` and rises with ``q`` up to these bounds (as on the
    double integrator: its trade-off figure), the best corner is the constrained optimum,
    found by bisection apart from the design's search."""
    import math

    import numpy as np
    from scipy.optimize import minimize_scalar

    from cpsmc.analysis.design import _weights
    from cpsmc.analysis.objective import CommonRuns, estimate
    from cpsmc.analysis.summary import scenario_system
    from cpsmc.model.sliding import design_surface

    limit, T = 1.0 - margin, scenario.plant.T
    M = scenario.network.bound + 1
    common = CommonRuns(seed, runs, steps)
    weights = _weights(scenario)

    def at(r, N, qT=None, epsT=None):
        changes = {"surface": design_surface(scenario.plant, [r]), "N": N, "M": M}
        if qT is not None:
            changes["q"] = qT / T
        if epsT is not None:
            changes["eps"] = epsT / T
        return scenario.with_overrides(**changes)

    def bisect(feasible, infeasible, ok, iterations=30):
        for _ in range(iterations):
            middle = (feasible + infeasible) / 2
            feasible, infeasible = (middle, infeasible) if ok(middle) else (feasible, middle)
        return feasible

    def corner(N):
        def layer_ok(r):
            return scenario_system(at(r, N), "layer").spectral_radius() <= limit

        scan = np.linspace(0.80, 0.98, 19)
        top = max(i for i, r in enumerate(scan) if layer_ok(r))
        r = (
            float(scan[top])
            if top + 1 == len(scan)
            else bisect(float(scan[top]), float(scan[top + 1]), layer_ok)
        )

        def reaching_ok(lq):
            return scenario_system(at(r, N, qT=math.exp(lq)), "reaching").spectral_radius() <= limit

        logs = np.log(np.geomspace(0.005, 0.9, 30))
        first = next(i for i, lq in enumerate(logs) if reaching_ok(lq))
        lq = float(logs[0]) if first == 0 else bisect(float(logs[first]), float(logs[first - 1]), reaching_ok)

        def cost(le):
            return estimate(at(r, N, math.exp(lq), math.exp(le)), common, weights).mean

        best = minimize_scalar(
            cost, bounds=(math.log(1e-4), math.log(0.5)), method="bounded", options={"xatol": 1e-3}
        )
        return {
            "N": N,
            "pole_radius": r,
            "q": math.exp(lq) / T,
            "eps": math.exp(best.x) / T,
            "cost": float(best.fun),
        }

    return [corner(N) for N in range(M, M + 7)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fine", type=int, default=16, help="points per parameter of the fine grid")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    from cpsmc import load_scenario
    from cpsmc._progress import quiet
    from cpsmc.analysis.design import DesignSpace, best_on_grid, design, tradeoffs
    from cpsmc.cli.main import main as cli
    from cpsmc.io.output import versions

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "di.toml"
        assert cli(["init", str(path), "--plant", "double-integrator"]) == 0
        scenario = load_scenario(path)
    times, chosen = [], None
    with quiet():
        for _ in range(args.repeats):
            start = time.perf_counter()
            chosen = design(scenario, margin=0.1, steps=args.steps)
            times.append(time.perf_counter() - start)
            print(f"design: {times[-1]:.1f} s, cost {chosen.cost:.6g}", file=sys.stderr)
        start = time.perf_counter()
        fine = best_on_grid(
            scenario, margin=0.1, steps=args.steps, space=DesignSpace(grid=args.fine, horizon_step=1)
        )
        fine_seconds = time.perf_counter() - start
        corners = boundary_corners(scenario, steps=args.steps)
    corner = min(corners, key=lambda c: c["cost"])
    assert chosen is not None
    args.out.mkdir(parents=True, exist_ok=True)
    with quiet():
        tradeoffs(chosen, args.out / "design_tradeoffs.png", steps=args.steps)
    print(f"fine grid: {fine_seconds:.1f} s, cost {fine['objective'].mean:.6g}", file=sys.stderr)
    record = chosen.to_dict()
    # what the linearized in-layer analysis says of the chosen loop (the old objective)
    from cpsmc.analysis.loop import analyze

    designed = chosen.scenario
    assert designed.network is not None
    linearized = analyze(designed.controller(), designed.network, designed.x0, args.steps)
    median = statistics.median(times)
    gap = chosen.cost / fine["objective"].mean - 1.0
    result = {
        "command": f"python benchmarks/bench_design.py --repeats {args.repeats} --fine {args.fine} --out DIR",
        "scenario": "cpsmc init --plant double-integrator (the paper's channels), margin 0.1",
        "steps": args.steps,
        "design": {
            "median_s": median,
            "times_s": times,
            "target_s": TARGET_SECONDS,
            "met": median <= TARGET_SECONDS,
            "cost": chosen.cost,
            "objective": record["objective"],
            "parameters": {k: record[k] for k in ("pole_radius", "q", "eps", "N", "H")},
            "spectral_radius": chosen.spectral_radius,
            "reaching_radius": chosen.reaching_radius,
            "runner_up": record["runner_up"],
            "distinguishable": chosen.distinguishable,
            "candidates": len(record["candidates"]),
            "timing": record["timing"],
            "linearized_in_layer_cost": float(linearized.expected_cost["horizon"]),
        },
        "fine_grid": {
            "points_per_parameter": args.fine,
            "seconds": fine_seconds,
            "cost": fine["objective"].mean,
            "parameters": {k: fine[k] for k in ("pole_radius", "q", "eps", "N", "H")},
            "evaluated": fine["evaluated"],
        },
        "boundary_corners": corners,
        "best_corner": corner,
        "gap_to_best_corner": chosen.cost / corner["cost"] - 1.0,
        "gap_to_fine_grid": gap,
        "target_gap": TARGET_GAP,
        "gap_met": gap <= TARGET_GAP,
        "time_ratio_design_to_fine_grid": median / fine_seconds,
        "versions": versions(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "design.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out / 'design.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
