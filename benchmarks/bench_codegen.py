"""Speed of the generated C against the Python it replaces, measured in the same run.

- ``psmc_sequence`` (ns per call) against ``PSMCLaw.sequence`` in Python;
- ``psmc_simulate`` (ns per closed-loop step) against ``simulate`` in Python;
- the batch engines: 1000 x 300 closed loops with ``engine="numpy"`` and ``engine="c"``,
  the links drawn in numpy or (``sampling="c"``) in C (run-steps per second, the numpy
  engine is the baseline);
- the constrained step: the embedded QP, the dual active-set step and OSQP's generated
  solver (median / p99 / worst per step, from a C harness, on the constrained example
  and on the state-bounded one) against the Python step with DAQP (primal check).

The C timings come from a harness compiled here at ``-O2`` that loops in C, so no
Python call overhead is in them. Run from the repository root:

    python benchmarks/bench_codegen.py [--repeats 5] --out docs/bench
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from cpsmc import Controller, load_scenario, paper_scenario_path
from cpsmc._threads import run_threads
from cpsmc.codegen.build import compiler
from cpsmc.codegen.c_loop import generate
from cpsmc.codegen.compiled import build
from cpsmc.codegen.embedded import build_inputs, write_embedded
from cpsmc.network.channel import DelayTrace
from cpsmc.sim import LoopOptions
from cpsmc.sim.batch import _loop, _sample, simulate_batch
from cpsmc.sim.simulate import simulate
from cpsmc.studies import study_path

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include "psmc.h"
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
static int compare(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
int main(int argc, char **argv)
{
    int repeats = atoi(argv[1]), steps = atoi(argv[2]), i, r;
    static double x0[PSMC_N_STATES], xs[4096][PSMC_N_STATES], U[PSMC_M * PSMC_N_INPUTS];
    int *delays = malloc(sizeof(int) * steps); /* the harness, not the generated code, allocates */
    double *x_out = malloc(sizeof(double) * (steps + 1) * PSMC_N_STATES), *u_out = malloc(sizeof(double) * steps * PSMC_N_INPUTS);
    double *per_call = malloc(sizeof(double) * repeats), *per_step = malloc(sizeof(double) * repeats), sink = 0.0;
    FILE *in = fopen(argv[3], "r");
    for (i = 0; i < PSMC_N_STATES; ++i) if (fscanf(in, "%lf", &x0[i]) != 1) return 2;
    for (i = 0; i < steps; ++i) if (fscanf(in, "%d", &delays[i]) != 1) return 2;
    fclose(in);
    if (psmc_simulate(x0, delays, steps, x_out, u_out) != 0) return 3;
    for (i = 0; i < 4096; ++i) for (r = 0; r < PSMC_N_STATES; ++r) xs[i][r] = x_out[(i % steps) * PSMC_N_STATES + r];
    for (r = 0; r < repeats; ++r) {
        double t0 = now();
        for (i = 0; i < 100000; ++i) { psmc_sequence(xs[i & 4095], U); sink += U[0]; }
        per_call[r] = (now() - t0) / 100000;
        t0 = now();
        for (i = 0; i < 200; ++i) { psmc_simulate(x0, delays, steps, x_out, u_out); sink += x_out[PSMC_N_STATES]; }
        per_step[r] = (now() - t0) / (200.0 * steps);
    }
    qsort(per_call, repeats, sizeof(double), compare);
    qsort(per_step, repeats, sizeof(double), compare);
    printf("%.6e %.6e %g\n", per_call[repeats / 2], per_step[repeats / 2], sink);
    return 0;
}
"""

QP_HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include "psmc_qp.h"
#include "psmc.h"
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
int main(int argc, char **argv)
{
    int steps = atoi(argv[1]), i, j, iterations, passes = atoi(argv[3]), p;
    double *x = malloc(sizeof(double) * steps * PSMC_N_STATES), *u = malloc(sizeof(double) * steps * PSMC_N_INPUTS);
    double U[PSMC_M * PSMC_N_INPUTS];
    FILE *in = fopen(argv[2], "r");
    for (i = 0; i < steps; ++i) {
        for (j = 0; j < PSMC_N_STATES; ++j) if (fscanf(in, "%lf", &x[i * PSMC_N_STATES + j]) != 1) return 2;
        for (j = 0; j < PSMC_N_INPUTS; ++j) if (fscanf(in, "%lf", &u[i * PSMC_N_INPUTS + j]) != 1) return 2;
    }
    fclose(in);
    for (p = 0; p < passes; ++p) {
        psmc_qp_reset(); /* every pass is the run from its start */
        for (i = 0; i < steps; ++i) {
            double t0 = now();
            int status = psmc_qp_step(&x[i * PSMC_N_STATES], &u[i * PSMC_N_INPUTS], U, &iterations);
            printf("%.9e %d %d\n", now() - t0, iterations, status);
        }
    }
    return 0;
}
"""


def qp_timings(cc: str, controller: Controller, pairs: list, solver: str, repeats: int) -> dict[str, float]:
    """Per-step times of the embedded step of ``solver`` on ``pairs`` of (x, u_prev), from
    the C harness (``repeats`` passes over the run)."""
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        write_embedded(controller, work, solver=solver)
        (work / "bench.c").write_text(QP_HARNESS)
        (work / "pairs.txt").write_text(
            "\n".join(" ".join(repr(float(v)) for v in [*x, *u]) for x, u in pairs)
        )
        sources, includes = build_inputs(work)
        subprocess.run(
            [cc, "-O2", *includes, "-o", str(work / "qpbench"), str(work / "bench.c"), *sources, "-lm"],
            check=True,
        )
        done = subprocess.run(
            [str(work / "qpbench"), str(len(pairs)), str(work / "pairs.txt"), str(repeats)],
            check=True,
            capture_output=True,
            text=True,
        )
        rows = np.array([line.split() for line in done.stdout.splitlines()], dtype=float)
    seconds, iterations = rows[:, 0], rows[:, 1]
    # the cost of each step without the machine's interruptions: its median over the passes
    per_step = np.median(seconds.reshape(repeats, len(pairs)), axis=0)
    return {
        "worst_step_us": float(per_step.max()) * 1e6,
        "median_us": float(np.median(seconds)) * 1e6,
        "p99_us": float(np.quantile(seconds, 0.99)) * 1e6,
        "worst_us": float(seconds.max()) * 1e6,
        "iterations_median": float(np.median(iterations)),
        "iterations_max": float(iterations.max()),
    }


def render_table(r: dict) -> str:
    """The Markdown table of a run's results (docs/bench/codegen.md and the block
    ``<!-- bench: codegen -->`` of docs/codegen.md; a test renders the committed JSON and
    compares)."""
    run_steps = 1000 * 300
    t = r["targets"]
    yes = lambda met: "yes" if met else "**no**"  # noqa: E731
    rows = [
        "| what | Python (baseline) | C | speed-up | target | met? |",
        "|---|---|---|---|---|---|",
        f"| sequence of law (23), per call | {r['py_sequence_ns'] / 1e3:.2f} us | {r['c_sequence_ns']:.0f} ns | "
        f"{r['py_sequence_ns'] / r['c_sequence_ns']:.0f}x | <= 200 ns | {yes(r['c_sequence_ns'] <= 200)} |",
        f"| closed loop on a delay trace, per step | {r['py_simulate_ns_per_step'] / 1e3:.2f} us | "
        f"{r['c_simulate_ns_per_step']:.0f} ns | {r['py_simulate_ns_per_step'] / r['c_simulate_ns_per_step']:.0f}x "
        f"| <= 150 ns | {yes(r['c_simulate_ns_per_step'] <= 150)} |",
        f"| batch 1000 x 300, the loop alone, {r['threads']} threads | numpy {r['numpy_engine_loop_s']:.3f} s "
        f"({run_steps / r['numpy_engine_loop_s'] / 1e6:.2f} M run-steps/s) | {r['c_engine_loop_s'] * 1e3:.1f} ms "
        f"({run_steps / r['c_engine_loop_s'] / 1e6:.1f} M run-steps/s; one thread "
        f"{r['c_engine_loop_1thread_s'] * 1e3:.1f} ms) | {r['numpy_engine_loop_s'] / r['c_engine_loop_s']:.0f}x | | |",
        f"| batch 1000 x 300, whole call, links drawn in numpy | numpy {r['numpy_batch_s']:.3f} s | "
        f"{r['c_batch_s'] * 1e3:.1f} ms | {r['numpy_batch_s'] / r['c_batch_s']:.1f}x | | |",
        f"| batch 1000 x 300, whole call, links drawn in C (`sampling='c'`) | numpy {r['numpy_batch_s']:.3f} s | "
        f"{r['c_sampled_batch_s'] * 1e3:.1f} ms ({r['c_sampled_run_steps_per_s'] / 1e6:.1f} M run-steps/s) | "
        f"{r['c_sampled_ratio_to_numpy']:.1f}x | >= 8x numpy, >= 20 M run-steps/s | "
        f"{yes(t['met_ratio'])}, {yes(t['met_run_steps'])} |",
        f"| the same with the metrics and the delay-free reference (the defaults) | numpy "
        f"{r['numpy_batch_full_s']:.3f} s | {r['c_sampled_batch_full_s'] * 1e3:.1f} ms | "
        f"{r['c_sampled_full_ratio_to_numpy']:.1f}x | >= 8x numpy | {yes(t['met_full_ratio'])} |",
        f"| the same, the C call alone | | {r['c_sampled_call_s'] * 1e3:.1f} ms (one thread "
        f"{r['c_sampled_call_1thread_s'] * 1e3:.1f} ms), {r['c_sampled_call_s'] / r['c_engine_loop_s']:.2f}x the "
        "loop alone | | | |",
    ]
    for name in ("constrained", "state-bounded"):
        for solver in ("active-set", "osqp"):
            key = f"{name}_{solver}"
            bound = "median <= 10 us, worst <= 50 us" if solver == "active-set" else ""
            met = yes(r[f"{key}_median_us"] <= 10 and r[f"{key}_worst_us"] <= 50) if bound else ""
            rows.append(
                f"| constrained step ({name}), {solver} | DAQP in Python {r[f'{name}_daqp_step_us']:.1f} us | "
                f"median {r[f'{key}_median_us']:.1f} us, p99 {r[f'{key}_p99_us']:.1f} us, worst "
                f"{r[f'{key}_worst_us']:.1f} us, worst step (median of the passes) {r[f'{key}_worst_step_us']:.1f} us "
                f"(iterations median {r[f'{key}_iterations_median']:.0f}, max {r[f'{key}_iterations_max']:.0f}) | "
                f"{r[f'{name}_daqp_step_us'] / r[f'{key}_median_us']:.1f}x (median) | {bound} | {met} |"
            )
    return "\n".join(rows) + "\n"


def median_seconds(function, repeats: int, inner: int) -> float:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            function()
        out.append((time.perf_counter() - start) / inner)
    return float(np.median(out))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--out", required=True, help="folder to write codegen.md into (docs/bench for the docs' figures)"
    )
    args = parser.parse_args()
    cc = compiler()
    scenario = load_scenario(paper_scenario_path())
    controller = scenario.controller()
    rng = np.random.default_rng(2019)
    run = simulate(
        controller,
        scenario.x0,
        network=scenario.network,
        steps=300,
        rng=rng,
        options=LoopOptions(delay_free_reference=False),
    )
    delays = run.delay_applied
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        generate(controller).write(work)
        (work / "bench.c").write_text(HARNESS)
        (work / "input.txt").write_text(
            " ".join(repr(float(v)) for v in scenario.x0) + "\n" + " ".join(map(str, delays))
        )
        subprocess.run(
            [
                cc,
                "-std=c99",
                "-O2",
                "-o",
                str(work / "bench"),
                str(work / "bench.c"),
                str(work / "psmc.c"),
                "-lm",
            ],
            check=True,
        )
        done = subprocess.run(
            [str(work / "bench"), str(args.repeats), str(delays.size), str(work / "input.txt")],
            check=True,
            capture_output=True,
            text=True,
        )
        per_call, per_step, _ = done.stdout.split()
        results["c_sequence_ns"] = float(per_call) * 1e9
        results["c_simulate_ns_per_step"] = float(per_step) * 1e9
    law = controller.law
    states = run.x[:300]
    index = iter(range(10**9))
    results["py_sequence_ns"] = (
        median_seconds(lambda: law.sequence(states[next(index) % 300]), args.repeats, 2000) * 1e9
    )
    trace = DelayTrace.from_lumped(delays)
    results["py_simulate_ns_per_step"] = (
        median_seconds(
            lambda: simulate(
                controller, scenario.x0, trace=trace, options=LoopOptions(delay_free_reference=False)
            ),
            args.repeats,
            3,
        )
        / delays.size
        * 1e9
    )

    seeds = list(range(1000))
    X0 = np.ascontiguousarray(np.broadcast_to(scenario.x0, (1000, 3)))

    def batch_call(engine: str, sampling: str = "numpy", full: bool = False):
        return lambda: simulate_batch(
            controller,
            scenario.x0,
            seeds=seeds,
            network=scenario.network,
            steps=300,
            metrics=full,
            engine=engine,
            sampling=sampling,
            options=LoopOptions(delay_free_reference=full),
        )

    # the whole calls measured in rounds, each round timing every variant once, so that a
    # slower stretch of the shared machine falls on all of them alike (same-run ratios)
    variants = {
        "numpy_batch_s": batch_call("numpy"),
        "c_batch_s": batch_call("c"),
        "c_sampled_batch_s": batch_call("c", "c"),
        "numpy_batch_full_s": batch_call("numpy", full=True),
        "c_sampled_batch_full_s": batch_call("c", "c", full=True),
    }
    for call in variants.values():
        call()  # build, caches
    rounds: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(max(args.repeats, 5)):
        for name, call in variants.items():
            start = time.perf_counter()
            call()
            rounds[name].append(time.perf_counter() - start)
    results.update({name: float(np.median(times)) for name, times in rounds.items()})
    # the engines alone, on the same sampled traces (the sampling of the links is shared)
    data, _ = _sample(scenario.network, 300, seeds, None, 3)
    compiled = build(generate(controller), 3, 2)
    results["threads"] = run_threads(None, 1000)
    results["c_engine_loop_s"] = median_seconds(lambda: compiled.run(X0, data.applied), args.repeats, 1)
    results["c_engine_loop_1thread_s"] = median_seconds(
        lambda: compiled.run(X0, data.applied, threads=1), args.repeats, 1
    )
    results["numpy_engine_loop_s"] = median_seconds(
        lambda: _loop(controller, scenario.plant, X0, data, None, None, np.zeros(2)), args.repeats, 1
    )
    sampled = build(generate(controller, network=scenario.network), 3, 2)
    keys = np.arange(1000, dtype=np.uint64)
    results["c_sampled_call_s"] = median_seconds(lambda: sampled.run_sampled(X0, keys, 300), args.repeats, 1)
    results["c_sampled_call_1thread_s"] = median_seconds(
        lambda: sampled.run_sampled(X0, keys, 300, threads=1), args.repeats, 1
    )
    run_steps = 1000 * 300
    results["c_sampled_run_steps_per_s"] = run_steps / results["c_sampled_batch_s"]
    results["c_sampled_ratio_to_numpy"] = results["numpy_batch_s"] / results["c_sampled_batch_s"]
    results["c_sampled_full_ratio_to_numpy"] = (
        results["numpy_batch_full_s"] / results["c_sampled_batch_full_s"]
    )
    results["targets"] = {
        "c_sampled_ratio_to_numpy": 8.0,
        "c_sampled_run_steps_per_s": 20e6,
        "met_ratio": results["c_sampled_ratio_to_numpy"] >= 8.0,
        "met_full_ratio": results["c_sampled_full_ratio_to_numpy"] >= 8.0,
        "met_run_steps": results["c_sampled_run_steps_per_s"] >= 20e6,
    }

    examples = {
        "constrained": load_scenario(paper_scenario_path(constrained=True)),
        "state-bounded": load_scenario(study_path("state-bounds").with_name("state-bounds-scenario.toml")),
    }
    for name, example in examples.items():
        qp_controller = example.with_backend("daqp").controller()
        qp_run = example.simulate(qp_controller, rng=1)
        pairs = [(qp_run.x[k], qp_run.u[k - 1] if k else np.zeros(2)) for k in range(qp_run.u.shape[0])]
        planner = qp_controller.planner()
        step_times = []
        for _ in range(args.repeats):
            planner.reset()
            for x, u_prev in pairs:
                start = time.perf_counter()
                planner.solve(x, None, u_prev)
                step_times.append(time.perf_counter() - start)
        results[f"{name}_daqp_step_us"] = float(np.median(step_times)) * 1e6
        for solver in ("active-set", "osqp"):
            timing = qp_timings(cc, qp_controller, pairs, solver, args.repeats)
            results.update({f"{name}_{solver}_{key}": value for key, value in timing.items()})
    print(json.dumps(results, indent=1))
    table = render_table(results)
    lines = [
        "# Generated C against Python, same run",
        "",
        f"`python benchmarks/bench_codegen.py --repeats {args.repeats}`; medians; C compiled at `-O2` "
        "(SSE2, no `-march`), timed by a harness looping in C.",
        "",
        table,
    ]
    page = Path(__file__).resolve().parents[1] / "docs" / "codegen.md"
    if Path(args.out).resolve() == page.parent / "bench":  # the committed run: its table in the page too
        from cpsmc._records import regenerate_blocks

        page.write_text(
            regenerate_blocks(page.read_text(encoding="utf-8"), "bench", lambda _: table), encoding="utf-8"
        )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "codegen.md").write_text("\n".join(lines), encoding="utf-8")
    (Path(args.out) / "codegen.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
