"""``cpsmc loop``: the loop of the paper's Fig. 1 as five OS processes over UDP on the
loopback interface, with the outputs of ``cpsmc simulate`` plus what the network did.

The orchestrator validates everything, plans the links, binds and connects every
node's two sockets (so a taken port is refused before any process starts), starts the
nodes (:mod:`cpsmc.realloop.node`) with their configuration, key and a fresh run nonce on a
pipe, hands them a common start time, collects what they stream, waits for the run
(killing any node that outlives it) and writes ``trajectory.npz``, ``delays.txt``,
``packets.parquet`` and ``summary.json``. On SIGINT or SIGTERM it stops the nodes,
writes what they recorded with ``"complete": false`` and raises
:class:`LoopInterrupted`. Nothing is written to disk but the outputs.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._files import atomic_write_text
from .._typing import ArrayLike
from .._validation import check_run_memory, positive_float, positive_int
from ..control.compensator import Selection
from ..errors import CPSMCError, ProblemError
from ..io.output import versions, write_json, write_trajectory
from ..io.run_folder import check_out_dir
from ..io.scenario import Scenario, to_toml
from ..network.channel import check_lumped_trace
from ..network.parametric import ParametricLink
from ..sim import inputs
from ..sim.metrics import compute_metrics
from ..sim.records import Events
from ..sim.simulate import SimulationResult, about_reference
from ..sim.tracking import tracking_metrics
from .c_nodes import C_NODES, c_node_line
from .links import plan_from_link, plans_from_lumped
from .node import BUDGETS, DOWNSTREAM, ROLE_OF, UPSTREAM
from .packet import HOPS, NONCE_BYTES, TAG_BYTES, encode

__all__ = ["Faults", "LoopSettings", "LoopInterrupted", "LoopError", "run_loop", "NODES"]

#: The five processes: name -> role.
NODES = {"plant": "plant", "sc": "relay", "controller": "controller", "ca": "relay", "actuator": "actuator"}
START_TIMEOUT = 60.0
#: The longest period the loop takes (seconds): a real-time loop, not a batch job.
MAX_PERIOD = 10.0
#: Replay tolerance on x: the loop and its replay run the same arithmetic.
REPLAY_ATOL = 1e-9


class LoopError(CPSMCError):
    """The real loop could not run (a node failed to start, a port is taken)."""


class LoopInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the loop; what the nodes recorded is written."""

    def __init__(self, out: Path, signal_number: int, started: bool = True) -> None:
        super().__init__(
            f"the loop was interrupted; what was done is in {out}"
            if started
            else "the loop was interrupted during start-up; nothing was written"
        )
        self.out, self.signal_number, self.started = out, signal_number, started


@dataclass(frozen=True)
class Faults:
    """Faults to inject (tests, studies and benchmarks).

    Parameters
    ----------
    kill_at : int, optional
        Step at which ``kill_node`` is killed with SIGKILL.
    kill_node : str
        The node to kill: ``"plant"``, ``"sc"``, ``"controller"``, ``"ca"`` or
        ``"actuator"``.
    flood_rate : float
        Random datagrams per second sent to every node's port from an address that is
        not its peer (the kernel drops them at the connected socket).
    forge_rate : float
        Datagrams per second sent to every node from its peer's own socket: forged tags,
        correctly signed datagrams of another run (a replay) and of another hop (a
        misroute). Without a key, only those of another run.
    burst : int
        Datagrams of another run (a recording replayed, signed with the key), sent all at
        once at the start time to ``burst_node`` from its peer's own socket.
    burst_node : str
        The node the burst is sent to.
    """

    kill_at: int | None = None
    kill_node: str = "controller"
    flood_rate: float = 0.0
    forge_rate: float = 0.0
    burst: int = 0
    burst_node: str = "controller"

    def __post_init__(self) -> None:
        from .._validation import finite_float

        for name in ("kill_node", "burst_node"):
            if getattr(self, name) not in NODES:
                raise ProblemError(
                    f"{name} = {getattr(self, name)!r}; choose one of {', '.join(NODES)}", parameter=name
                )
        positive_int(self.burst, "burst", minimum=0)
        if self.burst > 1_000_000:
            raise ProblemError(
                f"burst = {self.burst} but must be at most 1000000 datagrams", parameter="burst"
            )
        if self.kill_at is not None:
            positive_int(self.kill_at, "kill_at", minimum=0)
        for name in ("flood_rate", "forge_rate"):
            value = finite_float(getattr(self, name), name)
            if value < 0 or value > 1e7:
                raise ProblemError(
                    f"{name} = {value:g} but must be between 0 and 1e7 datagrams per second", parameter=name
                )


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
    realtime : bool
        Ask for ``SCHED_FIFO`` for the C nodes (granted to root or with
        ``CAP_SYS_NICE``; ``summary.json`` says per node whether it was).
    nodes : {"python", "c", "all-c"}
        Who runs the nodes: Python, or the C program built from the scenario's generated
        loop (:mod:`cpsmc.realloop.c_nodes`) for the controller and the actuator (``"c"``) or
        for every node (``"all-c"``: the relays then need plans, not parametric links).
    """

    period: float | None = None
    backend: str | None = None
    key: bytes | None = None
    port_base: int | None = None
    faults: Faults = field(default_factory=Faults)
    on_start: Callable[[dict[str, int], int], None] | None = None
    nodes: str = "python"
    realtime: bool = False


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
    fault_counts: dict[str, int]
    nodes: str = "python"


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
        ``{"ca": {...}, "sc": {...}}``: :class:`~cpsmc.realloop.links.ParametricLink` keys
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
        raise ProblemError(
            f"settings must be a LoopSettings; got {type(settings).__name__}", parameter="settings"
        )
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
    if period > MAX_PERIOD:
        raise ProblemError(
            f"period = {period:g} s but the real loop takes at most {MAX_PERIOD:g} s per step; "
            "the model keeps the scenario's T whatever the wall-clock period",
            parameter="period",
        )
    if key is not None and (not isinstance(key, bytes) or len(key) < 16):
        raise ProblemError(
            "key must hold at least 16 bytes (a file of random bytes: head -c 32 /dev/urandom > key)",
            parameter="key",
        )
    if port_base is not None:
        port_base = positive_int(port_base, "port_base", minimum=1024)
        if port_base + len(NODES) - 1 > 65535:
            raise ProblemError(
                f"port_base = {port_base}: the five nodes need ports up to {port_base + 4} <= 65535",
                parameter="port_base",
            )
    if not isinstance(faults, Faults):
        raise ProblemError(f"faults must be a Faults; got {type(faults).__name__}", parameter="faults")
    seed = scenario.seed if seed is None else positive_int(seed, "seed", minimum=0)
    rng = np.random.default_rng(seed)  # as simulate: the links' chains first, then the disturbance
    mode, steps, plans, link_traces, parametric = _plan_links(
        scenario, rng, delays, link_delays, parametric, steps
    )
    disturbance = None
    if scenario.disturbance is not None:  # drawn here, applied by the plant node
        disturbance = scenario.disturbance.sample(steps, scenario.plant.n_states, rng)
    if faults.kill_at is not None and not 0 <= faults.kill_at < steps:
        raise ProblemError(
            f"kill_at = {faults.kill_at} but the run has steps 0..{steps - 1}", parameter="faults"
        )
    out = check_out_dir(Path(out), "out")

    run = os.urandom(NONCE_BYTES)  # this run's nonce: never derived from the seed
    base = {
        "scenario": to_toml(scenario.to_dict()),
        "backend": backend,
        "period": period,
        "steps": steps,
        "key": key.hex() if key else None,
        "run": run.hex(),
    }
    if settings.nodes not in ("python", "c", "all-c"):
        raise ProblemError(
            f"nodes = {settings.nodes!r} but must be 'python', 'c' or 'all-c'", parameter="nodes"
        )
    if settings.realtime and settings.nodes == "python":
        raise ProblemError(
            "realtime asks the C nodes for SCHED_FIFO: set nodes = 'c' or 'all-c'", parameter="realtime"
        )
    program = None
    if settings.nodes != "python":  # checked and built before any socket or process
        from .c_nodes import build_c_nodes, check_c_nodes

        check_c_nodes(scenario, key)
        if settings.nodes == "all-c" and parametric is not None:
            raise ProblemError(
                "nodes = 'all-c': the C relays follow plans; parametric links need the Python relays "
                "(use nodes = 'c')",
                parameter="nodes",
            )
        program = build_c_nodes(scenario)
    sockets = _bind(port_base)  # a taken port is refused here, before any process
    ports = {name: rx.getsockname()[1] for name, (rx, _) in sockets.items()}
    processes: dict[str, subprocess.Popen[str]] = {}
    streams: dict[str, _Stream] = {}
    stopped: dict[str, int] = {}
    received_signal: list[int] = []
    handlers: dict[int, Any] = {}

    halt = threading.Event()  # stops the fault threads early (a signal, or the run ended)

    def on_signal(signum: int, frame: Any) -> None:
        received_signal.append(signum)
        halt.set()
        for process in processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)

    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            handlers[signum] = signal.signal(signum, on_signal)
    threads: list[threading.Thread] = []
    sent: dict[str, int] = {}  # datagrams the flood and forge faults sent
    try:
        try:
            _start(
                processes,
                streams,
                sockets,
                base,
                plans,
                parametric,
                seed,
                disturbance,
                received_signal,
                program,
                settings.nodes,
                settings.realtime,
                # the steady states of a reference, for the C controller
                None if program is None else scenario.controller().equilibria(steps),
            )
        except _StartInterrupted:
            raise LoopInterrupted(out, received_signal[0], started=False) from None
        finally:
            for rx, tx in sockets.values():
                rx.close()  # the nodes hold their own copies
                if not (faults.forge_rate or faults.burst):
                    tx.close()
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").unlink(missing_ok=True)  # present means complete
        t0 = time.monotonic_ns() + int(max(0.5, 2 * period) * 1e9)  # every node is ready and waiting
        for process in processes.values():
            assert process.stdin is not None
            try:
                process.stdin.write(json.dumps({"t0": t0}) + "\n")
                process.stdin.close()
            except OSError:
                pass  # the node died after it was ready: its exit status says so
        threads = _inject(faults, processes, sockets, ports, (t0, period, steps), key, run, sent, halt)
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
        halt.set()
        for thread in threads:
            thread.join()
    finally:
        for process in processes.values():  # never leave a node behind
            if process.poll() is None:
                process.kill()
                process.wait()
        for stream in streams.values():
            stream.join()
        for _, tx in sockets.values():
            tx.close()
        for number, handler in handlers.items():
            signal.signal(number, handler)
    results = {name: stream.collect() for name, stream in streams.items()}
    errors = {name: stream.stderr_text() for name, stream in streams.items() if stream.stderr_text()}
    plan = _Plan(
        scenario, out, mode, steps, seed, period, key, faults, plans, link_traces, sent, settings.nodes
    )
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
        steps = inputs.run_length(steps, trace.size)
        plans["sc"], plans["ca"] = plans_from_lumped(trace)
        mode = "lumped trace"
    elif link_delays is not None:
        ca = check_lumped_trace(link_delays[0], "C-A link delays")
        sc = check_lumped_trace(link_delays[1], "S-C link delays")
        if ca.size != sc.size:
            raise ProblemError(
                f"the C-A trace has {ca.size} samples and the S-C trace {sc.size}; give equal lengths"
            )
        steps = inputs.run_length(steps, ca.size)
        link_traces = {"ca": ca, "sc": sc}
        plans = {name: plan_from_link(t, f"{name} link delays") for name, t in link_traces.items()}
        mode = "per-link traces"
    elif parametric is not None:
        if set(parametric) != {"ca", "sc"}:
            raise ProblemError("parametric needs exactly the tables [ca] and [sc]")
        parametric = {
            name: ParametricLink.from_dict(parametric[name], f"[{name}]").as_dict() for name in ("ca", "sc")
        }
        steps = inputs.run_length(scenario.steps if steps is None else steps, None)
        check_run_memory(steps, scenario.plant.n_states, scenario.plant.n_inputs)
        mode = "parametric"
    else:
        if scenario.network is None:
            raise ProblemError("the scenario has no [channel] table; add one or give a delay trace")
        steps = inputs.run_length(scenario.steps if steps is None else steps, None)
        check_run_memory(steps, scenario.plant.n_states, scenario.plant.n_inputs)
        sampled = scenario.network.sample(steps, rng)
        assert sampled.ca is not None and sampled.sc is not None
        link_traces = {"ca": sampled.ca, "sc": sampled.sc}
        plans = {name: plan_from_link(t) for name, t in link_traces.items()}
        mode = "Markov chains"
    return mode, steps, plans, link_traces, parametric


def _bind(port_base: int | None) -> dict[str, tuple[socket.socket, socket.socket]]:
    """Each node's receiving and sending socket on 127.0.0.1, connected to its one
    upstream and downstream peer (the kernel then drops datagrams from any other
    address)."""
    sockets: dict[str, tuple[socket.socket, socket.socket]] = {}
    try:
        for offset, name in enumerate(NODES):
            rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sockets[name] = (rx, tx)
            port = 0 if port_base is None else port_base + offset
            try:
                rx.bind(("127.0.0.1", port))
            except OSError as exc:
                raise LoopError(
                    f"the {name} node cannot bind 127.0.0.1:{port}: {exc.strerror}; free the port or "
                    "choose another port_base",
                    parameter="port_base",
                ) from None
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            tx.bind(("127.0.0.1", 0))
        for name, (rx, tx) in sockets.items():
            rx.connect(sockets[UPSTREAM[name]][1].getsockname())
            tx.connect(sockets[DOWNSTREAM[name]][0].getsockname())
    except BaseException:
        for rx, tx in sockets.values():
            rx.close()
            tx.close()
        raise
    return sockets


class _StartInterrupted(Exception):
    """A signal came while the nodes were starting."""


class _Stream:
    """What one node streams on its stdout (and says on stderr), read by two threads so
    that a node never waits on the orchestrator."""

    def __init__(self, name: str, process: subprocess.Popen[str]) -> None:
        self.name, self.ready = name, threading.Event()
        self.lines: list[str] = []
        self._errors: list[str] = []
        stdout, stderr = process.stdout, process.stderr
        assert stdout is not None and stderr is not None
        self._threads = [
            threading.Thread(target=self._read, args=(stdout,), daemon=True),
            threading.Thread(target=lambda: self._errors.extend(stderr), daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _read(self, stdout: Any) -> None:
        for line in stdout:
            self.lines.append(line)
            if not self.ready.is_set():
                self.ready.set()
        self.ready.set()  # at the end of the stream too: the node is gone

    def join(self) -> None:
        for thread in self._threads:
            thread.join(timeout=10)

    def stderr_text(self) -> str:
        return "".join(self._errors).strip()

    def collect(self) -> dict[str, Any]:
        """The node's records, as the lists and counts :func:`_write` reads (a node killed
        mid-run leaves the steps it streamed; its last counts are those of its last step)."""
        steps: list[dict[str, Any]] = []
        packets: list[dict[str, Any]] = []
        rejected_rows: list[dict[str, Any]] = []
        end: dict[str, Any] | None = None
        for line in self.lines:
            try:
                record = json.loads(line)
            except ValueError:
                continue  # a line cut by SIGKILL
            event = record.pop("event", None)
            if event == "step":
                steps.append(record)
            elif event == "packet":
                packets.append({**record, "delivered_ns": None, "delay_samples": None, "outcome": "dropped"})
            elif event == "delivered" and 0 <= record["index"] < len(packets):
                row = packets[record["index"]]
                row.update(delivered_ns=record["delivered_ns"], delay_samples=record["delay_samples"])
                row["outcome"], row["late"] = "delivered", record["late"]
            elif event == "rejected":
                rejected_rows.append({"delivered_ns": None, "delay_samples": None, **record})
            elif event == "end":
                end = record
        counts = (end or (steps[-1] if steps else {})).get("rejected", {})
        results: dict[str, Any] = {
            "steps": steps,
            "packets": [{k: v for k, v in row.items() if k not in ("index", "late")} for row in packets],
            "late": sum(bool(row.get("late")) for row in packets),
            "rejected": counts,
            "rejected_rows": rejected_rows,
            "rows_omitted": max(0, sum(counts.values()) - counts.get("send_failed", 0) - len(rejected_rows)),
            "ended": end is not None,
            "timing": {key: [row[key] for row in steps] for key in ("scheduled", "started", "finished")},
        }
        if end is not None:
            results.update({k: v for k, v in end.items() if k not in ("rejected", "rows_omitted")})
        return results


def _start(
    processes: dict[str, subprocess.Popen[str]],
    streams: dict[str, _Stream],
    sockets: dict[str, tuple[socket.socket, socket.socket]],
    base: dict[str, Any],
    plans: dict[str, Any],
    parametric: dict[str, Any] | None,
    seed: int | None,
    disturbance: np.ndarray | None,
    received_signal: list[int],
    program: Path | None = None,
    nodes: str = "python",
    realtime: bool = False,
    about: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """Start the five nodes (those of ``C_NODES[nodes]`` from ``program``), hand each its
    sockets and configuration, and wait until each is ready."""
    for offset, (name, role) in enumerate(NODES.items()):
        rx, tx = sockets[name]
        environment = None
        if program is not None and name in C_NODES[nodes]:
            command = [str(program), name]
            if realtime:
                environment = {**os.environ, "CPSMC_NODE_REALTIME": "1"}
            line = c_node_line(
                name,
                rx.fileno(),
                tx.fileno(),
                base,
                plan=plans.get(name),
                disturbance=disturbance,
                about=about,
            )
        else:
            config = {**base, "name": name, "rx_fd": rx.fileno(), "tx_fd": tx.fileno()}
            if role == "plant":
                config["disturbance"] = None if disturbance is None else disturbance.tolist()
            if role == "relay":
                config.update(
                    plan=None if name not in plans else plans[name].tolist(),
                    parametric=None if parametric is None else parametric[name],
                    seed=[0 if seed is None else seed, offset],
                )
            command, line = [sys.executable, "-m", "cpsmc.realloop", role], json.dumps(config) + "\n"
        process = subprocess.Popen(
            command,
            env=environment,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            pass_fds=(rx.fileno(), tx.fileno()),
        )
        processes[name] = process
        streams[name] = _Stream(name, process)
        assert process.stdin is not None
        try:  # the key and the nonce travel on the pipe, never through a file
            process.stdin.write(line)
            process.stdin.flush()
        except OSError:
            pass  # it died at once: said below
    deadline = time.monotonic() + START_TIMEOUT
    for name, process in processes.items():
        stream = streams[name]
        while not stream.ready.wait(0.05):
            if received_signal:
                raise _StartInterrupted
            if time.monotonic() > deadline:
                raise LoopError(f"the {name} node did not start within {START_TIMEOUT:g} s")
        if received_signal:
            raise _StartInterrupted
        if not stream.lines:
            process.wait(timeout=5)
            stream.join()
            message = stream.stderr_text() or f"the {name} node exited with status {process.returncode}"
            raise LoopError(message.splitlines()[-1])


def _inject(
    faults: Faults,
    processes: dict[str, subprocess.Popen[str]],
    sockets: dict[str, tuple[socket.socket, socket.socket]],
    ports: dict[str, int],
    timing: tuple[int, float, int],
    key: bytes | None,
    run: bytes,
    sent: dict[str, int],
    halt: threading.Event,
) -> list[threading.Thread]:
    """Start the threads of the faults; they count what they send into ``sent`` and stop
    when ``halt`` is set."""
    t0, period, steps = timing
    threads = []
    stop = t0 + int((steps + 1) * period * 1e9)
    if faults.kill_at is not None:

        def kill() -> None:
            when = t0 + int((faults.kill_at + 0.4) * period * 1e9)  # type: ignore[operator]
            if halt.wait(max(0.0, (when - time.monotonic_ns()) / 1e9)):
                return
            if processes[faults.kill_node].poll() is None:
                processes[faults.kill_node].kill()

        threads.append(threading.Thread(target=kill, daemon=True))
    if faults.flood_rate > 0:
        rng = random.Random(12345)
        flood_pool = [_flood_datagram(rng, steps, key, run) for _ in range(512)]

        def flood() -> None:  # from an address that is no node's peer
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            targets = [("127.0.0.1", port) for port in ports.values()]

            def one(i: int) -> None:
                sock.sendto(flood_pool[i % len(flood_pool)], targets[i % len(targets)])

            sent["flood"] = _paced(faults.flood_rate, t0, stop, one, halt)
            sock.close()

        threads.append(threading.Thread(target=flood, daemon=True))
    if faults.forge_rate > 0:
        rng = random.Random(54321)
        names = list(NODES)
        forge_pool = {
            name: [_forged_datagram(rng, name, steps, key, run) for _ in range(128)] for name in names
        }

        def forge() -> None:  # from every node's own sending socket: the receiver's one peer

            def one(i: int) -> None:
                name = names[i % len(names)]
                sockets[name][1].send(forge_pool[name][(i // len(names)) % 128])

            sent["forge"] = _paced(faults.forge_rate, t0, stop, one, halt)

        threads.append(threading.Thread(target=forge, daemon=True))
    if faults.burst:
        rng = random.Random(271828)
        target = faults.burst_node
        peer = UPSTREAM[target]
        recorded = [_recorded_datagram(rng, peer, target, steps, key) for _ in range(faults.burst)]

        def burst() -> None:  # a recording of another run, replayed at once from the peer's socket
            if halt.wait(max(0.0, (t0 - time.monotonic_ns()) / 1e9)):
                return
            count = 0
            for data in recorded:
                try:
                    sockets[peer][1].send(data)
                    count += 1
                except OSError:
                    pass  # the receiver's buffer is full: the kernel drops it
            sent["burst"] = count

        threads.append(threading.Thread(target=burst, daemon=True))
    for thread in threads:
        thread.start()
    return threads


def _paced(rate: float, t0: int, stop: int, send: Callable[[int], None], halt: threading.Event) -> int:
    """Call ``send(i)`` ``rate`` times per second from ``t0`` to ``stop`` (ns), in bursts of
    up to a millisecond's worth (a sleep per datagram cannot keep high rates); the number
    sent (a busy machine may fall behind the rate)."""
    if halt.wait(max(0.0, (t0 - time.monotonic_ns()) / 1e9)):
        return 0
    sent, start = 0, time.monotonic_ns()
    while (now := time.monotonic_ns()) < stop and not halt.is_set():
        due = min(int((now - start) * rate / 1e9) + 1, sent + int(rate / 100) + 1)
        while sent < due:
            try:
                send(sent)
            except OSError:
                pass  # a full buffer: that datagram is lost, as on a real network
            sent += 1
        time.sleep(0.0005)
    return sent


def _flood_datagram(rng: random.Random, steps: int, key: bytes | None, run: bytes) -> bytes:
    """Noise, or a datagram that would pass every check: this run, a real hop, the key."""
    if rng.random() < 0.5:
        return rng.randbytes(rng.randrange(0, 120))
    hop = rng.choice(list(HOPS))
    seq = rng.randrange(0, steps)
    return encode(HOPS[hop], seq, seq, 0, np.zeros(5), key, run=run, hop=hop)


def _forged_datagram(rng: random.Random, sender: str, steps: int, key: bytes | None, run: bytes) -> bytes:
    """What a process holding the sender's address (but not the key) or a recorder of
    earlier runs could send: a wrong tag, another run's datagram, or another hop's."""
    hop = (ROLE_OF[sender], ROLE_OF[DOWNSTREAM[sender]])
    link = HOPS[hop]
    kind = rng.randrange(3) if key else 1
    seq = rng.randrange(0, steps)
    payload = np.array([rng.uniform(-1e3, 1e3) for _ in range(rng.choice([2, 5, 18]))])
    if kind == 0:  # this run and hop, a tag made without the key
        data = bytearray(encode(link, seq, seq, 0, payload, key, run=run, hop=hop))
        data[-TAG_BYTES:] = rng.randbytes(TAG_BYTES)
        return bytes(data)
    if kind == 1:  # a datagram of another run (signed with the same key): a replay
        return encode(link, seq, seq, 0, payload, key, run=rng.randbytes(NONCE_BYTES), hop=hop)
    other = rng.choice([h for h in HOPS if h != hop])  # this run, signed, another hop: a misroute
    return encode(HOPS[other], seq, seq, 0, payload, key, run=run, hop=other)


def _recorded_datagram(
    rng: random.Random, sender: str, receiver: str, steps: int, key: bytes | None
) -> bytes:
    """A datagram ``sender`` sent ``receiver`` in another run: right hop, link, size and
    tag, another nonce."""
    hop = (ROLE_OF[sender], ROLE_OF[receiver])
    seq = rng.randrange(0, steps)
    payload = np.array([rng.uniform(-1.0, 1.0) for _ in range(4)])
    return encode(HOPS[hop], seq, seq, 0, payload, key, run=rng.randbytes(NONCE_BYTES), hop=hop)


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
        deviation, u, s, scenario.plant.T, controller.law.reaching.eta, scenario.x_tolerance, None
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
    summary = {
        "complete": complete and all(code == 0 for code in stopped.values()) and plant_done and ran == steps,
        "replayable": replay["replayable"],
        "replay": replay,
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
        # rejected datagrams counted but not logged row by row in packets.parquet
        "rejected_rows_omitted": {name: int(data.get("rows_omitted", 0)) for name, data in results.items()},
        "events": events.as_dict(),
        "metrics": metrics.as_dict(),
        **({"tracking": [t.as_dict() for t in result.tracking]} if result.tracking else {}),
        "controller": controller.name,
        # the Python controller's QP outcomes (ConstrainedLaw.counts); None for the closed form
        "qp_counts": results.get("controller", {}).get("qp"),
        # which program ran each node (LoopSettings.nodes)
        "node_programs": {name: "c" if name in C_NODES[plan.nodes] else "python" for name in NODES},
        # per C node: whether SCHED_FIFO was asked for and granted (LoopSettings.realtime)
        "realtime": {name: bool(results.get(name, {}).get("realtime")) for name in C_NODES[plan.nodes]},
        "nodes": {
            name: {"exit": stopped.get(name), **({"stderr": errors[name]} if name in errors else {})}
            for name in NODES
        },
        # per Python node: the modules a timed step imported (each such step stalled)
        "late_imports": {name: list(results.get(name, {}).get("late_imports", [])) for name in NODES},
        "faults": {
            "kill_at": faults.kill_at,
            "kill_node": faults.kill_node,
            "flood_rate": faults.flood_rate,
            "forge_rate": faults.forge_rate,
            "flood_sent": plan.fault_counts.get("flood", 0),
            "forge_sent": plan.fault_counts.get("forge", 0),
            "burst": faults.burst,
            "burst_node": faults.burst_node,
            "burst_sent": plan.fault_counts.get("burst", 0),
        },
        "scenario": scenario.to_dict(),
        "versions": versions(),
    }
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
        ]
    )
    table = pa.Table.from_pylist(
        [{name: row.get(name) for name in schema.names} for row in rows], schema=schema
    )
    partial = path.with_suffix(".partial")
    pq.write_table(table, partial)
    os.replace(partial, path)
    return path
