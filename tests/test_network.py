"""cpsmc network: the loop's traffic through ns-3, the delay rule, the fits, and the loop on
the generated traces against an independent implementation."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from cpsmc.cli.main import main
from cpsmc.errors import BackendNotFound, ScenarioError, TraceError
from cpsmc.io.scenario import load_scenario, paper_scenario_path, parse_scenario
from cpsmc.network.channel import DelayTrace, allowed_transitions
from cpsmc.realloop.ns3 import (
    NetSpec,
    equivalent_delays,
    find_ns3,
    load_netspec,
    packet_delays,
    parse_netspec,
    simulate_network,
)

from .conftest import assert_written_as

try:
    find_ns3()
    HAVE_NS3 = True
except BackendNotFound:
    HAVE_NS3 = False

needs_ns3 = pytest.mark.skipif(not HAVE_NS3, reason='ns-3 is not installed (pip install "cpsmc[ns3]")')


@pytest.fixture(scope="module")
def paper():
    return load_scenario(paper_scenario_path())


def _read_links(path):
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pydict()


# -- the NETSPEC, checked before ns-3 runs -------------------------------------------


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"kind": "p2p", "p2p": {"rate": 1e6}}, "[p2p] has an unknown key 'rate'"),
        ({"kind": "p2p", "p2p": {"rate_bps": -1e6}}, "rate_bps = -1000000.0 but must be > 0.0"),
        ({"kind": "csma", "csma": {"nodes": 1}}, "nodes = 1 but must be >= 2"),
        ({"kind": "wifi", "wifi": {"standard": "g"}}, "standard = 'g' but must be one of 'a', 'n', 'ac'"),
        ({"kind": "ethernet"}, "kind = 'ethernet' but must be one of"),
        ({"kind": "p2p", "bluetooth": {}}, "unknown table [bluetooth]"),
        ({"kind": "p2p", "phase_c": 0.8, "phase_a": 0.5}, "phase_a = 0.5 must come after phase_c = 0.8"),
        ({"kind": "lrwpan", "lrwpan": {"min_be": 6, "max_be": 4}}, "min_be = 6 is above max_be = 4"),
        ({"kind": "p2p", "wifi": {"stations": -2}}, "stations = -2 but must be >= 0"),
        ({"kind": "p2p", "p2p": {"queue_packets": 2.5}}, "queue_packets = 2.5 must be an integer"),
        (
            {"kind": "wifi", "wifi": {"loss_model": "range", "max_range_m": 5.0, "distance_m": 10.0}},
            "no frame would reach the access point",
        ),
        # data_mode goes into the program's key-value configuration: only a mode of the standard
        (
            {"kind": "wifi", "wifi": {"data_mode": "HtMcs0 seed 7"}},
            "data_mode = 'HtMcs0 seed 7' is not a mode of 802.11n",
        ),
        ({"kind": "wifi", "wifi": {"data_mode": "HtMcs0\nsteps 100000000"}}, "is not a mode of 802.11n"),
        ({"kind": "wifi", "wifi": {"standard": "a", "data_mode": "HtMcs0"}}, "give one of OfdmRate6Mbps"),
    ],
)
def test_a_bad_netspec_is_one_line_naming_the_key(data, message):
    with pytest.raises(ScenarioError) as error:
        parse_netspec(data)
    assert message in str(error.value)
    assert "\n" not in str(error.value)


def test_the_issues_example_spec_loads_with_every_default_filled_in(tmp_path):
    path = tmp_path / "net.toml"
    path.write_text(
        'kind = "p2p"\nseed = 1\n[p2p]\nrate_bps = 1e6\ndelay_s = 0.002\nqueue_packets = 100\n'
        'cross_load = 0.0\n[wifi]\nstandard = "n"\nstations = 5\ndistance_m = 10.0\n'
        "background_pps = 100\n[lrwpan]\nnodes = 2\ndistance_m = 10.0\n"
    )
    spec = load_netspec(path)
    assert spec.kind == "p2p" and spec.seed == 1
    assert spec.options["rate_bps"] == 1e6 and spec.options["cross_kind"] == "poisson"
    assert spec.top["tau_quantile"] == 0.99
    assert spec.with_seed(7).seed == 7 and spec.with_options(cross_load=0.5).options["cross_load"] == 0.5


def test_the_cli_refuses_a_bad_netspec_before_running(tmp_path, capsys):
    net = tmp_path / "net.toml"
    net.write_text('kind = "p2p"\n[p2p]\nrate_bps = -5\n')
    out = tmp_path / "out"
    assert main(["network", str(paper_scenario_path()), "--net", str(net), "--out", str(out)]) == 2
    assert "rate_bps = -5 but must be > 0" in capsys.readouterr().err
    assert not out.exists()


# -- the delay rule ---------------------------------------------------------------------


def test_packet_delays_count_the_reading_instants_after_the_arrival():
    T, read = 10_000_000, 2_500_000  # the controller reads at 0.25 T
    step = np.array([0, 1, 2, 3, 4])
    recv = np.array([2_000_000, 10_000_000 + 2_500_000, 20_000_000 + 2_500_001, 0, 40_000_000 + 25_000_000])
    lost = np.array([False, False, False, True, False])
    # on time; exactly at the reading instant; 1 ns after it; lost; 2.25 T after its reading
    assert packet_delays(step, recv, lost, T, read).tolist() == [0, 0, 1, -1, 3]


def test_equivalent_delays_age_the_newest_usable_packet():
    # stamps -1 .. 5; packet 1 lost, packet 2 three periods late (a dropout at tau_max 2)
    step = np.array([-1, 0, 1, 2, 3, 4, 5])
    delta = np.array([0, 1, -1, 3, 0, 2, 0])
    trace = equivalent_delays(step, delta, steps=6, tau_max=2)
    # k=0: holds -1 (age 1, clipped to 0); k=1: packet 0 (1); k=2: still 0 (2);
    # k=3: packet 3 on time (0); k=4: 3 (1); k=5: packet 5 (0), packet 4 is older
    assert trace.tolist() == [0, 1, 2, 0, 1, 0]
    mask = allowed_transitions(2, 1)
    assert all(mask[a, b] for a, b in zip(trace[:-1], trace[1:], strict=True))


def _independent_trace(steps_, delta, steps, tau_max):
    """The rule of docs/network.md, one step at a time."""
    out = []
    for k in range(steps):
        held = [j for j, d in zip(steps_, delta, strict=True) if 0 <= d <= tau_max and j + d <= k]
        out.append(min(k - max(held), k) if held else k)
    return out


# -- ns-3 runs --------------------------------------------------------------------------


@needs_ns3
def test_a_point_to_point_link_without_cross_traffic_is_propagation_plus_transmission(paper, tmp_path):
    net = tmp_path / "p2p.toml"
    net.write_text('kind = "p2p"\n[p2p]\nrate_bps = 2e6\ndelay_s = 0.0031\n')
    out = tmp_path / "out"
    assert (
        main(["network", str(paper_scenario_path()), "--net", str(net), "--steps", "150", "--out", str(out)])
        == 0
    )
    links = _read_links(out / "links.parquet")
    assert set(links) >= {"link", "step", "send_s", "recv_s", "lost", "bytes"}
    sizes = {"sc": 48 + 8 * (3 + 2) + 16, "ca": 48 + 8 * 9 * 2 + 16}
    for i, link in enumerate(links["link"]):
        assert not links["lost"][i]
        assert links["bytes"][i] == sizes[link]
        assert links["wire_bytes"][i] == sizes[link] + 8 + 20 + 2  # UDP, IPv4, PPP
        # integer nanoseconds: exact
        assert links["recv_ns"][i] - links["send_ns"][i] == 3_100_000 + links["wire_bytes"][i] * 8 * 1e9 / 2e6
        assert math.isclose(
            links["recv_s"][i] - links["send_s"][i], 0.0031 + links["wire_bytes"][i] * 8 / 2e6
        )
    # the lumped delays follow from the rule: S-C arrives 3.664 ms after k T, after the
    # controller's reading at 2.5 ms; C-A 4.82 ms after 2.5 ms, before the actuator's 7 ms
    assert set(np.loadtxt(out / "delays_sc.txt", dtype=int)[1:]) == {1}
    assert set(np.loadtxt(out / "delays_ca.txt", dtype=int)) == {0}
    summary = json.loads((out / "summary.json").read_text())
    assert_written_as(summary, "cpsmc.realloop.ns3.run.NetworkSummary")
    assert summary["links"]["sc"]["tau_max"] == 1 and summary["links"]["ca"]["tau_max"] == 0
    assert summary["links"]["sc"]["loss_rate"] == 0.0 and summary["ns3_seconds"] > 0


@needs_ns3
def test_the_same_seed_gives_byte_identical_output_and_another_seed_another_trace(tmp_path):
    net = tmp_path / "csma.toml"
    net.write_text('kind = "csma"\n[csma]\nnodes = 4\ncross_load = 0.7\nrate_bps = 2e6\n')
    runs = {}
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        out = tmp_path / name
        argv = ["network", str(paper_scenario_path()), "--net", str(net), "--steps", "200", "--seed", seed]
        assert main([*argv, "--out", str(out)]) == 0
        runs[name] = out
    for name in ("links.parquet", "delays_ca.txt", "delays_sc.txt", "channel.toml"):
        assert (runs["a"] / name).read_bytes() == (runs["b"] / name).read_bytes()
    assert (runs["a"] / "links.parquet").read_bytes() != (runs["c"] / "links.parquet").read_bytes()


@needs_ns3
def test_traces_follow_the_rule_and_fit_a_chain_the_scenario_loads(paper, tmp_path):
    spec = parse_netspec({"kind": "csma", "csma": {"nodes": 3, "cross_load": 0.8, "rate_bps": 1.5e6}})
    run = simulate_network(paper, spec, steps=300)
    period = run.period_ns
    for link, read in (("sc", 0.25), ("ca", 0.7)):
        p = run.packets[link]
        for j, recv, lost, d in zip(p["step"], p["recv_ns"], p["lost"], p["delay_periods"], strict=True):
            assert d == (-1 if lost else max(0, math.ceil((recv - (j + read) * period) / period)))
        tau_max, rho_max = run.bounds[link]
        assert run.delays[link].tolist() == _independent_trace(
            p["step"].tolist(), p["delay_periods"].tolist(), 300, tau_max
        )
        assert rho_max == max(0, run.delays[link].max() - tau_max)  # the longest dropout run
    # the written [channel] tables load into the paper's scenario as they are
    from cpsmc.realloop.ns3 import write_network

    write_network(run, tmp_path)
    data = load_scenario(paper_scenario_path()).to_dict()
    from cpsmc._validation import parse_toml

    data["channel"] = parse_toml((tmp_path / "channel.toml").read_text(), "channel.toml")["channel"]
    scenario = parse_scenario(data)
    assert scenario.network.compose == "timestamp"
    assert np.allclose(scenario.network.ca.P, run.fits["ca"].P)


@needs_ns3
@pytest.mark.slow
def test_wifi_delay_grows_with_the_station_count(paper):
    means = []
    for stations in (1, 12):
        spec = parse_netspec({"kind": "wifi", "wifi": {"stations": stations, "background_pps": 150}})
        run = simulate_network(paper, spec, steps=150)
        delays = []
        for link in ("sc", "ca"):
            p = run.packets[link]
            delays += (p["recv_ns"] - p["send_ns"])[~p["lost"]].tolist()
        means.append(np.mean(delays))
    assert means[1] > 1.5 * means[0]


@needs_ns3
@pytest.mark.parametrize(
    "data",
    [
        {"kind": "lrwpan", "lrwpan": {"nodes": 3, "background_pps": 1.0}},
        {"kind": "lte", "lte": {"stations": 1, "background_pps": 20.0}},
    ],
)
@pytest.mark.slow
def test_the_radio_kinds_run(data, tmp_path):
    # 802.15.4 cannot carry the paper's 10 ms loop: a slower one (T = 0.1 s)
    scenario_data = load_scenario(paper_scenario_path()).to_dict()
    scenario_data["plant"]["T"] = 0.1
    scenario = parse_scenario(scenario_data)
    run = simulate_network(scenario, parse_netspec(data), steps=60)
    for link in ("sc", "ca"):
        p = run.packets[link]
        arrived = ~p["lost"]
        assert arrived.mean() > 0.5
        assert np.all(p["recv_ns"][arrived] > p["send_ns"][arrived])
        assert run.delays[link].size == 60


@needs_ns3
def test_the_loop_on_the_generated_traces_equals_an_independent_loop(tmp_path, capsys):
    from tests.reference import paper_model as ref

    net = tmp_path / "net.toml"
    net.write_text('kind = "csma"\n[csma]\nnodes = 3\ncross_load = 0.9\nrate_bps = 1.2e6\n')
    out = tmp_path / "net"
    assert (
        main(["network", str(paper_scenario_path()), "--net", str(net), "--steps", "150", "--out", str(out)])
        == 0
    )
    ca = np.loadtxt(out / "delays_ca.txt", dtype=int)
    sc = np.loadtxt(out / "delays_sc.txt", dtype=int)
    assert ca.max() + sc.max() > 0  # the network delayed something
    sim = tmp_path / "sim"
    # the reference below composes by timestamp; the paper's scenario says "sum"
    argv = ["simulate", str(paper_scenario_path()), "--compose", "timestamp", "--link-delays"]
    assert main([*argv, str(out / "delays_ca.txt"), str(out / "delays_sc.txt"), "--out", str(sim)]) == 0
    x_cpsmc = np.load(sim / "trajectory.npz")["x"]
    # the loop written from the paper: timestamp composition, logic ZOH, entry d of the sequence
    x = [ref.x0]
    applied = -1
    sequences = {}
    for k in range(ca.size):
        d = ca[k] + sc[k - ca[k]]
        applied = min(d, applied + 1, k)
        stamp = k - applied
        if stamp not in sequences:
            sequences[stamp] = ref.sequence(x[stamp])
        u = sequences[stamp][min(applied, ref.M - 1)]
        x.append(ref.A @ x[k] + ref.B @ u)
    np.testing.assert_allclose(x_cpsmc, np.array(x), rtol=1e-9, atol=1e-9)


def test_delay_trace_from_links_refuses_what_a_logic_zoh_cannot_hold():
    with pytest.raises(TraceError, match=r"tau_ca\[0\] = 1 > k = 0"):
        DelayTrace.from_links([1, 1], [0, 0])
    trace = DelayTrace.from_links([0, 1, 0], [0, 0, 1], tau_max=(0, 0))
    assert trace.lumped.tolist() == [0, 1, 1] and trace.dropouts_ca == 1 and trace.dropouts_sc == 1


def test_netspec_is_frozen():
    spec = NetSpec("p2p")
    with pytest.raises(AttributeError):
        spec.kind = "wifi"  # type: ignore[misc]


# -- campaigns over networks --------------------------------------------------------------


@needs_ns3
@pytest.mark.slow
def test_a_network_campaign_runs_ns3_per_run_and_each_row_replays(tmp_path):
    from cpsmc.studies.campaign import parse_spec, run_chunk
    from cpsmc.studies.campaign.network_source import NS3_SEEDS

    (tmp_path / "csma.toml").write_text('kind = "csma"\n[csma]\nnodes = 3\nrate_bps = 1.2e6\n')
    data = {
        "campaign": {"scenario": "paper", "runs": 3, "seed": 11, "steps": 120, "controllers": ["PSMC", "#1"]},
        "network": {"source": "ns3", "netspec": "csma.toml"},
        "sweep": {"axes": {"network.cross_load": [0.2, 0.9]}},
    }
    spec = parse_spec(data, root=tmp_path)
    assert spec.netspec(1).options["cross_load"] == 0.9
    rows = run_chunk(spec, 1, "#1", "closed-form", 0)
    scenario = spec.scenario(1)
    for seed, iae in zip(rows["seed"], rows["iae_x"], strict=True):
        run = simulate_network(scenario, spec.netspec(1).with_seed(int(seed) % NS3_SEEDS), steps=120)
        replay = scenario.simulate(scenario.paper_controllers()["#1"], trace=run.trace(), rng=int(seed))
        assert replay.metrics.iae_x == pytest.approx(iae, rel=1e-12)
    # the heavy point delays more than the light one
    light = run_chunk(spec, 0, "#1", "closed-form", 0)
    assert np.mean(rows["iae_x"]) > np.mean(light["iae_x"])


def test_a_posterior_campaign_draws_other_chains_per_run(tmp_path):
    from cpsmc.studies.campaign import parse_spec, run_chunk

    folder = tmp_path / "fit"
    folder.mkdir()
    rng = np.random.default_rng(0)
    chain = load_scenario(paper_scenario_path()).network
    for link in ("ca", "sc"):
        (folder / f"delays_{link}.txt").write_text("\n".join(map(str, getattr(chain, link).sample(400, rng))))
    (folder / "channel.toml").write_text(
        "[channel.ca]\ntau_max = 2\nrho_max = 2\n[channel.sc]\ntau_max = 2\nrho_max = 2\n"
    )
    data = {
        "campaign": {"scenario": "paper", "runs": 6, "seed": 3, "controllers": ["#1"]},
        "network": {"source": "posterior", "traces": "fit"},
    }
    spec = parse_spec(data, root=tmp_path)
    first = run_chunk(spec, 0, "#1", "closed-form", 0)
    again = run_chunk(parse_spec(data, root=tmp_path), 0, "#1", "closed-form", 0)
    np.testing.assert_array_equal(first["iae_x"], again["iae_x"])
    assert np.unique(first["iae_x"]).size == 6
    # each run's chains are posterior draws: not the point estimate's realization
    seed = int(first["seed"][0])
    draw = np.random.default_rng(seed)
    ca = spec.network.fits["ca"].sample_posterior(1, draw)[0]
    assert not np.allclose(ca.P, spec.network.fits["ca"].P)


@pytest.mark.parametrize(
    ("network", "axes", "message"),
    [
        ({"source": "posterior"}, {}, "needs traces"),
        ({"source": "radio"}, {}, "source = 'radio' but must be one of"),
        (None, {"network.stations": [1, 2]}, "needs a [network] table"),
    ],
)
def test_a_bad_network_table_is_refused_when_the_spec_is_read(tmp_path, network, axes, message):
    from cpsmc.studies.campaign import CampaignError, parse_spec

    data = {"campaign": {"scenario": "paper", "runs": 2, "seed": 1}, "sweep": {"axes": axes}}
    if network is not None:
        data["network"] = network
    with pytest.raises(CampaignError, match=re.escape(message)):
        parse_spec(data, root=tmp_path)


@needs_ns3
def test_a_network_axis_must_be_a_key_of_the_netspec(tmp_path):
    from cpsmc.studies.campaign import CampaignError, parse_spec

    (tmp_path / "wifi.toml").write_text('kind = "wifi"\n')
    data = {
        "campaign": {"scenario": "paper", "runs": 2, "seed": 1},
        "network": {"source": "ns3", "netspec": "wifi.toml"},
        "sweep": {"axes": {"network.cross_load": [0.1]}},
    }
    with pytest.raises(CampaignError, match="the wifi NETSPEC has no key 'cross_load'"):
        parse_spec(data, root=tmp_path)
    data["sweep"]["axes"] = {"network.stations": [-1]}
    with pytest.raises(CampaignError, match="stations = -1 but must be >= 0"):
        parse_spec(data, root=tmp_path)


# -- the Markov-validity study and the docs -------------------------------------------------


@needs_ns3
@pytest.mark.slow
def test_the_markov_validity_study_writes_each_network_and_resumes(tmp_path):
    from cpsmc.studies.markov_validity import run_markov_validity

    lines = []
    summary = run_markov_validity(
        tmp_path, runs=3, steps=120, networks=("ethernet-light", "lrwpan-2"), say=lines.append
    )
    assert set(summary["verdicts"]) == {"ethernet-light", "lrwpan-2"} and len(lines) == 2
    result = json.loads((tmp_path / "ethernet-light.json").read_text())
    assert set(result["loops"]) == {f"{c}, {s}" for c in ("PSMC", "#1", "#2") for s in ("closed form", "QP")}
    for metrics in result["loops"].values():
        assert set(metrics) == {"p_not_settling", "iae_x", "tv_u", "settling_time"}
        for entry in metrics.values():
            # JSON has no infinity: a run that never settles is null; the Wilson
            # interval's ends are rounded (5.6e-17 for 0 of 20)
            low, high, estimate = (
                math.inf if v is None else v for v in (*entry["raw"]["interval"], entry["raw"]["estimate"])
            )
            assert low - 1e-12 <= estimate <= high + 1e-12
            assert 0.0 <= entry["p_value"] <= 1.0
            equivalence = entry["equivalence"]
            # a ratio with a median that never settles: an infinite end (null in JSON)
            low, high = equivalence["interval"]
            low, high = -math.inf if low is None else low, math.inf if high is None else high
            assert low <= high and equivalence["equivalent"] == (
                -math.log1p(equivalence["margin"]) < low and high < math.log1p(equivalence["margin"])
                if "log_ratio" in equivalence
                else -equivalence["margin"] < low and high < equivalence["margin"]
            )
    assert result["held_out"] is True  # compared on ns-3 runs the chains were not fitted to
    assert summary["verdicts"]["ethernet-light"].split()[0] in ("equivalent", "different", "undecided")
    link = result["links"]["sc"]
    order = link["markov_order"]
    assert order["df"] >= 0 and 0.0 <= order["p_value"] <= 1.0 and order["transitions"] == 2 * 3 * (120 - 2)
    assert math.isclose(sum(link["delay_distribution"]["raw"]), 1.0)
    assert 0.0 <= link["delay_tv_distance"] <= 1.0 and len(link["autocorrelation"]["raw"]) == 20
    assert result["T"] == 0.01 and json.loads((tmp_path / "lrwpan-2.json").read_text())["T"] == 0.05
    assert (tmp_path / "ethernet-light.png").exists() and (tmp_path / "markov_validity.md").exists()
    # resume keeps what is written: nothing is recomputed
    before = (tmp_path / "ethernet-light.json").stat().st_mtime_ns
    lines.clear()
    run_markov_validity(
        tmp_path, runs=3, steps=120, networks=("ethernet-light", "lrwpan-2"), resume=True, say=lines.append
    )
    assert lines == [] and (tmp_path / "ethernet-light.json").stat().st_mtime_ns == before


def test_the_network_page_documents_every_netspec_key():
    from pathlib import Path

    from cpsmc.realloop.ns3 import KEYS, TOP_KEYS

    page = (Path(__file__).parents[1] / "docs" / "network.md").read_text()
    for key in {*TOP_KEYS, *(k for table in KEYS.values() for k in table)}:
        assert f"`{key}`" in page, key


@needs_ns3
@pytest.mark.slow
def test_the_real_loop_replays_an_ns3_trace_through_its_relays(paper, tmp_path):
    """The relays deliver each packet at the step the ns-3 trace says; when every node kept
    its deadlines the receivers saw exactly the traces, and the run is the simulator's on
    them (whatever the timing, the applied delays are checked against the composition)."""
    from cpsmc.realloop import LoopSettings, run_loop

    spec = parse_netspec({"kind": "csma", "csma": {"nodes": 3, "cross_load": 0.9, "rate_bps": 1.2e6}})
    run = simulate_network(paper, spec, steps=120)
    ca, sc = run.delays["ca"], run.delays["sc"]
    assert ca.max() + sc.max() > 0
    summary = run_loop(paper, tmp_path, link_delays=(ca, sc), settings=LoopSettings(period=0.01))
    data = np.load(tmp_path / "trajectory.npz")
    assert summary["mode"] == "per-link traces"
    assert all(node["exit"] == 0 for node in summary["nodes"].values())
    trace = run.trace()
    if summary["deadline_misses"] == 0:
        np.testing.assert_array_equal(data["delay_ca"], ca)
        np.testing.assert_array_equal(data["delay_sc"], sc)
    exact = summary["deadline_misses"] == 0 or np.array_equal(data["delay_applied"], trace.applied)
    if exact:
        np.testing.assert_array_equal(data["delay_applied"], trace.applied)
        reference = paper.simulate(trace=trace, delay_free_reference=False)
        np.testing.assert_allclose(data["x"], reference.x, rtol=0, atol=1e-9)
    from .conftest import skip_unless_checked

    skip_unless_checked(summary, exact, "equality with the simulator on the ns-3 traces")


def test_without_ns3_the_command_says_what_to_install(tmp_path, capsys, monkeypatch):
    from importlib import metadata

    real = metadata.distribution

    def missing(name):
        if name == "ns3":
            raise metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(metadata, "distribution", missing)
    net = tmp_path / "net.toml"
    net.write_text('kind = "p2p"\n')
    out = tmp_path / "out"
    assert main(["network", str(paper_scenario_path()), "--net", str(net), "--out", str(out)]) == 2
    assert 'pip install "cpsmc[ns3]"' in capsys.readouterr().err and not out.exists()


@needs_ns3
def test_the_program_refuses_unknown_and_repeated_configuration_keys(tmp_path, paper):
    """The configuration the program reads is what cpsmc wrote: a repeated key (a value
    smuggled in after a validated one), an unknown key or a line that is not `key value`
    stops it before it simulates anything."""
    import subprocess

    from cpsmc.realloop.ns3.build import build_program
    from cpsmc.realloop.ns3.run import _config

    program, _ = build_program()
    good = "".join(
        f"{k} {v}\n"
        for k, v in _config(load_netspec_text('kind = "p2p"\n', tmp_path), paper, 5, 10_000_000).items()
    )
    for extra, message in (
        ("seed 7\n", "configuration repeats the key seed"),
        ("volume 11\n", "configuration has an unknown key volume"),
        ("steps 5 more\n", "configuration line is not `key value`"),
    ):
        config = tmp_path / "config.txt"
        config.write_text(good + extra)
        done = subprocess.run(
            [str(program), str(config), str(tmp_path / "out.txt")], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 1 and message in done.stderr, done.stderr


def load_netspec_text(text, folder):
    path = folder / "net.toml"
    path.write_text(text)
    return load_netspec(path)


@needs_ns3
def test_a_network_campaigns_fingerprint_holds_the_simulator(tmp_path, monkeypatch):
    """The ns-3 version and the program's digest are part of what determines the rows: a
    resume after an upgrade of either is refused instead of mixing two simulators."""
    import hashlib

    from cpsmc.realloop.ns3 import build
    from cpsmc.studies.campaign import parse_spec, run_campaign
    from cpsmc.studies.campaign.data import CampaignError

    (tmp_path / "p2p.toml").write_text('kind = "p2p"\n')
    data = {
        "campaign": {
            "scenario": "paper",
            "runs": 2,
            "seed": 3,
            "steps": 30,
            "chunk": 1,
            "controllers": ["PSMC"],
        },
        "network": {"source": "ns3", "netspec": "p2p.toml"},
    }
    spec = parse_spec(data, root=tmp_path)
    simulator = spec.fingerprint()["network"]["simulator"]
    source = build.files(build.__package__).joinpath(build.SOURCE).read_text()
    assert simulator == {
        "ns3": build.find_ns3().version,
        "program_sha256": hashlib.sha256(source.encode()).hexdigest(),
    }
    run_campaign(spec, tmp_path / "c", stop_after=1)
    monkeypatch.setattr(build, "program_digest", lambda: {**simulator, "ns3": "9.99"})
    with pytest.raises(
        CampaignError, match=r"made with another spec: network.simulator.ns3 \"[^\"]+\" -> \"9.99\""
    ):
        run_campaign(parse_spec(data, root=tmp_path), tmp_path / "c", resume=True)


# -- processes and scratch folders never outlive cpsmc ----------------------------------


def _children(pid):
    """The pids whose parent is ``pid`` (from /proc)."""
    from pathlib import Path

    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _gone(pid, seconds=20.0):
    """Whether ``pid`` exits (or is only a zombie) within ``seconds``."""
    import time
    from pathlib import Path

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return True
        if state == "Z":
            return True
        time.sleep(0.05)
    return False


def _start_a_long_ns3_run(tmp_path):
    """``cpsmc network`` on 200000 steps of a CSMA bus, with its own temp folder; the
    process and the ns-3 program's pid once it runs."""
    import os
    import subprocess
    import sys
    import time

    (tmp_path / "tmp").mkdir()
    net = tmp_path / "csma.toml"
    net.write_text('kind = "csma"\n[csma]\nnodes = 6\n')
    process = subprocess.Popen(
        [sys.executable, "-m", "cpsmc", "network", str(paper_scenario_path()), "--net", str(net)]
        + ["--steps", "200000", "--out", str(tmp_path / "out")],
        env={**os.environ, "TMPDIR": str(tmp_path / "tmp")},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    end = time.monotonic() + 600  # the first run compiles the program
    while time.monotonic() < end and process.poll() is None:
        children = _children(process.pid)
        if children and list((tmp_path / "tmp").glob("cpsmc-ns3-*")):
            return process, children[0]
        time.sleep(0.1)
    process.kill()
    pytest.fail(f"ns-3 never started: {process.communicate()[1][-2000:]}")


@needs_ns3
@pytest.mark.slow
def test_sigterm_stops_the_ns3_program_and_removes_its_scratch_folder(tmp_path):
    """SIGTERM to ``cpsmc network`` while ns-3 runs: exit 143 with one line, the program
    gone with it, no scratch folder left."""
    import signal

    process, program = _start_a_long_ns3_run(tmp_path)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert stderr.strip().splitlines()[-1].startswith("cpsmc: stopped by SIGTERM")
    assert _gone(program), "the ns-3 program outlived cpsmc"
    assert not list((tmp_path / "tmp").iterdir())


@needs_ns3
def test_after_a_kill_9_the_program_dies_and_the_next_run_removes_the_folder(tmp_path, monkeypatch):
    """SIGKILL runs no clean-up: the program dies with its parent (PR_SET_PDEATHSIG), and
    the scratch folder named after the dead process is removed by the next scratch folder
    of that kind; a folder of a live process is kept."""
    import os
    import tempfile

    from cpsmc._process import scratch_folder

    process, program = _start_a_long_ns3_run(tmp_path)
    process.kill()
    process.wait(timeout=60)
    assert _gone(program), "the ns-3 program outlived a kill -9 of cpsmc"
    left = list((tmp_path / "tmp").glob("cpsmc-ns3-*"))
    assert [folder.name.split("-")[2] for folder in left] == [str(process.pid)]
    live = tmp_path / "tmp" / f"cpsmc-ns3-{os.getppid()}-kept"
    live.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    with scratch_folder("cpsmc-ns3-") as mine:
        assert sorted(p.name for p in (tmp_path / "tmp").iterdir()) == sorted([live.name, mine.name])
    assert [p.name for p in (tmp_path / "tmp").iterdir()] == [live.name]


@needs_ns3
@pytest.mark.slow
def test_sigterm_to_an_ns3_campaign_leaves_no_program_and_no_scratch_folder(tmp_path):
    """Two workers each running ns-3 when the campaign gets SIGTERM: it stops with what is
    done, its workers' programs die with them, and their scratch folders are removed."""
    import os
    import signal
    import subprocess
    import sys
    import time

    (tmp_path / "tmp").mkdir()
    (tmp_path / "csma.toml").write_text('kind = "csma"\n[csma]\nnodes = 6\n')
    (tmp_path / "spec.toml").write_text(
        '[campaign]\nscenario = "paper"\nruns = 4\nseed = 11\nsteps = 100000\ncontrollers = ["PSMC"]\n'
        '[network]\nsource = "ns3"\nnetspec = "csma.toml"\n'
        '[sweep]\naxes = { "network.cross_load" = [0.2, 0.9] }\n'
    )
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cpsmc",
            "campaign",
            str(tmp_path / "spec.toml"),
            "--out",
            str(tmp_path / "out"),
        ]
        + ["--workers", "2"],
        env={**os.environ, "TMPDIR": str(tmp_path / "tmp")},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    end, programs = time.monotonic() + 600, []
    while time.monotonic() < end and process.poll() is None and len(programs) < 2:
        programs = [child for worker in _children(process.pid) for child in _children(worker)]
        time.sleep(0.1)
    assert programs, process.communicate()[1][-2000:]
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143, stderr
    assert "chunks are done and kept" in stderr
    assert all(_gone(program) for program in programs)
    assert not list((tmp_path / "tmp").glob("cpsmc-ns3-*"))
