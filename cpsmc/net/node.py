"""The processes of the real loop: ``python -m cpsmc.net ROLE CONFIG.json``.

Roles: ``plant`` (the simulated plant and its sensor, advanced at every period),
``controller`` (the law, closed form or QP, on the newest state it holds), ``actuator``
(logic ZOH and compensator), and ``relay`` (one per link: delays or drops datagrams).
They use the simulator's own objects: :func:`cpsmc.sim.simulate.advance`, the
:class:`~cpsmc.control.controller.Controller` and its planner, :class:`~cpsmc.model.prediction.
ErrorFeedback` and :class:`~cpsmc.control.compensator.Compensator`.

Start-up: a node binds ``127.0.0.1`` (its configured port, or any free one), prints
``{"port": P}`` on stdout, then reads one JSON line on stdin: the peers' ports and the
start time ``t0`` (``CLOCK_MONOTONIC`` ns, shared by all processes). Step ``k`` of a
node starts at ``t0 + (k + phase) period``: plant 0.0, S-C deliveries 0.05, controller
0.25, C-A deliveries 0.45, actuator 0.7. On SIGTERM or SIGINT, when its parent dies, or
past its time bound, a node stops, writes what it recorded (``ROLE.json``) and exits.
"""

from __future__ import annotations

import heapq
import json
import os
import selectors
import signal
import socket
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ..io.scenario import Scenario
from .packet import Link, Packet, Reason, decode, encode

PHASES = {"plant": 0.0, "sc": 0.05, "controller": 0.25, "ca": 0.45, "actuator": 0.7}
#: Fraction of the period a node's step may take before it counts as a deadline miss.
BUDGETS = {"plant": 0.25, "controller": 0.2, "actuator": 0.3}
LINK_OF = {"sc": Link.STATE, "ca": Link.SEQUENCE}
#: Names of the links in packets.parquet: sensor -> controller, controller -> actuator,
#: actuator -> plant (a direct wire, no relay).
LINK_NAMES = ("sc", "ca", "input")
#: How long (periods) the plant waits for u(k-1) past its phase before it holds the last
#: input, and past which a waited-for input counts as a deadline miss.
INPUT_GRACE, INPUT_LATE = 2.0, 0.1


class Node:
    """Socket, signals, the clock and the records every role shares."""

    def __init__(self, role: str, config: dict[str, Any]) -> None:
        self.role, self.config = role, config
        self.key = bytes.fromhex(config["key"]) if config.get("key") else None
        self.period_ns = int(round(config["period"] * 1e9))
        self.steps = int(config["steps"])
        self.stop = False
        self.parent = os.getppid()
        self.rejected: Counter[str] = Counter()
        self.rows: list[dict[str, Any]] = []  # rejected datagrams
        self.seen: set[tuple[int, int]] = set()
        self.timing: dict[str, list[int]] = {"scheduled": [], "started": [], "finished": []}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        port = int(config.get("port") or 0)
        try:
            self.sock.bind(("127.0.0.1", port))
        except OSError as exc:
            print(
                f"cpsmc loop: the {role} node cannot bind 127.0.0.1:{port}: {exc.strerror}; free the port or "
                "choose another --port-base",
                file=sys.stderr,
                flush=True,
            )
            raise SystemExit(3) from None
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self.sock, selectors.EVENT_READ)
        self._pending: list[Packet | Reason] = []
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        print(json.dumps({"port": self.sock.getsockname()[1]}), flush=True)
        line = sys.stdin.readline()
        if not line:
            raise SystemExit(4)  # the orchestrator went away during start-up
        start = json.loads(line)
        self.peers: dict[str, int] = start["peers"]
        self.t0 = int(start["t0"])
        # a hard bound: never outlive the run, whatever happens to the others
        self.deadline = self.t0 + (self.steps + 5) * self.period_ns + int(5e9)

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.stop = True

    def alive(self) -> bool:
        return not self.stop and os.getppid() == self.parent and time.monotonic_ns() < self.deadline

    def wait_until(self, when_ns: int) -> bool:
        """Sleep until ``when_ns``, taking in datagrams as they come (a flood must not fill
        the socket's buffer and push out a real packet); False if the node must stop."""
        while True:
            if not self.alive():
                return False
            left = when_ns - time.monotonic_ns()
            if left <= 0:
                return True
            if left > 1_500_000:  # epoll rounds up to whole ms: select for the coarse part
                if self._selector.select(min(left - 1_500_000, 50_000_000) / 1e9):
                    self._drain()
            else:
                time.sleep(left / 1e9)

    def _drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, OSError):
                return
            self._pending.append(decode(data, self.key))

    def scheduled(self, k: int, phase: float) -> int:
        return self.t0 + int(round((k + phase) * self.period_ns))

    def send(self, peer: str, link: Link, seq: int, stamp: int, payload: np.ndarray) -> int:
        sent = time.monotonic_ns()
        try:
            self.sock.sendto(
                encode(link, seq, stamp, sent, payload, self.key), ("127.0.0.1", self.peers[peer])
            )
        except OSError:
            self.rejected["send_failed"] += 1
        return sent

    def receive(self, link: Link, size: int | None) -> list[Packet]:
        """Every valid datagram waiting, of ``link`` and ``size`` values; the others are
        counted by reason and dropped."""
        self._drain()
        out: list[Packet] = []
        for item in self._pending:
            packet = self.check(item, link, size)
            if packet is not None:
                out.append(packet)
        self._pending.clear()
        return out

    def check(self, packet: Packet | Reason, link: Link, size: int | None) -> Packet | None:
        if isinstance(packet, Reason):
            self.reject(packet, None)
            return None
        reason = None
        if packet.link != link:
            reason = Reason.WRONG_LINK
        elif size is not None and packet.payload.size != size:
            reason = Reason.WRONG_SIZE
        elif (packet.link, packet.seq) in self.seen:
            reason = Reason.DUPLICATE
        if reason is not None:
            self.reject(reason, packet)
            return None
        self.seen.add((packet.link, packet.seq))
        return packet

    def reject(self, reason: Reason | str, packet: Packet | None) -> None:
        reason = reason.value if isinstance(reason, Reason) else reason
        self.rejected[reason] += 1
        if len(self.rows) < 100_000:  # a flood must not fill the memory
            self.rows.append(
                {
                    "node": self.role,
                    "link": None if packet is None else LINK_NAMES[packet.link],
                    "seq": None if packet is None else packet.seq,
                    "stamp": None if packet is None else packet.stamp,
                    "sent_ns": None if packet is None else packet.sent_ns,
                    "outcome": reason,
                }
            )

    def timed(self, k: int, phase: float) -> bool:
        when = self.scheduled(k, phase)
        if not self.wait_until(when):
            return False
        self.timing["scheduled"].append(when)
        self.timing["started"].append(time.monotonic_ns())
        return True

    def done_step(self) -> None:
        self.timing["finished"].append(time.monotonic_ns())

    def write(self, results: dict[str, Any]) -> None:
        out = Path(self.config["results"])
        payload = {
            "role": self.role,
            "rejected": dict(self.rejected),
            "rejected_rows": self.rows,
            "timing": self.timing,
            "stopped": self.stop,
            **results,
        }
        partial = out.with_suffix(".partial")
        partial.write_text(json.dumps(payload), encoding="utf-8")
        os.replace(partial, out)


def _scenario(config: dict[str, Any]) -> Any:
    from ..io.scenario import parse_scenario, tomllib

    scenario = parse_scenario(tomllib.loads(config["scenario"]), source="cpsmc loop", need_channel=False)
    if config.get("backend"):
        scenario = scenario.with_backend(config["backend"])
    return scenario


def run_plant(node: Node, scenario: Scenario) -> dict[str, Any]:
    from ..sim.simulate import advance

    controller = scenario.controller()
    model = controller.law.prediction.plant
    plant = scenario.true_plant if scenario.true_plant is not None else model
    n, m = model.n_states, model.n_inputs
    x = np.array(scenario.x0, dtype=float)
    u_before = np.zeros(m) if scenario.u_prev0 is None else np.array(scenario.u_prev0, dtype=float)
    xs, us = [x.tolist()], []
    inputs: dict[int, np.ndarray] = {}
    disturbance = None if node.config.get("disturbance") is None else np.asarray(node.config["disturbance"])
    late = missing = 0
    for k in range(node.steps + 1):
        if not node.timed(k, PHASES["plant"]):
            break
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
            if time.monotonic_ns() > node.scheduled(k, PHASES["plant"] + INPUT_LATE):
                late += 1
            u = inputs.pop(k - 1, None)
            if u is None:
                missing += 1
                u = u_before
            x, _ = advance(model, plant, x, u, None if disturbance is None else disturbance[k - 1])
            us.append(u.tolist())
            xs.append(x.tolist())
            u_before = u
            if not np.all(np.isfinite(x)):
                node.done_step()
                break
        if k < node.steps:
            node.send("sc", Link.STATE, k, k, np.concatenate([x, u_before]))
        node.done_step()
    return {"x": xs, "u": us, "input_late": late, "input_missing": missing, "n": n, "m": m}


def run_controller(node: Node, scenario: Scenario) -> dict[str, Any]:
    from ..model.prediction import ErrorFeedback
    from ..sim.simulate import advance

    controller = scenario.controller()
    law = controller.law
    model = law.prediction
    n, m, M = model.plant.n_states, model.m, model.M
    planner = controller.planner()
    feedback = ErrorFeedback(model, node.steps) if law.uses_error_feedback else None
    held: dict[int, np.ndarray] = {}
    newest = -1
    cached: tuple[int, np.ndarray | None] | None = None
    computed, sent, stale = 0, 0, 0
    newest_by_step: list[int] = []
    early: list[Packet] = []  # states stamped after this step: the controller runs late
    for j in range(node.steps):
        if not node.timed(j, PHASES["controller"]):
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
        newest_by_step.append(newest)
        if newest >= 0:
            if cached is None or cached[0] != newest:
                state = held[newest]
                x, u_prev = state[:n], state[n:]
                rows = 0
                while newest - 1 - rows in held:
                    rows += 1
                E = None if feedback is None else feedback.errors(newest, rows)
                if planner is None:
                    sequence: np.ndarray | None = law.sequence(x, E)
                else:
                    sequence, _, _ = planner.plan(x, E, u_prev)
                cached = (newest, sequence)
                computed += 1
            if cached[1] is not None:
                node.send("ca", Link.SEQUENCE, j, cached[0], np.asarray(cached[1]).reshape(-1))
                sent += 1
        node.done_step()
    return {
        "computed": computed,
        "sent": sent,
        "stale_states": stale,
        "newest_by_step": newest_by_step,
        "M": M,
    }


def run_actuator(node: Node, scenario: Scenario) -> dict[str, Any]:
    from ..control.compensator import Compensator, Selection

    controller = scenario.controller()
    model = controller.law.prediction
    M, m = model.M, model.m
    compensator = Compensator(M, m, controller.compensation)
    actuator = controller.constraints
    newest_seq, newest_seq_stamp = -1, -1
    applied, lumped, ca, selections, stale = [], [], [], [], 0
    early: list[Packet] = []  # sequences stamped after this step: the actuator runs late
    for k in range(node.steps):
        if not node.timed(k, PHASES["actuator"]):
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
        node.send("plant", Link.INPUT, k, k, np.asarray(u, dtype=float))
        applied.append(k - compensator.stamp if compensator.stamp >= 0 else -1)
        lumped.append(k - newest_seq_stamp if newest_seq_stamp >= 0 else -1)
        ca.append(k - newest_seq if newest_seq >= 0 else -1)
        selections.append(selection.value)
        node.done_step()
    counts = Counter(selections)
    return {
        "applied": applied,
        "lumped": lumped,
        "ca": ca,
        "stale_sequences": stale,
        "hold_last": counts.get(Selection.HOLD_LAST.value, 0),
        "zero_input": counts.get(Selection.ZERO.value, 0),
    }


def run_relay(node: Node, scenario: Scenario | None) -> dict[str, Any]:
    link_name = node.config["link"]
    link = LINK_OF[link_name]
    receiver = "controller" if link_name == "sc" else "actuator"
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
    queue: list[tuple[int, int, bytes]] = []
    records: list[dict[str, Any]] = []
    late = 0
    selector = node._selector
    end = node.scheduled(node.steps + 1, 0.0)
    while node.alive() and (time.monotonic_ns() < end or queue):
        now = time.monotonic_ns()
        timeout = (queue[0][0] - now) / 1e9 if queue else 0.05
        if queue and timeout < 0.002:  # epoll rounds its timeout up to whole ms: sleep the rest exactly
            time.sleep(max(0.0, timeout))
        elif selector.select(min(timeout - 0.0015, 0.05) if queue else 0.05):
            for packet in node.receive(link, None):
                row = {
                    "link": link_name,
                    "seq": packet.seq,
                    "stamp": packet.stamp,
                    "sent_ns": packet.sent_ns,
                    "delivered_ns": None,
                    "delay_samples": None,
                    "outcome": "dropped",
                }
                records.append(row)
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
                heapq.heappush(queue, (when, len(records) - 1, packet.raw))
        now = time.monotonic_ns()
        while queue and queue[0][0] <= now:
            when, index, data = heapq.heappop(queue)
            try:
                node.sock.sendto(data, ("127.0.0.1", node.peers[receiver]))
            except OSError:
                records[index]["outcome"] = "send_failed"
                continue
            delivered = time.monotonic_ns()
            row = records[index]
            row["delivered_ns"], row["outcome"] = delivered, "delivered"
            if plan is not None:
                # measured, not planned: the step whose delivery window [phase, phase + 1)
                # holds the forwarding time (a relay late by a period shows a longer delay)
                step = int(np.floor((delivered - node.t0) / node.period_ns - phase))
                late += delivered > node.scheduled(int(plan[row["seq"]]), receive_phase)
            else:  # the first step whose receiving phase comes at or after the delivery
                step = int(np.ceil((delivered - node.t0) / node.period_ns - receive_phase))
            row["delay_samples"] = max(step, row["seq"]) - row["seq"]
    return {"packets": records, "late": int(late)}


def _warm_up(scenario: Any) -> None:
    """Run each code path once before the start time, so that step 0 is not the one that
    pays for first calls (lazy imports, numpy's dispatch caches)."""
    decode(encode(0, 0, 0, 0, np.zeros(4), b"warm-up key 0123"), b"warm-up key 0123")
    if scenario is None:
        return
    from ..sim.simulate import advance

    controller = scenario.controller()
    model = controller.law.prediction
    x = np.array(scenario.x0, dtype=float)
    advance(model.plant, scenario.true_plant or model.plant, x, np.zeros(model.m))
    controller.law.sequence(x)
    planner = controller.planner()
    if planner is not None:  # the first solve imports and sets up the solver's checks
        planner.plan(x, None, np.zeros(model.m))


ROLES = {"plant": run_plant, "controller": run_controller, "actuator": run_actuator}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    role, path = argv[0], argv[1]
    config = json.loads(Path(path).read_text(encoding="utf-8"))
    # the scenario and the law are built before the start time is set: no step waits on imports
    scenario = None if role == "relay" else _scenario(config)
    _warm_up(scenario)
    node = Node(config.get("name", role), config)
    try:
        if role == "relay":  # a relay needs no scenario
            results = run_relay(node, None)
        else:
            assert scenario is not None
            results = ROLES[role](node, scenario)
    except Exception as exc:  # report, and still leave a result file
        print(
            f"cpsmc loop: the {node.role} node failed: {type(exc).__name__}: {exc}",
            file=sys.stderr,
            flush=True,
        )
        node.write({"error": f"{type(exc).__name__}: {exc}"})
        return 1
    node.write(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
