"""The processes of the real loop: ``python -m cpsmc.realloop ROLE`` (the orchestrator starts
them; nothing else should).

Roles: ``plant`` (the simulated plant and its sensor, advanced at every period),
``controller`` (the law, closed form or QP, on the newest state it holds), ``actuator``
(logic ZOH and compensator), and ``relay`` (one per link: delays or drops datagrams).
They use the simulator's own objects: :func:`cpsmc.sim.simulate.advance`, the
:class:`~cpsmc.control.controller.Controller` and its planner, :class:`~cpsmc.model.prediction.
ErrorFeedback` and :class:`~cpsmc.control.compensator.Compensator`.

Start-up: the orchestrator binds and connects two UDP sockets per node on ``127.0.0.1``
(one that receives from the node's one upstream peer, one that sends to its one
downstream peer; the kernel drops datagrams from any other address) and passes them as
file descriptors. The node reads its configuration (key and run nonce included: they
never touch the disk) as one JSON line on stdin, builds its objects, prints
``{"ready": true}`` and reads a second line: the start time ``t0`` (``CLOCK_MONOTONIC``
ns, shared by all processes). Step ``k`` of a node starts at ``t0 + (k + phase)
period``: plant 0.0, S-C deliveries 0.05, controller 0.25, C-A deliveries 0.45, actuator
0.7.

The node streams what happens as JSON lines on stdout, one per step or packet, so a
node killed with SIGKILL leaves every step it completed to the orchestrator. On SIGTERM
or SIGINT, when its parent dies, or past its time bound, it stops and writes a last
``end`` line.
"""

from __future__ import annotations

import fcntl
import heapq
import json
import os
import selectors
import signal
import socket
import sys
import time
from collections import Counter
from typing import IO, Any

import numpy as np

from ..io.scenario import Scenario
from .packet import Link, Packet, Reason, Role, decode, encode, quick_reason

PHASES = {"plant": 0.0, "sc": 0.05, "controller": 0.25, "ca": 0.45, "actuator": 0.7}
#: Fraction of the period a node's step may take before it counts as a deadline miss.
BUDGETS = {"plant": 0.25, "controller": 0.2, "actuator": 0.3}
#: Fraction of each period a node may spend on decoding and logging datagrams it rejects;
#: past it, junk is only compared with the run's nonce and hop, counted and dropped.
REJECT_BUDGET = 0.1
#: Rejected datagrams a node logs row by row (all are counted; the summary says how many
#: rows were left out).
MAX_REJECTED_ROWS = 20_000
LINK_OF = {"sc": Link.STATE, "ca": Link.SEQUENCE}
#: Names of the links in packets.parquet: sensor -> controller, controller -> actuator,
#: actuator -> plant (a direct wire, no relay).
LINK_NAMES = ("sc", "ca", "input")
#: The role of each node name, and the hops it receives on and sends on.
ROLE_OF = {
    "plant": Role.PLANT,
    "sc": Role.SC,
    "controller": Role.CONTROLLER,
    "ca": Role.CA,
    "actuator": Role.ACTUATOR,
}
UPSTREAM = {"plant": "actuator", "sc": "plant", "controller": "sc", "ca": "controller", "actuator": "ca"}
DOWNSTREAM = {upstream: name for name, upstream in UPSTREAM.items()}
#: How long (periods) the plant waits for u(k-1) past its phase before it holds the last
#: input, and past which a waited-for input counts as a deadline miss.
INPUT_GRACE, INPUT_LATE = 2.0, 0.1


class Node:
    """Sockets, signals, the clock, the stream and the counts every role shares."""

    def __init__(self, name: str, config: dict[str, Any], stream: IO[str]) -> None:
        self.role, self.config, self.stream = name, config, stream
        self.key = bytes.fromhex(config["key"]) if config.get("key") else None
        self.run = bytes.fromhex(config["run"])
        self.period_ns = int(round(config["period"] * 1e9))
        self.steps = int(config["steps"])
        self.stop = False
        self.parent = os.getppid()
        self.rejected: Counter[str] = Counter()
        self.rows_logged = 0
        self.seen: set[int] = set()
        me = ROLE_OF[name]
        self.in_hop = (ROLE_OF[UPSTREAM[name]], me)
        self.out_hop = (me, ROLE_OF[DOWNSTREAM[name]])
        self.rx = socket.socket(fileno=int(config["rx_fd"]))
        self.tx = socket.socket(fileno=int(config["tx_fd"]))
        self.rx.setblocking(False)
        self.tx.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self.rx, selectors.EVENT_READ)
        self._pending: list[Packet] = []
        self._spent_ns = 0  # on rejected datagrams since the last step
        # the modules loaded when the node is ready: an import after it stalls a step
        self._modules_at_start: set[str] | None = None
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        self.t0 = self.deadline = 0

    def start(self) -> None:
        """Say "ready" and take the start time. A role calls it once everything it builds
        is built (the law, the QP, the reference's steady states): the orchestrator sets
        ``t0`` a fixed lead after the last node is ready, so no step waits on set-up."""
        self._modules_at_start = set(sys.modules)
        self.emit({"event": "ready"})
        line = sys.stdin.readline()
        if not line:
            raise SystemExit(4)  # the orchestrator went away during start-up
        self.t0 = int(json.loads(line)["t0"])
        # a hard bound: never outlive the run, whatever happens to the others
        self.deadline = self.t0 + (self.steps + 5) * self.period_ns + int(5e9)

    def emit(self, record: dict[str, Any], flush: bool = True) -> None:
        """Stream one record to the orchestrator (a dead orchestrator stops the node);
        rejected datagrams are not flushed one by one (a step or packet flushes them)."""
        try:
            self.stream.write(json.dumps(record, separators=(",", ":")) + "\n")
            if flush:
                self.stream.flush()
        except (BrokenPipeError, OSError):
            self.stop = True

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.stop = True

    def alive(self) -> bool:
        return not self.stop and os.getppid() == self.parent and time.monotonic_ns() < self.deadline

    def over_budget(self) -> bool:
        return self._spent_ns > REJECT_BUDGET * self.period_ns

    def wait_until(self, when_ns: int) -> bool:
        """Sleep until ``when_ns``, taking in datagrams as they come (a flood must not fill
        the socket's buffer and push out, or hold back, a real packet); False if the node
        must stop. After a read that rejected something it sleeps a twentieth of a period,
        so a flood is read in batches, not one wake-up per datagram."""
        while True:
            if not self.alive():
                return False
            left = when_ns - time.monotonic_ns()
            if left <= 0:
                return True
            if left > 1_500_000:
                # epoll rounds up to whole ms: select for the coarse part
                if self._selector.select(min(left - 1_500_000, 50_000_000) / 1e9) and self._drain():
                    time.sleep(min(left - 1_500_000, self.period_ns // 20) / 1e9)
            else:
                time.sleep(min(left, 50_000_000) / 1e9)

    def _drain(self) -> int:
        """Read everything that waits; the number of datagrams rejected.

        Within the period's budget for junk, each datagram is decoded and a rejected one
        is counted and logged. Past it, a datagram is first compared with this run's
        nonce and hop at their fixed offsets (:func:`~cpsmc.realloop.packet.quick_reason`):
        one that differs is counted by that reason, not decoded and not logged, so junk
        costs little more than the read and never holds back the genuine datagrams
        behind it; one that matches is decoded as before."""
        rejected = 0
        while True:
            try:
                data = self.rx.recv(65536)
            except (BlockingIOError, OSError):
                break
            started = time.monotonic_ns()
            if self.over_budget():
                reason = quick_reason(data, self.run, self.in_hop)
                if reason is not None:
                    self.rejected[reason.value] += 1
                    rejected += 1
                    self._spent_ns += time.monotonic_ns() - started
                    continue
            item = decode(data, self.key, run=self.run, hop=self.in_hop)
            if isinstance(item, Reason):
                self.reject(item, None)
                rejected += 1
                self._spent_ns += time.monotonic_ns() - started
            else:
                self._pending.append(item)
        return rejected

    def scheduled(self, k: int, phase: float) -> int:
        return self.t0 + int(round((k + phase) * self.period_ns))

    def send(self, link: Link, seq: int, stamp: int, payload: np.ndarray, sent: int | None = None) -> int:
        sent = time.monotonic_ns() if sent is None else sent
        try:
            self.tx.send(encode(link, seq, stamp, sent, payload, self.key, run=self.run, hop=self.out_hop))
        except OSError:
            self.rejected["send_failed"] += 1
        return sent

    def receive(self, link: Link, size: int | None) -> list[Packet]:
        """Every genuine datagram waiting, of ``link`` and ``size`` values, each sequence
        number once; the others are counted by reason and dropped."""
        self._drain()
        out: list[Packet] = []
        for packet in self._pending:
            reason = None
            if packet.link != link:
                reason = Reason.WRONG_LINK
            elif size is not None and packet.payload.size != size:
                reason = Reason.WRONG_SIZE
            elif not 0 <= packet.seq < self.steps + 1:
                reason = Reason.OUT_OF_RANGE
            elif packet.seq in self.seen:
                reason = Reason.REPLAYED
            if reason is not None:
                self.reject(reason, packet)
                continue
            self.seen.add(packet.seq)
            out.append(packet)
        self._pending.clear()
        return out

    def reject(self, reason: Reason | str, packet: Packet | None) -> None:
        reason = reason.value if isinstance(reason, Reason) else reason
        self.rejected[reason] += 1
        if self.rows_logged < MAX_REJECTED_ROWS:  # a flood must not fill the stream
            self.rows_logged += 1
            self.emit(
                {
                    "event": "rejected",
                    "node": self.role,
                    "link": None if packet is None else LINK_NAMES[packet.link],
                    "seq": None if packet is None else packet.seq,
                    "stamp": None if packet is None else packet.stamp,
                    "sent_ns": None if packet is None else packet.sent_ns,
                    "outcome": reason,
                },
                flush=False,
            )

    def timed(self, k: int, phase: float) -> tuple[int, int] | None:
        """Wait for step ``k``; its scheduled and actual start (ns), or None to stop."""
        when = self.scheduled(k, phase)
        if not self.wait_until(when):
            return None
        self._spent_ns = 0
        return when, time.monotonic_ns()

    def step(self, times: tuple[int, int], **record: Any) -> None:
        """Stream one completed step with its timing and the counts so far."""
        self.emit(
            {
                "event": "step",
                "scheduled": times[0],
                "started": times[1],
                "finished": time.monotonic_ns(),
                "rejected": dict(self.rejected),
                **record,
            }
        )

    def end(self, totals: dict[str, Any]) -> None:
        rows_omitted = sum(self.rejected.values()) - self.rows_logged
        self.emit(
            {
                "event": "end",
                "stopped": self.stop,
                "rejected": dict(self.rejected),
                "rows_omitted": max(0, rows_omitted - self.rejected.get("send_failed", 0)),
                # what a step imported (a one-time cost paid inside the timed loop)
                "late_imports": sorted(set(sys.modules) - (self._modules_at_start or set(sys.modules))),
                **totals,
            }
        )


def _scenario(config: dict[str, Any]) -> Any:
    from .._validation import parse_toml
    from ..io.scenario import parse_scenario

    scenario = parse_scenario(
        parse_toml(config["scenario"], "cpsmc loop"), source="cpsmc loop", need_channel=False
    )
    if config.get("backend"):
        scenario = scenario.with_backend(config["backend"])
    return scenario


def run_plant(node: Node, scenario: Scenario) -> dict[str, Any]:
    from ..sim.simulate import advance

    controller = scenario.controller()
    model = controller.law.prediction.plant
    plant = scenario.true_plant if scenario.true_plant is not None else model
    m = model.n_inputs
    x = np.array(scenario.x0, dtype=float)
    u_before = np.zeros(m) if scenario.u_prev0 is None else np.array(scenario.u_prev0, dtype=float)
    inputs: dict[int, np.ndarray] = {}
    disturbance = None if node.config.get("disturbance") is None else np.asarray(node.config["disturbance"])
    node.start()
    for k in range(node.steps + 1):
        times = node.timed(k, PHASES["plant"])
        if times is None:
            break
        u: np.ndarray | None = None
        is_late = is_missing = False
        if k > 0:
            # the input u(k-1) left the actuator at phase 0.7 of step k-1: wait for it, up to
            # two periods (a late one is a deadline miss but still the input applied, so the
            # run stays replayable), and hold the last one if it never comes (no actuator)
            grace = node.scheduled(k, PHASES["plant"] + INPUT_GRACE)
            while k - 1 not in inputs and node.alive():
                for packet in node.receive(Link.INPUT, m):
                    inputs[packet.seq] = packet.payload
                if k - 1 in inputs or time.monotonic_ns() >= grace:
                    break
                node._selector.select(min(grace - time.monotonic_ns(), 1_000_000) / 1e9)  # wake on arrival
            is_late = time.monotonic_ns() > node.scheduled(k, PHASES["plant"] + INPUT_LATE)
            u = inputs.pop(k - 1, None)
            if u is None:
                is_missing = True
                u = u_before
            x, _ = advance(model, plant, x, u, None if disturbance is None else disturbance[k - 1])
            u_before = u
        if k < node.steps and np.all(np.isfinite(x)):
            node.send(Link.STATE, k, k, np.concatenate([x, u_before]))
        node.step(
            times,
            k=k,
            x=x.tolist(),
            u=None if u is None else u.tolist(),
            late=is_late,
            missing=is_missing,
        )
        if not np.all(np.isfinite(x)):
            break
    return {}  # late and missing inputs are in every step record


def run_controller(node: Node, scenario: Scenario) -> dict[str, Any]:
    from ..model.prediction import ErrorFeedback
    from ..sim.simulate import advance

    controller = scenario.controller()
    law = controller.law
    model = law.prediction
    n, m = model.plant.n_states, model.m
    planner = controller.planner()
    feedback = ErrorFeedback(model, node.steps) if law.uses_error_feedback else None
    if planner is not None:
        planner.prepare()  # before t0: the first solve with an active limit must not import
    # the reference is scheduled here: a sequence regulates about the steady state in force
    # at its stamp, and carries that steady state's inputs to the actuator
    offsets = controller.equilibria(node.steps)
    held: dict[int, np.ndarray] = {}
    newest = -1
    cached: tuple[int, np.ndarray | None] | None = None
    computed, sent, stale = 0, 0, 0
    early: list[Packet] = []  # states stamped after this step: the controller runs late
    node.start()
    for j in range(node.steps):
        times = node.timed(j, PHASES["controller"])
        if times is None:
            break
        arrived = early + node.receive(Link.STATE, n + m)
        early = [p for p in arrived if j < p.stamp < node.steps]
        for packet in sorted(
            (p for p in arrived if p.stamp <= j or p.stamp >= node.steps), key=lambda p: p.stamp
        ):
            if packet.stamp in held or packet.stamp < 0 or packet.stamp >= node.steps:
                stale += 1
                continue
            held[packet.stamp] = packet.payload
            if feedback is not None and packet.stamp - 1 in held:
                # delta(k) = x(k) - A x(k-1) - B u(k-1): packet k carries u(k-1)
                _, predicted = advance(
                    model.plant, model.plant, held[packet.stamp - 1][:n], packet.payload[n:]
                )
                feedback.record(packet.stamp, packet.payload[:n], predicted)
            newest = max(newest, packet.stamp)
        if newest >= 0:
            if cached is None or cached[0] != newest:
                state = held[newest]
                x, u_prev = state[:n], state[n:]
                rows = 0
                while newest - 1 - rows in held:
                    rows += 1
                E = None if feedback is None else feedback.errors(newest, rows)
                about = None if offsets is None else (offsets[0][newest], offsets[1][newest])
                if planner is None:
                    sequence: np.ndarray | None = law.sequence(x, E, about)
                else:
                    sequence, _, _ = planner.plan(x, E, u_prev, about)
                cached = (newest, sequence)
                computed += 1
            if cached[1] is not None:
                node.send(Link.SEQUENCE, j, cached[0], np.asarray(cached[1]).reshape(-1))
                sent += 1
        node.step(times, j=j, newest=newest)
    qp = None if planner is None else dict(planner.counts)
    return {"computed": computed, "sent": sent, "stale_states": stale, "M": model.M, "qp": qp}


def run_actuator(node: Node, scenario: Scenario) -> dict[str, Any]:
    from ..control.compensator import Compensator

    controller = scenario.controller()
    model = controller.law.prediction
    M, m = model.M, model.m
    compensator = Compensator(M, m, controller.compensation)
    actuator = controller.constraints
    newest_seq, newest_seq_stamp = -1, -1
    stale = 0
    early: list[Packet] = []  # sequences stamped after this step: the actuator runs late
    node.start()
    for k in range(node.steps):
        times = node.timed(k, PHASES["actuator"])
        if times is None:
            break
        arrived = early + node.receive(Link.SEQUENCE, M * m)
        early = [p for p in arrived if p.stamp > k]
        for packet in sorted((p for p in arrived if p.stamp <= k), key=lambda p: p.seq):
            if packet.seq > newest_seq:
                newest_seq, newest_seq_stamp = packet.seq, packet.stamp
            if not compensator.receive(packet.stamp, packet.payload.reshape(M, m)):
                stale += 1  # the logic ZOH keeps the newest stamp
        planned, selection = compensator.output(k)
        u = actuator.saturate(planned) if actuator is not None else planned
        node.send(Link.INPUT, k, k, np.asarray(u, dtype=float))
        node.step(
            times,
            k=k,
            applied=k - compensator.stamp if compensator.stamp >= 0 else -1,
            lumped=k - newest_seq_stamp if newest_seq_stamp >= 0 else -1,
            ca=k - newest_seq if newest_seq >= 0 else -1,
            selection=selection.value,
        )
    return {"stale_sequences": stale}


def run_relay(node: Node, scenario: Scenario | None) -> dict[str, Any]:
    link_name = node.role
    link = LINK_OF[link_name]
    phase = PHASES[link_name]
    plan = np.asarray(node.config["plan"], dtype=np.int64) if node.config.get("plan") is not None else None
    sampler = None
    if node.config.get("parametric") is not None:
        from ..network.parametric import ParametricLink, ParametricSampler

        sampler = ParametricSampler(
            ParametricLink.from_dict(node.config["parametric"], link_name),
            np.random.default_rng(node.config["seed"]),
        )
    receive_phase = PHASES["controller" if link_name == "sc" else "actuator"]
    node.start()
    queue: list[tuple[int, int, Packet]] = []
    count = 0
    selector = node._selector
    end = node.scheduled(node.steps + 1, 0.0)
    period = -1
    while node.alive() and (time.monotonic_ns() < end or queue):
        now = time.monotonic_ns()
        if (now - node.t0) // node.period_ns != period:  # a fresh budget every period
            period, node._spent_ns = (now - node.t0) // node.period_ns, 0
        timeout = (queue[0][0] - now) / 1e9 if queue else 0.05
        if queue and timeout < 0.002:  # epoll rounds its timeout up to whole ms: sleep the rest exactly
            time.sleep(max(0.0, timeout))
        elif selector.select(min(timeout - 0.0015, 0.05) if queue else 0.05):
            for packet in node.receive(link, None):
                index, count = count, count + 1
                node.emit(
                    {
                        "event": "packet",
                        "index": index,
                        "link": link_name,
                        "seq": packet.seq,
                        "stamp": packet.stamp,
                        "sent_ns": packet.sent_ns,
                    }
                )
                if plan is not None:
                    target = int(plan[packet.seq]) if 0 <= packet.seq < plan.size else -1
                    if target < 0:
                        continue
                    when = node.scheduled(target, phase)
                else:
                    assert sampler is not None
                    delay = sampler.draw()
                    if delay is None:
                        continue
                    when = packet.sent_ns + int(delay * 1e9)
                heapq.heappush(queue, (when, index, packet))
        now = time.monotonic_ns()
        while queue and queue[0][0] <= now:
            when, index, packet = heapq.heappop(queue)
            # forwarded re-signed for the next hop: a datagram of the hop before cannot
            # reach the receiver past the relay
            node.send(link, packet.seq, packet.stamp, packet.payload, sent=packet.sent_ns)
            delivered = time.monotonic_ns()
            if plan is not None:
                # measured, not planned: the step whose delivery window [phase, phase + 1)
                # holds the forwarding time (a relay late by a period shows a longer delay)
                step = int(np.floor((delivered - node.t0) / node.period_ns - phase))
                is_late = delivered > node.scheduled(int(plan[packet.seq]), receive_phase)
            else:  # the first step whose receiving phase comes at or after the delivery
                step = int(np.ceil((delivered - node.t0) / node.period_ns - receive_phase))
                is_late = False
            node.emit(
                {
                    "event": "delivered",
                    "index": index,
                    "delivered_ns": delivered,
                    "delay_samples": max(step, packet.seq) - packet.seq,
                    "late": bool(is_late),
                }
            )
    return {}  # late deliveries are counted by the orchestrator from the "delivered" records


def _warm_up(scenario: Any) -> None:
    """Run each code path once before the start time, so that step 0 is not the one that
    pays for first calls (lazy imports, numpy's dispatch caches)."""
    decode(encode(0, 0, 0, 0, np.zeros(4), b"warm-up key 0123"), b"warm-up key 0123")  # hmac, numpy
    if scenario is None:
        return
    from ..sim.simulate import advance

    controller = scenario.controller()
    model = controller.law.prediction
    x = np.array(scenario.x0, dtype=float)
    advance(model.plant, scenario.true_plant or model.plant, x, np.zeros(model.m))
    controller.law.sequence(x)
    planner = controller.planner()
    if planner is not None:  # the first solve sets up the solver; prepare() what it may import
        planner.plan(x, None, np.zeros(model.m))
        planner.prepare()
    controller.equilibria(2)  # the reference's steady states


ROLES = {"plant": run_plant, "controller": run_controller, "actuator": run_actuator}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    role = argv[0]
    line = sys.stdin.readline()
    if not line:
        return 4  # the orchestrator went away before it sent the configuration
    config = json.loads(line)
    stream = sys.stdout
    try:  # room for a few periods of records, so a busy orchestrator never stalls a step
        fcntl.fcntl(stream.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
    except OSError:
        pass
    # the scenario and the law are built before the start time is set: no step waits on imports
    scenario = None if role == "relay" else _scenario(config)
    _warm_up(scenario)
    node = Node(config["name"], config, stream)
    try:
        if role == "relay":  # a relay needs no scenario
            totals = run_relay(node, None)
        else:
            assert scenario is not None
            totals = ROLES[role](node, scenario)
    except Exception as exc:  # report, and still end the stream
        print(
            f"cpsmc loop: the {node.role} node failed: {type(exc).__name__}: {exc}",
            file=sys.stderr,
            flush=True,
        )
        node.end({"error": f"{type(exc).__name__}: {exc}"})
        return 1
    node.end(totals)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
