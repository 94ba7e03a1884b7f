"""Accuracy of every backend on the constraint layer's problems (state, output and linear
bounds, hard and soft) against the independent active-set solve of tests/reference.

    python benchmarks/constraint_accuracy.py          # prints a Markdown table

The problems are those of tests/test_constraint_layer.py (the paper's law, N = 12, M = 9,
|u| <= 40, |du| <= 20, at two states).
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cpsmc import BackendNotFound, Plant, SlidingSurface  # noqa: E402
from cpsmc.qp.backends import tolerance  # noqa: E402
from cpsmc.qp.constrained import ConstrainedLaw, SolverConfig  # noqa: E402
from cpsmc.qp.constraints import ConstraintSet  # noqa: E402
from tests.conftest import A, B, C, make_law  # noqa: E402
from tests.reference import constraint_problems  # noqa: E402
from tests.test_constraint_layer import LIMITS, PROBLEMS, SOLVERS, STATES, U_PREV, M, N  # noqa: E402


def main() -> None:
    law = make_law(SlidingSurface(C, Plant(A, B, 0.01)))
    print("| backend | " + " | ".join(PROBLEMS) + " | required |")
    print("|---|" + "---|" * (len(PROBLEMS) + 1))
    for backend in SOLVERS:
        cells = []
        for ours, reference in PROBLEMS.values():
            try:
                planner = ConstrainedLaw(
                    law, ConstraintSet(2, -40, 40, -20, 20, **ours), SolverConfig(backend, fast_path=False)
                )
            except BackendNotFound:
                cells.append("not installed")
                continue
            worst = 0.0
            for x, u_prev in zip(STATES, U_PREV, strict=True):
                U_ref, _ = constraint_problems.solve(
                    {**LIMITS, **reference}, law.hessian, law.sequence(x), x, u_prev, A, B, N, M
                )
                result = planner.solve(x, u_prev=u_prev)
                error = np.inf if result.status.value != "solved" else float(np.max(np.abs(result.U - U_ref)))
                worst = max(worst, error / max(1.0, float(np.max(np.abs(U_ref)))))
            cells.append("failed" if not np.isfinite(worst) else f"{worst:.1e}")
        print(f"| {backend} | " + " | ".join(cells) + f" | {tolerance(backend).exact:.0e} |")


if __name__ == "__main__":
    main()
