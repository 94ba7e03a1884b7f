"""The ``cpsmc`` command: ``simulate``, ``reproduce``, ``backends``, ``bench``, ``campaign``,
``study``, ``fit-channel``.

Errors in the input (scenario, delay file, arguments) are reported as one line
``cpsmc: error: ...`` with exit status 2, before any simulation runs; warnings as
``cpsmc: warning: ...`` lines. A campaign stopped by Ctrl-C or SIGTERM keeps its
finished chunks, says how to resume, and exits with ``128 + signal``.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from .._validation import read_text
from ..errors import CPSMCError, CPSMCWarning, ProblemError, TraceError
from ..io.run_folder import check_out_dir

__all__ = ["main"]


_INTEGER = re.compile(r"[+-]?[0-9]+")


def _read_delays(path: str, option: str = "--delays") -> np.ndarray:
    """One integer per line, digits only (blank lines and ``#`` comments ignored);
    ``option`` names the argument in error messages."""
    lines = read_text(Path(path), f"{option}: delay file", TraceError).splitlines()
    values = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if not _INTEGER.fullmatch(text):  # int() would also take "1_0" as 10
            raise TraceError(f"{option}: {path}, line {number}: {text!r} is not an integer (digits only)")
        values.append(int(text))
    if not values:
        raise TraceError(f"{option}: {path} holds no delay")
    return np.array(values, dtype=np.int64)


def _solver_warning(solver: dict[str, Any] | None) -> str | None:
    """A warning line when some solves of a run did not succeed, else None."""
    if not solver:
        return None
    statuses = solver.get("statuses", {})
    failed = {status: count for status, count in statuses.items() if status != "solved" and count}
    if not failed:
        return None
    counts = ", ".join(f"{count} {status}" for status, count in failed.items())
    return (f"{sum(failed.values())} of {solver.get('sequences', 0)} solves did not succeed ({counts}); "
            f"the fallback was taken {solver.get('fallbacks', 0)} times (see summary.json, solver)")


def _simulate(args: argparse.Namespace) -> int:
    from ..io.output import SOLVER_PACKAGES, versions, write_json, write_trajectory
    from ..io.scenario import load_scenario, resolve_seed
    from ..network.channel import DelayTrace

    out = check_out_dir(Path(args.out), "--out")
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
    scenario.check_solver()  # a missing package or a rejected option is reported here
    controller = scenario.controller()

    result = scenario.simulate(controller, trace=trace, rng=seed)
    # a summary.json present means a complete run: drop the old one before any new file
    (out / "summary.json").unlink(missing_ok=True)
    written = write_trajectory(result, out)
    if args.plot:
        from ..io.plotting import plot_run

        written.append(plot_run(result, out / f"trajectory.{args.format}",
                                title=f"{result.controller} on {Path(args.scenario).name}, seed {seed}"))
    summary = {
        "controller": result.controller,
        "seed": seed,
        "delays": "file " + args.delays if args.delays else "sampled from [channel]",
        "metrics": result.metrics.as_dict(),
        "events": result.events,
        "solver": result.solver,
        "violations": result.violations,
        "scenario": scenario.to_dict(),
        "versions": versions(SOLVER_PACKAGES if scenario.constraints is not None else ()),
    }
    # last: a summary.json that exists means the run's files are complete
    written.append(write_json(out / "summary.json", summary))
    for path in written:
        print(f"wrote {path}", file=sys.stderr)
    warning = _solver_warning(result.solver)
    if warning is not None:
        print(f"cpsmc: warning: {warning}", file=sys.stderr)
    metrics = result.metrics
    print(f"{result.controller}: settling {metrics.settling_time:.3g} s, reach {metrics.reach_time:.3g} s, "
          f"IAE {metrics.iae_x:.4g}, TV(u) {metrics.tv_u:.4g}, delay invariance {metrics.delay_invariance:.3g}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from ..io.scenario import load_scenario, paper_scenario_path
    from ..studies.reproduce import reproduce, reproduce_constrained

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario or paper_scenario_path(constrained=args.constrained))
    if args.constrained:
        if args.backend is not None:
            scenario = scenario.with_backend(args.backend)
        scenario.check_solver()
        summary = reproduce_constrained(out, seed=args.seed, scenario=scenario, steps=args.steps,
                                        report=lambda line: print(line, file=sys.stderr), fmt=args.format)
        print(f"first PSMC input: {summary['first_input_PSMC']}")
        print((out / "constrained_metrics.md").read_text(), end="")
        print(f"results in {out}")
        return 0
    if args.backend is not None:
        raise CPSMCError("--backend goes with --constrained")
    summary = reproduce(out, seed=args.seed, scenario=scenario, steps=args.steps,
                        report=lambda line: print(line, file=sys.stderr), extra_seeds=args.seeds, fmt=args.format)
    for verdict in summary["verdicts"]:
        mark = "holds        " if verdict["holds"] else "does not hold"
        print(f"[{mark}] {verdict['claim']}: {verdict['measured']}")
    for row in summary["verdicts_over_seeds"] or []:
        print(f"[{row['holds']:4d}/{row['seeds']}] {row['claim']}")
    print(f"results in {out}")
    return 0


def _fit_channel(args: argparse.Namespace) -> int:
    from ..network.channel import fit_delay_chain

    trace = _read_delays(args.trace, option="trace")
    estimate = fit_delay_chain(trace, args.tau_max, args.rho_max, pseudocount=args.pseudocount,
                               name=f"trace {args.trace}")
    rows = ",\n     ".join("[" + ", ".join(f"{p:.6g}" for p in row) + "]" for row in estimate.P)
    print(f"# estimated from {trace.size} samples of {args.trace}")
    if estimate.unvisited:
        print(f"# states never visited (rows set uniform over allowed moves): {list(estimate.unvisited)}")
    print(f"tau_max = {args.tau_max}\nrho_max = {args.rho_max}\nP = [{rows}]")
    return 0


def _backends(args: argparse.Namespace) -> int:
    from ..qp.backends import tolerance
    from ..qp.probe import installed_backends

    rows = installed_backends()
    width = max(len(row.name) for row in rows)
    print(f"{'backend':{width}}  usable  exact to  detail")
    for row in rows:
        exact = "-" if row.name.endswith(":*") or row.name.startswith("closed-form") \
            else f"{tolerance(row.name).exact:.0e}"
        print(f"{row.name:{width}}  {'yes' if row.usable else 'no ':3}     {exact:8}  {row.detail}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from ..studies.bench import run_solver_benchmark

    backends = [name.strip() for name in args.backends.split(",")] if args.backends else None
    out = check_out_dir(Path(args.out), "--out")
    run_solver_benchmark(out, quick=args.quick, backends=backends, peers=not args.no_peers,
                         report=lambda line: print(line, file=sys.stderr), fmt=args.format, only=args.families)
    print((out / "results.md").read_text(), end="")
    print(f"results in {out}")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    from ..studies.campaign.report import write_report
    from ..studies.campaign.spec import load_spec

    if args.spec == "report":
        if args.directory is None:
            raise CPSMCError("cpsmc campaign report DIR: give the campaign folder")
        for path in write_report(Path(args.directory), args.format):
            print(f"wrote {path}", file=sys.stderr)
        print((Path(args.directory) / "summary.md").read_text(), end="")
        return 0
    if args.directory is not None:
        raise CPSMCError(f"cpsmc campaign SPEC.toml --out DIR: unexpected argument {args.directory!r}")
    if args.out is None:
        raise CPSMCError("cpsmc campaign SPEC.toml --out DIR: --out is required")
    return _run(load_spec(args.spec), args, f"cpsmc campaign {args.spec}")


def _study(args: argparse.Namespace) -> int:
    from ..studies.campaign.spec import load_spec
    from ..studies.specs import study_path

    return _run(load_spec(study_path(args.name)), args, f"cpsmc study {args.name}")


def _run(spec: Any, args: argparse.Namespace, command: str) -> int:
    """Run a campaign for ``campaign`` and ``study``; an interrupt keeps what is done."""
    from ..studies.campaign.spec import CampaignInterrupted, run_campaign

    if args.workers > 1 and args.dask:
        raise CPSMCError("--workers and --dask exclude each other: give one")
    out = check_out_dir(Path(args.out), "--out")
    try:
        out = run_campaign(spec, out, workers=args.workers, dask=args.dask, resume=args.resume, fmt=args.format)
    except CampaignInterrupted as stop:
        print(f"cpsmc: interrupted: {stop.done} of {stop.total} chunks are done and kept in {stop.out}; "
              f"finish with: {command} --out {args.out} --resume", file=sys.stderr)
        return 128 + stop.signal_number
    print((out / "summary.md").read_text(), end="")
    print(f"results in {out}")
    return 0


def _analyze(args: argparse.Namespace) -> int:
    from ..analysis.report import write_analysis
    from ..io.scenario import load_scenario

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario)
    done = write_analysis(scenario, out, kind=args.controller, steps=args.steps, runs=args.runs, fmt=args.format)
    summary = done["summary"]
    print(f"{summary['controller']}: spectral radius {summary['spectral_radius']:.6g} "
          f"({'mean-square stable' if summary['mean_square_stable'] else 'NOT mean-square stable'}), "
          f"{summary['reachable_spectral_radius']:.6g} on the states reached from the start "
          f"({'stable' if summary['reachable_mean_square_stable'] else 'NOT stable'}), "
          f"{summary['modes']} modes, E|x|^2 falls by {summary['decay_per_step']:.3g} per step from x0")
    print(f"wrote {out / 'analysis.json'} and {done['figure']}", file=sys.stderr)
    return 0


def _grid(text: str, name: str) -> list[float]:
    """``start:stop:count`` (``count`` evenly spaced values) or a comma-separated list."""
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            return [float(v) for v in np.linspace(float(start), float(stop), int(count))]
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise CPSMCError(f"{name} = {text!r}: give start:stop:count (e.g. 0:0.3:16) or a list (0,0.1,0.2)") from None


def _stability_map(args: argparse.Namespace) -> int:
    from ..analysis.study import write_stability_study
    from ..io.scenario import load_scenario

    mismatches, dropouts = _grid(args.mismatch, "--mismatch"), _grid(args.dropout, "--dropout")
    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario)
    done = write_stability_study(scenario, out, mismatches, dropouts, runs=args.runs, fmt=args.format)
    for row in done["horizons"]:
        print(f"N = {row['N']:2d}, M = {row['M']:2d}: invariance residual {row['invariance_residual']:.2e}, "
              f"spectral radius {row['spectral_radius']:.4f}, reachable {row['reachable_spectral_radius']:.4f}")
    print(f"wrote {out} ({', '.join(str(f.name) for f in done['figures'])})", file=sys.stderr)
    return 0


def _loop(args: argparse.Namespace) -> int:
    from ..io.scenario import load_scenario, tomllib
    from ..net import LoopInterrupted, run_loop

    if args.delays is not None and args.steps is not None:
        raise CPSMCError("--delays fixes the run's length: it goes without --steps")
    if sum(v is not None for v in (args.delays, args.link_delays, args.parametric)) > 1:
        raise CPSMCError("give one of --delays, --link-delays and --parametric")
    delays = _read_delays(args.delays) if args.delays is not None else None
    link_delays = None
    if args.link_delays is not None:
        link_delays = (_read_delays(args.link_delays[0], "--link-delays (C-A)"),
                       _read_delays(args.link_delays[1], "--link-delays (S-C)"))
    parametric = None
    if args.parametric is not None:
        text = read_text(Path(args.parametric), "--parametric: link model", ProblemError)
        try:
            parametric = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise CPSMCError(f"--parametric {args.parametric}: invalid TOML: {exc}") from None
    key = None
    if args.key is not None:
        try:
            key = Path(args.key).read_bytes()
        except OSError as exc:
            raise CPSMCError(f"--key {args.key}: cannot read the key file: {exc.strerror}") from None
    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario, need_channel=delays is not None or link_delays is not None
                             or parametric is not None)
    try:
        def started(ports: dict[str, int], t0: int) -> None:
            listing = ", ".join(f"{name} {port}" for name, port in ports.items())
            print(f"cpsmc: loop started on 127.0.0.1 ({listing})", file=sys.stderr, flush=True)

        summary = run_loop(scenario, out, delays=delays, link_delays=link_delays, parametric=parametric,
                           steps=args.steps, seed=args.seed, period=args.period, backend=args.backend, key=key,
                           port_base=args.port_base, on_start=started)
    except LoopInterrupted as stop:
        print(f"cpsmc: interrupted: what the nodes did is in {stop.out} (summary.json: \"complete\": false)",
              file=sys.stderr)
        return 128 + stop.signal_number
    timing = summary["timing"]
    jitter = ", ".join(f"{name} {t['jitter']['p99_us']:.0f}" for name, t in timing.items())
    print(f"{summary['controller']} over UDP ({summary['mode']}), {summary['steps']} steps at "
          f"{summary['period'] * 1e3:g} ms: {summary['deadline_misses']} deadline misses, jitter p99 (us): {jitter}; "
          f"settling {summary['metrics']['settling_time']:.3g} s")
    print(f"wrote {out}/trajectory.npz, delays.txt, packets.parquet, summary.json", file=sys.stderr)
    return 0 if summary["complete"] else 1


def _codegen(args: argparse.Namespace) -> int:
    from ..codegen.c_loop import generate
    from ..io.scenario import load_scenario

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario, need_channel=False)
    if args.qp:
        if scenario.constraints is None:
            raise CPSMCError(f"--qp: {args.scenario} has no [constraints] table: the embedded QP needs limits")
        from ..codegen.embedded import write_embedded

        for path in write_embedded(scenario.controller(), out, prefix=args.prefix):
            print(f"wrote {path}", file=sys.stderr)
        return 0
    if scenario.constraints is not None:
        raise CPSMCError(f"{args.scenario}: [constraints]: the generated closed form has no limits; pass --qp for "
                         "the embedded constrained step, or remove the table")
    code = generate(scenario.controller(), scenario.true_plant, prefix=args.prefix)
    if scenario.disturbance is not None:
        print(f"cpsmc: warning: {args.scenario}: [disturbance] is not part of the generated code: "
              f"{code.prefix}_simulate runs without it ({code.prefix}_batch takes one as an array)", file=sys.stderr)
    for path in code.write(out):
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _example(args: argparse.Namespace) -> int:
    from ..studies.examples import EXAMPLES

    if args.name not in EXAMPLES:
        raise CPSMCError(f"example {args.name!r} is not one of {', '.join(EXAMPLES)}")
    out = check_out_dir(Path(args.out), "--out")
    runner, _ = EXAMPLES[args.name]
    runner(out, seed=args.seed, steps=args.steps, backend=args.backend, fmt=args.format,
           report=lambda line: print(line, file=sys.stderr))
    for path in sorted(out.glob("*_metrics.md")):
        print(path.read_text(), end="")
    print(f"results in {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the docs and tests)."""
    from ..io.plotting import FORMATS
    from ..studies.specs import STUDIES

    parser = argparse.ArgumentParser(
        prog="cpsmc", description="Predictive sliding-mode control of networked systems "
        "with delay and packet dropout (Zhang et al., IEEE Access 2019).")
    parser.add_argument("--version", action="version", version=f"cpsmc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def format_option(p: argparse.ArgumentParser) -> None:
        p.add_argument("--format", choices=FORMATS, default="png",
                       help="figure format (default: %(default)s; pdf and svg are vector figures)")

    sim = sub.add_parser("simulate", help="simulate one scenario file",
                         description="Simulate one scenario: writes trajectory.npz, trajectory.csv and, last, "
                         "summary.json (its presence means the run is complete).")
    sim.add_argument("scenario", help="TOML scenario file (see docs/scenario.md)")
    sim.add_argument("--controller", choices=["psmc", "hold"], help="compensation (overrides [controller] kind)")
    sim.add_argument("--law", choices=["chattering-free", "classic"], help="reaching law (overrides [reaching] law)")
    sim.add_argument("--delays", metavar="FILE", help="lumped delay per step, one integer per line; replaces [channel]")
    sim.add_argument("--seed", type=int, help="seed of the delay and disturbance draws")
    sim.add_argument("--steps", type=int, help="number of steps (overrides [simulation] steps)")
    sim.add_argument("--backend", help="QP backend (overrides [solver] backend; see cpsmc backends)")
    sim.add_argument("--plot", action="store_true", help="also draw states, inputs, sliding variables and delays")
    format_option(sim)
    sim.add_argument("--out", required=True, help="output folder (created if missing)")
    sim.set_defaults(run=_simulate)

    loop = sub.add_parser("loop", help="run the loop for real: processes over UDP on loopback, with channel relays",
                          description="Plant+sensor, controller and actuator as separate processes exchanging UDP "
                          "datagrams on 127.0.0.1 through one relay per link, in real time. Writes trajectory.npz "
                          "(as cpsmc simulate), delays.txt (replay with cpsmc simulate --delays), packets.parquet and "
                          "summary.json (docs/real-loop.md).")
    loop.add_argument("scenario", help="TOML scenario file")
    loop.add_argument("--delays", metavar="FILE", help="lumped delay per step, realized exactly on the links")
    loop.add_argument("--link-delays", nargs=2, metavar=("CA", "SC"), help="per-link equivalent-delay traces")
    loop.add_argument("--parametric", metavar="FILE", help="TOML with [ca] and [sc]: delay, jitter (s), p_gb, p_bg, "
                      "loss_good, loss_bad (Gilbert-Elliott)")
    loop.add_argument("--steps", type=int, help="number of steps (default: the scenario's)")
    loop.add_argument("--seed", type=int, help="seed of the links' Markov chains and the disturbance (default: the "
                      "scenario's)")
    loop.add_argument("--period", type=float, help="wall-clock seconds per step (default: the scenario's T)")
    loop.add_argument("--backend", help="QP backend of a constrained scenario")
    loop.add_argument("--key", metavar="FILE", help="sign every datagram with HMAC-SHA256 under this key")
    loop.add_argument("--port-base", type=int, help="bind the nodes to PORT..PORT+4 (default: free ports)")
    loop.add_argument("--out", required=True, help="output folder")
    loop.set_defaults(run=_loop)

    rep = sub.add_parser("reproduce", help="reproduce the paper's Sec. IV study (Figs. 3-10)")
    rep.add_argument("--out", default="cpsmc-reproduce", help="output folder (default: %(default)s)")
    rep.add_argument("--seed", type=int, help="seed of the delay realization (default: the scenario's)")
    rep.add_argument("--steps", type=int, help="number of steps (default: the scenario's)")
    rep.add_argument("--scenario", help="another scenario file with a [channel] table (any n and m)")
    rep.add_argument("--seeds", type=int, default=0, metavar="K",
                     help="also judge the claims on K further seeds (default 0)")
    rep.add_argument("--constrained", action="store_true",
                     help="the example with |u| <= 40, |du| <= 20: closed form vs clipped vs QP")
    rep.add_argument("--backend", help="QP backend for --constrained (default: the scenario's)")
    format_option(rep)
    rep.set_defaults(run=_reproduce)

    bk = sub.add_parser("backends", help="list the QP backends, whether they are installed and usable",
                        description="List every QP backend cpsmc knows. Each is probed on its own: it solves "
                        "a small constrained PSMC problem, whose exact answer cpsmc computes by enumerating "
                        "active sets, and is usable if its answer is within the tolerance in the 'exact to' "
                        "column. Missing ones say which pip extra installs them.")
    bk.set_defaults(run=_backends)

    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="what", required=True)
    solvers = bench_sub.add_parser("solvers", help="closed-loop QP benchmark of every backend, the loop, and peers")
    solvers.add_argument("--quick", action="store_true", help="small problems, warm only (a smoke test)")
    solvers.add_argument("--out", default="cpsmc-bench", help="output folder (default: %(default)s)")
    solvers.add_argument("--backends", help="comma-separated backends (default: every usable one)")
    solvers.add_argument("--no-peers", action="store_true", help="skip do-mpc and the rebuilt CasADi Opti")
    solvers.add_argument("--families", metavar="TEXT", help="only the families whose name contains TEXT")
    format_option(solvers)
    solvers.set_defaults(run=_bench)

    def campaign_options(p: argparse.ArgumentParser, out_required: bool) -> None:
        p.add_argument("--out", required=out_required, help="output folder (the dataset)")
        p.add_argument("--workers", type=int, default=1, help="processes on this machine (default 1)")
        p.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS instead "
                       "(e.g. tcp://127.0.0.1:8786)")
        p.add_argument("--resume", action="store_true", help="finish an interrupted run in --out (the spec "
                       "must be the one it was made with)")
        format_option(p)

    camp = sub.add_parser("campaign", help="run a Monte Carlo campaign spec, or `campaign report DIR`")
    camp.add_argument("spec", help="campaign spec (TOML, see docs/campaigns.md), or the word report")
    camp.add_argument("directory", nargs="?", help="with report: the campaign folder")
    campaign_options(camp, out_required=False)
    camp.set_defaults(run=_campaign)

    listing = "\n".join(f"  {name:23} {question}" for name, question in STUDIES.items())
    study = sub.add_parser("study", help="run a shipped study (" + ", ".join(STUDIES) + ")",
                           description=f"Run one of the shipped studies (docs/studies):\n{listing}",
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    study.add_argument("name", metavar="NAME", help="one of: " + ", ".join(STUDIES))
    campaign_options(study, out_required=True)
    study.set_defaults(run=_study)

    analysis = sub.add_parser("analyze", help="exact mean-square analysis of a scenario's linearized loop",
                              description="The loop linearized at the origin as a Markov jump linear system over "
                              "the two links: exact E|x(k)|^2, the spectral radius of the second-moment operator "
                              "(mean-square stable if < 1), the stationary second moment under the scenario's "
                              "disturbance, and a figure against Monte Carlo of the real loop (docs/analysis.md).")
    analysis.add_argument("scenario", help="TOML scenario file with a [channel] table")
    analysis.add_argument("--controller", choices=["psmc", "hold"], help="compensation (default: the scenario's)")
    analysis.add_argument("--steps", type=int, help="steps of the transient (default: the scenario's)")
    analysis.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs for the figure (default 1000)")
    analysis.add_argument("--out", required=True, help="output folder")
    format_option(analysis)
    analysis.set_defaults(run=_analyze)

    codegen = sub.add_parser("codegen", help="generate C99 of the scenario's PSMC loop",
                             description="Writes PREFIX.h, PREFIX.c and a README into DIR: the sequence of law (23), "
                             "the closed loop on a delay trace, the actuator's logic ZOH and compensator, and a batch "
                             "entry point; C99, no heap, standard headers only (docs/codegen.md).")
    codegen.add_argument("scenario", help="TOML scenario file")
    codegen.add_argument("--out", required=True, help="output folder")
    codegen.add_argument("--prefix", default="psmc", help="prefix of every C name (default psmc)")
    codegen.add_argument("--qp", action="store_true", help="the constrained step instead: OSQP's generated solver "
                         "of the scenario's QP with cpsmc's glue (needs [constraints])")
    codegen.set_defaults(run=_codegen)

    stability = sub.add_parser("stability-map", help="mean-square stability boundary over mismatch and dropout",
                               description="The spectral radius of the linearized loop (H = 0) of PSMC and #1 over "
                               "model mismatch (A (1 + m), B (1 - m)) and dropout probability on both links "
                               "(tau_max = rho_max = 2), Monte Carlo points of the real loop, the delay invariance as "
                               "N - M grows, and the reaching phase at 10%% mismatch (docs/studies/mean-square.md).")
    stability.add_argument("scenario", help="TOML scenario file: plant, surface, law, x0 and [channel]")
    stability.add_argument("--mismatch", default="0:0.3:16", help="grid of m: start:stop:count or a list "
                           "(default 0:0.3:16)")
    stability.add_argument("--dropout", default="0:0.6:13", help="grid of dropout probabilities (default 0:0.6:13)")
    stability.add_argument("--runs", type=int, default=300, help="Monte Carlo runs per point (default 300)")
    stability.add_argument("--out", required=True, help="output folder")
    format_option(stability)
    stability.set_defaults(run=_stability_map)

    from ..studies.examples import EXAMPLES

    examples = "\n".join(f"  {name:17} {line}" for name, (_, line) in EXAMPLES.items())
    example = sub.add_parser("example", help="run a worked example beyond the paper (" + ", ".join(EXAMPLES) + ")",
                             description=f"Worked examples (docs/nonlinear.md):\n{examples}",
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    example.add_argument("name", metavar="NAME", help="one of: " + ", ".join(EXAMPLES))
    example.add_argument("--out", required=True, help="output folder")
    example.add_argument("--seed", type=int, default=2019, help="seed of the delay realization (default 2019)")
    example.add_argument("--steps", type=int, default=240, help="number of steps (default 240)")
    example.add_argument("--backend", default="daqp", help="QP backend (default daqp)")
    format_option(example)
    example.set_defaults(run=_example)

    fit = sub.add_parser("fit-channel", help="estimate a link's transition matrix from a delay trace",
                         description="Maximum-likelihood estimate of one link's transition matrix (paper (5)) "
                         "from its observed equivalent delays; prints a [channel.ca]-style table.")
    fit.add_argument("trace", help="equivalent delay per step, one integer per line")
    fit.add_argument("--tau-max", type=int, required=True, metavar="K",
                     help="largest delay of a packet that arrives (the link's tau_max)")
    fit.add_argument("--rho-max", type=int, required=True, metavar="K",
                     help="most consecutive dropouts (the link's rho_max); states above tau_max are dropouts")
    fit.add_argument("--pseudocount", type=float, default=0.0, help="Laplace smoothing (default 0: MLE)")
    fit.set_defaults(run=_fit_channel)
    return parser


def _show_warning(message: Any, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    """cpsmc's warnings as one ``cpsmc: warning:`` line (others as Python prints them)."""
    if issubclass(category, CPSMCWarning):
        print(f"cpsmc: warning: {message}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cpsmc`` console script."""
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    for name in ("steps", "seed", "seeds", "workers", "runs"):
        value = getattr(args, name, None)
        minimum = 1 if name in ("steps", "workers") else 2 if name == "runs" else 0
        if value is not None and value < minimum:
            print(f"cpsmc: error: --{name} {value} must be >= {minimum}", file=sys.stderr)
            return 2
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.run(args))
    except CPSMCError as exc:
        print(f"cpsmc: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `cpsmc backends | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
