"""The real loop's processes: the five nodes started with their sockets, run, and
killed on every exit path.

:class:`NodeGroup` is a context manager over one :class:`~cpsmc.realloop.plan.LoopPlan`:
entering binds and connects every node's two sockets on 127.0.0.1 (a taken port is
refused before any process starts), turns SIGINT and SIGTERM into a stop of the nodes,
and starts the nodes with their configuration on a pipe, waiting until each is ready;
:meth:`NodeGroup.run` hands them a common start time, injects the faults and waits for
the run; leaving, however it happens, kills any node still alive, closes the sockets and
restores the signal handlers.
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
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from ..errors import CPSMCError
from .c_nodes import C_NODES, c_node_line
from .node import DOWNSTREAM, ROLE_OF, UPSTREAM
from .packet import HOPS, NONCE_BYTES, TAG_BYTES, encode
from .plan import NODES, Faults, LoopPlan

__all__ = ["NodeGroup", "LoopError", "LoopInterrupted", "START_TIMEOUT"]

START_TIMEOUT = 60.0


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


class NodeGroup:
    """The nodes of one run (see the module docstring).

    Parameters
    ----------
    plan : LoopPlan
        What to run.

    Attributes
    ----------
    ports : dict
        Each node's receiving port (known once entered).
    stopped : dict
        Each node's exit status (after :meth:`run`).
    sent : dict
        The datagrams the flood, forge and burst faults sent.
    received_signal : list of int
        The signals that stopped the run (empty for a run that was not interrupted).
    """

    def __init__(self, plan: LoopPlan) -> None:
        self.plan = plan
        self.processes: dict[str, subprocess.Popen[str]] = {}
        self.streams: dict[str, _Stream] = {}
        self.stopped: dict[str, int] = {}
        self.sent: dict[str, int] = {}
        self.received_signal: list[int] = []
        self.ports: dict[str, int] = {}
        self._sockets: dict[str, tuple[socket.socket, socket.socket]] = {}
        self._handlers: dict[int, Any] = {}
        self._threads: list[threading.Thread] = []
        self._halt = threading.Event()  # stops the fault threads early (a signal, or the run ended)

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.received_signal.append(signum)
        self._halt.set()
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)

    def __enter__(self) -> NodeGroup:
        plan = self.plan
        self._sockets = _bind(plan.settings.port_base)  # a taken port is refused here, before any process
        self.ports = {name: rx.getsockname()[1] for name, (rx, _) in self._sockets.items()}
        try:
            if threading.current_thread() is threading.main_thread():
                for signum in (signal.SIGINT, signal.SIGTERM):
                    self._handlers[signum] = signal.signal(signum, self._on_signal)
            try:
                _start(
                    self.processes,
                    self.streams,
                    self._sockets,
                    plan.node_config,
                    plan.plans,
                    plan.parametric,
                    plan.seed,
                    plan.disturbance,
                    self.received_signal,
                    plan.program,
                    plan.nodes,
                    plan.settings.realtime,
                    plan.equilibria(),  # the steady states of a reference, for the C controller
                )
            except _StartInterrupted:
                raise LoopInterrupted(plan.out, self.received_signal[0], started=False) from None
            finally:
                faults = plan.faults
                for rx, tx in self._sockets.values():
                    rx.close()  # the nodes hold their own copies
                    if not (faults.forge_rate or faults.burst):
                        tx.close()
        except BaseException:
            self._stop()
            raise
        return self

    def run(self) -> None:
        """Hand every node the start time, inject the faults and wait for the run (a node
        that outlives it is killed)."""
        plan, period, steps = self.plan, self.plan.period, self.plan.steps
        t0 = time.monotonic_ns() + int(max(0.5, 2 * period) * 1e9)  # every node is ready and waiting
        for process in self.processes.values():
            assert process.stdin is not None
            try:
                process.stdin.write(json.dumps({"t0": t0}) + "\n")
                process.stdin.close()
            except OSError:
                pass  # the node died after it was ready: its exit status says so
        self._threads = _inject(
            plan.faults,
            self.processes,
            self._sockets,
            self.ports,
            (t0, period, steps),
            plan.key,
            plan.run_nonce,
            self.sent,
            self._halt,
        )
        if plan.settings.on_start is not None:
            plan.settings.on_start(self.ports, t0)
        end = time.monotonic() + (t0 - time.monotonic_ns()) / 1e9 + (steps + 3) * period + 15.0
        for name, process in self.processes.items():
            try:
                process.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            self.stopped[name] = process.returncode
        self._halt.set()
        for thread in self._threads:
            thread.join()

    def results(self) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
        """What each node streamed (collected from its stdout) and what each said on stderr."""
        results = {name: stream.collect() for name, stream in self.streams.items()}
        errors = {name: stream.stderr_text() for name, stream in self.streams.items() if stream.stderr_text()}
        return results, errors

    def _stop(self) -> None:
        self._halt.set()
        for process in self.processes.values():  # never leave a node behind
            if process.poll() is None:
                process.kill()
                process.wait()
        for stream in self.streams.values():
            stream.join()
        for rx, tx in self._sockets.values():
            rx.close()
            tx.close()
        for number, handler in self._handlers.items():
            signal.signal(number, handler)
        self._handlers = {}

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self._stop()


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
                packets.append(
                    {
                        **record,
                        "delivered_ns": None,
                        "delay_samples": None,
                        "outcome": "dropped",
                        "late": None,
                    }
                )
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
            "packets": [{k: v for k, v in row.items() if k != "index"} for row in packets],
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
