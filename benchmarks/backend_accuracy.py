"""Accuracy of every installed QP backend on the paper's problems, against its tolerance.

For each backend: the largest ``|U - U_cf|`` against the closed form on problems with no
active limit (no limits, and limits at 1e4), the largest ``|U - U_ref|`` against the
stored active-set reference (``tests/reference/qp_reference.npz``), the largest KKT
residual computed by cpsmc, and the tolerances of the backend registry (``cpsmc.qp.backends.registry``);
and OSQP at its own default settings. Writes ``backend_accuracy.md`` (the table
docs/constrained.md shows) and ``backend_accuracy.json`` (every number). Run from the
repository root:

    python benchmarks/backend_accuracy.py --out docs/bench
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import cpsmc
from cpsmc.qp.backends import tolerance
from cpsmc.qp.constrained import ConstrainedLaw, SolverConfig
from cpsmc.qp.probe import installed_backends
from cpsmc.qp.problem import InputConstraints

REFERENCE = Path(__file__).parents[1] / "tests" / "reference" / "qp_reference.npz"


def measure() -> dict:
    """Per installed backend the three errors and its tolerances; and OSQP at its defaults."""
    reference = np.load(REFERENCE)
    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    law = scenario.controller().law
    rng = np.random.default_rng(0)
    states = [scenario.x0] + [scenario.x0 * rng.uniform(-1, 1, 3) for _ in range(3)]
    rows = []
    for info in installed_backends():
        name = info.name
        if name.startswith("closed-form") or not info.usable:
            continue
        free = 0.0
        for limits in (InputConstraints(2), InputConstraints(2, -1e4, 1e4, -1e4, 1e4)):
            solver = ConstrainedLaw(law, limits, SolverConfig(backend=name, fast_path=False))
            for x in states:
                free = max(free, float(np.abs(solver.solve(x).U - law.sequence(x)).max()))
        constrained = kkt = 0.0
        for i in range(reference["x"].shape[0]):
            limits = InputConstraints(2, *(reference[k][i] for k in ("u_min", "u_max", "du_min", "du_max")))
            result = ConstrainedLaw(law, limits, SolverConfig(backend=name, fast_path=False)).solve(
                reference["x"][i], u_prev=reference["u_prev"][i]
            )
            constrained = max(constrained, float(np.abs(result.U - reference["U"][i]).max()))
            kkt = max(kkt, result.kkt_residual)
        tol = tolerance(name)
        rows.append(
            {
                "backend": name,
                "free": free,
                "constrained": constrained,
                "kkt": kkt,
                "exact_tol": tol.exact,
                "kkt_tol": tol.kkt,
            }
        )

    # why cpsmc does not use OSQP's own defaults: the first constrained problem at x0
    limits = InputConstraints(2, *(reference[k][0] for k in ("u_min", "u_max", "du_min", "du_max")))
    loose = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False}
    result = ConstrainedLaw(law, limits, SolverConfig(backend="osqp", fast_path=False, options=loose)).solve(
        reference["x"][0], u_prev=reference["u_prev"][0]
    )
    defaults = {
        "settings": loose,
        "status": result.status.value,
        "max_abs_difference": float(np.abs(result.U - reference["U"][0]).max()),
        "first_input_max_abs_difference": float(np.abs(result.U[0] - reference["U"][0][0]).max()),
        "first_input": [float(v) for v in result.U[0]],
        "exact_first_input": [float(v) for v in reference["U"][0][0]],
    }
    return {"backends": rows, "osqp_defaults": defaults}


def table(results: dict) -> str:
    """The Markdown table of :func:`measure`'s backends."""
    lines = [
        "| backend | max \\|U - U_cf\\| (no active limit) | max \\|U - U_ref\\| (constrained) | "
        "max KKT | exact tol. | KKT tol. |",
        "|---|---|---|---|---|---|",
    ]
    for r in results["backends"]:
        lines.append(
            f"| {r['backend']} | {r['free']:.1e} | {r['constrained']:.1e} | {r['kkt']:.1e} | "
            f"{r['exact_tol']:.0e} | {r['kkt_tol']:.0e} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder of backend_accuracy.md and .json (docs/bench)")
    args = parser.parse_args()
    from cpsmc.io.output import versions, write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = measure()
    (out / "backend_accuracy.md").write_text(table(results), encoding="utf-8")
    write_json(
        out / "backend_accuracy.json",
        {**results, "versions": versions(("osqp", "daqp", "qpsolvers", "casadi"))},
    )
    print(table(results), end="")
    d = results["osqp_defaults"]
    print(
        f"\nOSQP at its default eps = 1e-3, no polishing, at x0: status {d['status']}, "
        f"max |U - U_ref| = {d['max_abs_difference']:.3g}, first input {np.round(d['first_input'], 3).tolist()} "
        f"vs exact {d['exact_first_input']}"
    )


if __name__ == "__main__":
    main()
