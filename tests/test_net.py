"""The real loop over UDP on loopback: the packet format, the link plans, and runs of the
five processes against the simulator, under faults."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from cpsmc import DelayChain, ProblemError, load_scenario, paper_scenario_path
from cpsmc.errors import TraceError
from cpsmc.network.channel import DelayTrace, logic_zoh
from cpsmc.network.parametric import GilbertElliott, ParametricLink, ParametricSampler
from cpsmc.realloop import (
    Faults,
    LoopError,
    LoopSettings,
    decode,
    encode,
    plan_from_link,
    plans_from_lumped,
    run_loop,
)
from cpsmc.realloop.links import fit_from_packets, measured_link_trace
from cpsmc.realloop.packet import HEADER, Role

from .conftest import assert_written_as, skip_unless_checked

KEY = bytes(range(32))


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(paper_scenario_path())


#: Every process this module's loops start inherits it: "none left" checks count this
#: run's nodes, orphans included, and not those of another suite on the same machine.
TAG = f"CPSMC_TEST_RUN=test_net-{os.getpid()}-{time.monotonic_ns()}".encode()


@pytest.fixture(autouse=True)
def _tag_the_nodes(monkeypatch):
    name, value = TAG.decode().split("=", 1)
    monkeypatch.setenv(name, value)


def _node_processes(parent=None):
    """PIDs of live node processes of this module's loops (``python -m cpsmc.realloop ROLE``, or
    a C node), found by the tag in their environment, of ``parent`` only when given."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as handle:
                    argv = handle.read().split(b"\0")
                with open(f"/proc/{entry}/stat", "rb") as handle:
                    ppid = int(handle.read().rsplit(b")", 1)[1].split()[1])
                with open(f"/proc/{entry}/environ", "rb") as handle:
                    tagged = TAG in handle.read().split(b"\0")
            except (OSError, ValueError, IndexError):
                continue
            node = b"cpsmc.realloop" in argv or any(b"c_node" in word for word in argv[:1])
            if tagged and node and (parent is None or ppid == parent):
                found.append(int(entry))
    return found


def test_the_packet_format_round_trips_and_rejects_every_bad_datagram():
    payload = np.array([1.5, -2.0, 3e-300])
    run, hop = bytes(range(16)), (Role.CONTROLLER, Role.CA)
    for key in (None, KEY):
        data = encode(1, 7, 5, 123456789, payload, key, run=run, hop=hop)
        packet = decode(data, key, run=run, hop=hop, size=3)
        assert (packet.link, packet.seq, packet.stamp, packet.sent_ns) == (1, 7, 5, 123456789)
        assert (packet.source, packet.destination) == hop
        np.testing.assert_array_equal(packet.payload, payload)
        # the run and the hop are checked (and, with a key, authenticated)
        assert decode(data, key, run=bytes(16), hop=hop) == "wrong_run"
        assert decode(data, key, run=run, hop=(Role.CA, Role.ACTUATOR)) == "wrong_hop"
        assert decode(data, key, run=run, hop=hop, size=4) == "wrong_size"
    # a genuine state datagram forwarded straight to the controller is another hop's
    state = encode(0, 3, 3, 0, payload, KEY, run=run, hop=(Role.PLANT, Role.SC))
    assert decode(state, KEY, run=run, hop=(Role.SC, Role.CONTROLLER)) == "wrong_hop"
    # a hop that does not carry the link it claims
    assert decode(encode(2, 0, 0, 0, payload, KEY, run=run, hop=hop), KEY) == "wrong_link"
    # with a key, the run and hop bytes are under the tag: rewriting them breaks it
    rewritten = bytearray(encode(1, 7, 5, 0, payload, KEY, run=run, hop=hop))
    rewritten[12:28] = bytes(16)
    assert decode(bytes(rewritten), KEY, run=bytes(16), hop=hop) == "bad_tag"
    good = encode(0, 1, 1, 1, payload)
    assert decode(good[:10]) == "truncated"
    assert decode(b"XXXX" + good[4:]) == "bad_magic"
    assert decode(good[:4] + bytes([1]) + good[5:]) == "bad_version"
    assert decode(good[:5] + bytes([9]) + good[6:]) == "bad_link"
    assert decode(good + b"\0") == "bad_length"
    assert decode(good, KEY) == "unsigned"
    signed = bytearray(encode(0, 1, 1, 1, payload, KEY))
    signed[HEADER.size] ^= 1  # one flipped bit of the payload
    assert decode(bytes(signed), KEY) == "bad_tag"
    assert decode(encode(0, 1, 1, 1, payload, b"another key of sixteen"), KEY) == "bad_tag"
    assert decode(encode(0, 1, 1, 1, np.array([np.nan]))) == "not_finite"
    assert decode(b"") == "truncated"


def test_a_link_plan_realizes_its_trace_and_the_lumped_plans_the_applied_delay():
    rng = np.random.default_rng(3)
    chain = DelayChain(2, 2, load_scenario(paper_scenario_path()).network.sc.P)
    tau = chain.sample(400, rng)
    target = plan_from_link(tau)
    for k in range(400):  # the receiver holds the newest packet delivered by step k
        assert max(j for j in range(400) if 0 <= target[j] <= k) == k - tau[k]
    lumped = logic_zoh(rng.integers(0, 6, 400))
    sc, ca = plans_from_lumped(lumped)
    newest_state = np.maximum.accumulate(np.where(sc >= 0, np.arange(400), -1))  # controller: newest stamp
    for k in range(400):
        delivered = [j for j in range(400) if 0 <= ca[j] <= k]
        assert newest_state[max(delivered)] == k - lumped[k]


def test_gilbert_elliott_loss_runs_are_geometric():
    sampler = ParametricSampler(
        ParametricLink(0.001, 0.0005, GilbertElliott(0.05, 0.25)), np.random.default_rng(1)
    )
    lost = np.array([sampler.draw() is None for _ in range(60000)])
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]]))))[::2]
    assert runs.mean() == pytest.approx(1 / 0.25, rel=0.05)  # geometric with p = p_bg
    for length in (1, 2, 3):  # P(run = L) = p (1 - p)^(L - 1)
        assert np.mean(runs == length) == pytest.approx(0.25 * 0.75 ** (length - 1), abs=0.02)
    assert lost.mean() == pytest.approx(0.05 / (0.05 + 0.25), abs=0.01)  # stationary share of Bad
    with pytest.raises(ProblemError, match="p_gb = 1.5 but must be a probability"):
        GilbertElliott(1.5, 0.2)


@pytest.fixture(scope="module")
def trace_run(scenario, tmp_path_factory):
    """A trace-driven run, signed, flooded from a foreign address with datagrams that would
    pass every check, and sent forgeries, replays and misroutes from each peer's own
    address."""
    delays = scenario.simulate(rng=5, delay_free_reference=False).delay_applied[:150]
    out = tmp_path_factory.mktemp("trace")
    summary = run_loop(
        scenario,
        out,
        delays=delays,
        settings=LoopSettings(period=0.01, key=KEY, faults=Faults(flood_rate=1500.0, forge_rate=1500.0)),
    )
    return delays, out, summary


@pytest.mark.slow
def test_a_trace_driven_run_is_the_simulator(scenario, trace_run):
    delays, out, summary = trace_run
    data = np.load(out / "trajectory.npz")
    reference = scenario.simulate(trace=DelayTrace.from_lumped(delays), delay_free_reference=False)
    assert all(node["exit"] == 0 for node in summary["nodes"].values())
    assert summary["complete"] or summary["deadline_misses"] > 0  # a step without a sequence was late
    # an overloaded machine can make the actuator miss the plant altogether (recorded); the
    # replay property is then not defined for this run
    # not replayable only for a reason the summary states: a late step (which also changes
    # what the error feedback saw) or an input that never came
    assert summary["replayable"] or summary["deadline_misses"] > 0 or summary["events"]["zero_input"] > 0
    for key in ("t", "x", "u", "s", "delay_lumped", "delay_applied"):
        assert data[key].shape == getattr(reference, key).shape, key
    # a late step may make the actuator apply another delay (then only the replay below
    # holds); whenever the links realized the trace, the run is the simulator
    exact = summary["deadline_misses"] == 0 or np.array_equal(data["delay_applied"], delays)
    if exact:
        np.testing.assert_array_equal(data["delay_applied"], delays)
        np.testing.assert_allclose(data["x"], reference.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(data["u"], reference.u, rtol=0, atol=1e-9)
    if summary["replayable"]:
        replay = scenario.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(out / "delays.txt", dtype=int)),
            delay_free_reference=False,
        )
        np.testing.assert_allclose(data["x"], replay.x, rtol=0, atol=1e-9)
    skip_unless_checked(summary, exact or summary["replayable"], "equality with the simulator or its replay")


@pytest.mark.slow
def test_a_flood_and_forged_datagrams_change_nothing(trace_run):
    delays, out, summary = trace_run
    rejected = summary["rejected"]
    for node in ("plant", "sc", "controller", "ca", "actuator"):
        # every node was sent forged tags, replays of another run and misroutes by its peer's
        # socket, and counted each by reason
        assert set(rejected[node]) == {"bad_tag", "wrong_run", "wrong_hop"}, (node, rejected[node])
        assert min(rejected[node].values()) > 0
    # the flood from a foreign address held this run's nonce, real hops and the key's tag:
    # had one reached a node it would have been accepted or counted as replayed; the
    # connected sockets dropped them all in the kernel
    assert summary["faults"]["flood_rate"] == 1500.0
    table = pq.read_table(out / "packets.parquet").to_pylist()
    assert {row["outcome"] for row in table} >= {"delivered", "dropped", "bad_tag", "wrong_run", "wrong_hop"}
    assert set(table[0]) == {
        "node",
        "link",
        "seq",
        "stamp",
        "sent_ns",
        "delivered_ns",
        "delay_samples",
        "outcome",
        "late",
    }
    dropped = [row for row in table if row["outcome"] != "delivered"]
    assert all(
        row["delivered_ns"] is None and row["delay_samples"] is None and row["late"] is None
        for row in dropped
    )
    assert all(isinstance(row["late"], bool) for row in table if row["outcome"] == "delivered")
    # every rejected datagram is a row, or counted as omitted from the log
    for node, counts in rejected.items():
        rows = sum(1 for row in table if row["node"] == node and row["outcome"] in counts)
        assert rows + summary["rejected_rows_omitted"][node] == sum(counts.values()), node


@pytest.mark.slow
def test_a_chain_driven_run_replays_and_its_packets_recover_the_chains(scenario, tmp_path):
    steps = 4000
    summary = run_loop(scenario, tmp_path, steps=steps, seed=11, settings=LoopSettings(period=0.004))
    assert_written_as(
        json.loads((tmp_path / "summary.json").read_text()), "cpsmc.realloop.record.LoopSummary"
    )
    data = np.load(tmp_path / "trajectory.npz")
    # at 4 ms per step a shared machine misses some deadlines: the run is real, the checks
    # are the replay (when no input went missing) and the links' statistics
    assert summary["mode"] == "Markov chains" and all(n["exit"] == 0 for n in summary["nodes"].values()), (
        summary["nodes"]
    )
    if summary["replayable"]:
        replay = scenario.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(tmp_path / "delays.txt", dtype=int)),
            delay_free_reference=False,
        )
        np.testing.assert_allclose(data["x"], replay.x, rtol=0, atol=1e-9)
    rows = pq.read_table(tmp_path / "packets.parquet").to_pylist()
    late_relays = []
    for name, chain in (("ca", scenario.network.ca), ("sc", scenario.network.sc)):
        trace = measured_link_trace(rows, name, steps)
        assert trace.size >= steps - 5
        estimate, forbidden = fit_from_packets(trace, chain.tau_max, chain.rho_max)
        # a relay late by a whole period shows a transition the chain forbids, and only
        # where the summary counted late deliveries; how many depends on the machine's load,
        # so the statistics are held to the chain only when the relay kept every deadline
        late = summary["deadline_misses_per_node"][name]
        assert forbidden == 0 or late > 0, (name, forbidden)
        distance = (
            0.5 * np.abs(estimate.chain.stationary_distribution() - chain.stationary_distribution()).sum()
        )
        if late == 0:
            assert forbidden == 0 and distance <= 0.02, (name, forbidden, distance)
        else:
            late_relays.append(name)
    skip_unless_checked(
        summary,
        summary["replayable"] and not late_relays,
        "the replay equality and the statistics of every link"
        + (f" (relays {', '.join(late_relays)} were late)" if late_relays else ""),
    )


def test_the_fit_from_packets_skips_what_the_model_forbids():
    trace = np.array([0, 1, 2, 3, 3, 0, 1, 0, 0, 1, 2, 0])  # 3 -> 3: a late packet, not a chain move
    estimate, forbidden = fit_from_packets(trace, 2, 2)
    assert forbidden == 1 and estimate.counts.sum() == trace.size - 2
    assert estimate.counts[3, 3] == 0 and estimate.counts[0, 1] == 3 and estimate.counts[3, 0] == 1


@pytest.mark.slow
def test_parametric_links_lose_packets_as_their_gilbert_elliott_draws_say(scenario, tmp_path):
    """The relay draws one loss decision per packet it receives, from its own seeded
    generator: the outcomes in packets.parquet are those draws, replayed here from the same
    seed, whatever the machine's load (which packets were sent can change under load; what
    the relay does with each does not). The draws' burst statistics are the sampler's,
    checked on 60 000 draws above."""
    from cpsmc.realloop.loop import NODES

    model = {
        "ca": {"delay": 0.0005, "jitter": 0.0003, "p_gb": 0.1, "p_bg": 0.4},
        "sc": {"delay": 0.0, "jitter": 0.0, "p_gb": 0.0, "p_bg": 1.0},
    }
    summary = run_loop(scenario, tmp_path, parametric=model, steps=2500, settings=LoopSettings(period=0.002))
    assert summary["mode"] == "parametric"
    rows = pq.read_table(tmp_path / "packets.parquet").to_pylist()
    ca = [r for r in rows if r["node"] == "ca"]  # in the order the relay received them
    sampler = ParametricSampler(
        ParametricLink.from_dict(model["ca"], "ca"),
        np.random.default_rng([summary["seed"], list(NODES).index("ca")]),
    )
    drawn = np.array([sampler.draw() is None for _ in ca])
    dropped = np.array([r["outcome"] == "dropped" for r in ca])
    assert drawn.sum() > 100  # bursts happened
    assert np.all(dropped[drawn])  # every drawn loss is a dropped packet
    # a drawn delivery is delivered, but for packets still queued when the relay stopped
    late = np.flatnonzero(dropped & ~drawn)
    assert late.size <= 3 and np.all(late >= len(ca) - 3), late
    sc_rows = [r for r in rows if r["node"] == "sc"]
    assert all(r["outcome"] == "delivered" for r in sc_rows)  # a lossless link


@pytest.mark.slow
def test_killing_the_controller_leaves_the_actuator_on_its_last_sequence(scenario, tmp_path):
    delays = np.zeros(200, dtype=int)
    summary = run_loop(
        scenario,
        tmp_path,
        delays=delays,
        settings=LoopSettings(period=0.01, faults=Faults(kill_at=60)),
    )
    data = np.load(tmp_path / "trajectory.npz")
    assert summary["nodes"]["controller"]["exit"] == -signal.SIGKILL
    assert not summary["complete"] and summary["nodes"]["actuator"]["exit"] == 0
    applied = data["delay_applied"]
    stamps = np.arange(200) - applied
    last = int(stamps.max())  # the stamp of the last sequence the controller sent
    assert 0 < last <= 62  # killed at step 60.4: a loaded machine may have let it lag behind
    after = np.arange(int(np.flatnonzero(stamps == last)[0]), 200)
    np.testing.assert_array_equal(applied[after], after - last)  # the rest of it, then older and older
    M = scenario.M
    assert summary["events"]["hold_last"] == 200 - (last + M)  # entries 0..M-1, then the last one held
    held = data["u"][last + M - 1 :]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    assert np.all(np.isfinite(data["x"]))
    assert not _node_processes()


def test_a_node_that_cannot_bind_says_so_and_nothing_is_left(scenario, tmp_path):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    port = blocker.getsockname()[1]
    try:
        with pytest.raises(LoopError, match=f"the controller node cannot bind 127.0.0.1:{port}: .*in use"):
            run_loop(
                scenario,
                tmp_path,
                delays=np.zeros(20, dtype=int),
                settings=LoopSettings(period=0.01, port_base=port - 2),
            )
    finally:
        blocker.close()
    time.sleep(0.2)
    assert not _node_processes()


@pytest.mark.slow
def test_sigterm_stops_the_loop_cleanly_and_keeps_what_was_done(tmp_path):
    out = tmp_path / "run"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cpsmc",
            "loop",
            str(paper_scenario_path()),
            "--steps",
            "2000",
            "--period",
            "0.005",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert process.stderr is not None
    first = process.stderr.readline()  # blocks until every node is up
    assert "cpsmc: loop started on 127.0.0.1" in first, first
    assert len(_node_processes()) == 5
    time.sleep(3.0)  # 1 s to the start time, then about 400 steps
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 128 + signal.SIGTERM, err
    assert "interrupted" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False
    assert 0 < np.isfinite(np.load(out / "trajectory.npz")["u"][:, 0]).sum() < 2000
    time.sleep(0.2)
    assert not _node_processes()


def test_bad_arguments_are_refused_before_any_process_starts(scenario, tmp_path):
    from cpsmc.cli.main import main

    with pytest.raises(ProblemError, match="give one of delays, link_delays and parametric"):
        run_loop(scenario, tmp_path, delays=[0, 1], link_delays=([0], [0]))
    with pytest.raises(ProblemError, match="key must hold at least 16 bytes"):
        run_loop(scenario, tmp_path, delays=[0, 1], settings=LoopSettings(key=b"short"))
    with pytest.raises(ProblemError, match="period = -1 but must be a finite number > 0"):
        run_loop(scenario, tmp_path, delays=[0, 1], settings=LoopSettings(period=-1))
    with pytest.raises(TraceError, match=r"^delays\[2\] = 5 > k = 2"):
        run_loop(scenario, tmp_path, delays=[0, 1, 5])
    with pytest.raises(ProblemError, match="kill_at = 9 but the run has steps 0..2"):
        run_loop(scenario, tmp_path, delays=[0, 1, 2], settings=LoopSettings(faults=Faults(kill_at=9)))
    with pytest.raises(
        ProblemError, match="period = 1e[+]06 s but the real loop takes at most 10 s per step"
    ):
        run_loop(scenario, tmp_path, delays=[0, 1], settings=LoopSettings(period=1e6))
    with pytest.raises(ProblemError, match="kill_node = 'sensor'; choose one of plant, sc, controller"):
        Faults(kill_at=1, kill_node="sensor")
    with pytest.raises(ProblemError, match="flood_rate = nan but must be a finite number"):
        Faults(flood_rate=float("nan"))
    with pytest.raises(ProblemError, match="port_base = 65532: the five nodes need ports up to 65536"):
        run_loop(scenario, tmp_path, delays=[0, 1], settings=LoopSettings(port_base=65532))
    assert (
        main(
            [
                "loop",
                str(paper_scenario_path()),
                "--delays",
                "x.txt",
                "--steps",
                "5",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert not _node_processes() and not any(tmp_path.iterdir())


@pytest.mark.slow
def test_per_link_traces_and_a_qp_backend(tmp_path):
    """Given per-link traces, the actuator applies their timestamp composition (with the
    logic ZOH), and the constrained controller (DAQP) plans as in the simulator."""
    from cpsmc import Network

    scenario = load_scenario(paper_scenario_path(constrained=True))
    rng = np.random.default_rng(4)
    ca, sc = scenario.network.ca.sample(120, rng), scenario.network.sc.sample(120, rng)
    summary = run_loop(
        scenario, tmp_path, link_delays=(ca, sc), settings=LoopSettings(period=0.01, backend="daqp")
    )
    data = np.load(tmp_path / "trajectory.npz")
    assert summary["mode"] == "per-link traces" and all(
        node["exit"] == 0 for node in summary["nodes"].values()
    )
    assert summary["complete"] or summary["deadline_misses"] > 0, (summary["events"], summary["nodes"])
    timestamped = Network(scenario.network.ca, scenario.network.sc, "timestamp").trace_from_links(ca, sc)
    controller = scenario.with_backend("daqp").controller()
    if summary["deadline_misses"] == 0:  # every packet on time: the receivers saw the traces
        np.testing.assert_array_equal(data["delay_ca"], ca)
        np.testing.assert_array_equal(data["delay_sc"], sc)
    exact = summary["deadline_misses"] == 0 or np.array_equal(data["delay_applied"], timestamped.applied)
    if exact:
        np.testing.assert_array_equal(data["delay_applied"], timestamped.applied)
        reference = scenario.with_backend("daqp").simulate(
            controller, trace=timestamped, delay_free_reference=False
        )
        np.testing.assert_allclose(data["x"], reference.x, rtol=0, atol=1e-9)
    assert np.all(np.abs(data["u"]) <= 40 + 1e-9)  # the limits of the constrained example
    skip_unless_checked(summary, exact, "equality with the simulator on the traces")


@pytest.mark.slow
def test_a_disturbed_run_draws_the_simulators_disturbance(scenario, tmp_path):
    from cpsmc import Disturbance

    disturbed = scenario.with_overrides(disturbance=Disturbance("gaussian", 1e-3))
    delays = disturbed.simulate(rng=9, delay_free_reference=False).delay_applied[:100]
    summary = run_loop(disturbed, tmp_path, delays=delays, seed=4, settings=LoopSettings(period=0.01))
    data = np.load(tmp_path / "trajectory.npz")
    assert summary["seed"] == 4
    # not replayable only for a reason the summary states: a late step (which also changes
    # what the error feedback saw, or let the first sequence come after step 0) or an input
    # that never came
    assert summary["replayable"] or summary["deadline_misses"] > 0 or summary["events"]["zero_input"] > 0
    if summary["replayable"]:
        reference = disturbed.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(tmp_path / "delays.txt", dtype=int)),
            rng=4,
            delay_free_reference=False,
        )  # cpsmc simulate --delays .. --seed 4
        np.testing.assert_allclose(data["x"], reference.x, rtol=0, atol=1e-12)
    undisturbed = scenario.simulate(trace=DelayTrace.from_lumped(delays), delay_free_reference=False)
    assert np.max(np.abs(data["x"][50:] - undisturbed.x[50:])) > 1e-4  # the disturbance is there
    skip_unless_checked(summary, summary["replayable"], "the replay equality")


@pytest.mark.slow
def test_killed_nodes_leave_the_steps_they_completed(scenario, tmp_path):
    """The nodes stream every step: SIGKILL of the plant keeps its 60 steps, which replay
    through delays.txt; SIGKILL of the actuator keeps the delays it applied."""
    delays = np.zeros(120, dtype=int)
    summary = run_loop(
        scenario,
        tmp_path / "plant",
        delays=delays,
        settings=LoopSettings(period=0.01, faults=Faults(kill_at=60, kill_node="plant")),
    )
    data = np.load(tmp_path / "plant" / "trajectory.npz")
    assert summary["nodes"]["plant"]["exit"] == -signal.SIGKILL and not summary["complete"]
    done = int(np.isfinite(data["x"]).all(axis=1).sum())
    # killed at step 60's time: how far a loaded machine let the plant get is not the point;
    # that every completed step is kept, and nothing after it, is
    assert 0 < done <= 62 and np.isfinite(data["x"][:done]).all() and np.isnan(data["x"][done:]).all()
    # the replay covers the completed steps, and says so
    assert (
        summary["replay"]["steps"] == done - 1 or summary["events"]["zero_input"] > 0
    )  # a late first sequence: no replay
    plant_replayed = summary["replayable"]
    if plant_replayed:
        replay = scenario.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(tmp_path / "plant" / "delays.txt", dtype=int)),
            delay_free_reference=False,
        )
        np.testing.assert_allclose(data["x"][:done], replay.x[:done], rtol=0, atol=1e-9)
    summary = run_loop(
        scenario,
        tmp_path / "actuator",
        delays=delays,
        settings=LoopSettings(period=0.01, faults=Faults(kill_at=60, kill_node="actuator")),
    )
    assert summary["nodes"]["actuator"]["exit"] == -signal.SIGKILL
    written = np.atleast_1d(np.loadtxt(tmp_path / "actuator" / "delays.txt", dtype=int, ndmin=1))
    assert written.size <= 62  # the steps it applied before it died, and none after
    # every step it ran is written, unless the first sequence came after step 0 on a loaded
    # machine (a lumped trace cannot say "no sequence yet": delays.txt is then empty)
    assert written.size > 0 or summary["events"]["zero_input"] > 0
    # once the actuator is dead the plant and the sc relay miss every later step (no input
    # comes): the delays it applied are the trace's when nothing on the way to it was late
    # before, the relays' datagrams of those steps and the controller's and its own steps
    relayed = pq.read_table(tmp_path / "actuator" / "packets.parquet").to_pylist()
    before = [row for row in relayed if row["link"] in ("sc", "ca") and row["seq"] < 60]
    misses = summary["deadline_misses_per_node"]
    on_time = (
        misses["controller"] == misses["actuator"] == 0
        and len(before) == 120
        and all(row["outcome"] == "delivered" and row["late"] is False for row in before)
    )
    if on_time:
        np.testing.assert_array_equal(written, delays[: written.size])
    assert not _node_processes()
    skip_unless_checked(
        summary,
        plant_replayed and on_time,
        "the plant's replay and the actuator's delays",
    )


@pytest.mark.slow
def test_the_key_and_the_run_nonce_never_touch_the_disk(scenario, tmp_path):
    """Nothing of the run goes to the system's temp folder, the key is on no node's
    command line, and each run draws a fresh nonce (two runs of one seed differ in it)."""
    import tempfile

    key = os.urandom(32)
    before = set(os.listdir(tempfile.gettempdir()))
    seen: dict[str, bytes] = {}

    def inspect(ports, t0):
        for pid in _node_processes():
            with open(f"/proc/{pid}/cmdline", "rb") as handle:
                seen[str(pid)] = handle.read()

    run_loop(
        scenario,
        tmp_path / "run",
        delays=np.zeros(10, dtype=int),
        settings=LoopSettings(period=0.01, key=key, on_start=inspect),
    )
    assert len(seen) == 5 and not any(key.hex().encode() in line for line in seen.values())
    assert not [name for name in set(os.listdir(tempfile.gettempdir())) - before if "cpsmc" in name]
    for path in (tmp_path / "run").rglob("*"):
        if path.is_file():
            assert key.hex().encode() not in path.read_bytes() and key not in path.read_bytes(), path


@pytest.mark.slow
def test_the_port_range_ends_at_65535_and_a_scenario_without_chains_runs_a_trace(tmp_path):
    from cpsmc.cli.main import main

    scenario = load_scenario(paper_scenario_path())
    try:  # the five ports 65531..65535 are valid (a taken one is a clean error)
        summary = run_loop(
            scenario,
            tmp_path / "ports",
            delays=np.zeros(5, dtype=int),
            settings=LoopSettings(period=0.01, port_base=65531),
        )
        assert summary["nodes"]["actuator"]["exit"] == 0
    except LoopError as exc:
        assert "cannot bind" in str(exc)
    text = paper_scenario_path().read_text()
    bare = tmp_path / "bare.toml"  # the example without its [channel] tables
    bare.write_text(text[: text.index("[channel]")] + text[text.index("[simulation]") :])
    trace = tmp_path / "d.txt"
    trace.write_text("0\n1\n1\n0\n0\n")
    assert (
        main(["loop", str(bare), "--delays", str(trace), "--period", "0.01", "--out", str(tmp_path / "a")])
        == 0
    )
    assert main(["loop", str(bare), "--period", "0.01", "--out", str(tmp_path / "b")]) == 2
    assert not (tmp_path / "b").exists()


def test_sigint_during_start_up_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "run"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cpsmc",
            "loop",
            str(paper_scenario_path()),
            "--steps",
            "50",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while len(_node_processes(process.pid)) < 5 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.02)  # this loop's nodes exist and are importing: start-up
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    if "loop started" in err:  # the start came first on a fast machine: then it is a stop
        assert process.returncode == 130
    else:
        assert process.returncode == 130, err
        assert "interrupted during start-up" in err and not out.exists()
    time.sleep(0.2)
    assert not _node_processes()  # every node, orphans too: none outlived the loop


@pytest.mark.slow
def test_a_c_a_delay_above_a_period_completes_and_says_why_it_does_not_replay(tmp_path, capsys):
    """The first sequence reaches the actuator after step 0 whatever the load: the run is
    complete (exit 0), delays.txt holds nothing a replay would misread, and one line says
    why it does not replay."""
    from cpsmc.cli.main import main

    model = tmp_path / "links.toml"
    model.write_text("[ca]\ndelay = 0.015\njitter = 0.0\n[sc]\ndelay = 0.0\njitter = 0.0\n")
    out = tmp_path / "run"
    args = [
        "loop",
        str(paper_scenario_path()),
        "--parametric",
        str(model),
        "--steps",
        "40",
        "--period",
        "0.01",
    ]
    assert main([*args, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "delays.txt does not replay this run: no sequence had reached the actuator at step 0" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and not summary["replayable"] and summary["events"]["zero_input"] >= 1
    assert (out / "delays.txt").read_text() == ""


@pytest.mark.parametrize("nodes", ["c", "all-c"])
@pytest.mark.slow
def test_c_nodes_run_the_loop_as_the_python_nodes_and_reject_what_they_reject(scenario, tmp_path, nodes):
    """The controller and the actuator in C (``--nodes c``; every node with ``all-c``),
    signed, sent forgeries, replays of another run and misroutes from their peers'
    sockets: the same run as the simulator (to the rounding of the generated sums)
    whenever the links realized the trace, each forgery counted by reason, the run
    replayable or not for a reason it states."""
    delays = scenario.simulate(rng=5, delay_free_reference=False).delay_applied[:120]
    summary = run_loop(
        scenario,
        tmp_path,
        delays=delays,
        settings=LoopSettings(period=0.01, key=KEY, nodes=nodes, faults=Faults(forge_rate=1000.0)),
    )
    in_c = [name for name, program in summary["node_programs"].items() if program == "c"]
    assert in_c == (
        ["controller", "actuator"] if nodes == "c" else ["plant", "sc", "controller", "ca", "actuator"]
    )
    assert all(node["exit"] == 0 for node in summary["nodes"].values())
    for node in in_c:
        assert set(summary["rejected"][node]) == {"bad_tag", "wrong_run", "wrong_hop"}, summary["rejected"][
            node
        ]
    data = np.load(tmp_path / "trajectory.npz")
    simulated = scenario.simulate(trace=DelayTrace.from_lumped(delays), delay_free_reference=False)
    exact = summary["deadline_misses"] == 0 or np.array_equal(data["delay_applied"], delays)
    if exact:
        np.testing.assert_array_equal(data["delay_applied"], delays)
        np.testing.assert_allclose(data["x"], simulated.x, rtol=0, atol=1e-12)
    assert summary["replayable"] or summary["deadline_misses"] > 0 or summary["events"]["zero_input"] > 0
    if summary["replayable"]:
        replay = scenario.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(tmp_path / "delays.txt", dtype=int)),
            delay_free_reference=False,
        )
        np.testing.assert_allclose(data["x"], replay.x, rtol=0, atol=1e-12)
    table = pq.read_table(tmp_path / "packets.parquet").to_pylist()
    assert {row["outcome"] for row in table if row["node"] == "controller"} >= {"bad_tag", "wrong_run"}
    skip_unless_checked(summary, exact or summary["replayable"], "equality with the simulator or its replay")


def test_c_nodes_refuse_what_they_do_not_run_before_any_process(scenario, tmp_path):
    from cpsmc import InputConstraints

    limited = scenario.with_overrides(constraints=InputConstraints(2, -40.0, 40.0))
    with pytest.raises(ProblemError, match=r"--nodes c runs the closed form: \[constraints\]"):
        run_loop(limited, tmp_path / "a", delays=[0, 1], settings=LoopSettings(nodes="c"))
    with pytest.raises(ProblemError, match="nodes = 'rust' but must be 'python', 'c' or 'all-c'"):
        run_loop(scenario, tmp_path / "b", delays=[0, 1], settings=LoopSettings(nodes="rust"))
    # a key longer than the C nodes take was accepted and the nodes exited with status 4
    with pytest.raises(ProblemError, match="--key has 300 bytes but the C nodes take at most 256"):
        run_loop(scenario, tmp_path / "c", delays=[0, 1], settings=LoopSettings(nodes="c", key=bytes(300)))
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())


def test_a_c_node_refuses_a_period_that_would_overflow_its_clock(scenario, tmp_path):
    """A configuration with a period of 9e18 ns made the node's deadline overflow (UBSan)
    and hang; it is refused with a message, before the node waits for anything."""
    from cpsmc.realloop.c_nodes import build_c_nodes

    program = build_c_nodes(scenario)
    line = f"controller 0 1 10 9000000000000000000 - {'00' * 16} 0\n"
    done = subprocess.run([str(program)], input=line, capture_output=True, text=True, timeout=30)
    assert done.returncode == 4 and "period 9000000000000000000 ns must be in (0, 10000000000]" in done.stderr


@pytest.mark.slow
def test_realtime_c_nodes_say_whether_they_were_granted_sched_fifo(scenario, tmp_path):
    summary = run_loop(
        scenario,
        tmp_path,
        delays=[0, 1, 1, 0, 0, 1],
        settings=LoopSettings(period=0.01, nodes="c", realtime=True),
    )
    # granted to root or with CAP_SYS_NICE, refused otherwise: either way said, and the run is the run
    assert set(summary["realtime"]) == {"controller", "actuator"}
    assert all(isinstance(v, bool) for v in summary["realtime"].values())
    assert all(node["exit"] == 0 for node in summary["nodes"].values())
    with pytest.raises(ProblemError, match="realtime asks the C nodes for SCHED_FIFO"):
        run_loop(scenario, tmp_path / "p", delays=[0, 1], settings=LoopSettings(realtime=True))


@pytest.mark.slow
def test_a_burst_of_recorded_datagrams_holds_back_no_genuine_state(scenario, tmp_path):
    """2000 datagrams of another run sent at once at t0 from the S-C relay's own socket:
    every one the kernel let through is counted as ``wrong_run``, most of them past the
    junk budget (compared, counted, not logged); when no step was late the links realized
    the trace, so no genuine state waited behind the junk."""
    delays = scenario.simulate(rng=5, delay_free_reference=False).delay_applied[:120]
    summary = run_loop(
        scenario, tmp_path, delays=delays, settings=LoopSettings(period=0.01, faults=Faults(burst=2000))
    )
    assert summary["faults"]["burst_sent"] == 2000 and summary["faults"]["burst_node"] == "controller"
    counted = summary["rejected"]["controller"]
    assert set(counted) == {"wrong_run"} and 0 < counted["wrong_run"] <= 2000
    logged = [
        row
        for row in pq.read_table(tmp_path / "packets.parquet").to_pylist()
        if row["node"] == "controller" and row["outcome"] == "wrong_run"
    ]
    assert len(logged) + summary["rejected_rows_omitted"]["controller"] == counted["wrong_run"]
    data = np.load(tmp_path / "trajectory.npz")
    exact = summary["deadline_misses"] == 0
    if exact:
        np.testing.assert_array_equal(data["delay_applied"], delays)
        simulated = scenario.simulate(trace=DelayTrace.from_lumped(delays), delay_free_reference=False)
        np.testing.assert_allclose(data["x"], simulated.x, rtol=0, atol=1e-9)
    skip_unless_checked(summary, exact, "that the links realized the trace")


def test_a_burst_is_refused_when_it_names_no_node():
    with pytest.raises(ProblemError, match="burst_node = 'router'; choose one of plant, sc, controller"):
        Faults(burst=10, burst_node="router")
    with pytest.raises(ProblemError, match="burst = 2000000 but must be at most 1000000"):
        Faults(burst=2_000_000)
