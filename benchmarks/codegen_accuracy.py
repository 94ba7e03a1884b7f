"""The accuracy figures docs/codegen.md quotes: the compiled engine against the numpy
engine, and the generated constrained steps (the active-set method and OSQP's generated
solver, with the settings cpsmc ships and with the alternatives they were chosen over)
against DAQP, written to ``codegen_accuracy.json``.

Every number of the page's accuracy paragraphs comes from that file
(``tests/test_doc_numbers.py`` compares them). Needs a C compiler and the test extra.
Run from the repository root (a few minutes: each OSQP variant is compiled)::

    python benchmarks/codegen_accuracy.py --out docs/bench
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test suite's cases
from tests.reference.codegen_cases import daqp_run, engine_cases, engine_run  # noqa: E402

#: The OSQP settings the shipped ones were chosen over, each with what it changes.
OSQP_ALTERNATIVES: dict[str, tuple[str, dict[str, Any]]] = {
    "no_adaptive_rho": (
        "rho fixed (embedded mode 1 has no adaptation), 20000 iterations",
        {"adaptive_rho": 0, "max_iter": 20000},
    ),
    "adapt_every_25": ("rho adapted every 25 iterations", {"adaptive_rho_interval": 25}),
    "eps_1e-10": ("eps_abs = eps_rel = 1e-10", {"eps_abs": 1e-10, "eps_rel": 1e-10}),
}


def engines() -> dict[str, Any]:
    """Per case of tests/test_codegen.py, the largest difference of the compiled and the
    numpy engine over x, u, s and u_delay_free, relative to the largest value; and the
    mismatched 4-state case with the limits the test leaves out."""
    from cpsmc.sim.batch import simulate_batch

    def gap(controller, plant, saturate=None) -> float:
        options = engine_run(controller, plant, saturate)
        x0 = options.pop("x0")
        if controller.law.uses_error_feedback:  # the generated code has no error feedback
            options["options"] = replace(options["options"], disturbance=None)
        numpy_run = simulate_batch(controller, x0, **options)
        compiled = simulate_batch(controller, x0, engine="c", **options)
        worst = 0.0
        for field in ("x", "u", "s", "u_delay_free"):
            a, b = getattr(compiled, field), getattr(numpy_run, field)
            worst = max(worst, float(np.nanmax(np.abs(a - b)) / np.nanmax(np.abs(b))))
        return worst

    cases = {name: gap(controller, plant) for name, controller, plant in engine_cases()}
    name, controller, plant = next(case for case in engine_cases() if case[2] is not None)
    return {
        "runs": 40,
        "steps": 200,
        "cases": cases,
        "largest": max(cases.values()),
        "saturated_mismatched": {"case": name, "relative": gap(controller, plant, saturate=True)},
    }


@contextmanager
def _osqp_settings(changes: dict[str, Any]):
    """The generator's OSQP settings changed for one build (restored after it)."""
    from cpsmc.codegen import embedded

    saved = dict(embedded.EMBEDDED_SETTINGS)
    embedded.EMBEDDED_SETTINGS.update(changes)
    try:
        yield
    finally:
        embedded.EMBEDDED_SETTINGS.clear()
        embedded.EMBEDDED_SETTINGS.update(saved)


def _against_daqp(scenario_name: str, solver: str, changes: dict[str, Any] | None = None) -> dict[str, Any]:
    """The generated step on every state and previous input of a DAQP run (as
    tests/test_codegen.py checks it): the largest difference from DAQP's sequence, the
    iterations and the statuses."""
    from cpsmc.codegen.embedded import build_embedded

    controller, run, planner = daqp_run(scenario_name)
    with _osqp_settings(changes or {}):
        embedded = build_embedded(controller, solver=solver)
    worst, iterations, statuses = 0.0, [], Counter()
    for k in range(run.u.shape[0]):
        u_prev = run.u[k - 1] if k else np.zeros(controller.law.prediction.m)
        reference = planner.solve(run.x[k], None, u_prev).U
        U, status, count = embedded.step(run.x[k], u_prev)
        worst = max(worst, float(np.max(np.abs(U - reference))))
        iterations.append(count)
        statuses[status.name] += 1
    return {
        "steps": int(run.u.shape[0]),
        "max_abs_difference": worst,
        "iterations_max": int(max(iterations)),
        "iterations_median": float(np.median(iterations)),
        "statuses": dict(sorted(statuses.items())),  # steps per status
        "hessian_condition_number": float(np.linalg.cond(planner.qp.P)),
    }


def constrained_steps() -> dict[str, Any]:
    """Both generated solvers on the constrained example and with the hard state bound,
    and the OSQP alternatives on the constrained example."""
    from cpsmc.codegen.embedded import EMBEDDED_SETTINGS

    out: dict[str, Any] = {"osqp_settings": dict(EMBEDDED_SETTINGS)}
    for solver in ("active-set", "osqp"):
        out[solver] = {name: _against_daqp(name, solver) for name in ("paper-constrained", "state-bounds")}
    out["osqp_alternatives"] = {
        key: {"what": what, "changes": changes, **_against_daqp("paper-constrained", "osqp", changes)}
        for key, (what, changes) in OSQP_ALTERNATIVES.items()
    }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder of codegen_accuracy.json (docs/bench)")
    args = parser.parse_args(argv)
    from cpsmc.codegen.build import compiler
    from cpsmc.io.output import versions, write_json

    compiler()  # before any work: say what to install
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = {
        "command": "python benchmarks/codegen_accuracy.py --out DIR",
        "engines": engines(),
        "constrained": constrained_steps(),
    }
    result["seconds"] = time.perf_counter() - start
    result["versions"] = versions(("osqp", "daqp"))
    write_json(out / "codegen_accuracy.json", result)
    print(f"wrote {out / 'codegen_accuracy.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
