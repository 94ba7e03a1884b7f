"""The measurements docs/analysis.md quotes: the mean-square analysis of the paper's loop
against Monte Carlo of the real loop and against independent computations.

Every number of the page's prose comes from ``numbers.json``, which this script writes
(``tests/test_doc_numbers.py`` compares them). Run from the repository root (a few
minutes)::

    python benchmarks/analysis_numbers.py --out docs/analysis
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import cpsmc
from cpsmc.analysis import analyze, linearized_loop
from cpsmc.analysis.certificate import certify_links
from cpsmc.analysis.invariance import invariance_residuals
from cpsmc.analysis.loop import layer_scale
from cpsmc.analysis.posterior import posterior_radii
from cpsmc.analysis.study import mismatched_plant
from cpsmc.errors import CPSMCWarning
from cpsmc.network import fit_delay_chain, lossy_link
from cpsmc.sim import LoopOptions, simulate, simulate_batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the shared small loop of tests/reference
from tests.reference.small_loop import small_loop  # noqa: E402


def _quiet(function, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CPSMCWarning)
        return function(*args, **kwargs)


def _squares(controller, network, x0, steps, runs, seed, plant=None, depth=1e-3):
    """``|x(k)|^2`` of ``runs`` runs of the real loop started inside the boundary layer
    (``||C x0|| = depth eta``), rescaled back to ``x0``: ``(runs, steps + 1)``."""
    scale = layer_scale(controller.law, x0, depth)
    batch = simulate_batch(
        controller,
        x0 * scale,
        seeds=np.random.SeedSequence(seed).spawn(runs),
        network=network,
        steps=steps,
        metrics=False,
        options=LoopOptions(plant=plant, delay_free_reference=False),
    )
    return np.sum(batch.x**2, axis=2) / scale**2, batch, scale


def paper_loops(scenario) -> dict:
    """The paper's example: both compositions, PSMC and #1 (``H = 0``: the loop the
    invariance argument is about)."""
    out = {}
    for compose in ("sum", "timestamp"):
        network = cpsmc.Network(scenario.network.ca, scenario.network.sc, compose)
        for name, kind in (("PSMC", "psmc"), ("#1", "hold")):
            controller = scenario.controller(kind)
            result = _quiet(analyze, controller, network, scenario.x0, 40)
            model = controller.law.prediction
            G0 = controller.law.state_gain[: model.m]
            closed = model.plant.A - model.plant.B @ G0
            out[f"{name}, {compose}"] = {
                "spectral_radius": result.spectral_radius,
                "reachable_spectral_radius": result.reachable_spectral_radius,
                "delay_free_radius_squared": float(np.max(np.abs(np.linalg.eigvals(closed)))) ** 2,
                "E_x2_at_10": float(result.second_moment[10]),
                "E_x2_at_30": float(result.second_moment[30]),
                "late_decay_per_step": float(result.second_moment[40] / result.second_moment[39]),
                "modes": result.modes,
                "lumped_modes": result.lumped_modes,
                "history": result.history,
                "radius_method": result.methods["layer"]["method"],
            }
    psmc = scenario.controller()
    residuals = invariance_residuals(psmc, list(range(7)))
    out["invariance_residuals"] = {str(a): r for a, r in residuals.items()}
    G0 = psmc.law.state_gain[:2]
    x = scenario.x0.copy()
    for _ in range(10):
        x = (scenario.plant.A - scenario.plant.B @ G0) @ x
    out["delay_free_fall_per_step"] = float((x @ x / (scenario.x0 @ scenario.x0)) ** (1 / 10))
    # N = M = 12: the invariance is exact in rational arithmetic, so the analysis's moment
    # is |x_f(k)|^2 with the float gain; the simulator's own rounding leaves a floor
    exact = scenario.with_overrides(N=12, M=12)
    result = analyze(exact.controller(), scenario.network, scenario.x0, 30)
    # the real loop started inside the boundary layer (the linearization's domain), rescaled
    squares, *_ = _squares(exact.controller(), scenario.network, scenario.x0, 30, 200, 3)
    out["N=M=12"] = {
        "all_residuals_zero": all(r == 0.0 for r in result.invariance_residuals.values()),
        "E_x2_at_30_exact": float(result.second_moment[30]),
        "reachable_spectral_radius": result.reachable_spectral_radius,
        "simulated_mean_x2_at_30": float(squares[:, 30].mean()),
        "runs": 200,
    }
    return out


def reaching_phase(scenario) -> dict:
    """The radii of both phases at 0, 5 and 10 % mismatch (``H = 0``), and the reaching
    phase's delay-free radius; the real loop at 10 %, from ``x0`` and from ``1e-6 x0``."""
    plain = scenario.with_overrides(H=0.0)
    controller = plain.controller()
    out: dict = {"radii": {}}
    for mismatch in (0.0, 0.05, 0.1):
        plant = mismatched_plant(plain.plant, mismatch)
        result = _quiet(analyze, controller, plain.network, plain.x0, 10, plant=plant)
        gain = controller.law.reaching_gain(1.0 - plain.q * plain.plant.T)[: plain.plant.n_inputs]
        free = float(np.max(np.abs(np.linalg.eigvals(plant.A - plant.B @ gain))))
        out["radii"][str(mismatch)] = {
            "layer": result.spectral_radius,
            "reaching": result.reaching_phase["spectral_radius"],
            "decides": result.reaching_phase["decides"],
            "reaching_delay_free": free,
        }
    plant = mismatched_plant(plain.plant, 0.1)
    eta = controller.law.reaching.eta
    run = simulate(
        controller, plain.x0, network=plain.network, steps=1000, rng=2019, options=LoopOptions(plant=plant)
    )
    s_ratio = np.max(np.abs(run.s), axis=1) / eta
    x_inf = np.max(np.abs(run.x), axis=1)
    small = simulate(
        controller,
        1e-6 * plain.x0,
        network=plain.network,
        steps=300,
        rng=2019,
        options=LoopOptions(plant=plant),
    )
    free = simulate(
        controller, plain.x0, steps=1000, options=LoopOptions(plant=plant)
    )  # no network: no delay
    out["ten_percent_run"] = {
        "s_over_eta_at_start": float(s_ratio[0]),
        "s_over_eta_smallest": float(s_ratio.min()),
        "s_over_eta_smallest_step": int(np.argmin(s_ratio)),
        "x_inf_at_300": float(x_inf[300]),
        "x_inf_at_999": float(x_inf[999]),
        "delay_free_x_inf_at_999": float(np.max(np.abs(free.x[999]))),
        "x_inf_at_300_from_1e-6_x0": float(np.max(np.abs(small.x[300]))),
    }
    return out


def departure(scenario) -> dict:
    """Where the Monte Carlo mean of the real loop leaves the exact curve, as the runs grow."""
    controller = scenario.controller()
    exact = analyze(controller, scenario.network, scenario.x0, 60).second_moment
    out = {"exact": {str(k): float(exact[k]) for k in (20, 30, 40, 60)}}
    for runs in (1000, 10_000, 50_000):
        squares, *_ = _squares(controller, scenario.network, scenario.x0, 60, runs, runs)
        mean = squares.mean(axis=0)
        out[str(runs)] = {f"log10_gap_at_{k}": float(np.log10(mean[k] / exact[k])) for k in (20, 40, 60)}
        out[str(runs)]["mean_at_30"] = float(mean[30])
    return out


def expected_cost(scenario) -> dict:
    """The exact expected cost against Monte Carlo: #1 (whose cost varies from run to run),
    PSMC, the delay-free loop's own sum, and the stationary cost per step."""
    Q_x, R_u = np.diag([1.0, 2.0, 0.5]), 0.01 * np.eye(2)
    out = {}
    steps, runs = 30, 4000
    for name, kind in (("#1", "hold"), ("PSMC", "psmc")):
        controller = scenario.controller(kind)
        exact = analyze(controller, scenario.network, scenario.x0, steps, weights=(Q_x, R_u)).expected_cost[
            "horizon"
        ]
        _, batch, scale = _squares(controller, scenario.network, scenario.x0, steps, runs, 5)
        x, u = batch.x[:, :steps] / scale, batch.u / scale
        sampled = np.einsum("rki,ij,rkj->r", x, Q_x, x) + np.einsum("rki,ij,rkj->r", u, R_u, u)
        out[name] = {
            "exact": exact,
            "monte_carlo_mean": float(sampled.mean()),
            "monte_carlo_half_width": float(1.959963984540054 * sampled.std(ddof=1) / np.sqrt(runs)),
            "monte_carlo_std": float(sampled.std(ddof=1)),
            "runs": runs,
        }
    controller = scenario.controller()
    free = cpsmc.Network(cpsmc.DelayChain(0, 0, [[1.0]]), cpsmc.DelayChain(0, 0, [[1.0]]))
    G0 = controller.law.state_gain[:2]
    x, total = scenario.x0.copy(), 0.0
    for _ in range(steps):
        u = -G0 @ x
        total += x @ Q_x @ x + u @ R_u @ u
        x = scenario.plant.A @ x + scenario.plant.B @ u
    exact = analyze(controller, free, scenario.x0, steps, weights=(Q_x, R_u)).expected_cost["horizon"]
    out["delay_free_relative_difference"] = float(abs(exact - total) / total)
    held = scenario.with_overrides(H=0.0).controller()
    disturbance = cpsmc.Disturbance("gaussian", 1e-6)
    per_step = analyze(
        held, scenario.network, np.zeros(3), 10, disturbance=disturbance, weights=(Q_x, R_u)
    ).expected_cost["stationary_per_step"]
    batch = simulate_batch(
        held,
        np.zeros(3),
        seeds=np.random.SeedSequence(3).spawn(1000),
        network=scenario.network,
        steps=300,
        metrics=False,
        options=LoopOptions(disturbance=disturbance, delay_free_reference=False),
    )
    xs, us = batch.x[:, 100:300], batch.u[:, 100:]
    sampled = (np.einsum("rki,ij,rkj->rk", xs, Q_x, xs) + np.einsum("rki,ij,rkj->rk", us, R_u, us)).mean(
        axis=1
    )
    out["stationary_per_step"] = {
        "exact": per_step,
        "monte_carlo_mean": float(sampled.mean()),
        "monte_carlo_half_width": float(1.959963984540054 * sampled.std(ddof=1) / np.sqrt(sampled.size)),
        "runs": int(sampled.size),
    }
    return out


def stationary_moments(scenario) -> dict:
    """The stationary second moment under ``w ~ N(0, (1e-6)^2 I)``, ``H = 0``, exact and from
    the time average of 2000 runs."""
    disturbance = cpsmc.Disturbance("gaussian", 1e-6)
    out = {}
    for name, kind in (("PSMC", "psmc"), ("#1", "hold")):
        controller = scenario.with_overrides(H=0.0).controller(kind)
        exact = float(
            np.trace(
                analyze(
                    controller, scenario.network, scenario.x0, 10, disturbance=disturbance
                ).stationary_second_moment
            )
        )
        batch = simulate_batch(
            controller,
            np.zeros(3),
            seeds=np.random.SeedSequence(3).spawn(2000),
            network=scenario.network,
            steps=300,
            metrics=False,
            options=LoopOptions(disturbance=disturbance, delay_free_reference=False),
        )
        per_run = np.sum(batch.x[:, 100:] ** 2, axis=2).mean(axis=1)
        out[name] = {
            "exact": exact,
            "monte_carlo_mean": float(per_run.mean()),
            "monte_carlo_half_width": float(1.959963984540054 * per_run.std(ddof=1) / np.sqrt(per_run.size)),
        }
    return out


def monte_carlo_agreement(scenario) -> dict:
    """The exact moment against 4000 runs from ``1e-6 x0`` (#1): the largest gap in standard
    errors over the steps where the runs differ (steps 0 and 1 are the same in every run:
    their relative difference instead, the reaching law's ``O(|s| / eta)`` term, also from
    ``1e-8 x0``); and a delay-free channel against the nominal loop."""
    controller = scenario.controller("hold")
    relative = {}
    for scale, runs in ((1e-6, 4000), (1e-8, 10)):
        x0 = scenario.x0 * scale
        exact = analyze(controller, scenario.network, x0, 15).second_moment
        batch = simulate_batch(
            controller,
            x0,
            seeds=np.random.SeedSequence(5).spawn(runs),
            network=scenario.network,
            steps=15,
            metrics=False,
            options=LoopOptions(delay_free_reference=False),
        )
        squares = np.sum(batch.x**2, axis=2)
        relative[scale] = float(abs(squares[:, 1].mean() - exact[1]) / exact[1])
        if scale == 1e-6:
            error = squares.std(axis=0, ddof=1) / np.sqrt(runs)
            random = error > 1e-6 * exact  # the steps whose runs differ
            gaps = np.abs(squares.mean(axis=0) - exact)[random] / error[random]
            first_random = int(np.argmax(random))
    free = cpsmc.Network(cpsmc.DelayChain(0, 0, [[1.0]]), cpsmc.DelayChain(0, 0, [[1.0]]))
    psmc = scenario.controller()
    result = analyze(psmc, free, scenario.x0, 20).second_moment
    closed = scenario.plant.A - scenario.plant.B @ psmc.law.state_gain[:2]
    x, nominal = scenario.x0.copy(), [scenario.x0 @ scenario.x0]
    for _ in range(20):
        x = closed @ x
        nominal.append(x @ x)
    return {
        "largest_gap_in_standard_errors": float(gaps.max()),
        "first_step_that_differs_between_runs": first_random,
        "step_1_relative_difference": relative[1e-6],
        "step_1_relative_difference_from_1e-8_x0": relative[1e-8],
        "delay_free_relative_difference": float(np.max(np.abs(result - nominal) / np.array(nominal))),
    }


def lossy_links(scenario) -> dict:
    link = cpsmc.DelayChain(2, 2, lossy_link(2, 2, 0.6))
    network = cpsmc.Network(link, link)
    return {
        name: {
            "spectral_radius": _quiet(
                analyze, scenario.controller(kind), network, scenario.x0, 5
            ).spectral_radius,
            "reachable_spectral_radius": _quiet(
                analyze, scenario.controller(kind), network, scenario.x0, 5
            ).reachable_spectral_radius,
        }
        for name, kind in (("PSMC", "psmc"), ("#1", "hold"))
    }


def posterior(scenario) -> dict:
    """The radius over the posterior of the paper's chains fitted to 20 000 steps each."""
    fits = {
        "ca": fit_delay_chain(scenario.network.ca.sample(20_000, 1), 2, 2),
        "sc": fit_delay_chain(scenario.network.sc.sample(20_000, 2), 2, 2),
    }
    radii = posterior_radii(scenario.controller(), fits, 100, 3, compose="sum")
    true = linearized_loop(scenario.controller(), scenario.network).system.spectral_radius()
    data = radii.to_dict()
    return {
        "true_radius": true,
        "radius_at_fit": radii.point,
        "quantiles": data["spectral_radius_quantiles"],
        "stable_fraction": data["stable_fraction"],
    }


def links_certificate() -> dict:
    """``certify_links`` on the small loop of the tests (both links fitted to 3000 steps)."""
    _, controller, network = small_loop()
    chain = network.ca
    fits = {link: fit_delay_chain(chain.sample(3000, i), 1, 1) for i, link in enumerate(("ca", "sc"))}
    out = {}
    for compose in ("sum", "timestamp"):
        start = time.perf_counter()
        proof = certify_links(controller, fits, compose, samples=20)
        out[compose] = {**proof.to_dict(), "seconds": time.perf_counter() - start}
        del out[compose]["joint_level"]["method"]
    out["true_radius"] = linearized_loop(controller, network).system.spectral_radius()
    return out


def unstable_but_looks_stable() -> dict:
    """The 12-state, 4-input plant: not mean-square stable, yet typical runs decay."""
    from cpsmc.studies.bench import _large_plant

    plant, x0 = _large_plant()
    surface = cpsmc.design_surface(plant, np.linspace(0.5, 0.8, plant.n_states - plant.n_inputs))
    law = cpsmc.PSMCLaw(
        cpsmc.PredictionModel(surface, 12, 9), cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, 0.01)
    )
    controller = cpsmc.Controller(law)
    network = cpsmc.load_scenario(cpsmc.paper_scenario_path()).network
    loop = linearized_loop(controller, network, lumped=False)
    radius = loop.system.spectral_radius()
    G = law.state_gain
    m = plant.n_inputs
    G0, G1 = G[:m], G[m : 2 * m]
    residual = float(np.abs(G1 - G0 @ (plant.A - plant.B @ G0)).max())
    batch = simulate_batch(
        controller,
        1e-8 * x0,
        seeds=np.random.SeedSequence(11).spawn(300),
        network=network,
        steps=50,
        metrics=False,
        options=LoopOptions(delay_free_reference=False),
    )
    relative = np.sum(batch.x[:, 50] ** 2, axis=1) / np.sum((1e-8 * x0) ** 2)
    # the linearized loop along sampled mode paths: x(k+1) = F_theta x(k) on xi
    rng = np.random.default_rng(12)
    P = np.asarray(loop.system.P)
    cumulative = np.cumsum(P, axis=1)
    F = np.stack([np.asarray(f) for f in loop.system.F])
    d = F.shape[1]
    paths = 20_000
    xi = np.zeros((paths, d))
    xi[:, : plant.n_states] = x0
    mode = np.zeros(paths, dtype=int)
    for _ in range(30):
        xi = np.einsum("pij,pj->pi", F[mode], xi)
        mode = (rng.random(paths)[:, None] > cumulative[mode]).sum(axis=1)
    final = np.sum(xi[:, : plant.n_states] ** 2, axis=1)
    return {
        "spectral_radius": radius,
        "G1_residual": residual,
        "runs": 300,
        "decayed_runs": int(np.sum(relative < 1.0)),
        "median_x2_at_50_relative": float(np.median(relative)),
        "paths": paths,
        "path_mean_x2_at_30": float(final.mean()),
        "path_max_x2_at_30": float(final.max()),
        "path_median_x2_at_30": float(np.median(final)),
    }


def baselines(scenario) -> dict:
    """The LQ cost of every controller over 300 runs of the paper's loop, against the
    full-information bound ``x0' X x0`` (``X`` the Riccati solution of the baselines'
    weights): NPC, with a perfect model, applies the delay-free LQR input whatever the delay."""
    import scipy.linalg

    Q_x, R_u = scenario.baseline_weights()
    A, B = scenario.plant.A, scenario.plant.B
    X = scipy.linalg.solve_discrete_are(A, B, Q_x, R_u)
    bound = float(scenario.x0 @ X @ scenario.x0)
    out: dict = {"bound": bound, "runs": 300}
    controllers = scenario.named_controllers()
    for name in ("PSMC", "#1", "PPC", "NPC"):
        batch = simulate_batch(
            controllers[name],
            scenario.x0,
            seeds=np.random.SeedSequence(2019).spawn(300),
            network=scenario.network,
            steps=300,
            options=LoopOptions(delay_free_reference=name == "NPC"),
        )
        x, u = batch.x[:, :300], batch.u
        cost = np.einsum("rki,ij,rkj->r", x, Q_x, x) + np.einsum("rki,ij,rkj->r", u, R_u, u)
        out[name] = {
            "mean_cost": float(cost.mean()),
            "cost_over_bound": float(cost.mean() / bound),
            "largest_relative_gap_to_bound": float(np.max(np.abs(cost / bound - 1.0))),
        }
        if name == "NPC":
            out[name]["largest_delay_invariance"] = float(np.max([m.delay_invariance for m in batch.metrics]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder for numbers.json (docs/analysis)")
    parser.add_argument("--only", nargs="+", help="recompute these parts only, keeping the others' numbers")
    args = parser.parse_args()
    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    parts = {
        "paper": lambda: paper_loops(scenario),
        "reaching_phase": lambda: reaching_phase(scenario),
        "departure": lambda: departure(scenario),
        "expected_cost": lambda: expected_cost(scenario),
        "stationary": lambda: stationary_moments(scenario),
        "agreement": lambda: monte_carlo_agreement(scenario),
        "lossy_links": lambda: lossy_links(scenario),
        "posterior": lambda: posterior(scenario),
        "links_certificate": links_certificate,
        "unstable_but_looks_stable": unstable_but_looks_stable,
        "baselines": lambda: baselines(scenario),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "numbers.json"
    data: dict = json.loads(path.read_text(encoding="utf-8")) if args.only and path.exists() else {}
    for name, part in parts.items():
        if args.only and name not in args.only:
            continue
        start = time.perf_counter()
        data[name] = part()
        print(f"{name}: {time.perf_counter() - start:.1f} s", flush=True)
        path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")  # written as it comes


if __name__ == "__main__":
    main()
