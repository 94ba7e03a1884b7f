"""``cpsmc campaign`` and ``cpsmc study``: Monte Carlo campaigns, resumable."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..errors import CPSMCError
from ..io.run_folder import check_out_dir
from ._common import campaign_options

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    from ..studies.specs import PROGRAM_STUDIES, STUDIES

    every = {**STUDIES, **PROGRAM_STUDIES}
    camp = sub.add_parser(
        "campaign",
        help="run a Monte Carlo campaign spec, or `campaign report DIR`",
        description="Run every closed loop of a campaign spec (sweep points x controllers x backends x "
        "runs) into --out, one checksummed Parquet chunk at a time, resumable with --resume; "
        "`cpsmc campaign report DIR` redraws the report of a finished folder (docs/campaigns.md).",
    )
    camp.add_argument("spec", help="campaign spec (TOML, see docs/campaigns.md), or the word report")
    camp.add_argument("directory", nargs="?", help="with report: the campaign folder")
    campaign_options(camp, out_required=False)
    camp.set_defaults(run=run)

    listing = "\n".join(f"  {name:23} {question}" for name, question in every.items())
    study = sub.add_parser(
        "study",
        help="run a shipped study (" + ", ".join(every) + ")",
        description=f"Run one of the shipped studies (docs/studies):\n{listing}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    study.add_argument("name", metavar="NAME", help="one of: " + ", ".join(every))
    campaign_options(study, out_required=True)
    study.add_argument(
        "--runs",
        type=int,
        help="markov-validity: ns-3 runs per network (default 20); "
        "tuned-baselines, input-latency: common runs (default 200)",
    )
    study.add_argument("--steps", type=int, help="markov-validity: steps of each run (default 500)")
    study.set_defaults(run=run_study)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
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


def run_study(args: argparse.Namespace) -> int:
    """Run ``cpsmc study NAME`` on the parsed ``args``; the exit status."""
    from ..studies.campaign.spec import load_spec
    from ..studies.specs import PROGRAM_STUDIES, study_path

    if args.name == "tuned-baselines":
        return _run_tuned_baselines(args)
    if args.name == "input-latency":
        return _run_input_latency(args)
    if args.name in PROGRAM_STUDIES:
        return _run_markov_validity(args)
    if args.runs is not None or args.steps is not None:
        raise CPSMCError(f"--runs and --steps belong to markov-validity; {args.name} sets them in its spec")
    return _run(load_spec(study_path(args.name)), args, f"cpsmc study {args.name}")


def _run_tuned_baselines(args: argparse.Namespace) -> int:
    from .._validation import positive_int
    from ..studies.tuned_baselines import run_tuned_baselines

    if args.dask or args.workers > 1 or args.resume or args.steps is not None:
        raise CPSMCError(
            "tuned-baselines runs in this process: it takes --out, --runs, --format, --dpi and --quiet only"
        )
    out = check_out_dir(Path(args.out), "--out")
    runs = positive_int(200 if args.runs is None else args.runs, "--runs", minimum=2)
    summary = run_tuned_baselines(
        out, runs=runs, fmt=args.format, say=lambda line: print(line, file=sys.stderr, flush=True)
    )
    print((out / "winners.md").read_text(), end="")
    print(f"results in {out} ({len(summary['conditions'])} conditions)")
    return 0


def _run_input_latency(args: argparse.Namespace) -> int:
    from .._validation import positive_int
    from ..studies.input_latency import RUNS, run_input_latency

    if args.dask or args.workers > 1 or args.resume or args.steps is not None:
        raise CPSMCError(
            "input-latency runs in this process: it takes --out, --runs, --format, --dpi and --quiet only"
        )
    out = check_out_dir(Path(args.out), "--out")
    runs = positive_int(RUNS if args.runs is None else args.runs, "--runs", minimum=2)
    summary = run_input_latency(
        out, runs=runs, fmt=args.format, say=lambda line: print(line, file=sys.stderr, flush=True)
    )
    print((out / "results.md").read_text(), end="")
    print(f"results in {out} ({len(summary['loops'])} latencies and gains)")
    return 0


def _run_markov_validity(args: argparse.Namespace) -> int:
    from .._validation import positive_int
    from ..realloop.ns3.build import find_ns3
    from ..studies.markov_validity import run_markov_validity

    if args.dask:
        raise CPSMCError("markov-validity runs on this machine: use --workers, not --dask")
    out = check_out_dir(Path(args.out), "--out")
    runs = positive_int(20 if args.runs is None else args.runs, "--runs", minimum=2)
    steps = positive_int(500 if args.steps is None else args.steps, "--steps", minimum=2)
    workers = positive_int(args.workers, "--workers")
    find_ns3()
    summary = run_markov_validity(
        out,
        runs=runs,
        steps=steps,
        workers=workers,
        resume=args.resume,
        fmt=args.format,
        say=lambda line: print(line, file=sys.stderr, flush=True),
    )
    print((out / "README.md").read_text(), end="")
    print(f"results in {out} ({len(summary['verdicts'])} networks)")
    return 0


def _run(spec: Any, args: argparse.Namespace, command: str) -> int:
    """Run a campaign for ``campaign`` and ``study``; an interrupt keeps what is done."""
    from ..studies.campaign.runner import CampaignInterrupted, run_campaign

    if args.workers > 1 and args.dask:
        raise CPSMCError("--workers and --dask exclude each other: give one")
    out = check_out_dir(Path(args.out), "--out")
    try:
        out = run_campaign(
            spec, out, workers=args.workers, dask=args.dask, resume=args.resume, fmt=args.format
        )
    except CampaignInterrupted as stop:
        print(
            f"cpsmc: interrupted: {stop.done} of {stop.total} chunks are done and kept in {stop.out}; "
            f"finish with: {command} --out {args.out} --resume",
            file=sys.stderr,
        )
        return 128 + stop.signal_number
    print((out / "summary.md").read_text(), end="")
    print(f"results in {out}")
    return 0
