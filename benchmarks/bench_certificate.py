"""Time of the robust mean-square certificates, and where the time of the semidefinite
program goes on the paper's loop.

For each loop and each box of relative errors ``|A error| <= m``, ``|B error| <= m``
(four vertex plants), both phases (the boundary layer and the reaching phase):

- ``iteration``: :func:`cpsmc.analysis.certificate.certify_robust` with
  ``method="iteration"``, its time and the decay its matrices prove (checked at every
  vertex by generalized eigenvalues);
- ``sdp``: the semidefinite program of the same inequalities, in a process of its own with
  its address space capped (``--memory-limit``, GiB), timed in parts: building the cvxpy
  expressions, cvxpy's compilation to the solver's form (with the sizes it produces), and
  the solver itself under a time limit (Clarabel and SCS), with its status; or where it
  ran out of memory. Its size is also counted without building it: unknowns, the rows of
  its matrix inequalities and the nonzeros of their coefficients.

The loops: a double integrator over two 3-state links (the small loop of the tests, the
baseline of the ratios) and the paper's example with ``H = 0`` and its "sum" composition
(50 modes of dimension 21). Run from the repository root::

    python benchmarks/bench_certificate.py --time-limit 120 --memory-limit 6 --out docs/bench
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import cpsmc
from cpsmc.analysis.certificate import certify_robust, plant_box, proven_decay, sdp_inequalities, sdp_size
from cpsmc.analysis.loop import linearized_loop

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the shared small loop of tests/reference
from tests.reference.small_loop import small_loop  # noqa: E402


def _loops():
    plant, controller, small = small_loop()
    paper = cpsmc.load_scenario(cpsmc.paper_scenario_path()).with_overrides(H=0.0)
    return [
        ("double integrator, two 3-state links (baseline)", controller, small, plant),
        ("paper's example, H = 0, sum", paper.controller(), paper.network, paper.plant),
    ]


def _sdp_parts(systems, gamma: float, solver: str, limit: float) -> dict:
    import cvxpy as cp

    start = time.perf_counter()
    X, constraints = sdp_inequalities(cp, systems, gamma)  # the program certify_robust solves
    problem = cp.Problem(cp.Minimize(sum(cp.trace(x) for x in X)), constraints)
    built = time.perf_counter() - start
    start = time.perf_counter()
    data, _, _ = problem.get_problem_data(getattr(cp, solver))
    compiled = time.perf_counter() - start
    options = {"time_limit": limit} if solver == "CLARABEL" else {"time_limit_secs": limit}
    start = time.perf_counter()
    try:
        problem.solve(solver=solver, **options)
        status = str(problem.status)
    except cp.error.SolverError as exc:
        status = f"solver error: {exc}"
    solved = time.perf_counter() - start
    out = {
        "solver": solver,
        "build_s": built,
        "compile_s": compiled,
        "solve_s": solved,
        "time_limit_s": limit,
        "status": status,
        "unknowns": sdp_size(systems)["unknowns"],
        "constraint_rows": int(data["A"].shape[0]),
        "constraint_nonzeros": int(data["A"].nnz),
        "psd_cones": len(constraints),
    }
    if X[0].value is not None and status.startswith("optimal"):
        Pm = np.stack([(x.value + x.value.T) / 2 for x in X])
        out["proven_decay"] = max(proven_decay(system, Pm) for system in systems)
    return out


def _sdp_child(index: int, box: float, phase: str, solver: str, limit: float, memory: float) -> dict:
    """One program in this process, its address space capped at ``memory`` GiB."""
    cap = int(memory * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    name, controller, network, plant = _loops()[index]
    systems = [linearized_loop(controller, network, v, phase).system for v in plant_box(plant, box)]
    gamma = (max(s.spectral_radius() for s in systems) + 1) / 2
    start = time.perf_counter()
    try:
        return _sdp_parts(systems, gamma, solver, limit)
    except MemoryError:
        return {
            "solver": solver,
            "status": f"out of memory at {memory:g} GiB",
            "seconds": time.perf_counter() - start,
        }


def _sdp(index: int, box: float, phase: str, solver: str, limit: float, memory: float) -> dict:
    argv = [sys.executable, __file__, "--sdp-child", json.dumps([index, box, phase, solver, limit, memory])]
    start = time.perf_counter()
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=3 * limit + 600)
    except subprocess.TimeoutExpired:
        return {
            "solver": solver,
            "status": "stopped past the benchmark's wait",
            "seconds": time.perf_counter() - start,
        }
    if done.returncode != 0 or not done.stdout.strip():
        said = (done.stderr.strip().splitlines() or ["no message"])[-1][:200]
        return {
            "solver": solver,
            "status": f"the process died under its {memory:g} GiB limit ({said})",
            "seconds": time.perf_counter() - start,
        }
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-limit", type=float, default=120.0, help="seconds per solver run")
    parser.add_argument("--memory-limit", type=float, default=6.0, help="GiB of a program's process")
    parser.add_argument("--out", help="folder for certificate.json and certificate.md")
    parser.add_argument("--sdp-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.sdp_child:
        print(json.dumps(_sdp_child(*json.loads(args.sdp_child))))
        return
    if not args.out:
        parser.error("--out is required")
    rows = []
    base = None
    for index, (name, controller, network, plant) in enumerate(_loops()):
        for m in (0.02, 0.05):
            for phase in ("layer", "reaching"):
                systems = [linearized_loop(controller, network, v, phase).system for v in plant_box(plant, m)]
                radii = [s.spectral_radius() for s in systems]
                start = time.perf_counter()
                proof = certify_robust(systems, method="iteration")
                seconds = time.perf_counter() - start
                base = base or seconds
                row = {
                    "loop": name,
                    "box": m,
                    "phase": phase,
                    "modes": systems[0].modes,
                    "dimension": systems[0].dimension,
                    "largest_vertex_radius": max(radii),
                    "iteration": {
                        "seconds": seconds,
                        "ratio": seconds / base,
                        "proven_decay": proof.proven_decay,
                        "verified": proof.verified,
                    },
                    "sdp_size": sdp_size(systems),
                    "sdp": [
                        _sdp(index, m, phase, solver, args.time_limit, args.memory_limit)
                        for solver in ("CLARABEL", "SCS")
                    ],
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "certificate.json").write_text(
        json.dumps(
            {"time_limit_s": args.time_limit, "memory_limit_GiB": args.memory_limit, "rows": rows}, indent=1
        )
        + "\n",
        encoding="utf-8",
    )
    text = [
        "# Robust certificates: time, and where the semidefinite program's time goes",
        "",
        f"Written by `python benchmarks/bench_certificate.py --time-limit {args.time_limit:g} --memory-limit "
        f"{args.memory_limit:g} --out docs/bench` (numbers: [certificate.json](certificate.json)). A box of relative "
        "errors of A and B (four vertex plants), both phases; the iteration's decay is the one its matrices prove "
        "at every vertex; the program (gamma half-way between the largest vertex radius and 1) in a process of "
        f"its own capped at {args.memory_limit:g} GiB, each solver under a limit of {args.time_limit:g} s.",
        "",
        "| loop | box | phase | modes x dimension | largest vertex radius | iteration s | ratio | proven decay | "
        "program: unknowns | coefficient nonzeros | Clarabel | SCS |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def solver_cell(run: dict) -> str:
        if "solve_s" not in run:
            return f"{run['status']} ({run['seconds']:.0f} s)"
        decay = f", proves {run['proven_decay']:.4f}" if "proven_decay" in run else ""
        return (
            f"build {run['build_s']:.1f} s, compile {run['compile_s']:.1f} s, solve {run['solve_s']:.1f} s: "
            f"{run['status']}{decay}"
        )

    for row in rows:
        clarabel, scs = row["sdp"]
        text.append(
            f"| {row['loop']} | {row['box']:g} | {row['phase']} | {row['modes']} x {row['dimension']} | "
            f"{row['largest_vertex_radius']:.4f} | {row['iteration']['seconds']:.1f} | "
            f"{row['iteration']['ratio']:.1f}x | {row['iteration']['proven_decay']:.4f} | "
            f"{row['sdp_size']['unknowns']} | {row['sdp_size']['coefficient_nonzeros']} | "
            f"{solver_cell(clarabel)} | {solver_cell(scs)} |"
        )
    (out / "certificate.md").write_text("\n".join(text) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
