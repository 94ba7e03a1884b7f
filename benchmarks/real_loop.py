"""The real loop on this machine: timing at T = 10 ms and 1 ms, and its validation
against the simulator (the chains fitted from its own packets, closed-loop metrics of
simulation and real loop over many seeds).

It also floods the loop at T = 10 ms, with Python nodes, the C controller and actuator
and every node in C: from an address that is no node's peer (which the connected
sockets drop in the kernel), with forgeries, replays of another run and misroutes sent
from each peer's own socket, and with a recording of another run sent to the controller
at once; the baseline is the same run without a flood, measured in the same session.

And it runs the same loop with Python nodes, with the C controller and actuator
(``--nodes c``) and with every node in C (``--nodes all-c``) at 10 ms, 1 ms and 250 us,
in the same session: deadline misses and the
jitter of each node, and how far the two runs' states are from each other.

Run from the repository root (about 6 minutes; ``--part floods`` about 3 minutes and
``--part nodes`` about 30 s, which update that part of results.json and rewrite
results.md):

    python benchmarks/real_loop.py [--seeds 10] [--out docs/real-loop] [--part all|floods|nodes]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from cpsmc import Network, load_scenario, paper_scenario_path
from cpsmc.network.channel import DelayTrace
from cpsmc.realloop import Faults, LoopSettings, run_loop
from cpsmc.realloop.links import fit_from_packets, measured_link_trace


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default="docs/real-loop")
    parser.add_argument("--part", choices=("all", "floods", "nodes"), default="all")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(paper_scenario_path())
    previous = out / "results.json"
    if args.part in ("floods", "nodes") and previous.exists():
        report = json.loads(previous.read_text(encoding="utf-8"))
        report[args.part] = floods(scenario) if args.part == "floods" else nodes(scenario)
        write(out, report)
        return
    report = {"timing": {}, "validation": [], "fit": {}}
    report.update(measure(scenario, args.seeds), floods=floods(scenario), nodes=nodes(scenario))
    write(out, report)


#: (label, faults): the flood rates are datagrams per second over the whole loop.
FLOODS = (
    ("none (baseline)", Faults()),
    ("foreign address, 20 k/s", Faults(flood_rate=20_000)),
    ("foreign address, 200 k/s", Faults(flood_rate=200_000)),
    ("peer's address, 2 k/s", Faults(forge_rate=2_000)),
    ("peer's address, 20 k/s", Faults(forge_rate=20_000)),
    ("peer's address, 40 k/s", Faults(forge_rate=40_000)),
    ("peer's address, 100 k/s", Faults(forge_rate=100_000)),
    ("recording of 2000 at t0, to the controller", Faults(burst=2000, burst_node="controller")),
)

#: The node programs each flood is run with: Python nodes, the C controller and actuator,
#: every node in C.
FLOOD_NODES = ("python", "c", "all-c")


def floods(scenario) -> list[dict]:
    """300 steps at 10 ms under each flood of :data:`FLOODS` with each of
    :data:`FLOOD_NODES`, signed, seed 1."""
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for program in FLOOD_NODES:
            for label, faults in FLOODS:
                summary = run_loop(
                    scenario,
                    Path(scratch) / "run",
                    steps=300,
                    seed=1,
                    settings=LoopSettings(period=0.01, key=bytes(range(32)), faults=faults, nodes=program),
                )
                sent = summary["faults"]
                row = {
                    "nodes": program,
                    "flood": label,
                    "sent": sent["flood_sent"] + sent["forge_sent"] + sent.get("burst_sent", 0),
                    "counted": int(sum(sum(r.values()) for r in summary["rejected"].values())),
                    "deadline_misses": summary["deadline_misses"],
                    "per_node": summary["deadline_misses_per_node"],
                    "inputs_missing": summary["inputs_missing"],
                    "replayable": summary["replayable"],
                    "compute_p50_us": {name: t["compute"]["p50_us"] for name, t in summary["timing"].items()},
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


#: (period in s, steps) of the node comparison.
NODE_PERIODS = ((0.01, 300), (0.001, 10_000), (0.00025, 4000))


def nodes(scenario) -> list[dict]:
    """The same chain-driven run (seed 1) with Python and with C controller and actuator."""
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for period, steps in NODE_PERIODS:
            runs = {}
            for program, realtime in (("python", False), ("c", False), ("all-c", False), ("all-c", True)):
                folder = Path(scratch) / f"{program}{realtime}{period}"
                summary = run_loop(
                    scenario,
                    folder,
                    steps=steps,
                    seed=1,
                    settings=LoopSettings(period=period, nodes=program, realtime=realtime),
                )
                x = np.load(folder / "trajectory.npz")["x"]
                if program == "python":
                    runs = x
                row = {
                    "period_us": period * 1e6,
                    "steps": steps,
                    "nodes": program,
                    "realtime": realtime,
                    "realtime_granted": all(summary["realtime"].values()) if realtime else False,
                    "deadline_misses": summary["deadline_misses"],
                    "per_node": summary["deadline_misses_per_node"],
                    "jitter": {name: t["jitter"] for name, t in summary["timing"].items()},
                    "compute": {name: t["compute"] for name, t in summary["timing"].items()},
                    "replayable": summary["replayable"],
                }
                if program != "python":
                    both = np.isfinite(runs) & np.isfinite(x)
                    row["max_x_gap_to_python_nodes"] = float(np.max(np.abs(runs - x)[both]))
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


def measure(scenario, seeds: int) -> dict:
    timestamped = scenario.with_overrides(
        network=Network(scenario.network.ca, scenario.network.sc, "timestamp")
    )
    report: dict = {"timing": {}, "validation": [], "fit": {}}
    with tempfile.TemporaryDirectory() as scratch:
        for period, steps in ((0.01, 300), (0.001, 1000)):
            summary = run_loop(
                scenario,
                Path(scratch) / f"t{period}",
                steps=steps,
                seed=1,
                settings=LoopSettings(period=period),
            )
            report["timing"][f"{period * 1e3:g} ms"] = {
                "steps": steps,
                "deadline_misses": summary["deadline_misses"],
                "per_node": summary["deadline_misses_per_node"],
                "timing": summary["timing"],
                "replayable": summary["replayable"],
            }
            print(period, summary["deadline_misses"], flush=True)
        for seed in range(1, seeds + 1):
            folder = Path(scratch) / f"seed{seed}"
            summary = run_loop(scenario, folder, steps=300, seed=seed, settings=LoopSettings(period=0.01))
            data = np.load(folder / "trajectory.npz")
            simulated = timestamped.simulate(rng=seed, delay_free_reference=False)
            replay = (
                scenario.simulate(
                    trace=DelayTrace.from_lumped(np.loadtxt(folder / "delays.txt", dtype=int)),
                    delay_free_reference=False,
                )
                if summary["replayable"]
                else None
            )
            row = {
                "seed": seed,
                "deadline_misses": summary["deadline_misses"],
                "real": {k: summary["metrics"][k] for k in ("settling_time", "iae_x", "tv_u")},
                "simulated": {k: simulated.metrics.to_dict()[k] for k in ("settling_time", "iae_x", "tv_u")},
                "max_x_gap_to_simulation": float(np.nanmax(np.abs(data["x"] - simulated.x))),
                "max_x_gap_to_replay": None
                if replay is None
                else float(np.nanmax(np.abs(data["x"] - replay.x))),
            }
            report["validation"].append(row)
            print(json.dumps(row), flush=True)
        steps = 6000
        folder = Path(scratch) / "fit"
        run_loop(scenario, folder, steps=steps, seed=11, settings=LoopSettings(period=0.004))
        rows = pq.read_table(folder / "packets.parquet").to_pylist()
        for name, chain in (("ca", scenario.network.ca), ("sc", scenario.network.sc)):
            estimate, forbidden = fit_from_packets(
                measured_link_trace(rows, name, steps), chain.tau_max, chain.rho_max
            )
            fitted = estimate.chain
            report["fit"][name] = {
                "configured": chain.P.tolist(),
                "fitted": fitted.P.tolist(),
                "stationary_configured": chain.stationary_distribution().tolist(),
                "stationary_fitted": fitted.stationary_distribution().tolist(),
                "tv": float(
                    0.5 * np.abs(fitted.stationary_distribution() - chain.stationary_distribution()).sum()
                ),
                "forbidden_transitions": forbidden,
            }
            print(name, report["fit"][name]["tv"], flush=True)
    return report


#: Who runs in C, as the tables say it.
IN_C = {"python": "none", "c": "controller, actuator", "all-c": "all"}


def _misses(total: int, per: dict) -> str:
    return (
        f"{total} ({per.get('plant')}, {per.get('sc')}, {per.get('controller')}, {per.get('ca')}, "
        f"{per.get('actuator')})"
    )


def timing_table(report: dict) -> str:
    """The timing of the Python loop at each period (results.md, docs/real-loop.md)."""
    lines = [
        "| period | steps | deadline misses (plant, S-C, controller, C-A, actuator) | jitter p50 / p99 / max "
        "(us): plant, controller, actuator |",
        "|---|---|---|---|",
    ]
    for name, t in report["timing"].items():
        jitter = "; ".join(
            f"{node} {v['jitter']['p50_us']:.0f} / {v['jitter']['p99_us']:.0f} / {v['jitter']['max_us']:.0f}"
            for node, v in t["timing"].items()
        )
        lines.append(f"| {name} | {t['steps']} | {_misses(t['deadline_misses'], t['per_node'])} | {jitter} |")
    return "\n".join(lines) + "\n"


def validation_table(report: dict) -> str:
    """Real loop against simulation, per seed."""
    lines = [
        "| seed | deadline misses | settling (s) real / sim | IAE real / sim | TV(u) real / sim | "
        "max abs x gap to sim (timestamp) | to replay |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in report["validation"]:
        r, s = row["real"], row["simulated"]
        gap = "n/a" if row["max_x_gap_to_replay"] is None else f"{row['max_x_gap_to_replay']:.1e}"
        lines.append(
            f"| {row['seed']} | {row['deadline_misses']} | {r['settling_time']:.3f} / {s['settling_time']:.3f}"
            f" | {r['iae_x']:.4f} / {s['iae_x']:.4f} | {r['tv_u']:.1f} / {s['tv_u']:.1f} | "
            f"{row['max_x_gap_to_simulation']:.1e} | {gap} |"
        )
    return "\n".join(lines) + "\n"


def fit_table(report: dict) -> str:
    """The chains fitted from the run's packets against the configured ones."""
    lines = [
        "| link | stationary distribution, configured | fitted from packets.parquet (6000 steps) | TV |",
        "|---|---|---|---|",
    ]
    for name, f in report["fit"].items():
        lines.append(
            f"| {name} | {', '.join(f'{v:.4f}' for v in f['stationary_configured'])} | "
            f"{', '.join(f'{v:.4f}' for v in f['stationary_fitted'])} | {f['tv']:.4f} |"
        )
    return "\n".join(lines) + "\n"


def floods_table(report: dict) -> str:
    """The floods at 10 ms per node program."""
    lines = [
        "| nodes in C | flood at 10 ms, 300 steps, signed | datagrams sent | counted by the nodes | deadline misses "
        "(plant, S-C, controller, C-A, actuator) | inputs missing | replayable |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in report.get("floods", []):
        lines.append(
            f"| {IN_C[row.get('nodes', 'python')]} | {row['flood']} | {row['sent']} | {row['counted']} | "
            f"{_misses(row['deadline_misses'], row['per_node'])} | {row['inputs_missing']} | {row['replayable']} |"
        )
    return "\n".join(lines) + "\n"


def nodes_table(report: dict) -> str:
    """The same run with each set of nodes in C (results.md, and the block
    ``<!-- bench: real-loop-nodes -->`` of docs/real-loop.md; a test renders the committed
    JSON and compares)."""
    lines = [
        "| period | steps | nodes in C | deadline misses (plant, S-C, controller, C-A, actuator) "
        "| jitter p50 / p99 / max (us): controller; actuator | compute p50 (us): controller; actuator "
        "| replayable | max abs x gap, C to Python nodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in report.get("nodes", []):
        j, c = row["jitter"], row["compute"]
        gap = row.get("max_x_gap_to_python_nodes")
        which = IN_C[row["nodes"]]
        if row.get("realtime"):
            which += ", SCHED_FIFO" + ("" if row.get("realtime_granted") else " (not granted)")
        lines.append(
            f"| {row['period_us']:g} us | {row['steps']} | {which} | {_misses(row['deadline_misses'], row['per_node'])} | "
            + "; ".join(
                f"{j[n]['p50_us']:.0f} / {j[n]['p99_us']:.0f} / {j[n]['max_us']:.0f}"
                for n in ("controller", "actuator")
            )
            + " | "
            + "; ".join(f"{c[n]['p50_us']:.1f}" for n in ("controller", "actuator"))
            + f" | {row['replayable']} | {'' if gap is None else f'{gap:.1e}'} |"
        )
    return "\n".join(lines) + "\n"


#: The page's generated blocks, by name.
PAGE_TABLES = {
    "real-loop-timing": timing_table,
    "real-loop-validation": validation_table,
    "real-loop-fit": fit_table,
    "real-loop-nodes": nodes_table,
}


def write(out: Path, report: dict) -> None:
    """``results.json`` and ``results.md``; for the committed run (``docs/real-loop``) also
    the tables of docs/real-loop.md."""
    (out / "results.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    tables = [timing_table, validation_table, fit_table, floods_table, nodes_table]
    text = "# The real loop on this machine\n\n`python benchmarks/real_loop.py`\n\n" + "\n".join(
        table(report) for table in tables
    )
    (out / "results.md").write_text(text, encoding="utf-8")
    page = Path(__file__).resolve().parents[1] / "docs" / "real-loop.md"
    if out.resolve() == page.with_suffix(""):
        from cpsmc._records import regenerate_blocks

        rendered = regenerate_blocks(
            page.read_text(encoding="utf-8"), "bench", lambda name: PAGE_TABLES[name](report)
        )
        page.write_text(rendered, encoding="utf-8")


if __name__ == "__main__":
    main()
