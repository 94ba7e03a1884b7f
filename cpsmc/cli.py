"""The ``cpsmc`` command: ``simulate``, ``reproduce``, ``backends``, ``bench``, ``fit-channel``.

Errors in the input (scenario, delay file, arguments) are reported as one line
``cpsmc: error: ...`` with exit status 2, before any simulation runs.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import __version__
from .errors import CPSMCError, TraceError

__all__ = ["main"]


def _read_delays(path: str) -> np.ndarray:
    """One integer per line (blank lines and ``#`` comments ignored)."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise TraceError(f"--delays: cannot read {path}: {exc.strerror}") from exc
    values = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            values.append(int(text))
        except ValueError:
            raise TraceError(f"--delays: {path}, line {number}: {text!r} is not an integer") from None
    if not values:
        raise TraceError(f"--delays: {path} holds no delay")
    return np.array(values, dtype=np.int64)


def _simulate(args: argparse.Namespace) -> int:
    from .channel import DelayTrace
    from .output import SOLVER_PACKAGES, versions, write_json, write_trajectory
    from .scenario import load_scenario, resolve_seed
    trace = None
    if args.delays is not None:
        delays = _read_delays(args.delays)
        trace = DelayTrace.from_lumped(delays, name=f"--delays {args.delays}")
        if args.steps is not None and args.steps != trace.steps:
            raise TraceError(f"--steps {args.steps} but --delays {args.delays} holds {trace.steps} delays")
        # a scenario given a trace needs no [channel] table
        scenario = load_scenario(args.scenario, need_channel=False)
        scenario = scenario.with_overrides(steps=trace.steps)
    else:
        scenario = load_scenario(args.scenario)
        if scenario.network is None:
            raise CPSMCError(f"{args.scenario}: no [channel] table; add one or pass --delays FILE")
        if args.steps is not None:
            scenario = scenario.with_overrides(steps=args.steps)
    seed = resolve_seed(scenario.seed if args.seed is None else args.seed)
    scenario = scenario.with_overrides(seed=seed)
    if args.controller is not None:
        scenario = scenario.with_overrides(kind=args.controller)
    if args.law is not None:
        scenario = scenario.with_overrides(law=args.law)
    if args.backend is not None:
        if scenario.constraints is None:
            raise CPSMCError(f"--backend {args.backend}: {args.scenario} has no [constraints] table to solve against")
        scenario = scenario.with_backend(args.backend)
    controller = scenario.controller()  # builds the solver: a missing package is reported here

    out = Path(args.out)
    result = scenario.simulate(controller, trace=trace, rng=seed)
    written = write_trajectory(result, out)
    summary = {
        "controller": result.controller,
        "seed": seed,
        "delays": "file " + args.delays if args.delays else "sampled from [channel]",
        "metrics": result.metrics.as_dict(),
        "events": result.events,
        "solver": result.solver,
        "scenario": scenario.to_dict(),
        "versions": versions(SOLVER_PACKAGES if scenario.constraints is not None else ()),
    }
    written.append(write_json(out / "summary.json", summary))
    for path in written:
        print(f"wrote {path}", file=sys.stderr)
    metrics = result.metrics
    print(f"{result.controller}: settling {metrics.settling_time:.3g} s, reach {metrics.reach_time:.3g} s, "
          f"IAE {metrics.iae_x:.4g}, TV(u) {metrics.tv_u:.4g}, delay invariance {metrics.delay_invariance:.3g}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce, reproduce_constrained
    from .scenario import load_scenario, paper_scenario_path

    scenario = load_scenario(args.scenario or paper_scenario_path(constrained=args.constrained))
    out = Path(args.out)
    if args.constrained:
        summary = reproduce_constrained(out, seed=args.seed, scenario=scenario, steps=args.steps,
                                        backend=args.backend, report=lambda line: print(line, file=sys.stderr))
        print(f"first PSMC input: {summary['first_input_PSMC']}")
        print((out / "constrained_metrics.md").read_text(), end="")
        print(f"results in {out}")
        return 0
    if args.backend is not None:
        raise CPSMCError("--backend goes with --constrained")
    summary = reproduce(out, seed=args.seed, scenario=scenario, steps=args.steps,
                        report=lambda line: print(line, file=sys.stderr), extra_seeds=args.seeds)
    for verdict in summary["verdicts"]:
        mark = "holds        " if verdict["holds"] else "does not hold"
        print(f"[{mark}] {verdict['claim']}: {verdict['measured']}")
    for row in summary["verdicts_over_seeds"] or []:
        print(f"[{row['holds']:4d}/{row['seeds']}] {row['claim']}")
    print(f"results in {out}")
    return 0


def _fit_channel(args: argparse.Namespace) -> int:
    from .channel import fit_delay_chain

    trace = _read_delays(args.trace)
    estimate = fit_delay_chain(trace, args.tau_max, args.rho_max, pseudocount=args.pseudocount,
                               name=f"trace {args.trace}")
    rows = ",\n     ".join("[" + ", ".join(f"{p:.6g}" for p in row) + "]" for row in estimate.P)
    print(f"# estimated from {trace.size} samples of {args.trace}")
    if estimate.unvisited:
        print(f"# states never visited (rows set uniform over allowed moves): {list(estimate.unvisited)}")
    print(f"tau_max = {args.tau_max}\nrho_max = {args.rho_max}\nP = [{rows}]")
    return 0


def _backends(args: argparse.Namespace) -> int:
    from .backends import tolerance
    from .probe import installed_backends

    rows = installed_backends()
    width = max(len(row.name) for row in rows)
    print(f"{'backend':{width}}  usable  exact to  detail")
    for row in rows:
        exact = "-" if row.name.endswith(":*") or row.name.startswith("closed-form") \
            else f"{tolerance(row.name).exact:.0e}"
        print(f"{row.name:{width}}  {'yes' if row.usable else 'no ':3}     {exact:8}  {row.detail}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from .bench import run_solver_benchmark

    backends = [name.strip() for name in args.backends.split(",")] if args.backends else None
    out = Path(args.out)
    run_solver_benchmark(out, quick=args.quick, backends=backends, peers=not args.no_peers,
                         report=lambda line: print(line, file=sys.stderr))
    print((out / "results.md").read_text(), end="")
    print(f"results in {out}")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    from .campaign import load_spec, run_campaign
    from .campaign_report import write_report

    if args.spec == "report":
        if args.directory is None:
            raise CPSMCError("cpsmc campaign report DIR: give the campaign folder")
        for path in write_report(Path(args.directory)):
            print(f"wrote {path}", file=sys.stderr)
        print((Path(args.directory) / "summary.md").read_text(), end="")
        return 0
    if args.out is None:
        raise CPSMCError("cpsmc campaign SPEC.toml --out DIR: --out is required")
    if args.workers > 1 and args.dask:
        raise CPSMCError("--workers and --dask exclude each other: give one")
    spec = load_spec(args.spec)  # every check before any run
    out = run_campaign(spec, Path(args.out), workers=args.workers, dask=args.dask, resume=args.resume)
    print((out / "summary.md").read_text(), end="")
    print(f"results in {out}")
    return 0


def _study(args: argparse.Namespace) -> int:
    from .campaign import load_spec, run_campaign
    from .studies import STUDIES, study_path

    if args.name not in STUDIES:
        raise CPSMCError(f"study {args.name!r} is not one of {', '.join(STUDIES)}")
    if args.workers > 1 and args.dask:
        raise CPSMCError("--workers and --dask exclude each other: give one")
    out = run_campaign(load_spec(study_path(args.name)), Path(args.out), workers=args.workers, dask=args.dask,
                       resume=args.resume)
    print((out / "summary.md").read_text(), end="")
    print(f"results in {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the docs and tests)."""
    parser = argparse.ArgumentParser(
        prog="cpsmc", description="Predictive sliding-mode control of networked systems "
        "with delay and packet dropout (Zhang et al., IEEE Access 2019).")
    parser.add_argument("--version", action="version", version=f"cpsmc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="simulate one scenario file")
    sim.add_argument("scenario", help="TOML scenario file (see docs/scenario.md)")
    sim.add_argument("--controller", choices=["psmc", "hold"], help="compensation (overrides [controller] kind)")
    sim.add_argument("--law", choices=["chattering-free", "classic"], help="reaching law (overrides [reaching] law)")
    sim.add_argument("--delays", metavar="FILE", help="lumped delay per step, one integer per line; replaces [channel]")
    sim.add_argument("--seed", type=int, help="seed of the delay and disturbance draws")
    sim.add_argument("--steps", type=int, help="number of steps (overrides [simulation] steps)")
    sim.add_argument("--backend", help="QP backend (overrides [solver] backend; see cpsmc backends)")
    sim.add_argument("--out", required=True, help="output folder")
    sim.set_defaults(run=_simulate)

    rep = sub.add_parser("reproduce", help="reproduce the paper's Sec. IV study (Figs. 3-10)")
    rep.add_argument("--out", default="cpsmc-reproduce", help="output folder (default: %(default)s)")
    rep.add_argument("--seed", type=int, help="seed of the delay realization (default: the scenario's)")
    rep.add_argument("--steps", type=int, help="number of steps (default: the scenario's)")
    rep.add_argument("--scenario", help="another scenario file with a [channel] table")
    rep.add_argument("--seeds", type=int, default=0, metavar="K",
                     help="also judge the claims on K further seeds (default 0)")
    rep.add_argument("--constrained", action="store_true",
                     help="the example with |u| <= 40, |du| <= 20: closed form vs clipped vs QP")
    rep.add_argument("--backend", help="QP backend for --constrained (default: the scenario's)")
    rep.set_defaults(run=_reproduce)

    bk = sub.add_parser("backends", help="list the QP backends, whether they are installed and usable")
    bk.set_defaults(run=_backends)

    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="what", required=True)
    solvers = bench_sub.add_parser("solvers", help="closed-loop QP benchmark of every backend, the loop, and peers")
    solvers.add_argument("--quick", action="store_true", help="small problems, warm only (a smoke test)")
    solvers.add_argument("--out", default="cpsmc-bench", help="output folder (default: %(default)s)")
    solvers.add_argument("--backends", help="comma-separated backends (default: every usable one)")
    solvers.add_argument("--no-peers", action="store_true", help="skip do-mpc and the rebuilt CasADi Opti")
    solvers.set_defaults(run=_bench)

    camp = sub.add_parser("campaign", help="run a Monte Carlo campaign spec, or `campaign report DIR`")
    camp.add_argument("spec", help="campaign spec (TOML, see docs/campaigns.md), or the word report")
    camp.add_argument("directory", nargs="?", help="with report: the campaign folder")
    camp.add_argument("--out", help="output folder")
    camp.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    camp.add_argument("--dask", metavar="ADDRESS", help="run on a Dask scheduler at ADDRESS instead")
    camp.add_argument("--resume", action="store_true", help="finish an interrupted campaign in --out")
    camp.set_defaults(run=_campaign)

    study = sub.add_parser("study", help="run a shipped study (paper-claims, delay-bounds, "
                                         "constrained-actuators, robustness)")
    study.add_argument("name")
    study.add_argument("--out", required=True)
    study.add_argument("--workers", type=int, default=1)
    study.add_argument("--dask", metavar="ADDRESS")
    study.add_argument("--resume", action="store_true")
    study.set_defaults(run=_study)

    fit = sub.add_parser("fit-channel", help="estimate a link's transition matrix from a delay trace")
    fit.add_argument("trace", help="equivalent delay per step, one integer per line")
    fit.add_argument("--tau-max", type=int, required=True)
    fit.add_argument("--rho-max", type=int, required=True)
    fit.add_argument("--pseudocount", type=float, default=0.0, help="Laplace smoothing (default 0: MLE)")
    fit.set_defaults(run=_fit_channel)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cpsmc`` console script."""
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    for name in ("steps", "seed", "seeds", "workers"):
        value = getattr(args, name, None)
        minimum = 1 if name in ("steps", "workers") else 0
        if value is not None and value < minimum:
            print(f"cpsmc: error: --{name} {value} must be >= {minimum}", file=sys.stderr)
            return 2
    try:
        return int(args.run(args))
    except CPSMCError as exc:
        print(f"cpsmc: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `cpsmc backends | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
