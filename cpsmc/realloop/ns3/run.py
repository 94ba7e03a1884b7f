"""``cpsmc network``: the loop's traffic through ns-3, its per-packet trace, the links'
equivalent delays and the chains fitted to them."""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..._files import atomic_write_text
from ..._process import NS3_SCRATCH, die_with_parent, scratch_folder
from ..._progress import working
from ..._records import Record
from ..._validation import check_memory, format_duration, positive_int
from ...errors import ProblemError
from ...io.output import versions, write_json
from ...io.scenario import Scenario
from ...network.channel import ChainEstimate, Composition, DelayTrace, Network, fit_segments
from ..packet import datagram_bytes
from .build import build_program, find_ns3
from .spec import NetSpec
from .trace import choose_tau_max, equivalent_delays, longest_run, packet_delays

__all__ = [
    "NetworkRun",
    "NetworkSummary",
    "LINKS",
    "COLUMNS",
    "estimate_seconds",
    "simulate_network",
    "write_network",
]

#: The loop's two links, in the program's order.
LINKS: tuple[str, ...] = ("sc", "ca")

#: Seconds ns-3 may take per simulated second before the run is stopped.
TIMEOUT_FACTOR = 600.0
#: The longest a run may take, whatever it simulates (a week: a wait the OS can still time).
MAX_WAIT_S = 7 * 86400.0
#: The longest a run may be estimated to take (:func:`estimate_seconds`) before it is refused.
NS3_BUDGET_S = 3600.0
#: Bytes per packet of what a run holds: the program's text output, its parsed table, the
#: packet arrays and the Parquet table written from them.
PACKET_BYTES = 400


@dataclass(frozen=True, eq=False)
class NetworkRun:
    """What one ns-3 run of the loop's traffic gave.

    Attributes
    ----------
    spec : NetSpec
        The network.
    steps : int
        Steps of the trace.
    period_ns : int
        The period T in ns.
    packets : dict
        Per link (``"sc"``, ``"ca"``), arrays ``step``, ``send_ns``, ``tx_ns``,
        ``recv_ns``, ``wire_bytes``, ``bytes``, ``delay_periods``: times in ns after step
        0's sensor send, -1 where the packet never arrived or was never transmitted.
    delays : dict
        Per link, the equivalent delay per step (:mod:`cpsmc.realloop.ns3.trace`).
    bounds : dict
        Per link, ``(tau_max, rho_max)``.
    fits : dict
        Per link, the fitted :class:`~cpsmc.network.channel.ChainEstimate`.
    forbidden : dict
        Per link, transitions of the trace beyond a given ``rho_max`` (not counted in the fit).
    ns3_seconds, compile_seconds : float
        Wall-clock time of the simulation and of the program's compilation (0 if cached).
    """

    spec: NetSpec
    steps: int
    period_ns: int
    packets: dict[str, dict[str, np.ndarray]]
    delays: dict[str, np.ndarray]
    bounds: dict[str, tuple[int, int]]
    fits: dict[str, ChainEstimate]
    forbidden: dict[str, int]
    ns3_seconds: float
    compile_seconds: float

    def network(self) -> Network:
        """The fitted chains as the loop's links, composed by timestamp (what the
        packets do)."""
        return Network(ca=self.fits["ca"].chain, sc=self.fits["sc"].chain, compose="timestamp")

    def trace(self, compose: Composition = "timestamp") -> DelayTrace:
        """The run's delays as the trace a simulation replays.

        Parameters
        ----------
        compose : {"timestamp", "sum"}
            How the links compose (``"timestamp"``: as the packets do).
        """
        bounds = (self.bounds["ca"][0], self.bounds["sc"][0])
        return DelayTrace.from_links(self.delays["ca"], self.delays["sc"], compose, tau_max=bounds)


def _config(spec: NetSpec, scenario: Scenario, steps: int, period_ns: int) -> dict[str, Any]:
    """The program's ``key value`` lines: integers in ns, every key the kind needs."""
    top, options = spec.top, spec.options
    plant = scenario.plant
    config: dict[str, Any] = {
        "kind": spec.kind,
        "seed": spec.seed,
        "period_ns": period_ns,
        "steps": steps,
        "warmup_steps": top["warmup_steps"],
        "phase_c_ns": round(top["phase_c"] * period_ns),
        "settle_ns": round(top["settle_s"] * 1e9),
        "drain_ns": round(top["drain_s"] * 1e9),
        "sc_bytes": datagram_bytes(plant.n_states + plant.n_inputs, top["signed"]),
        "ca_bytes": datagram_bytes(scenario.M * plant.n_inputs, top["signed"]),
    }
    for key, value in options.items():
        if key.endswith("_s") and key not in ("cross_on_s", "cross_off_s"):
            config[key[: -len("_s")] + "_ns"] = round(value * 1e9)
        else:
            config[key] = value
    if spec.kind == "wifi" and not options["data_mode"]:
        config["data_mode"] = {"a": "OfdmRate6Mbps", "n": "HtMcs0", "ac": "VhtMcs0"}[options["standard"]]
    config.setdefault("cross_kind", "poisson")
    config.setdefault("cross_on_s", 0.1)
    config.setdefault("cross_off_s", 0.1)
    return config


def _read_output(path: Path) -> tuple[int, np.ndarray]:
    lines = path.read_text().splitlines()
    origin = int(lines[0].split()[1])
    table = np.array([line.split() for line in lines[1:]], dtype=np.int64).reshape(-1, 7)
    return origin, table


def simulate_network(scenario: Scenario, spec: NetSpec, steps: int | None = None) -> NetworkRun:
    """Run the loop's traffic through ns-3 and derive the links' delays and chains.

    Parameters
    ----------
    scenario : Scenario
        Gives the period ``T``, the datagram sizes (``n + m`` and ``M m`` values) and,
        by default, the number of steps.
    spec : NetSpec
        The network (:func:`~cpsmc.realloop.ns3.spec.load_netspec`).
    steps : int, optional
        Steps of loop traffic after the warm-up (the scenario's ``steps`` by default).

    Returns
    -------
    NetworkRun

    Raises
    ------
    BackendNotFound
        Without ns-3 or a C++ compiler, saying what to install.
    ProblemError
        If the program fails or runs past its time limit.
    """
    # two steps at least: a chain is fitted to the transitions (checked before ns-3 runs)
    steps = positive_int(scenario.steps if steps is None else steps, "steps", minimum=2)
    period_ns = round(scenario.plant.T * 1e9)
    if period_ns < 1000:
        raise ProblemError(
            f"the scenario's T = {scenario.plant.T} s is below 1 us; ns-3 times the loop in ns"
        )
    _check_latency(scenario, spec)
    find_ns3()  # before any work: say what to install
    _check_memory(spec, steps)
    _check_time(spec, steps, scenario.plant.T)
    program, compile_seconds = build_program()
    config = _config(spec, scenario, steps, period_ns)
    simulated = (
        config["settle_ns"] + (spec.top["warmup_steps"] + steps) * period_ns + config["drain_ns"]
    ) / 1e9
    wait = min(max(60.0, TIMEOUT_FACTOR * simulated), MAX_WAIT_S)
    # named after this process, swept when it is gone; the program dies with it
    with scratch_folder(NS3_SCRATCH) as work:
        (work / "config.txt").write_text("".join(f"{key} {value}\n" for key, value in config.items()))
        start = time.perf_counter()
        try:
            with working(f"ns-3: {steps} periods of the loop's traffic over {spec.kind}"):
                done = subprocess.run(
                    [str(program), str(work / "config.txt"), str(work / "packets.txt")],
                    capture_output=True,
                    text=True,
                    timeout=wait,
                    env={**os.environ, "NS_LOG": ""},
                    preexec_fn=die_with_parent(),
                )
        except subprocess.TimeoutExpired:
            raise ProblemError(
                f"ns-3 ran past {wait:.0f} s on {spec.kind}; "
                "simulate fewer steps (--steps) or a lighter network"
            ) from None
        ns3_seconds = time.perf_counter() - start
        if done.returncode != 0:
            raise ProblemError(f"ns-3 failed on the {spec.kind} network:\n{done.stderr.strip()[-2000:]}")
        origin, table = _read_output(work / "packets.txt")
    return _derive(spec, steps, period_ns, origin, table, ns3_seconds, compile_seconds)


def _check_latency(scenario: Scenario, spec: NetSpec) -> None:
    """A scenario that models its input latency (``[plant] input_latency``) must be run with
    the actuator reading at that latency: the two are one instant of the loop."""
    if scenario.latency is None:
        return
    T = scenario.plant.T
    read_s = spec.top["phase_a"] * T
    if abs(read_s - scenario.latency.seconds) > 1e-9:
        raise ProblemError(
            f"the scenario's actuator applies its input at input_latency = {scenario.latency.seconds:g} s "
            f"but the NETSPEC's actuator reads at phase_a = {spec.top['phase_a']:g} ({read_s:g} s): set "
            f"phase_a = {scenario.latency.seconds / T:g} in the NETSPEC, or input_latency = {read_s:g} in "
            "the scenario's [plant]"
        )


def unmodelled_latency(scenario: Scenario, spec: NetSpec) -> float:
    """Seconds between ``kT`` and the actuator's reading that the scenario's plant does not
    model (0 when it has ``[plant] input_latency``, :func:`_check_latency`)."""
    return 0.0 if scenario.latency is not None else spec.top["phase_a"] * scenario.plant.T


def _check_memory(spec: NetSpec, steps: int) -> None:
    """Refuse, before ns-3 runs, a run whose packets or fitted chains would not fit in
    memory: two packets a step (and the warm-up's), and with bounds given in the NETSPEC
    the chains' ``(tau_max + rho_max + 1)^2`` matrices (about eight of them per link)."""
    top = spec.top
    packets = 2.0 * (top["warmup_steps"] + steps)
    states = top["tau_max"] + top["rho_max"] + 1 if top["tau_max"] >= 0 and top["rho_max"] >= 0 else 0
    check_memory(
        packets * PACKET_BYTES + 2 * 8 * 8.0 * states**2,
        f"the ns-3 run of {steps} steps"
        + (f" with chains of {states} states (tau_max + rho_max + 1)" if states else ""),
        "simulate fewer steps (--steps)" + (" or give smaller tau_max and rho_max" if states else ""),
        "steps",
    )


def _background(spec: NetSpec) -> tuple[float, float]:
    """Background datagrams generated per second, and the seconds of ns-3 each costs."""
    options = spec.options
    if spec.kind in ("p2p", "csma"):
        generated = options["cross_load"] * options["rate_bps"] / (8.0 * options["cross_bytes"])
        return generated, 5.5e-5 if spec.kind == "p2p" else 8.5e-6 * options["nodes"]
    if spec.kind == "lrwpan":
        return (options["nodes"] - 2) * options["background_pps"], 2.8e-5
    return options["stations"] * options["background_pps"], 1.1e-5 if spec.kind == "wifi" else 2e-5


def estimate_seconds(spec: NetSpec, steps: int, period_s: float) -> float:
    """Estimate the wall-clock seconds of one ns-3 run, before it runs.

    A model fitted to runs of every kind on a 2-core x86-64 machine: per simulated second,
    each Wi-Fi station costs 0.2 s and each LTE user 0.17 s; each 802.15.4 frame costs
    6e-5 s per node that hears it (up to the channel's 700 frames a second); each
    generated background or cross datagram 1.1e-5 to 5.5e-5 s (queued or dropped, it is
    an event); each loop datagram 3e-5 s. ``benchmarks/ns3_estimate.py`` compares it with
    measured runs (docs/network.md).

    Parameters
    ----------
    spec : NetSpec
        The network.
    steps : int
        Steps of loop traffic after the warm-up.
    period_s : float
        The loop's period ``T``.
    """
    top, options = spec.top, spec.options
    simulated = top["settle_s"] + (top["warmup_steps"] + steps) * period_s + top["drain_s"]
    generated, per_datagram = _background(spec)
    per_second = generated * per_datagram + 2.0 / period_s * 3e-5
    if spec.kind == "wifi":
        per_second += 0.2 * (options["stations"] + 2)
    elif spec.kind == "lte":
        per_second += 0.17 * (options["stations"] + 1)
    elif spec.kind == "lrwpan":
        per_second += 6e-5 * options["nodes"] * min(generated + 2.0 / period_s, 700.0)
    return 0.3 + simulated * per_second


def _check_time(spec: NetSpec, steps: int, period_s: float) -> None:
    """Refuse, before ns-3 runs, a run estimated past :data:`NS3_BUDGET_S`."""
    seconds = estimate_seconds(spec, steps, period_s)
    if seconds > NS3_BUDGET_S:
        generated, _ = _background(spec)
        raise ProblemError(
            f"the ns-3 run of {steps} steps on {spec.kind} would take about {format_duration(seconds)} "
            f"(an estimate: {generated:.3g} background datagrams a second"
            + (f", {spec.options['stations']} stations" if "stations" in spec.options else "")
            + (f", {spec.options['nodes']} nodes" if "nodes" in spec.options else "")
            + f"), more than the {format_duration(NS3_BUDGET_S)} cpsmc allows one run; simulate fewer steps "
            "(--steps), fewer stations or nodes, or less background traffic",
            parameter="steps",
        )


def _derive(
    spec: NetSpec,
    steps: int,
    period_ns: int,
    origin: int,
    table: np.ndarray,
    ns3_seconds: float,
    compile_seconds: float,
) -> NetworkRun:
    top = spec.top
    reads = {"sc": round(top["phase_c"] * period_ns), "ca": round(top["phase_a"] * period_ns)}
    packets: dict[str, dict[str, np.ndarray]] = {}
    for index, link in enumerate(LINKS):
        rows = table[table[:, 0] == index]
        lost = rows[:, 4] < 0
        packets[link] = {
            "step": rows[:, 1],
            # times from step 0's sensor send (the warm-up's are negative)
            "send_ns": rows[:, 2] - origin,
            "tx_ns": rows[:, 3] - origin,
            "transmitted": rows[:, 3] >= 0,
            "recv_ns": rows[:, 4] - origin,
            "lost": lost,
            "wire_bytes": rows[:, 5],
            "bytes": rows[:, 6],
            "delay_periods": packet_delays(rows[:, 1], rows[:, 4] - origin, lost, period_ns, reads[link]),
        }
    delays, bounds, fits, forbidden = {}, {}, {}, {}
    for link in LINKS:
        delta = packets[link]["delay_periods"]
        in_run = packets[link]["step"] >= 0
        tau_max = (
            top["tau_max"] if top["tau_max"] >= 0 else choose_tau_max(delta[in_run], top["tau_quantile"])
        )
        trace = equivalent_delays(packets[link]["step"], delta, steps, tau_max)
        rho_max = top["rho_max"] if top["rho_max"] >= 0 else longest_run(trace, tau_max)
        delays[link], bounds[link] = trace, (tau_max, rho_max)
        fits[link], forbidden[link] = fit_segments(trace, tau_max, rho_max)
    return NetworkRun(
        spec=spec,
        steps=steps,
        period_ns=period_ns,
        packets=packets,
        delays=delays,
        bounds=bounds,
        fits=fits,
        forbidden=forbidden,
        ns3_seconds=ns3_seconds,
        compile_seconds=compile_seconds,
    )


#: The columns of links.parquet (docs/network.md says what each holds).
COLUMNS: tuple[str, ...] = (
    "link", "step", "send_s", "recv_s", "lost", "bytes", "wire_bytes", "delay_s", "delay_periods",
    "send_ns", "tx_ns", "recv_ns",
)  # fmt: skip


def _links_table(run: NetworkRun) -> Any:
    import pyarrow as pa

    def optional(values: np.ndarray, present: np.ndarray) -> list[int | None]:
        return [int(v) if ok else None for v, ok in zip(values.tolist(), present.tolist(), strict=False)]

    columns: dict[str, list[Any]] = {name: [] for name in COLUMNS}
    for link in LINKS:
        p = run.packets[link]
        lost = p["lost"]
        columns["link"] += [link] * p["step"].size
        columns["step"] += p["step"].tolist()
        columns["send_s"] += (p["send_ns"] / 1e9).tolist()
        columns["recv_s"] += np.where(lost, np.nan, p["recv_ns"] / 1e9).tolist()
        columns["lost"] += lost.tolist()
        columns["bytes"] += p["bytes"].tolist()
        columns["wire_bytes"] += optional(p["wire_bytes"], p["wire_bytes"] >= 0)
        columns["delay_s"] += np.where(lost, np.nan, (p["recv_ns"] - p["send_ns"]) / 1e9).tolist()
        columns["delay_periods"] += optional(p["delay_periods"], ~lost)
        columns["send_ns"] += p["send_ns"].tolist()
        columns["tx_ns"] += optional(p["tx_ns"], p["transmitted"])
        columns["recv_ns"] += optional(p["recv_ns"], ~lost)
    types = {"link": pa.string(), "lost": pa.bool_(), "send_s": pa.float64(), "recv_s": pa.float64()}
    types["delay_s"] = pa.float64()
    schema = pa.schema([(name, types.get(name, pa.int64())) for name in COLUMNS])
    return pa.Table.from_pydict(columns, schema=schema)


def _link_summary(run: NetworkRun, link: str) -> dict[str, Any]:
    p = run.packets[link]
    inside = p["step"] >= 0
    lost = p["lost"][inside]
    delay = ((p["recv_ns"] - p["send_ns"])[inside][~lost]) / 1e9
    periods = p["delay_periods"][inside][~lost]
    runs, current = 0, 0
    for gone in lost.tolist():
        current = current + 1 if gone else 0
        runs = max(runs, current)
    trace = run.delays[link]
    tau_max, rho_max = run.bounds[link]
    fit = run.fits[link]
    return {
        "packets": int(inside.sum()),
        "lost": int(lost.sum()),
        "loss_rate": float(lost.mean()) if lost.size else 0.0,
        "longest_loss_run": runs,
        "delay_s": {
            "mean": float(delay.mean()) if delay.size else None,
            "min": float(delay.min()) if delay.size else None,
            "median": float(np.median(delay)) if delay.size else None,
            "p95": float(np.quantile(delay, 0.95)) if delay.size else None,
            "p99": float(np.quantile(delay, 0.99)) if delay.size else None,
            "max": float(delay.max()) if delay.size else None,
        },
        "delay_periods": {
            str(int(v)): int(c) for v, c in zip(*np.unique(periods, return_counts=True), strict=False)
        },
        "tau_max": tau_max,
        "rho_max": rho_max,
        "equivalent_delay": {
            str(int(v)): int(c) for v, c in zip(*np.unique(trace, return_counts=True), strict=False)
        },
        "dropout_steps": int(np.sum(trace > tau_max)),
        "longest_dropout_run": longest_run(trace, tau_max),
        "transitions_beyond_bounds": run.forbidden[link],
        "few_visit_rows": list(fit.few_visits),
    }


@dataclass(frozen=True)
class NetworkSummary(Record):
    """``summary.json`` of ``cpsmc network``.

    Attributes
    ----------
    kind : str
        The network (p2p, csma, wifi, lrwpan, lte).
    seed : int
        ns-3's seed.
    steps : int
        Control periods simulated.
    T : float
        The period (seconds).
    scenario : str
        The scenario file the datagram sizes and the period came from.
    netspec : dict
        The NETSPEC as run (every key, defaults filled in).
    links : dict
        Per link: packets, losses and the longest loss run, the delay's statistics
        (seconds) and histogram (periods), the bounds, dropout steps and the longest
        dropout run, transitions beyond the bounds, and the fitted chain's rows with few
        visits.
    ns3_seconds : float
        Wall-clock seconds of the ns-3 run.
    compile_seconds : float
        Seconds spent compiling the ns-3 program (0 when it was cached).
    ns3_seconds_per_simulated_second : float
        Wall-clock seconds per simulated second.
    versions : dict
        Python, cpsmc, ns-3 and pyarrow.
    """

    kind: str
    seed: int
    steps: int
    T: float
    scenario: str
    netspec: dict[str, Any]
    links: dict[str, Any]
    ns3_seconds: float
    compile_seconds: float
    ns3_seconds_per_simulated_second: float
    versions: dict[str, str]


def write_network(run: NetworkRun, out: Path, *, scenario_source: str = "") -> dict[str, Path]:
    """Write ``links.parquet``, ``delays_ca.txt``, ``delays_sc.txt``, ``channel.toml``
    and ``summary.json`` into ``out``.

    Parameters
    ----------
    run : NetworkRun
        From :func:`simulate_network`.
    out : pathlib.Path
        The folder (created).
    scenario_source : str
        The scenario's file, recorded in the summary.

    Returns
    -------
    dict
        Each file's path, by name.
    """
    import pyarrow.parquet as pq

    from ...io.channel_table import chain_table

    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    partial = out / "links.parquet.partial"
    pq.write_table(_links_table(run), partial)
    os.replace(partial, out / "links.parquet")
    written["links"] = out / "links.parquet"
    for link in LINKS:
        path = out / f"delays_{link}.txt"
        atomic_write_text(path, "".join(f"{int(d)}\n" for d in run.delays[link]))
        written[f"delays_{link}"] = path
    header = (
        f"# the links' chains fitted to {run.steps} steps of ns-3 traffic over the {run.spec.kind} "
        f"network (seed {run.spec.seed}); composed by timestamp, as the packets are\n"
        '[channel]\ncompose = "timestamp"\n\n'
    )
    tables = "\n".join(chain_table(link, run.fits[link], f"delays_{link}.txt") for link in ("ca", "sc"))
    written["channel"] = atomic_write_text(out / "channel.toml", header + tables)
    simulated = run.steps * run.period_ns / 1e9
    summary = NetworkSummary(
        kind=run.spec.kind,
        seed=run.spec.seed,
        steps=run.steps,
        T=run.period_ns / 1e9,
        scenario=scenario_source,
        netspec=run.spec.to_dict(),
        links={link: _link_summary(run, link) for link in LINKS},
        ns3_seconds=run.ns3_seconds,
        compile_seconds=run.compile_seconds,
        ns3_seconds_per_simulated_second=run.ns3_seconds / simulated,
        versions=versions(("ns3", "pyarrow")),
    ).to_dict()
    written["summary"] = write_json(out / "summary.json", summary)
    return written
