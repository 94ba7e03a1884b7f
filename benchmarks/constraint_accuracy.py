"""Accuracy of every backend on the constraint layer's problems (state, output and linear
bounds, hard and soft) against the independent active-set solve of tests/reference.

    python benchmarks/constraint_accuracy.py --out docs/bench

writes ``constraint_accuracy.md`` (the table docs/constrained.md shows) and
``constraint_accuracy.json``.

The problems are those of tests/test_constraint_layer.py (the paper's law, N = 12, M = 9,
|u| <= 40, |du| <= 20, at two states).
"""

import argparse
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


def measure() -> dict:
    """Per backend and problem the largest relative error (inf: failed; None: not installed)."""
    law = make_law(SlidingSurface(C, Plant(A, B, 0.01)))
    rows = []
    for backend in SOLVERS:
        errors: dict[str, float | None] = {}
        for problem, (ours, reference) in PROBLEMS.items():
            try:
                planner = ConstrainedLaw(
                    law, ConstraintSet(2, -40, 40, -20, 20, **ours), SolverConfig(backend, fast_path=False)
                )
            except BackendNotFound:
                errors[problem] = None
                continue
            worst = 0.0
            for x, u_prev in zip(STATES, U_PREV, strict=True):
                U_ref, _ = constraint_problems.solve(
                    {**LIMITS, **reference}, law.hessian, law.sequence(x), x, u_prev, A, B, N, M
                )
                result = planner.solve(x, u_prev=u_prev)
                error = np.inf if result.status.value != "solved" else float(np.max(np.abs(result.U - U_ref)))
                worst = max(worst, error / max(1.0, float(np.max(np.abs(U_ref)))))
            errors[problem] = worst
        rows.append({"backend": backend, "errors": errors, "required": tolerance(backend).exact})
    return {"problems": list(PROBLEMS), "backends": rows}


def table(results: dict) -> str:
    """The Markdown table of :func:`measure`."""

    def cell(value: float | None) -> str:
        if value is None:
            return "not installed"
        return "failed" if not np.isfinite(value) else f"{value:.1e}"

    lines = ["| backend | " + " | ".join(results["problems"]) + " | required |"]
    lines.append("|---|" + "---|" * (len(results["problems"]) + 1))
    for row in results["backends"]:
        cells = [cell(row["errors"][p]) for p in results["problems"]]
        lines.append(f"| {row['backend']} | " + " | ".join(cells) + f" | {row['required']:.0e} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1].strip() or "constraint accuracy")
    parser.add_argument(
        "--out", required=True, help="folder of constraint_accuracy.md and .json (docs/bench)"
    )
    args = parser.parse_args()
    from cpsmc.io.output import versions, write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = measure()
    (out / "constraint_accuracy.md").write_text(table(results), encoding="utf-8")
    finite = {
        **results,
        "backends": [
            {
                **r,
                "errors": {
                    k: (None if v is None else (v if np.isfinite(v) else "failed"))
                    for k, v in r["errors"].items()
                },
            }
            for r in results["backends"]
        ],
    }
    write_json(
        out / "constraint_accuracy.json",
        {**finite, "versions": versions(("osqp", "daqp", "qpsolvers", "casadi"))},
    )
    print(table(results), end="")


if __name__ == "__main__":
    main()
