"""The real loop's run folder: ``trajectory.npz``/``.csv``, ``delays.txt``,
``packets.parquet`` and, last, ``summary.json`` (present means complete), from what the
nodes streamed, with the replay of the run in :func:`~cpsmc.sim.simulate`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._files import atomic_write_text
from .._records import OMIT_EMPTY, Record
from ..control.compensator import Selection
from ..io.output import versions, write_json, write_trajectory
from ..io.scenario import Scenario
from ..sim.metrics import Metrics, compute_metrics
from ..sim.records import Events
from ..sim.simulate import SimulationResult, about_reference
from ..sim.tracking import StepResponse, tracking_metrics
from .c_nodes import C_NODES
from .node import BUDGETS
from .plan import NODES, LoopPlan

__all__ = ["write_run", "LoopSummary", "REPLAY_ATOL"]

#: Replay tolerance on x: the loop and its replay run the same arithmetic.
REPLAY_ATOL = 1e-9


@dataclass(frozen=True)
class LoopSummary(Record):
    """``summary.json`` of ``cpsmc loop`` (written last: present means complete).

    Attributes
    ----------
    complete : bool
        Every node ran every step and exited 0, and no signal stopped the run.
    replayable : bool
        ``cpsmc simulate --delays delays.txt --seed SEED`` gives the streamed trajectory.
    replay : dict
        The replay's steps, its largest state gap and why it does or does not replay.
    inputs_missing : int
        Plant steps that had no input from the actuator in time.
    mode : str
        Where the delays came from: a lumped trace, per-link traces, parametric links or
        the scenario's chains.
    steps : int
        The run's length.
    period : float
        Wall-clock seconds per step.
    T : float
        The model's sampling time (seconds).
    seed : int or None
        The seed of the chains and the disturbance.
    authenticated : bool
        Whether the datagrams were signed (HMAC-SHA256).
    deadline_misses : int
        Steps, over every node, that finished past their budget.
    deadline_misses_per_node : dict
        The same, per node (the relays count late deliveries).
    timing : dict
        Per node, the median, 99th percentile and largest jitter and compute time (us).
    packets : dict
        Per relay and link, the datagrams delivered, dropped and late.
    rejected : dict
        Per node and reason, the datagrams it refused.
    rejected_rows_omitted : dict
        Per node, refused datagrams counted but not logged in packets.parquet.
    events : Events
        What the loop did, as in ``cpsmc simulate``.
    metrics : Metrics
        The run's metrics, as in ``cpsmc simulate``.
    tracking : tuple of StepResponse
        With a reference, per row and output; omitted without one.
    controller : str
        The controller's label.
    qp_counts : dict or None
        The Python controller's QP outcomes; None for the closed form.
    node_programs : dict
        Which program ran each node (python or c).
    realtime : dict
        Per C node, whether SCHED_FIFO was asked for and granted.
    nodes : dict
        Per node, its exit status (and what it said on stderr).
    late_imports : dict
        Per Python node, the modules a timed step imported (each such step stalled).
    faults : dict
        The injected faults and the datagrams they sent.
    scenario : dict
        The scenario as run.
    versions : dict
        Python, cpsmc and the packages that computed the run.
    """

    complete: bool
    replayable: bool
    replay: dict[str, Any]
    inputs_missing: int
    mode: str
    steps: int
    period: float
    T: float
    seed: int | None
    authenticated: bool
    deadline_misses: int
    deadline_misses_per_node: dict[str, int]
    timing: dict[str, Any]
    packets: dict[str, dict[str, int]]
    rejected: dict[str, Any]
    rejected_rows_omitted: dict[str, int]
    events: Events
    metrics: Metrics
    tracking: tuple[StepResponse, ...] = field(metadata=OMIT_EMPTY)
    controller: str
    qp_counts: dict[str, int] | None
    node_programs: dict[str, str]
    realtime: dict[str, bool]
    nodes: dict[str, dict[str, Any]]
    late_imports: dict[str, list[str]]
    faults: dict[str, Any]
    scenario: dict[str, Any]
    versions: dict[str, str]


def _stats(values_ns: np.ndarray) -> dict[str, float]:
    if values_ns.size == 0:
        return {"p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    return {
        "p50_us": float(np.median(values_ns)) / 1e3,
        "p99_us": float(np.quantile(values_ns, 0.99)) / 1e3,
        "max_us": float(values_ns.max()) / 1e3,
    }


def write_run(
    plan: LoopPlan,
    results: dict[str, Any],
    stopped: dict[str, int],
    errors: dict[str, str],
    sent: dict[str, int],
    complete: bool,
) -> dict[str, Any]:
    """Write the run folder of ``plan`` from what the nodes streamed; the summary.

    Parameters
    ----------
    plan : LoopPlan
        The run.
    results : dict
        Per node, its records (:meth:`~cpsmc.realloop.processes.NodeGroup.results`).
    stopped : dict
        Per node, its exit status.
    errors : dict
        Per node, what it said on stderr (if anything).
    sent : dict
        The datagrams the faults sent.
    complete : bool
        False when a signal stopped the run.
    """
    scenario, out, mode, steps, seed = plan.scenario, plan.out, plan.mode, plan.steps, plan.seed
    period, key, faults, link_traces = plan.period, plan.key, plan.faults, plan.link_traces
    controller = scenario.controller()
    model = controller.law.prediction
    n, m = model.plant.n_states, model.m
    plant = results.get("plant", {})
    actuator = results.get("actuator", {})
    plant_steps = plant.get("steps", [])
    actuator_steps = actuator.get("steps", [])
    x = np.full((steps + 1, n), np.nan)
    u = np.full((steps, m), np.nan)
    for row in plant_steps[: steps + 1]:  # what the plant streamed, up to its last step
        x[row["k"]] = row["x"]
        if row["u"] is not None:
            u[row["k"] - 1] = row["u"]
    selections = [row["selection"] for row in actuator_steps]

    def padded(values: list[int] | None) -> np.ndarray:
        array = np.full(steps, -1, dtype=np.int64)
        if values:
            array[: min(steps, len(values))] = values[:steps]
        return array

    applied = padded([row["applied"] for row in actuator_steps])
    lumped = padded([row["lumped"] for row in actuator_steps])
    delay_ca = padded([row["ca"] for row in actuator_steps])
    newest = padded([row["newest"] for row in results.get("controller", {}).get("steps", [])])
    delay_sc = np.where(newest >= 0, np.arange(steps) - newest, -1)
    deviation, r = about_reference(controller, x)
    s = np.einsum("ij,kj->ki", model.C, deviation)
    metrics = compute_metrics(
        deviation[:, : scenario.plant.x_states],
        u,
        s,
        scenario.plant.T,
        controller.law.reaching.eta,
        scenario.x_tolerance,
        None,
    )
    finite = np.isfinite(x).all(axis=1)
    events = Events(
        hold_last=selections.count(Selection.HOLD_LAST.value),
        zero_input=selections.count(Selection.ZERO.value),
        sequences_used=int(np.unique(np.arange(steps)[applied >= 0] - applied[applied >= 0]).size),
        diverged_at=int(np.argmin(finite)) if not finite.all() else -1,
        zoh_capped=int(np.sum((applied < lumped) & (applied >= 0))),
        dropouts_ca=int(np.sum(link_traces["ca"] > scenario.network.ca.tau_max))
        if "ca" in link_traces and scenario.network is not None
        else 0,
        dropouts_sc=int(np.sum(link_traces["sc"] > scenario.network.sc.tau_max))
        if "sc" in link_traces and scenario.network is not None
        else 0,
    )
    result = SimulationResult(
        controller=controller.name,
        t=np.arange(steps + 1) * scenario.plant.T,
        x=x,
        u=u,
        s=s,
        delay_lumped=lumped,
        delay_applied=applied,
        delay_ca=delay_ca,
        delay_sc=delay_sc,
        events=events,
        metrics=metrics,
        r=r,
        tracking=() if controller.reference is None else tracking_metrics(controller.reference, x),
    )
    written = write_trajectory(result, out, names=scenario.signal_names)
    # delays.txt: the applied delays up to the first step without a sequence (a lumped
    # trace cannot say "nothing arrived yet"), for the steps the actuator ran
    ran = len(actuator_steps)
    usable = applied[:ran]
    known = _lumped_prefix(usable)
    written.append(atomic_write_text(out / "delays.txt", "".join(f"{int(d)}\n" for d in known)))
    rows = []
    for name in ("sc", "ca"):
        for row in results.get(name, {}).get("packets", []):
            rows.append({"node": name, **row})
    for data in results.values():
        rows.extend(data.get("rejected_rows", []))
    written.append(_write_packets(out / "packets.parquet", rows))
    timing, misses = {}, {}
    for name, data in results.items():
        if name in ("sc", "ca"):
            misses[name] = int(data.get("late", 0))
            continue
        t = {k: np.asarray(v, dtype=np.int64) for k, v in data.get("timing", {}).items()}
        count = min(len(t.get("scheduled", [])), len(t.get("finished", [])))
        jitter = t["started"][:count] - t["scheduled"][:count] if count else np.zeros(0)
        compute = t["finished"][:count] - t["started"][:count] if count else np.zeros(0)
        late = (
            (t["finished"][:count] - t["scheduled"][:count]) > BUDGETS[name] * period * 1e9
            if count
            else np.zeros(0, dtype=bool)
        )
        misses[name] = int(np.sum(late))
        timing[name] = {"jitter": _stats(jitter), "compute": _stats(compute), "steps": int(count)}
    outcomes: dict[str, dict[str, int]] = {}
    for row in rows:
        bucket = outcomes.setdefault(f"{row['node']}:{row.get('link')}", {})
        bucket[row["outcome"]] = bucket.get(row["outcome"], 0) + 1
    missing = sum(bool(row["missing"]) for row in plant_steps)
    misses["plant"] = misses.get("plant", 0) + sum(bool(row["late"]) for row in plant_steps)
    replay = _replay(scenario, x, usable, seed)
    plant_done = len(plant_steps) == steps + 1
    summary = LoopSummary(
        complete=complete and all(code == 0 for code in stopped.values()) and plant_done and ran == steps,
        replayable=replay["replayable"],
        replay=replay,
        inputs_missing=missing,
        mode=mode,
        steps=steps,
        period=period,
        T=scenario.plant.T,
        seed=seed,
        authenticated=key is not None,
        deadline_misses=int(sum(misses.values())),
        deadline_misses_per_node=misses,
        timing=timing,
        packets=outcomes,
        rejected={name: data.get("rejected", {}) for name, data in results.items()},
        rejected_rows_omitted={name: int(data.get("rows_omitted", 0)) for name, data in results.items()},
        events=events,
        metrics=metrics,
        tracking=result.tracking,
        controller=controller.name,
        qp_counts=results.get("controller", {}).get("qp"),
        node_programs={name: "c" if name in C_NODES[plan.nodes] else "python" for name in NODES},
        realtime={name: bool(results.get(name, {}).get("realtime")) for name in C_NODES[plan.nodes]},
        nodes={
            name: {"exit": stopped.get(name), **({"stderr": errors[name]} if name in errors else {})}
            for name in NODES
        },
        late_imports={name: list(results.get(name, {}).get("late_imports", [])) for name in NODES},
        faults={
            "kill_at": faults.kill_at,
            "kill_node": faults.kill_node,
            "flood_rate": faults.flood_rate,
            "forge_rate": faults.forge_rate,
            "flood_sent": sent.get("flood", 0),
            "forge_sent": sent.get("forge", 0),
            "burst": faults.burst,
            "burst_node": faults.burst_node,
            "burst_sent": sent.get("burst", 0),
        },
        scenario=scenario.to_dict(),
        versions=versions(),
    ).to_dict()
    written.append(write_json(out / "summary.json", summary))  # last: present means written
    return summary


def _lumped_prefix(applied: np.ndarray) -> np.ndarray:
    """What ``delays.txt`` holds: the applied delays up to the first step without a sequence
    (``-1``; a lumped trace cannot say "nothing arrived yet")."""
    return applied[: int(np.argmax(applied < 0))] if np.any(applied < 0) else applied


def _replay(scenario: Scenario, x: np.ndarray, applied: np.ndarray, seed: int | None) -> dict[str, Any]:
    """Replay the run as ``cpsmc simulate --delays delays.txt --seed SEED`` does, and say
    whether it gives the trajectory the plant streamed (over the steps it completed).
    ``applied``: the actuator's applied delay of every step it ran (-1: no sequence)."""
    from ..network.channel import DelayTrace

    known = _lumped_prefix(applied)
    if applied.size and applied[0] < 0:  # the actuator started without a sequence
        first = int(np.argmax(applied >= 0)) if np.any(applied >= 0) else None
        why = (
            "no sequence had reached the actuator at step 0 (it applied u = 0 until "
            + (f"step {first}" if first is not None else "the end")
            + "): a lumped trace cannot say that, so delays.txt is empty and the run does not replay"
        )
        return {"replayable": False, "steps": 0, "max_x_gap": None, "why": why}
    done = int(np.sum(np.isfinite(x).all(axis=1))) - 1  # steps the plant completed
    if known.size == 0 or done < 1:
        return {"replayable": False, "steps": 0, "max_x_gap": None, "why": "no step has an applied delay"}
    try:
        replayed = scenario.simulate(
            trace=DelayTrace.from_lumped(known), rng=seed, delay_free_reference=False
        )
    except Exception as exc:  # a replay that cannot run must not lose the run's outputs
        return {"replayable": False, "steps": 0, "max_x_gap": None, "why": f"the replay failed: {exc}"}
    count = min(done, known.size)
    gap = float(np.max(np.abs(x[: count + 1] - replayed.x[: count + 1])))
    replayable = bool(gap <= REPLAY_ATOL)
    return {
        "replayable": replayable,
        "steps": count,
        "max_x_gap": gap,
        "why": "the replay gives the streamed trajectory"
        if replayable
        else "the replay departs from the run: a late step or lost input changed what the "
        "controller saw, which delays.txt does not record",
    }


def _write_packets(path: Path, rows: list[dict[str, Any]]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema(
        [
            ("node", pa.string()),
            ("link", pa.string()),
            ("seq", pa.int64()),
            ("stamp", pa.int64()),
            ("sent_ns", pa.int64()),
            ("delivered_ns", pa.int64()),
            ("delay_samples", pa.int64()),
            ("outcome", pa.string()),
            ("late", pa.bool_()),  # delivered after the receiver read the planned step
        ]
    )
    table = pa.Table.from_pylist(
        [{name: row.get(name) for name in schema.names} for row in rows], schema=schema
    )
    partial = path.with_suffix(".partial")
    pq.write_table(table, partial)
    os.replace(partial, path)
    return path
