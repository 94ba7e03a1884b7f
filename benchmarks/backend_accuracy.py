"""Accuracy of every installed QP backend on the paper's problems, against its tolerance.

For each backend: the largest ``|U - U_cf|`` against the closed form on problems with no
active limit (no limits, and limits at 1e4), the largest ``|U - U_ref|`` against the
stored active-set reference (``tests/reference/qp_reference.npz``), the largest KKT
residual computed by cpsmc, and the tolerances of the backend registry (``cpsmc.qp.backends.registry``). Run
from the repository root:

    python benchmarks/backend_accuracy.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import cpsmc
from cpsmc.qp.backends import tolerance
from cpsmc.qp.constrained import ConstrainedLaw, SolverConfig
from cpsmc.qp.probe import installed_backends
from cpsmc.qp.problem import InputConstraints

REFERENCE = Path(__file__).parents[1] / "tests" / "reference" / "qp_reference.npz"


def main() -> None:
    reference = np.load(REFERENCE)
    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    law = scenario.controller().law
    rng = np.random.default_rng(0)
    states = [scenario.x0] + [scenario.x0 * rng.uniform(-1, 1, 3) for _ in range(3)]
    print(
        "| backend | max \\|U - U_cf\\| (no active limit) | max \\|U - U_ref\\| (constrained) | "
        "max KKT | exact tol. | KKT tol. |"
    )
    print("|---|---|---|---|---|---|")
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
        print(f"| {name} | {free:.1e} | {constrained:.1e} | {kkt:.1e} | {tol.exact:.0e} | {tol.kkt:.0e} |")

    # why cpsmc does not use OSQP's own defaults: the first constrained problem at x0
    limits = InputConstraints(2, *(reference[k][0] for k in ("u_min", "u_max", "du_min", "du_max")))
    loose = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False}
    result = ConstrainedLaw(law, limits, SolverConfig(backend="osqp", fast_path=False, options=loose)).solve(
        reference["x"][0], u_prev=reference["u_prev"][0]
    )
    print(
        f"\nOSQP at its default eps = 1e-3, no polishing, at x0: status {result.status.value}, "
        f"max |U - U_ref| = {np.abs(result.U - reference['U'][0]).max():.3g}, "
        f"first input {np.round(result.U[0], 3).tolist()} vs exact {reference['U'][0][0].tolist()}"
    )


if __name__ == "__main__":
    main()
