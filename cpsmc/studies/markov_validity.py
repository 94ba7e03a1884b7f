"""Does the Markov model hold? The closed loop on raw ns-3 traces beside the same loop on
traces drawn from the chains fitted to them (``cpsmc study markov-validity``).

For each shipped network, ``runs`` ns-3 runs (seeds ``seed .. seed + runs - 1``) of
``steps`` steps give the traces the chains are fitted on, with one ``tau_max`` per link
for all runs (the largest of the runs' choices) and ``rho_max`` the longest dropout run
(:func:`~cpsmc.network.channel.fit_segments`, the runs' counts pooled); ``runs`` other
ns-3 runs (the next seeds) give the raw traces the loops are compared on, so the chains
are never judged on the traces they were fitted to; ``runs`` traces of the same length
are drawn from the chains. The same loops (PSMC, #1 and #2; the closed form on the
paper's scenario and the QP of its constrained scenario) run on the held-out raw traces
and on the drawn ones. Per metric the study reports each set's estimate with its 95 %
interval, a two-sample test of difference (Fisher's exact test for the probability of
not settling, Mann-Whitney's U for IAE, TV(u) and the settling time, a run that never
settles ranking last) and a test of equivalence within the practical margin of
:data:`MARGINS` (:mod:`cpsmc.studies.equivalence`); per link the total-variation distance
between the delay distributions and between the dropout run-length distributions, the
autocorrelations of the traces up to lag ``LAGS``, and the likelihood-ratio test of a
first-order chain against a second-order one on all the link's raw traces
(:func:`~cpsmc.network.order.markov_order_test`). A network is written as soon as it is done (``NAME.json``), so an interrupted
study resumes where it stopped.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._files import atomic_write_text
from .._progress import progress, quiet
from ..io.output import versions, write_json, write_table
from ..io.scenario import Scenario, load_scenario, paper_scenario_path, parse_scenario
from ..network.channel import ChainEstimate, DelayTrace, Network, fit_segments
from ..network.order import markov_order_test
from ..realloop.ns3.run import simulate_network
from ..realloop.ns3.spec import NetSpec, parse_netspec
from ..realloop.ns3.trace import equivalent_delays, longest_run
from ..sim.metrics import Z95, wilson_interval
from .equivalence import median_equivalence, median_interval, proportion_equivalence

__all__ = [
    "NETWORKS",
    "PERIODS",
    "LAGS",
    "MARGINS",
    "NetworkTraces",
    "network_traces",
    "compare_network",
    "run_markov_validity",
]

_ETHERNET = {"nodes": 4, "rate_bps": 2e6}
_WIFI = {"standard": "a", "background_pps": 200.0, "distance_m": 10.0}

#: The shipped networks: each a NETSPEC.
NETWORKS: dict[str, dict[str, Any]] = {
    "ethernet-light": {"kind": "csma", "csma": {**_ETHERNET, "cross_load": 0.3}},
    "ethernet-heavy": {
        "kind": "csma",
        "csma": {
            **_ETHERNET,
            "cross_load": 0.6,
            "cross_kind": "onoff",
            "cross_on_s": 0.05,
            "cross_off_s": 0.05,
        },
    },
    "wifi-1": {"kind": "wifi", "wifi": {**_WIFI, "stations": 1}},
    "wifi-5": {"kind": "wifi", "wifi": {**_WIFI, "stations": 5}},
    "wifi-10": {"kind": "wifi", "wifi": {**_WIFI, "stations": 10}},
    "wifi-20": {"kind": "wifi", "wifi": {**_WIFI, "stations": 20}},
    "lrwpan-2": {"kind": "lrwpan", "lrwpan": {"nodes": 2}},
    "lrwpan-10": {"kind": "lrwpan", "lrwpan": {"nodes": 10, "background_pps": 3.0}},
}

#: The loop's period where the paper's 10 ms cannot be carried: 802.15.4's 250 kbit/s
#: take about 27 ms for one period's five frames (the discrete loop is unchanged).
PERIODS: dict[str, float] = {"lrwpan-2": 0.05, "lrwpan-10": 0.05}

#: Autocorrelation lags compared.
LAGS = 20

#: The practical margins of the equivalence tests: relative on the medians of IAE, TV(u)
#: and the settling time (0.1: the chain's median within 10 % of the network's), absolute
#: on the probability of not settling.
MARGINS: dict[str, float] = {"p_not_settling": 0.1, "iae_x": 0.1, "tv_u": 0.1, "settling_time": 0.1}

CONTROLLERS = ("PSMC", "#1", "#2")
SOLVERS = ("closed form", "QP")
METRICS = ("p_not_settling", "iae_x", "tv_u", "settling_time")


@dataclass(frozen=True, eq=False)
class NetworkTraces:
    """One network's raw traces, the chains fitted to them and the traces drawn from them.

    Attributes
    ----------
    raw : list of (numpy.ndarray, numpy.ndarray)
        Per held-out ns-3 run, ``(tau_ca, tau_sc)``: the traces the loops are compared on.
    fitted_on : list of (numpy.ndarray, numpy.ndarray)
        Per ns-3 run the chains were fitted to, the same.
    drawn : list of (numpy.ndarray, numpy.ndarray)
        Per draw, the same from the fitted chains.
    bounds : dict
        Per link, ``(tau_max, rho_max)``.
    fits : dict
        Per link, the :class:`~cpsmc.network.channel.ChainEstimate`.
    ns3_seconds : float
        Wall-clock time of the ns-3 runs.
    """

    raw: list[tuple[np.ndarray, np.ndarray]]
    fitted_on: list[tuple[np.ndarray, np.ndarray]]
    drawn: list[tuple[np.ndarray, np.ndarray]]
    bounds: dict[str, tuple[int, int]]
    fits: dict[str, ChainEstimate]
    ns3_seconds: float


def network_scenario(name: str, scenario: Scenario) -> Scenario:
    """``scenario`` at the period the shipped network ``name`` runs the loop at
    (:data:`PERIODS`; the scenario itself elsewhere).

    Parameters
    ----------
    name : str
        A key of :data:`NETWORKS`.
    scenario : Scenario
        The loop.
    """
    if name not in PERIODS:
        return scenario
    data = scenario.to_dict()
    data["plant"]["T"] = PERIODS[name]
    return parse_scenario(data, source=f"{scenario.source} at T = {PERIODS[name]}")


def network_traces(scenario: Scenario, spec: NetSpec, runs: int, steps: int, seed: int = 0) -> NetworkTraces:
    """Traces of ``2 runs`` ns-3 runs: the first ``runs`` to fit the chains on, the next
    ``runs`` held out to compare with; and ``runs`` traces drawn from the chains.

    Parameters
    ----------
    scenario : Scenario
        Sets the period and the datagram sizes.
    spec : NetSpec
        The network.
    runs : int
        ns-3 runs of each set (seeds ``seed .. seed + 2 runs - 1``), and draws.
    steps : int
        Steps of each.
    seed : int
        The first seed; the draws use ``SeedSequence(seed)``.
    """
    runs_bar = progress(range(2 * runs), what=f"{spec.kind}: ns-3 runs")
    with quiet():  # each run's own lines: the bar counts them
        networks = [simulate_network(scenario, spec.with_seed(seed + r), steps) for r in runs_bar]
    fitting, held_out = networks[:runs], networks[runs:]
    bounds, fits, per_link, kept = {}, {}, {}, {}
    for link in ("ca", "sc"):
        tau_max = max(run.bounds[link][0] for run in fitting)

        def traces(group: list[Any], tau_max: int = tau_max, link: str = link) -> list[np.ndarray]:
            return [
                equivalent_delays(
                    run.packets[link]["step"], run.packets[link]["delay_periods"], steps, tau_max
                )
                for run in group
            ]

        fitted, compared = traces(fitting), traces(held_out)
        rho_max = max(longest_run(trace, tau_max) for trace in fitted)
        fits[link], _ = fit_segments(fitted, tau_max, rho_max)  # the runs' counts pooled
        bounds[link], per_link[link], kept[link] = (tau_max, rho_max), compared, fitted
    fitted_network = Network(ca=fits["ca"].chain, sc=fits["sc"].chain, compose="timestamp")
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(runs)]
    drawn = []
    for rng in rngs:
        sampled = fitted_network.sample(steps, rng)
        assert sampled.ca is not None and sampled.sc is not None
        drawn.append((sampled.ca, sampled.sc))
    raw = list(zip(per_link["ca"], per_link["sc"], strict=True))
    fitted_on = list(zip(kept["ca"], kept["sc"], strict=True))
    return NetworkTraces(raw, fitted_on, drawn, bounds, fits, sum(run.ns3_seconds for run in networks))


def _loops(
    scenario: Scenario, constrained: Scenario, traces: list[tuple[np.ndarray, np.ndarray]]
) -> dict[str, Any]:
    """Each controller and solver's metrics on each trace."""
    out: dict[str, Any] = {}
    for solver, base in zip(SOLVERS, (scenario, constrained), strict=True):
        controllers = base.paper_controllers()
        for name in CONTROLLERS:
            rows = []
            for ca, sc in traces:
                trace = DelayTrace.from_links(ca, sc, "timestamp")
                result = base.simulate(controllers[name], trace=trace, rng=0, delay_free_reference=False)
                rows.append(result.metrics)
            out[f"{name}, {solver}"] = {
                "iae_x": np.array([m.iae_x for m in rows]),
                "tv_u": np.array([m.tv_u for m in rows]),
                "settling_time": np.array([m.settling_time for m in rows]),
            }
    return out


def _compare(raw: dict[str, np.ndarray], drawn: dict[str, np.ndarray]) -> dict[str, Any]:
    from scipy.stats import fisher_exact, mannwhitneyu

    out: dict[str, Any] = {}
    stuck = {name: ~np.isfinite(table["settling_time"]) for name, table in (("raw", raw), ("chain", drawn))}
    n = stuck["raw"].size
    entry: dict[str, Any] = {}
    for name in ("raw", "chain"):
        k = int(stuck[name].sum())
        entry[name] = {"estimate": k / n, "interval": list(wilson_interval(k, n))}
    table = [
        [int(stuck["raw"].sum()), n - int(stuck["raw"].sum())],
        [int(stuck["chain"].sum()), n - int(stuck["chain"].sum())],
    ]
    entry["p_value"] = float(fisher_exact(table)[1])
    entry["test"] = "Fisher's exact test"
    entry["equivalence"] = proportion_equivalence(
        int(stuck["raw"].sum()), n, int(stuck["chain"].sum()), n, MARGINS["p_not_settling"]
    )
    out["p_not_settling"] = entry
    for metric in ("iae_x", "tv_u", "settling_time"):
        a = np.where(np.isfinite(raw[metric]), raw[metric], np.inf)
        b = np.where(np.isfinite(drawn[metric]), drawn[metric], np.inf)
        entry = {}
        for name, values in (("raw", a), ("chain", b)):
            median, low, high = median_interval(values)
            entry[name] = {"estimate": median, "interval": [low, high], "statistic": "median"}
        if np.all(a == a[0]) and np.all(b == a[0]):
            entry["p_value"] = 1.0  # the same value throughout: nothing to tell apart
        else:
            entry["p_value"] = float(mannwhitneyu(a, b, alternative="two-sided").pvalue)
        entry["test"] = "Mann-Whitney U"
        entry["equivalence"] = median_equivalence(a, b, MARGINS[metric], rng=0)
        out[metric] = entry
    return out


def _autocorrelation(traces: list[np.ndarray], lags: int) -> np.ndarray:
    """The mean over traces of each trace's autocorrelation at lags 1 .. ``lags`` (a
    constant trace counts as 0)."""
    values = []
    for trace in traces:
        x = trace.astype(float) - trace.mean()
        variance = float(x @ x)
        values.append(
            [float(x[:-lag] @ x[lag:]) / variance if variance > 0 else 0.0 for lag in range(1, lags + 1)]
        )
    return np.mean(values, axis=0)


def _runs(trace: np.ndarray, tau_max: int) -> list[int]:
    """Lengths of the maximal runs of dropout states (``tau > tau_max``)."""
    lengths, current = [], 0
    for dropped in (trace > tau_max).tolist():
        if dropped:
            current += 1
        elif current:
            lengths.append(current)
            current = 0
    if current:
        lengths.append(current)
    return lengths


def _distribution(values: list[int] | np.ndarray, size: int) -> np.ndarray:
    counts = np.bincount(np.asarray(values, dtype=np.int64), minlength=size)[:size].astype(float)
    return counts / counts.sum() if counts.sum() else counts


def _trace_statistics(data: NetworkTraces) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for index, link in enumerate(("ca", "sc")):
        tau_max, rho_max = data.bounds[link]
        raw = [pair[index] for pair in data.raw]
        drawn = [pair[index] for pair in data.drawn]
        size = tau_max + rho_max + 1
        p_raw, p_chain = _distribution(np.concatenate(raw), size), _distribution(np.concatenate(drawn), size)
        runs_raw = [r for t in raw for r in _runs(t, tau_max)]
        runs_chain = [r for t in drawn for r in _runs(t, tau_max)]
        longest = max([*runs_raw, *runs_chain, 0]) + 1
        r_raw, r_chain = _distribution(runs_raw, longest), _distribution(runs_chain, longest)
        a_raw, a_chain = _autocorrelation(raw, LAGS), _autocorrelation(drawn, LAGS)
        order = markov_order_test(raw + [pair[index] for pair in data.fitted_on])
        out[link] = {
            "tau_max": tau_max,
            "rho_max": rho_max,
            "delay_distribution": {"raw": p_raw.tolist(), "chain": p_chain.tolist()},
            "delay_tv_distance": 0.5 * float(np.abs(p_raw - p_chain).sum()),
            "mean_delay": {
                "raw": float(np.concatenate(raw).mean()),
                "chain": float(np.concatenate(drawn).mean()),
            },
            "dropout_runs": {"raw": len(runs_raw), "chain": len(runs_chain)},
            "dropout_run_distribution": {"raw": r_raw.tolist(), "chain": r_chain.tolist()},
            "dropout_run_tv_distance": 0.5 * float(np.abs(r_raw - r_chain).sum())
            if runs_raw or runs_chain
            else 0.0,
            "autocorrelation": {"raw": a_raw.tolist(), "chain": a_chain.tolist()},
            "autocorrelation_max_gap": float(np.max(np.abs(a_raw - a_chain))),
            "markov_order": order.to_dict(),
        }
    return out


def compare_network(
    name: str, scenario: Scenario, constrained: Scenario, runs: int, steps: int, seed: int = 0
) -> dict[str, Any]:
    """One network's whole comparison, as plain data.

    Parameters
    ----------
    name : str
        A key of :data:`NETWORKS`.
    scenario, constrained : Scenario
        The closed form's and the QP's scenarios.
    runs, steps : int
        ns-3 runs (and draws), and steps of each.
    seed : int
        The first ns-3 seed and the draws' seed.
    """
    spec = parse_netspec(NETWORKS[name], f"network {name}")
    scenario, constrained = network_scenario(name, scenario), network_scenario(name, constrained)
    data = network_traces(scenario, spec, runs, steps, seed)
    raw = _loops(scenario, constrained, data.raw)
    drawn = _loops(scenario, constrained, data.drawn)
    return {
        "network": name,
        "netspec": spec.to_dict(),
        "T": scenario.plant.T,
        "runs": runs,
        "steps": steps,
        "seed": seed,
        "held_out": True,  # the loops compared on ns-3 runs the chains were not fitted to
        "ns3_seconds": data.ns3_seconds,
        "links": _trace_statistics(data),
        "loops": {loop: _compare(raw[loop], drawn[loop]) for loop in raw},
    }


def _plot(result: dict[str, Any], path: Path) -> Path:
    import matplotlib

    from ..io.plotting import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, 3, figsize=(13, 7), layout="constrained")
    for row, link in enumerate(("sc", "ca")):
        stats = result["links"][link]
        dist = stats["delay_distribution"]
        states = np.arange(len(dist["raw"]))
        ax = axes[row, 0]
        ax.bar(states - 0.2, dist["raw"], width=0.4, label="raw ns-3")
        ax.bar(states + 0.2, dist["chain"], width=0.4, label="fitted chain")
        ax.axvline(stats["tau_max"] + 0.5, color="k", lw=0.8, ls=":")
        ax.set(
            title=f"{link.upper()} equivalent delay (TV {stats['delay_tv_distance']:.3f})", xlabel="periods"
        )
        ax.legend()
        runs = stats["dropout_run_distribution"]
        ax = axes[row, 1]
        lengths = np.arange(len(runs["raw"]))
        ax.bar(lengths - 0.2, runs["raw"], width=0.4, label="raw ns-3")
        ax.bar(lengths + 0.2, runs["chain"], width=0.4, label="fitted chain")
        ax.set(
            title=f"{link.upper()} dropout runs (TV {stats['dropout_run_tv_distance']:.3f})", xlabel="steps"
        )
        auto = stats["autocorrelation"]
        ax = axes[row, 2]
        lags = np.arange(1, len(auto["raw"]) + 1)
        ax.plot(lags, auto["raw"], "o-", label="raw ns-3")
        ax.plot(lags, auto["chain"], "s--", label="fitted chain")
        ax.set(title=f"{link.upper()} autocorrelation", xlabel="lag (steps)")
        ax.legend()
    figure.suptitle(
        f"{result['network']}: {result['runs']} ns-3 runs of {result['steps']} steps against the fitted chains"
    )
    return save_figure(figure, path)


def _rejected(result: dict[str, Any], alpha: float = 0.05) -> list[str]:
    """The loops' metrics whose two-sample test rejects "the chain's loop is the
    network's", with Holm's correction over a network's tests (so that a network's
    verdict holds at level ``alpha`` however many metrics it compares)."""
    tests = sorted(
        (entry["p_value"], f"{metric} of {loop}")
        for loop, metrics in result["loops"].items()
        for metric, entry in metrics.items()
    )
    rejected = []
    for rank, (p, name) in enumerate(tests):
        if p >= alpha / (len(tests) - rank):
            break
        rejected.append(name)
    return rejected


def _not_equivalent(result: dict[str, Any]) -> list[str]:
    """The loops' metrics not shown equivalent within their margins."""
    return [
        f"{metric} of {loop}"
        for loop, metrics in result["loops"].items()
        for metric, entry in metrics.items()
        if not entry["equivalence"]["equivalent"]
    ]


def _verdict(result: dict[str, Any]) -> str:
    """``equivalent`` when every loop's metric is shown equivalent within its margin;
    ``different`` when a test of difference rejects (Holm) a metric that is not;
    ``undecided`` otherwise (the runs show neither)."""
    open_ = _not_equivalent(result)
    total = sum(len(metrics) for metrics in result["loops"].values())
    if not open_:
        return f"equivalent (all {total} within their margins)"
    differing = [name for name in _rejected(result) if name in open_]
    if differing:
        return f"different on {len(differing)} of {total} ({', '.join(differing[:3])})"
    return f"undecided on {len(open_)} of {total} (neither equivalent nor told apart, e.g. {open_[0]})"


def run_markov_validity(
    out: Path,
    *,
    runs: int = 20,
    steps: int = 500,
    seed: int = 0,
    networks: tuple[str, ...] = tuple(NETWORKS),
    workers: int = 1,
    resume: bool = False,
    fmt: str = "png",
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the study into ``out``: ``NAME.json`` and ``NAME.{fmt}`` per network as each
    finishes, then ``markov_validity.csv``/``.md`` and ``markov_validity.json``.

    Parameters
    ----------
    out : pathlib.Path
        The folder.
    runs, steps : int
        ns-3 runs per network (and chain draws), and steps of each.
    seed : int
        The first ns-3 seed.
    networks : tuple of str
        Which of :data:`NETWORKS`.
    workers : int
        Networks run at once, in processes.
    resume : bool
        Keep the networks already written in ``out`` (with the same runs, steps and seed).
    fmt : str
        Figure format.
    say : callable
        Receives a line as each network finishes.
    """
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(paper_scenario_path()).with_overrides(steps=steps)
    constrained = load_scenario(paper_scenario_path(constrained=True)).with_overrides(steps=steps)
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for name in networks:
        path = out / f"{name}.json"
        if resume and path.exists():
            kept = json.loads(path.read_text())
            if (kept["runs"], kept["steps"], kept["seed"], kept.get("held_out")) == (runs, steps, seed, True):
                results[name] = kept
                continue
        todo.append(name)

    def finish(result: dict[str, Any]) -> None:
        name = result["network"]
        results[name] = result
        write_json(out / f"{name}.json", result)
        _plot(result, out / f"{name}.{fmt}")
        say(f"{name}: the Markov model {_verdict(result)} ({result['ns3_seconds']:.1f} s of ns-3)")

    if workers > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [
                pool.submit(compare_network, n, scenario, constrained, runs, steps, seed) for n in todo
            ]
            for future in as_completed(futures):
                finish(future.result())
    else:
        for name in todo:
            finish(compare_network(name, scenario, constrained, runs, steps, seed))
    rows = []
    for name in networks:
        result = results[name]
        for loop, metrics in result["loops"].items():
            for metric, entry in metrics.items():
                rows.append(
                    [
                        name,
                        loop,
                        metric,
                        entry["raw"]["estimate"],
                        *entry["raw"]["interval"],
                        entry["chain"]["estimate"],
                        *entry["chain"]["interval"],
                        entry["p_value"],
                        *entry["equivalence"]["interval"],
                        entry["equivalence"]["equivalent"],
                    ]
                )
    header = [
        "network",
        "loop",
        "metric",
        "raw",
        "raw_low",
        "raw_high",
        "chain",
        "chain_low",
        "chain_high",
        "p_value",
        "equivalence_low",
        "equivalence_high",
        "equivalent",
    ]
    write_table(out, "markov_validity", header, rows)

    def link_row(name: str, link: str) -> list[Any]:
        stats = results[name]["links"][link]
        return [
            name,
            link,
            stats["tau_max"],
            stats["rho_max"],
            stats["mean_delay"]["raw"],
            stats["mean_delay"]["chain"],
            stats["delay_tv_distance"],
            stats["dropout_run_tv_distance"],
            stats["autocorrelation"]["raw"][0],
            stats["autocorrelation"]["chain"][0],
            stats["autocorrelation_max_gap"],
            stats["markov_order"]["statistic"],
            stats["markov_order"]["df"],
            stats["markov_order"]["p_value"],
        ]

    links = [link_row(name, link) for name in networks for link in ("sc", "ca")]
    write_table(
        out,
        "traces",
        ["network", "link", "tau_max", "rho_max", "mean_raw", "mean_chain", "delay_tv", "run_tv", "acf1_raw",
         "acf1_chain", "acf_max_gap", "order_statistic", "order_df", "order_p"],
        links,
    )  # fmt: skip
    summary = {
        "runs": runs,
        "steps": steps,
        "seed": seed,
        "z95": Z95,
        "verdicts": {name: _verdict(results[name]) for name in networks},
        "rejected": {name: _rejected(results[name]) for name in networks},
        "not_equivalent": {name: _not_equivalent(results[name]) for name in networks},
        "equivalent_metrics": {
            name: sum(len(m) for m in results[name]["loops"].values()) - len(_not_equivalent(results[name]))
            for name in networks
        },
        "test_correction": "Holm over each network's tests, level 0.05",
        "equivalence": {
            "test": "two one-sided tests at level 0.05 each (the 90 % interval inside the margin)",
            "margins": MARGINS,
            "medians": "log ratio chain / raw, percentile bootstrap of 4000 resamples",
            "proportion": "difference chain - raw, Newcombe's hybrid score interval",
        },
        "fitted_on": "the first runs seeds; the loops compared on the next runs seeds (held out)",
        "versions": versions(("ns3", "scipy")),
    }
    write_json(out / "markov_validity.json", summary)
    atomic_write_text(out / "README.md", _readme(summary, results, networks))
    atomic_write_text(out / "verdicts.md", _verdicts_table(summary, results, networks))
    return summary


def _verdicts_table(
    summary: dict[str, Any], results: dict[str, dict[str, Any]], networks: tuple[str, ...]
) -> str:
    """Per network: the verdict, how many of the loops' metrics are shown equivalent, and
    per link the order test's p-value and the delay distributions' distance."""
    lines = [
        "| network | verdict | metrics shown equivalent | first order, p (S-C / C-A) | delay TV (S-C / C-A) |",
        "|---|---|---|---|---|",
    ]
    for name in networks:
        links = results[name]["links"]
        total = sum(len(m) for m in results[name]["loops"].values())
        order = " / ".join(f"{links[link]['markov_order']['p_value']:.2g}" for link in ("sc", "ca"))
        tv = " / ".join(f"{links[link]['delay_tv_distance']:.3f}" for link in ("sc", "ca"))
        lines.append(
            f"| {name} | {summary['verdicts'][name].split(' (')[0]} | {summary['equivalent_metrics'][name]} of {total} "
            f"| {order} | {tv} |"
        )
    return "\n".join(lines) + "\n"


def _readme(summary: dict[str, Any], results: dict[str, dict[str, Any]], networks: tuple[str, ...]) -> str:
    lines = [
        f"# Markov validity: {summary['runs']} ns-3 runs of {summary['steps']} steps per network",
        "",
        "| network | verdict | S-C mean delay raw / chain | C-A mean delay raw / chain | S-C acf(1) raw / chain |",
        "|---|---|---|---|---|",
    ]
    for name in networks:
        sc, ca = results[name]["links"]["sc"], results[name]["links"]["ca"]
        lines.append(
            f"| {name} | {summary['verdicts'][name]} | {sc['mean_delay']['raw']:.3f} / {sc['mean_delay']['chain']:.3f} "
            f"| {ca['mean_delay']['raw']:.3f} / {ca['mean_delay']['chain']:.3f} "
            f"| {sc['autocorrelation']['raw'][0]:.3f} / {sc['autocorrelation']['chain'][0]:.3f} |"
        )
    return "\n".join(lines) + "\n"
