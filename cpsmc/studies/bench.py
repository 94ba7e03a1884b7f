"""``cpsmc bench solvers``: closed-loop QP benchmarks, the fast loop, and peers.

What MPC users need and per-instance QP benchmarks do not measure: each problem family
is the *sequence* of per-step QPs of a real closed loop under Markov delays, replayed in
order, so warm starts act as they do over a receding horizon.

For every installed backend and family it measures, on the same QPs:

- success: status ``SOLVED`` *and* cpsmc's residuals below the backend's tolerance;
- accuracy against an active-set reference solve of each QP: ``max |U - U_ref|`` and
  ``max |u0 - u0_ref|``;
- the time of the backend call (median, p90, p99) and iterations;
- the closed-loop consequence: ``max |x - x_ref|`` when the loop is run with the backend.

Backends are run *warm* (one instance over the loop, warm-started from the previous
solution shifted by one step) and *cold* (a fresh instance per QP; set-up not timed).
The summary is a shifted geometric mean of per-step times with a shift of 10 us, about
the time of the fastest exact solves here: the shift keeps microsecond differences
visible (qpbenchmark's 10 s shift, made for second-long solves, would rank only
failures). A failed step counts as 1 s, so success matters as in qpbenchmark.

Timings are medians of repeated measurements on a shared machine; every ratio is
against a baseline measured in the same run.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .._progress import progress
from ..control.controller import Controller
from ..errors import BackendNotFound, ProblemError
from ..io.output import SOLVER_PACKAGES, versions, write_json
from ..io.plotting import check_format, save_figure
from ..io.scenario import load_scenario, paper_scenario_path
from ..model.law import PSMCLaw
from ..model.plant import Plant
from ..model.prediction import PredictionModel
from ..model.reaching import make_reaching_law
from ..model.sliding import design_surface
from ..network.channel import DelayTrace
from ..qp.backends import tolerance
from ..qp.constrained import ConstrainedLaw, SolverConfig
from ..qp.constraints import ConstraintSet, StateBox
from ..qp.probe import installed_backends
from ..qp.problem import InputConstraints, Status
from ..sim.records import LoopOptions
from ..sim.simulate import simulate

__all__ = [
    "Family",
    "families",
    "run_solver_benchmark",
    "shifted_geometric_mean",
    "REFERENCE_BACKENDS",
    "SGM_SHIFT",
    "FAILURE_TIME",
]

SGM_SHIFT = 10e-6
FAILURE_TIME = 1.0
#: Active-set backends usable as the exact reference, first available wins (quadprog, a
#: dual active-set method independent of the fastest backend, DAQP).
REFERENCE_BACKENDS = ("qpsolvers:quadprog", "daqp", "casadi:qpoases")


def shifted_geometric_mean(times: np.ndarray, shift: float = SGM_SHIFT) -> float:
    """``exp(mean(log(t + shift))) - shift``.

    Parameters
    ----------
    times : numpy.ndarray
        Solve times in seconds.
    shift : float
        The shift in seconds.
    """
    times = np.asarray(times, dtype=float)
    return float(np.exp(np.mean(np.log(times + shift))) - shift)


@dataclass(frozen=True, eq=False)
class Family:
    """A problem family: a law, limits and one delay realization of a closed loop.

    Parameters
    ----------
    name : str
        The family's name.
    law : PSMCLaw
        Its law.
    constraints : InputConstraints
        Its limits.
    x0 : numpy.ndarray
        The closed loop's start.
    trace : DelayTrace
        The delay realization.
    description : str
        One line for the report.
    """

    name: str
    law: PSMCLaw
    constraints: InputConstraints
    x0: np.ndarray
    trace: DelayTrace
    description: str

    @property
    def n_variables(self) -> int:
        """Variables of the QP: ``m M``, plus one slack per soft row."""
        return ConstrainedLaw(self.law, self.constraints, SolverConfig("closed-form")).qp.n_variables


def _large_plant(seed: int = 7) -> tuple[Plant, np.ndarray]:
    """A 12-state, 4-input plant from a fixed seed: continuous ``A = -I + 0.5 G`` (``G``
    standard normal), ``B`` standard normal, discretized by ZOH at ``T = 0.01``."""
    rng = np.random.default_rng(seed)
    n, m = 12, 4
    plant = Plant.from_continuous(-np.eye(n) + 0.5 * rng.normal(size=(n, n)), rng.normal(size=(n, m)), 0.01)
    return plant, rng.uniform(-1, 1, n)


def families(quick: bool = False, seed: int = 2019) -> list[Family]:
    """The benchmark's problem families (see ``docs/benchmarks.md``).

    Parameters
    ----------
    quick : bool
        The small problems only.
    seed : int
        Seed of the delay realizations.
    """
    scenario = load_scenario(paper_scenario_path())
    steps = 30 if quick else None
    network = scenario.network
    if network is None:
        raise ProblemError("the paper's scenario has no [channel] table")

    def trace(count: int) -> DelayTrace:
        return network.sample(steps or count, np.random.default_rng(seed))

    paper_law = scenario.controller().law
    inf = InputConstraints(2)
    quarter = InputConstraints(2, -40, 40, -20, 20)
    most = InputConstraints(2, -10, 10, -0.5, 0.5)
    out = [
        Family(
            "paper, unconstrained",
            paper_law,
            inf,
            scenario.x0,
            trace(100),
            "the paper's example, no limits (N = 12, M = 9, 18 variables)",
        ),
        Family(
            "paper, |u|<=40 |du|<=20",
            paper_law,
            quarter,
            scenario.x0,
            trace(100),
            "limits active on about a quarter of the steps (22% of 100 steps)",
        ),
        Family(
            "paper, |u|<=10 |du|<=0.5",
            paper_law,
            most,
            scenario.x0,
            trace(80),
            "limits active on most steps (74% of 80 steps)",
        ),
    ]
    x3_max = [np.inf, np.inf, 4.0]  # x3 overshoots to about 15 under the limits alone
    for soft in (False, True):
        bounded = ConstraintSet(
            2,
            -40,
            40,
            -20,
            20,
            bounds=[StateBox(x_max=x3_max, soft=soft)],
            soft_l1=100.0 if soft else 0.0,
            soft_l2=1000.0 if soft else 0.0,
        )
        kind = "soft" if soft else "hard"
        out.append(
            Family(
                f"paper, |u|<=40 |du|<=20, x3<=4 {kind}",
                paper_law,
                bounded,
                scenario.x0,
                trace(100),
                f"the quarter family plus x3(k+j|k) <= 4 on j = 1..12, {kind}"
                + (" (12 slacks, 30 variables)" if soft else " (12 more rows)"),
            )
        )
    horizons = ((12, 9), (24, 17)) if quick else ((12, 9), (24, 17), (48, 33), (96, 65))
    for N, M in horizons:
        law = scenario.with_overrides(N=N, M=M).controller().law
        out.append(
            Family(
                f"horizon N={N}, M={M}",
                law,
                quarter,
                scenario.x0,
                trace(100),
                f"the paper's plant with |u|<=40, |du|<=20, {2 * M} variables",
            )
        )
    plant, x0 = _large_plant()
    surface = design_surface(plant, np.linspace(0.5, 0.8, plant.n_states - plant.n_inputs))
    large = PSMCLaw(PredictionModel(surface, 12, 9), make_reaching_law("chattering-free", 8.0, 0.5, plant.T))
    peak = float(np.abs(large.sequence(x0)).max())
    limits = InputConstraints(plant.n_inputs, -0.5 * peak, 0.5 * peak, -0.1 * peak, 0.1 * peak)
    out.append(
        Family(
            "large plant n=12, m=4",
            large,
            limits,
            x0,
            trace(100),
            "random plant (seed 7), |u| <= half the unconstrained peak, |du| <= a tenth, 36 variables",
        )
    )
    return out


@dataclass
class _Instances:
    """The QPs of one closed loop: state and previous input per computed sequence."""

    x: list[np.ndarray] = field(default_factory=list)
    u_prev: list[np.ndarray] = field(default_factory=list)
    reference: list[np.ndarray] = field(default_factory=list)
    x_loop: np.ndarray | None = None


def _record(family: Family, reference: str) -> _Instances:
    controller = Controller(
        family.law,
        "psmc",
        "PSMC",
        constraints=family.constraints,
        solver=SolverConfig(backend=reference, fast_path=False),
    )
    result = simulate(
        controller, family.x0, trace=family.trace, options=LoopOptions(delay_free_reference=False)
    )
    if result.solver_log is None:
        raise ProblemError("the reference run kept no solver log")
    instances = _Instances(x_loop=result.x)
    exact = ConstrainedLaw(family.law, family.constraints, SolverConfig(backend=reference, fast_path=False))
    for stamp in np.flatnonzero(result.solver_log.status >= 0):
        u_prev = result.u[stamp - 1] if stamp > 0 else np.zeros(family.law.prediction.m)
        solved = exact.solve(result.x[stamp], u_prev=u_prev)
        if solved.status is Status.SOLVED:  # keep the feasible QPs: those have a reference
            instances.x.append(result.x[stamp])
            instances.u_prev.append(u_prev)
            instances.reference.append(solved.U)
    return instances


def _replay(
    family: Family, instances: _Instances, backend: str, warm: bool, options: dict[str, Any]
) -> dict[str, Any]:
    config = SolverConfig(backend=backend, fast_path=False, options=options)
    tol = tolerance(backend)
    solver = ConstrainedLaw(family.law, family.constraints, config) if warm else None
    times, iterations, errors, first, ok = [], [], [], [], 0
    steps: list[float] = []
    for x, u_prev, U_ref in zip(instances.x, instances.u_prev, instances.reference, strict=True):
        law = solver if solver is not None else ConstrainedLaw(family.law, family.constraints, config)
        start = time.perf_counter()
        result = law.solve(x, u_prev=u_prev)
        steps.append(time.perf_counter() - start)  # the whole step: law, bounds, solve, checks
        good = (
            result.status is Status.SOLVED
            and result.primal_residual <= tol.primal
            and result.kkt_residual <= tol.kkt
        )
        ok += good
        times.append(result.solve_time if good else FAILURE_TIME)
        if result.iterations is not None:
            iterations.append(result.iterations)
        if np.all(np.isfinite(result.U)):
            errors.append(float(np.abs(result.U - U_ref).max()))
            first.append(float(np.abs(result.U[0] - U_ref[0]).max()))
    solved_times = np.array([t for t in times if t < FAILURE_TIME])
    count = len(instances.x)
    return {
        "qps": count,
        "success_rate": ok / count if count else math.nan,
        "max_error_U": max(errors) if errors else math.nan,
        "max_error_u0": max(first) if first else math.nan,
        "time_median": float(np.median(solved_times)) if solved_times.size else math.nan,
        "time_p90": float(np.percentile(solved_times, 90)) if solved_times.size else math.nan,
        "time_p99": float(np.percentile(solved_times, 99)) if solved_times.size else math.nan,
        "sgm": shifted_geometric_mean(np.array(times)) if times else math.nan,
        "iterations_median": float(np.median(iterations)) if iterations else None,
        "step_median": float(np.median(steps)) if steps else math.nan,
    }


def _closed_loop_deviation(
    family: Family, instances: _Instances, backend: str, options: dict[str, Any]
) -> float:
    controller = Controller(
        family.law,
        "psmc",
        "PSMC",
        constraints=family.constraints,
        solver=SolverConfig(backend=backend, fast_path=False, options=options),
    )
    result = simulate(
        controller, family.x0, trace=family.trace, options=LoopOptions(delay_free_reference=False)
    )
    if instances.x_loop is None:
        raise ProblemError("no reference closed loop was recorded")
    with np.errstate(invalid="ignore"):
        return (
            float(np.nanmax(np.abs(result.x - instances.x_loop)))
            if np.all(np.isfinite(result.x))
            else math.inf
        )


def _timed(function: Callable[[], Any], repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        function()
        out[i] = time.perf_counter() - start
    return out


def loop_benchmark(quick: bool = False) -> dict[str, Any]:
    """The per-step cost of cpsmc itself on the paper's example, and the batched engine."""
    from ..sim.batch import simulate_batch

    scenario = load_scenario(paper_scenario_path())
    controllers = scenario.paper_controllers()
    law = controllers["PSMC"].law
    x0 = scenario.x0
    if scenario.network is None:
        raise ProblemError("the paper's scenario has no [channel] table")
    trace = scenario.network.sample(300, np.random.default_rng(2019))
    repeats = 200 if quick else 3000
    gain, vector = law.stacked_gain, np.random.default_rng(0).normal(size=law.stacked_gain.shape[1])
    matvec = float(np.median(_timed(lambda: gain @ vector, repeats)))
    from ..control.compensator import Compensator

    compensator = Compensator(law.prediction.M, law.prediction.m)

    def controller_step() -> None:
        compensator.receive(compensator.stamp + 1, law.sequence(x0))
        compensator.output(compensator.stamp)

    step = float(np.median(_timed(controller_step, repeats)))
    limits = InputConstraints(2, -40, 40, -20, 20)
    rows: dict[str, Any] = {"matvec_baseline_s": matvec, "controller_step_s": step}
    for backend, kkt in (("daqp", True), ("daqp", False)):
        try:
            qp = ConstrainedLaw(law, limits, SolverConfig(backend=backend, fast_path=False, kkt_check=kkt))
        except BackendNotFound:
            continue
        key = f"constrained_step_{backend}{'' if kkt else '_no_kkt'}_s"
        u_prev = np.zeros(2)
        rows[key] = float(np.median(_timed(partial(qp.solve, x0, u_prev=u_prev), repeats // 3)))
    runs = 3 if quick else 10
    rows["simulate_300_psmc_s"] = float(
        np.median(
            _timed(
                lambda: simulate(
                    controllers["PSMC"], x0, trace=trace, options=LoopOptions(delay_free_reference=False)
                ),
                runs,
            )
        )
    )
    rows["simulate_300_three_controllers_s"] = float(
        np.median(
            _timed(
                lambda: [
                    simulate(c, x0, trace=trace, options=LoopOptions(delay_free_reference=False))
                    for c in controllers.values()
                ],
                runs,
            )
        )
    )
    rows["simulate_300_three_controllers_with_delay_free_s"] = float(
        np.median(_timed(lambda: [simulate(c, x0, trace=trace) for c in controllers.values()], runs))
    )
    batch_runs = 50 if quick else 1000
    seeds = np.random.SeedSequence(2019).spawn(batch_runs)
    network = scenario.network
    batch = np.median(
        _timed(
            lambda: simulate_batch(
                controllers["PSMC"],
                x0,
                seeds=seeds,
                network=network,
                steps=300,
                metrics=False,
                options=LoopOptions(delay_free_reference=False),
            ),
            2 if quick else 5,
        )
    )
    rows["batch_runs"] = batch_runs
    rows["batch_300_steps_s"] = float(batch)
    rows["batch_run_steps_per_second"] = batch_runs * 300 / float(batch)
    per_run = float(
        np.median(
            _timed(
                lambda: [
                    simulate(
                        controllers["PSMC"],
                        x0,
                        rng=s,
                        network=network,
                        steps=300,
                        options=LoopOptions(delay_free_reference=False),
                    )
                    for s in seeds[:10]
                ],
                2,
            )
        )
    )
    rows["per_run_loop_run_steps_per_second"] = 10 * 300 / per_run
    return rows


def peers_benchmark(quick: bool = False) -> dict[str, Any]:
    """do-mpc and a CasADi Opti problem rebuilt every step, on the paper's problem."""
    from . import peers

    scenario = load_scenario(paper_scenario_path())
    law = scenario.controller().law
    limits = InputConstraints(2, -40, 40, -20, 20)
    steps = 5 if quick else 40
    out: dict[str, Any] = {}
    for name, function in (
        ("do-mpc make_step", peers.do_mpc_steps),
        ("CasADi Opti rebuilt every step", peers.opti_rebuilt_steps),
    ):
        try:
            out[name] = function(law, limits, scenario.x0, steps)
        except BackendNotFound as exc:
            out[name] = {"error": str(exc)}
    return out


def run_solver_benchmark(
    out: Path,
    quick: bool = False,
    backends: list[str] | None = None,
    peers: bool = True,
    report: Callable[[str], None] = print,
    fmt: str = "png",
    only: str | None = None,
) -> dict[str, Any]:
    """Run the whole benchmark and write ``results.json``, ``results.md`` and the plot
    ``time_vs_variables.{fmt}``; ``only`` keeps the families whose name contains it.

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    quick : bool
        Small problems, warm only (a smoke test).
    backends : list of str, optional
        The backends (every usable one by default).
    peers : bool
        Also time do-mpc and a CasADi Opti problem rebuilt every step.
    report : callable
        Called with each progress line.
    fmt : {"png", "pdf", "svg"}
        Format of the plot.
    only : str, optional
        Only the families whose name contains this text.
    """
    check_format(fmt)
    out.mkdir(parents=True, exist_ok=True)
    names = backends or [
        b.name for b in installed_backends() if b.usable and not b.name.startswith("closed-form")
    ]
    usable = [b.name for b in installed_backends() if b.usable]
    reference = next((b for b in REFERENCE_BACKENDS if b in usable), None)
    if reference is None:
        raise ProblemError(f"no active-set reference backend installed; install one of {REFERENCE_BACKENDS}")
    results: dict[str, Any] = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
        "versions": versions(SOLVER_PACKAGES),
        "quick": quick,
        "reference_backend": reference,
        "settings": {
            "sgm_shift_s": SGM_SHIFT,
            "failure_time_s": FAILURE_TIME,
            "success": "status SOLVED and residuals below the backend's tolerance (its record in cpsmc.qp.backends.registry)",
        },
        "families": [],
        "rows": [],
    }
    chosen = [f for f in families(quick) if only is None or only in f.name]
    if not chosen:
        raise ProblemError(
            f"families {only!r} matches no family; names: {', '.join(f.name for f in families(quick))}",
            parameter="families",
        )
    for family in chosen:
        instances = _record(family, reference)
        results["families"].append(
            {
                "name": family.name,
                "variables": family.n_variables,
                "qps": len(instances.x),
                "description": family.description,
            }
        )
        report(f"{family.name}: {len(instances.x)} QPs")
        runs = [(backend, warm) for backend in names for warm in (True, False) if warm or not quick]
        for backend, warm in progress(runs, what=f"{family.name}: backends"):
            row = {
                "family": family.name,
                "variables": family.n_variables,
                "backend": backend,
                "mode": "warm" if warm else "cold",
            }
            row.update(_replay(family, instances, backend, warm, {}))
            if warm:
                row["closed_loop_max_dx"] = _closed_loop_deviation(family, instances, backend, {})
            results["rows"].append(row)
        write_json(out / "results.json", results)  # written as it goes
    report("timing the control loop")
    results["loop"] = loop_benchmark(quick)
    if peers:
        report("timing the peers")
        results["peers"] = peers_benchmark(quick)
    write_json(out / "results.json", results)
    (out / "results.md").write_text(render_markdown(results), encoding="utf-8")
    plot_scaling(results, out / f"time_vs_variables.{fmt}")
    return results


LOOP_LABELS = {
    "matvec_baseline_s": "baseline: numpy matvec [K, -K Phi] @ [S_r; x] (18 x 26)",
    "controller_step_s": "closed-form controller step: reference (15), law (23), compensator",
    "constrained_step_daqp_s": "constrained step, DAQP, with cpsmc's KKT check",
    "constrained_step_daqp_no_kkt_s": "constrained step, DAQP, primal check only (kkt_check=False)",
    "simulate_300_psmc_s": "simulate 300 steps, PSMC",
    "simulate_300_three_controllers_s": "simulate 300 steps, PSMC + #1 + #2",
    "simulate_300_three_controllers_with_delay_free_s": "the same with the delay-free reruns (delay invariance)",
    "batch_300_steps_s": "batched engine, all runs x 300 steps",
}


def _us(value: Any) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value * 1e6:.1f}"


def render_markdown(results: dict[str, Any]) -> str:
    """The tables of ``docs/benchmarks.md`` from ``results.json``."""
    lines = ["## Backends per family (warm start, time of the backend call)", ""]
    for family in results["families"]:
        lines += [
            f"### {family['name']} ({family['variables']} variables, {family['qps']} QPs)",
            "",
            f"{family['description']}.",
            "",
            "| backend | mode | success | max \\|U-U_ref\\| | max \\|u0-u0_ref\\| | median (us) | p90 (us) "
            "| p99 (us) | SGM (us) | iterations | closed-loop max \\|dx\\| | whole step median (us) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        rows = sorted(
            (r for r in results["rows"] if r["family"] == family["name"]), key=lambda r: (r["sgm"], r["mode"])
        )
        for r in rows:
            dx = r.get("closed_loop_max_dx")
            iterations = "-" if r["iterations_median"] is None else f"{r['iterations_median']:g}"
            deviation = "-" if dx is None else f"{dx:.1e}"
            lines.append(
                f"| {r['backend']} | {r['mode']} | {100 * r['success_rate']:.0f}% | {r['max_error_U']:.1e} | "
                f"{r['max_error_u0']:.1e} | {_us(r['time_median'])} | {_us(r['time_p90'])} | {_us(r['time_p99'])} | "
                f"{_us(r['sgm'])} | {iterations} | {deviation} | {_us(r.get('step_median', math.nan))} |"
            )
        lines.append("")
    loop = results.get("loop")
    if loop:
        base = loop["matvec_baseline_s"]
        lines += [
            "## The control loop (paper's example)",
            "",
            "| measurement | median | ratio to the numpy matvec baseline |",
            "|---|---|---|",
        ]
        for key, value in loop.items():
            if key.endswith("_s"):
                lines.append(f"| {LOOP_LABELS.get(key, key)} | {_us(value)} us | {value / base:.1f} |")
        lines += [
            "",
            f"Batched engine: {loop['batch_runs']} runs x 300 steps in "
            f"{loop['batch_300_steps_s']:.3f} s, {loop['batch_run_steps_per_second'] / 1e6:.2f} M run-steps/s; "
            f"per-run loop {loop['per_run_loop_run_steps_per_second'] / 1e6:.3f} M run-steps/s.",
            "",
        ]
    peers = results.get("peers")
    if peers:
        lines += [
            "## Peers, same problem, same run",
            "",
            "| peer | median per step | note |",
            "|---|---|---|",
        ]
        for name, value in peers.items():
            if "error" in value:
                lines.append(f"| {name} | not run | {value['error']} |")
            else:
                note = value["note"].replace("|", "\\|")
                lines.append(f"| {name} | {_us(value['time_median'])} us | {note} |")
        lines.append("")
        do_mpc = peers.get("do-mpc make_step", {}).get("time_median")
        if loop and do_mpc:
            for key, label in (
                ("constrained_step_daqp_s", "constrained step (DAQP, KKT check)"),
                ("constrained_step_daqp_no_kkt_s", "constrained step (DAQP, primal check)"),
                ("controller_step_s", "closed-form controller step"),
            ):
                if key in loop:
                    lines.append(f"- {label}: {do_mpc / loop[key]:.0f}x faster than do-mpc's make_step")
            lines.append("")
    return "\n".join(lines)


def plot_scaling(results: dict[str, Any], path: Path) -> Path:
    """Log-log plot: warm per-step median time vs number of variables (horizon family)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 5))
    rows = [r for r in results["rows"] if r["family"].startswith("horizon") and r["mode"] == "warm"]
    backends = sorted({r["backend"] for r in rows})
    # one colour per solver and one line style per interface: daqp and casadi-opti:daqp
    # share a colour and differ in dashes, so 19 backends stay apart with 10 colours
    solvers = sorted({b.split(":")[-1] for b in backends})
    styles = {"": ("-", "o"), "qpsolvers": ("--", "s"), "casadi": ("-.", "^"), "casadi-opti": (":", "v")}
    for backend in backends:
        points = sorted(
            (r["variables"], r["time_median"])
            for r in rows
            if r["backend"] == backend and math.isfinite(r["time_median"])
        )
        interface = backend.split(":")[0] if ":" in backend else ""
        line, marker = styles.get(interface, ("-", "o"))
        color = plt.get_cmap("tab10" if len(solvers) <= 10 else "tab20")(
            solvers.index(backend.split(":")[-1])
        )
        if points:
            ax.loglog(*zip(*points, strict=True), ls=line, marker=marker, color=color, label=backend)
    ax.set_xlabel("number of variables (2 M)")
    ax.set_ylabel("median time of the backend call (s)")
    ax.set_title("Warm-started per-step QP time vs problem size (paper's plant, |u|<=40, |du|<=20)")
    # outside the axes: a quick run's few points must not hide under it
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="backend (colour: solver)")
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    return save_figure(fig, path)
