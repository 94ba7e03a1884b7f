"""The tables of docs/benchmarks.md, rendered from the committed benchmark outputs.

The page's ``<!-- bench: NAME -->`` blocks are these renderings of docs/bench/results.json
(``cpsmc bench solvers --out docs/bench``), docs/bench/state_bounds/results.json
(``cpsmc bench solvers --families "paper," --no-peers --out docs/bench/state_bounds``)
and docs/bench/core.json (``python benchmarks/bench_core.py --out docs/bench/core.json``);
``tests/test_doc_numbers.py`` renders the committed files and compares. After any of those
runs, rewrite the blocks (and ``docs/bench/results_summary.json``, the aggregates of
results.json the page's prose quotes) from the repository root::

    python benchmarks/bench_tables.py
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "docs" / "bench"
PAGE = ROOT / "docs" / "benchmarks.md"
#: The state-bound families, against the limits-only one.
LIMITS_ONLY = "paper, |u|<=40 |du|<=20"
HARD, SOFT = f"{LIMITS_ONLY}, x3<=4 hard", f"{LIMITS_ONLY}, x3<=4 soft"


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def fastest_table(results: dict[str, Any], count: int = 3) -> str:
    """Per family the ``count`` fastest backends, warm, by shifted geometric mean."""
    lines = ["| family | variables | QPs | fastest three, warm (SGM, us) |", "|---|---|---|---|"]
    families: dict[str, list[dict[str, Any]]] = {}
    for row in results["rows"]:
        if row["mode"] == "warm":
            families.setdefault(row["family"], []).append(row)
    for family, rows in families.items():
        best = sorted(rows, key=lambda r: r["sgm"])[:count]
        cells = " ; ".join(f"{r['backend']} {r['sgm'] * 1e6:.1f}" for r in best)
        lines.append(f"| {_escape(family)} | {rows[0]['variables']} | {rows[0]['qps']} | {cells} |")
    return "\n".join(lines) + "\n"


def state_bounds_table(results: dict[str, Any]) -> str:
    """Per backend, warm: the median solve and whole step with the limits only, with the
    hard and with the soft bound ``x3 <= 4`` (and the solve's ratio to the limits only),
    success and accuracy; ordered by the limits-only solve."""
    rows = {(r["family"], r["backend"]): r for r in results["rows"] if r["mode"] == "warm"}
    backends = sorted(
        {backend for family, backend in rows if family == LIMITS_ONLY},
        key=lambda b: rows[(LIMITS_ONLY, b)]["time_median"],
    )
    lines = [
        "| backend | limits only: median solve / whole step (us) | + x3 <= 4 hard: solve / step (us), solve ratio "
        "| + x3 <= 4 soft: solve / step (us), solve ratio | success (hard, soft) | max \\|U-U_ref\\| (hard, soft) |",
        "|---|---|---|---|---|---|",
    ]
    for backend in backends:
        base, hard, soft = (rows.get((family, backend)) for family in (LIMITS_ONLY, HARD, SOFT))
        if hard is None or soft is None:
            continue

        def timed(row: dict[str, Any]) -> str:
            return f"{row['time_median'] * 1e6:.0f} / {row['step_median'] * 1e6:.0f}"

        lines.append(
            f"| {backend} | {timed(base)} | {timed(hard)}, {hard['time_median'] / base['time_median']:.1f}x | "
            f"{timed(soft)}, {soft['time_median'] / base['time_median']:.1f}x | "
            f"{hard['success_rate']:.0%}, {soft['success_rate']:.0%} | "
            f"{hard['max_error_U']:.0e}, {soft['max_error_U']:.0e} |"
        )
    loop = results["loop"]
    lines += [
        "",
        f"Loop timings of the same run: batched engine {loop['batch_runs']} x 300 in {loop['batch_300_steps_s']:.2f} s, "
        f"closed-form controller step {loop['controller_step_s'] * 1e6:.1f} us, constrained DAQP step "
        f"{loop['constrained_step_daqp_s'] * 1e6:.0f} us.",
    ]
    return "\n".join(lines) + "\n"


#: The active-set backends (exact to rounding).
ACTIVE_SET = (
    "daqp",
    "qpsolvers:daqp",
    "qpsolvers:quadprog",
    "casadi:qpoases",
    "casadi-opti:qpoases",
    "casadi:daqp",
    "casadi-opti:daqp",
)
#: The interior-point backends.
INTERIOR_POINT = ("qpsolvers:proxqp", "qpsolvers:clarabel", "qpsolvers:piqp")


def summary(results: dict[str, Any]) -> dict[str, Any]:
    """The aggregates docs/benchmarks.md's prose quotes, over the warm rows of
    results.json (times in us): per backend the range of median times and of errors over
    the families (errors only where it succeeded on every QP), the families with failures,
    and the largest error of the active-set backends."""
    warm = [r for r in results["rows"] if r["mode"] == "warm"]
    largest = max(r["variables"] for r in warm)

    def span(values: list[float]) -> list[float]:
        return [min(values), max(values)] if values else []

    out: dict[str, Any] = {"backends": {}, "failures": [], "largest_variables": largest}
    for backend in sorted({r["backend"] for r in warm}):
        rows = [r for r in warm if r["backend"] == backend]
        solved = [r for r in rows if r["success_rate"] == 1.0]
        limited = [r for r in rows if r["family"] != "paper, unconstrained"]
        out["backends"][backend] = {
            "median_us": span([r["time_median"] * 1e6 for r in rows]),
            "median_us_at_18_variables": span([r["time_median"] * 1e6 for r in rows if r["variables"] == 18]),
            "median_us_up_to_66_variables": span(
                [r["time_median"] * 1e6 for r in rows if r["variables"] <= 66]
            ),
            "median_us_at_largest": span([r["time_median"] * 1e6 for r in rows if r["variables"] == largest]),
            "p90_us_with_limits": span([r["time_p90"] * 1e6 for r in limited]),
            "error_where_solved": span([r["max_error_U"] for r in solved]),
            "error_where_solved_but_the_large_plant": span(
                [r["max_error_U"] for r in solved if not r["family"].startswith("large plant")]
            ),
            "by_family": {
                r["family"]: {"median_us": r["time_median"] * 1e6, "error": r["max_error_U"]} for r in rows
            },
        }
        out["failures"] += [
            {"backend": backend, "family": r["family"], "qps": r["qps"], "success_rate": r["success_rate"],
             "failed": round((1.0 - r["success_rate"]) * r["qps"]), "error": r["max_error_U"]}
            for r in rows if r["success_rate"] < 1.0
        ]  # fmt: skip
    out["active_set_largest_error"] = max(
        r["max_error_U"] for r in warm if r["backend"] in ACTIVE_SET and r["success_rate"] == 1.0
    )
    return out


def core_table(core: dict[str, Any]) -> str:
    """The closed-form law's cases against the matvec baseline."""
    lines = ["| case | median | p90 | ratio to baseline |", "|---|---|---|---|"]
    for row in core["rows"]:
        lines.append(
            f"| {row['case']} | {row['median_s'] * 1e6:.2f} us | {row['p90_s'] * 1e6:.2f} us | "
            f"{row['ratio_to_baseline']:.1f} |"
        )
    return "\n".join(lines) + "\n"


#: Each block of the page: its rendering and the committed file it renders.
TABLES: dict[str, tuple[Callable[[dict[str, Any]], str], Path]] = {
    "fastest": (fastest_table, BENCH / "results.json"),
    "state-bounds": (state_bounds_table, BENCH / "state_bounds" / "results.json"),
    "core": (core_table, BENCH / "core.json"),
}


def render(name: str) -> str:
    """The block ``name`` from its committed file."""
    function, path = TABLES[name]
    return function(json.loads(path.read_text(encoding="utf-8")))


def main() -> int:
    from cpsmc._records import regenerate_blocks
    from cpsmc.io.output import write_json

    write_json(
        BENCH / "results_summary.json",
        summary(json.loads((BENCH / "results.json").read_text(encoding="utf-8"))),
    )

    PAGE.write_text(regenerate_blocks(PAGE.read_text(encoding="utf-8"), "bench", render), encoding="utf-8")
    print(f"rewrote the tables of {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
