"""``cpsmc loop``: the loop of the paper's Fig. 1 as five OS processes over UDP on the
loopback interface, with the outputs of ``cpsmc simulate`` plus what the network did.

The orchestrator validates everything, plans the links, starts the nodes
(:mod:`cpsmc.net.node`), hands them their peers and a common start time, waits for the
run (killing any node that outlives it) and writes ``trajectory.npz``, ``delays.txt``,
``packets.parquet`` and ``summary.json``. On SIGINT or SIGTERM it stops the nodes,
writes what they recorded with ``"complete": false`` and raises
:class:`LoopInterrupted`.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._files import atomic_write_text
from .._typing import ArrayLike
from .._validation import positive_float, positive_int
from ..errors import CPSMCError, ProblemError
from ..io.output import versions, write_json, write_trajectory
from ..io.scenario import Scenario, to_toml
from ..network.channel import check_lumped_trace
from ..network.parametric import ParametricLink
from ..sim.metrics import compute_metrics
from ..sim.records import Events
from ..sim.simulate import SimulationResult
from .links import plan_from_link, plans_from_lumped
from .node import BUDGETS

__all__ = ["Faults", "LoopSettings", "LoopInterrupted", "LoopError", "run_loop", "NODES"]

#: The five processes: name -> role.
NODES = {"plant": "plant", "sc": "relay", "controller": "controller", "ca": "relay", "actuator": "actuator"}
START_TIMEOUT = 60.0


class LoopError(CPSMCError):
    """The real loop could not run (a node failed to start, a port is taken)."""


class LoopInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the loop; what the nodes recorded is written."""

    def __init__(self, out: Path, signal_number: int) -> None:
        super().__init__(f"the loop was interrupted; what was done is in {out}")
        self.out, self.signal_number = out, signal_number


@dataclass(frozen=True)
class Faults:
    """Faults to inject (tests and studies): kill the controller with SIGKILL at a step,
    and flood every node's port with random datagrams (per second) during the run.

    Parameters
    ----------
    kill_controller_at : int, optional
        Step at which the controller is killed with SIGKILL.
    flood_rate : float
        Random datagrams per second sent to every node during the run.
    """

    kill_controller_at: int | None = None
    flood_rate: float = 0.0


@dataclass(frozen=True)
class LoopSettings:
    """How the real loop runs, besides its scenario and its links.

    Parameters
    ----------
    period : float, optional
        Wall-clock seconds per step (default the scenario's ``T``; the model keeps ``T``).
    backend : str, optional
        QP backend of a constrained scenario.
    key : bytes, optional
        HMAC-SHA256 key: every datagram is signed and checked.
    port_base : int, optional
        Bind the nodes to ``port_base .. port_base + 4`` instead of free ports.
    faults : Faults
        Faults to inject (none by default).
    on_start : callable, optional
        Called with the nodes' ports and the start time once every node is up.
    """

    period: float | None = None
    backend: str | None = None
    key: bytes | None = None
    port_base: int | None = None
    faults: Faults = field(default_factory=Faults)
    on_start: Callable[[dict[str, int], int], None] | None = None


@dataclass(frozen=True, eq=False)
class _Plan:
    """What the orchestrator decided before any node started."""

    scenario: Scenario
    out: Path
    mode: str
    steps: int
    seed: int | None
    period: float
    key: bytes | None
    faults: Faults
    plans: dict[str, np.ndarray]
    link_traces: dict[str, np.ndarray]


def run_loop(
    scenario: Scenario,
    out: Path,
    *,
    delays: ArrayLike | None = None,
    link_delays: tuple[ArrayLike, ArrayLike] | None = None,
    parametric: dict[str, Any] | None = None,
    steps: int | None = None,
    seed: int | None = None,
    settings: LoopSettings | None = None,
) -> dict[str, Any]:
    """Run the real loop and write its outputs into ``out``; returns the summary.

    Parameters
    ----------
    scenario : Scenario
    out : pathlib.Path
    delays : array_like, optional
        A lumped applied-delay trace the links realize exactly (``--delays``).
    link_delays : (array_like, array_like), optional
        Equivalent-delay traces of the C-A and the S-C link.
    parametric : dict, optional
        ``{"ca": {...}, "sc": {...}}``: :class:`~cpsmc.net.links.ParametricLink` keys
        (delay, jitter in seconds; Gilbert-Elliott ``p_gb``, ``p_bg``, ``loss_good``,
        ``loss_bad``).
    steps, seed : int, optional
        Without a trace: the run's length (default the scenario's). The seed (default
        the scenario's) draws the scenario's chains and then its disturbance, as
        :func:`~cpsmc.sim.simulate.simulate` with ``rng=seed`` does; the plant node adds
        the disturbance.
    settings : LoopSettings, optional
        Period, backend, key, ports, faults and the start callback (:class:`LoopSettings`).

    Returns
    -------
    dict
        The content of ``summary.json``.
    """
    settings = LoopSettings() if settings is None else settings
    if not isinstance(settings, LoopSettings):
        raise ProblemError(f"settings must be a LoopSettings; got {type(settings).__name__}")
    backend, key, port_base, faults = settings.backend, settings.key, settings.port_base, settings.faults
    modes = sum(x is not None for x in (delays, link_delays, parametric))
    if modes > 1:
        raise ProblemError("give one of delays, link_delays and parametric")
    if backend is not None:
        if scenario.constraints is None:
            raise ProblemError(
                f"backend {backend}: the scenario has no [constraints] table to solve against",
                parameter="backend",
            )
        scenario = scenario.with_backend(backend)
        scenario.check_solver()
    period = scenario.plant.T if settings.period is None else positive_float(settings.period, "period")
    if key is not None and (not isinstance(key, bytes) or len(key) < 16):
        raise ProblemError(
            "key must hold at least 16 bytes (a file of random bytes: head -c 32 /dev/urandom > key)"
        )
    if port_base is not None:
        port_base = positive_int(port_base, "port_base", minimum=1024)
        if port_base + len(NODES) > 65535:
            raise ProblemError(
                f"port_base = {port_base}: the five nodes need ports up to {port_base + 4} <= 65535"
            )
    if not isinstance(faults, Faults):
        raise ProblemError(f"faults must be a Faults; got {type(faults).__name__}")
    seed = scenario.seed if seed is None else positive_int(seed, "seed", minimum=0)
    rng = np.random.default_rng(seed)  # as simulate: the links' chains first, then the disturbance
    mode, steps, plans, link_traces, parametric = _plan_links(
        scenario, rng, delays, link_delays, parametric, steps
    )
    disturbance = None
    if scenario.disturbance is not None:  # drawn here, applied by the plant node
        disturbance = scenario.disturbance.sample(steps, scenario.plant.n_states, rng)
    if faults.kill_controller_at is not None and not 0 <= faults.kill_controller_at < steps:
        raise ProblemError(
            f"kill_controller_at = {faults.kill_controller_at} but the run has steps 0..{steps - 1}"
        )

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").unlink(missing_ok=True)  # present means complete
    work = Path(tempfile.mkdtemp(prefix="cpsmc-loop-"))
    base = {
        "scenario": to_toml(scenario.to_dict()),
        "backend": backend,
        "period": period,
        "steps": steps,
        "key": key.hex() if key else None,
    }
    processes: dict[str, subprocess.Popen[str]] = {}
    stopped: dict[str, int] = {}
    received_signal: list[int] = []
    handlers: dict[int, Any] = {}

    def on_signal(signum: int, frame: Any) -> None:
        received_signal.append(signum)
        for process in processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)

    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            handlers[signum] = signal.signal(signum, on_signal)
    try:
        try:
            ports = _start(processes, base, plans, parametric, seed, work, port_base, disturbance)
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)  # nothing ran: leave nothing behind
            raise
        t0 = time.monotonic_ns() + int(max(1.0, 5 * period) * 1e9)  # every node ready and asleep by then
        for process in processes.values():
            assert process.stdin is not None
            process.stdin.write(json.dumps({"peers": ports, "t0": t0}) + "\n")
            process.stdin.close()
        threads = _inject(faults, processes, ports, t0, period, steps, key)
        if settings.on_start is not None:
            settings.on_start(ports, t0)
        end = time.monotonic() + (t0 - time.monotonic_ns()) / 1e9 + (steps + 3) * period + 15.0
        for name, process in processes.items():
            try:
                process.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            stopped[name] = process.returncode
        for thread in threads:
            thread.join()
    finally:
        for process in processes.values():  # never leave a node behind
            if process.poll() is None:
                process.kill()
                process.wait()
        for number, handler in handlers.items():
            signal.signal(number, handler)
    results = {}
    errors = {}
    for name, process in processes.items():
        path = work / f"{name}.json"
        if path.exists():
            results[name] = json.loads(path.read_text(encoding="utf-8"))
        assert process.stderr is not None
        text = process.stderr.read().strip()
        if text:
            errors[name] = text
    shutil.rmtree(work, ignore_errors=True)
    plan = _Plan(scenario, out, mode, steps, seed, period, key, faults, plans, link_traces)
    summary = _write(plan, results, stopped, errors, complete=not received_signal)
    if received_signal:
        raise LoopInterrupted(out, received_signal[0])
    return summary


def _plan_links(
    scenario: Scenario,
    rng: np.random.Generator,
    delays: ArrayLike | None,
    link_delays: tuple[ArrayLike, ArrayLike] | None,
    parametric: dict[str, Any] | None,
    steps: int | None,
) -> tuple[str, int, dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any] | None]:
    """What the relays do: ``(mode, steps, plans, link traces, parametric links)``.

    A lumped trace, per-link traces or the scenario's chains (drawn from ``rng``) become
    delivery plans; the parametric model is checked and left to the relays' own draws.
    """
    plans: dict[str, Any] = {}
    link_traces: dict[str, np.ndarray] = {}
    if delays is not None:
        trace = check_lumped_trace(delays, "delays")
        steps = trace.size
        plans["sc"], plans["ca"] = plans_from_lumped(trace)
        mode = "lumped trace"
    elif link_delays is not None:
        ca = check_lumped_trace(link_delays[0], "C-A link delays")
        sc = check_lumped_trace(link_delays[1], "S-C link delays")
        if ca.size != sc.size:
            raise ProblemError(
                f"the C-A trace has {ca.size} samples and the S-C trace {sc.size}; give equal lengths"
            )
        steps = ca.size
        link_traces = {"ca": ca, "sc": sc}
        plans = {name: plan_from_link(t, f"{name} link delays") for name, t in link_traces.items()}
        mode = "per-link traces"
    elif parametric is not None:
        if set(parametric) != {"ca", "sc"}:
            raise ProblemError("parametric needs exactly the tables [ca] and [sc]")
        parametric = {
            name: ParametricLink.from_dict(parametric[name], f"[{name}]").as_dict() for name in ("ca", "sc")
        }
        steps = scenario.steps if steps is None else positive_int(steps, "steps")
        mode = "parametric"
    else:
        if scenario.network is None:
            raise ProblemError("the scenario has no [channel] table; add one or give a delay trace")
        steps = scenario.steps if steps is None else positive_int(steps, "steps")
        sampled = scenario.network.sample(steps, rng)
        assert sampled.ca is not None and sampled.sc is not None
        link_traces = {"ca": sampled.ca, "sc": sampled.sc}
        plans = {name: plan_from_link(t) for name, t in link_traces.items()}
        mode = "Markov chains"
    return mode, steps, plans, link_traces, parametric


def _start(
    processes: dict[str, subprocess.Popen[str]],
    base: dict[str, Any],
    plans: dict[str, Any],
    parametric: dict[str, Any] | None,
    seed: int | None,
    work: Path,
    port_base: int | None,
    disturbance: np.ndarray | None,
) -> dict[str, int]:
    """Start the five nodes and collect the ports they bound."""
    for offset, (name, role) in enumerate(NODES.items()):
        config = {
            **base,
            "name": name,
            "results": str(work / f"{name}.json"),
            "port": None if port_base is None else port_base + offset,
        }
        if role == "plant":
            config["disturbance"] = None if disturbance is None else disturbance.tolist()
        if role == "relay":
            config.update(
                link=name,
                plan=None if name not in plans else plans[name].tolist(),
                parametric=None if parametric is None else parametric[name],
                seed=[0 if seed is None else seed, offset],
            )
        path = work / f"{name}.config.json"
        path.write_text(json.dumps(config), encoding="utf-8")
        processes[name] = subprocess.Popen(
            [sys.executable, "-m", "cpsmc.net", role, str(path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    ports: dict[str, int] = {}
    deadline = time.monotonic() + START_TIMEOUT
    for name, process in processes.items():
        assert process.stdout is not None
        line = _read_line(process, deadline)
        if not line:
            process.wait(timeout=5)
            assert process.stderr is not None
            message = process.stderr.read().strip() or f"exited with status {process.returncode}"
            raise LoopError(message.splitlines()[-1] if message else f"the {name} node did not start")
        ports[name] = int(json.loads(line)["port"])
    return ports


def _read_line(process: subprocess.Popen[str], deadline: float) -> str:
    assert process.stdout is not None
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(process.stdout.readline()), daemon=True)  # type: ignore
    reader.start()
    reader.join(max(0.0, deadline - time.monotonic()))
    return result[0] if result else ""


def _inject(
    faults: Faults,
    processes: dict[str, subprocess.Popen[str]],
    ports: dict[str, int],
    t0: int,
    period: float,
    steps: int,
    key: bytes | None,
) -> list[threading.Thread]:
    threads = []
    if faults.kill_controller_at is not None:

        def kill() -> None:
            when = t0 + int((faults.kill_controller_at + 0.4) * period * 1e9)  # type: ignore[operator]
            time.sleep(max(0.0, (when - time.monotonic_ns()) / 1e9))
            if processes["controller"].poll() is None:
                processes["controller"].kill()

        threads.append(threading.Thread(target=kill, daemon=True))
    if faults.flood_rate > 0:

        def flood() -> None:
            from .packet import encode

            rng = random.Random(12345)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            stop = t0 + int((steps + 1) * period * 1e9)
            time.sleep(max(0.0, (t0 - time.monotonic_ns()) / 1e9))  # during the run
            interval = 1.0 / faults.flood_rate
            while time.monotonic_ns() < stop:
                port = rng.choice(list(ports.values()))
                kind = rng.random()
                if kind < 0.5:  # noise
                    data = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 120)))
                else:  # well-formed but wrong: unsigned, or forged values for real links and stamps
                    data = encode(
                        rng.randrange(0, 3),
                        rng.randrange(0, 2**31),
                        rng.randrange(-5, steps + 5),
                        time.monotonic_ns(),
                        np.array([rng.uniform(-1e3, 1e3) for _ in range(rng.choice([2, 5, 18]))]),
                        b"not the key, forged" if key else None,
                    )
                    if not key:  # without a key a forgery is indistinguishable: corrupt its magic
                        data = b"XXXX" + data[4:]
                try:
                    sock.sendto(data, ("127.0.0.1", port))
                except OSError:
                    pass
                time.sleep(interval)
            sock.close()

        threads.append(threading.Thread(target=flood, daemon=True))
    for thread in threads:
        thread.start()
    return threads


def _stats(values_ns: np.ndarray) -> dict[str, float]:
    if values_ns.size == 0:
        return {"p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    return {
        "p50_us": float(np.median(values_ns)) / 1e3,
        "p99_us": float(np.quantile(values_ns, 0.99)) / 1e3,
        "max_us": float(values_ns.max()) / 1e3,
    }


def _write(
    plan: _Plan, results: dict[str, Any], stopped: dict[str, int], errors: dict[str, str], complete: bool
) -> dict[str, Any]:
    scenario, out, mode, steps, seed = plan.scenario, plan.out, plan.mode, plan.steps, plan.seed
    period, key, faults, link_traces = plan.period, plan.key, plan.faults, plan.link_traces
    controller = scenario.controller()
    model = controller.law.prediction
    n, m = model.plant.n_states, model.m
    plant = results.get("plant", {})
    actuator = results.get("actuator", {})
    x = np.full((steps + 1, n), np.nan)
    u = np.full((steps, m), np.nan)
    if plant.get("x"):
        xs = np.asarray(plant["x"], dtype=float)[: steps + 1]
        x[: len(xs)] = xs
    if plant.get("u"):
        us = np.asarray(plant["u"], dtype=float)[:steps]
        u[: len(us)] = us

    def padded(values: list[int] | None) -> np.ndarray:
        array = np.full(steps, -1, dtype=np.int64)
        if values:
            array[: min(steps, len(values))] = values[:steps]
        return array

    applied, lumped = padded(actuator.get("applied")), padded(actuator.get("lumped"))
    delay_ca = padded(actuator.get("ca"))
    newest = padded(results.get("controller", {}).get("newest_by_step"))
    delay_sc = np.where(newest >= 0, np.arange(steps) - newest, -1)
    s = np.einsum("ij,kj->ki", model.C, x)
    metrics = compute_metrics(
        x, u, s, scenario.plant.T, controller.law.reaching.eta, scenario.x_tolerance, None
    )
    finite = np.isfinite(x).all(axis=1)
    events = Events(
        hold_last=int(actuator.get("hold_last", 0)),
        zero_input=int(actuator.get("zero_input", 0)),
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
    )
    written = write_trajectory(result, out)
    known = applied[applied >= 0]
    written.append(atomic_write_text(out / "delays.txt", "".join(f"{int(d)}\n" for d in known)))
    rows = []
    for name in ("sc", "ca"):
        for row in results.get(name, {}).get("packets", []):
            rows.append({"node": name, **row})
    for data in results.values():
        for row in data.get("rejected_rows", []):
            rows.append({"delivered_ns": None, "delay_samples": None, **row})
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
        misses[name] = int(np.sum(late)) + (int(data.get("input_late", 0)) if name == "plant" else 0)
        timing[name] = {"jitter": _stats(jitter), "compute": _stats(compute), "steps": int(count)}
    outcomes: dict[str, dict[str, int]] = {}
    for row in rows:
        bucket = outcomes.setdefault(f"{row['node']}:{row.get('link')}", {})
        bucket[row["outcome"]] = bucket.get(row["outcome"], 0) + 1
    missing = int(plant.get("input_missing", 0))
    # with error feedback that is not zero (a disturbance or a mismatched plant), E(k)
    # depends on which state packets reached the controller and when, which delays.txt
    # does not record: it replays only a lumped-trace run (the relays then deliver just
    # the applied states) in which no step was late
    feedback_depends_on_packets = controller.law.uses_error_feedback and (
        scenario.disturbance is not None or scenario.true_plant is not None
    )
    any_late = sum(misses.values()) > 0
    summary = {
        "complete": complete and all(code == 0 for code in stopped.values()) and len(known) == steps,
        # delays.txt replays the run unless the plant had to hold an input that never came,
        # or a late step changed what the error feedback saw
        "replayable": len(known) == steps
        and missing == 0
        and events.zero_input == 0
        and not (feedback_depends_on_packets and (mode != "lumped trace" or any_late)),
        "inputs_missing": missing,
        "mode": mode,
        "steps": steps,
        "period": period,
        "T": scenario.plant.T,
        "seed": seed,
        "authenticated": key is not None,
        "deadline_misses": int(sum(misses.values())),
        "deadline_misses_per_node": misses,
        "timing": timing,
        "packets": outcomes,
        "rejected": {name: data.get("rejected", {}) for name, data in results.items()},
        "events": events.as_dict(),
        "metrics": metrics.as_dict(),
        "controller": controller.name,
        "nodes": {
            name: {"exit": stopped.get(name), **({"stderr": errors[name]} if name in errors else {})}
            for name in NODES
        },
        "faults": {"kill_controller_at": faults.kill_controller_at, "flood_rate": faults.flood_rate},
        "scenario": scenario.to_dict(),
        "versions": versions(),
    }
    written.append(write_json(out / "summary.json", summary))  # last: present means written
    return summary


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
        ]
    )
    table = pa.Table.from_pylist(
        [{name: row.get(name) for name in schema.names} for row in rows], schema=schema
    )
    partial = path.with_suffix(".partial")
    pq.write_table(table, partial)
    os.replace(partial, path)
    return path
