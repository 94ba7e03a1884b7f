"""Coverage of the fitted chains' credible sets, measured over refits on fresh traces.

For the paper's two chains (``Pi`` and ``Delta``, ``tau_max = rho_max = 2``) and traces of
each length: ``--refits`` pairs of fresh traces from the true chains, each pair fitted
(:func:`cpsmc.fit_delay_chain`), and counted when both true matrices lie inside

- the joint 95 % set of both fits (:func:`cpsmc.network.joint_boxes`: Bonferroni over
  their free entries), what ``certify_links`` certifies;
- the product of each entry's own 95 % interval (what the boxes were before).

Then the 95 % credible interval of the loop's spectral radius from ``analyze --posterior``
(the 2.5 and 97.5 % quantiles over posterior draws of both chains): how often it holds the
true chains' radius, on a double integrator over two 3-state links. Each coverage comes
with its Wilson interval. Run from the repository root::

    python benchmarks/coverage.py --refits 1000 --out docs/bench
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import cpsmc
from cpsmc.analysis.loop import linearized_loop
from cpsmc.analysis.posterior import posterior_radii
from cpsmc.network import fit_delay_chain, joint_boxes
from cpsmc.sim.metrics import wilson_interval

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the shared small loop of tests/reference
from tests.reference.small_loop import small_loop  # noqa: E402


def _inside(lower, upper, P) -> bool:
    return bool(np.all((lower <= P + 1e-12) & (P <= upper + 1e-12)))


def chain_coverage(network, steps: int, refits: int, seed: int) -> dict:
    truth = {"ca": network.ca, "sc": network.sc}
    joint = marginal = 0
    for child in np.random.SeedSequence([seed, steps]).spawn(refits):
        a, b = (np.random.default_rng(c) for c in child.spawn(2))
        fits = {
            "ca": fit_delay_chain(truth["ca"].sample(steps, a), truth["ca"].tau_max, truth["ca"].rho_max),
            "sc": fit_delay_chain(truth["sc"].sample(steps, b), truth["sc"].tau_max, truth["sc"].rho_max),
        }
        boxes = joint_boxes(fits, 0.95)
        joint += all(_inside(*boxes[link], truth[link].P) for link in truth)
        marginal += all(_inside(*fits[link].marginal_interval(0.95), truth[link].P) for link in truth)
    return {
        "steps": steps,
        "refits": refits,
        "joint": joint / refits,
        "joint_interval": list(wilson_interval(joint, refits)),
        "per_entry_product": marginal / refits,
        "per_entry_product_interval": list(wilson_interval(marginal, refits)),
        "free_entries": fits["ca"].free_entries + fits["sc"].free_entries,
    }


def radius_coverage(steps: int, refits: int, draws: int, seed: int) -> dict:
    _, controller, network = small_loop()
    chain = network.ca
    true = linearized_loop(controller, network).system.spectral_radius()
    inside = 0
    for child in np.random.SeedSequence([seed, 7]).spawn(refits):
        a, b, c = (np.random.default_rng(g) for g in child.spawn(3))
        fits = {
            "ca": fit_delay_chain(chain.sample(steps, a), 1, 1),
            "sc": fit_delay_chain(chain.sample(steps, b), 1, 1),
        }
        radii = posterior_radii(controller, fits, draws, c, compose="sum").radii
        low, high = np.quantile(radii, [0.025, 0.975])
        inside += bool(low <= true <= high)
    return {
        "steps": steps,
        "refits": refits,
        "draws": draws,
        "true_radius": true,
        "coverage": inside / refits,
        "coverage_interval": list(wilson_interval(inside, refits)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--refits", type=int, default=1000)
    parser.add_argument("--radius-refits", type=int, default=200)
    parser.add_argument("--draws", type=int, default=100)
    parser.add_argument("--seed", type=int, default=2019)
    parser.add_argument("--out", required=True, help="folder for coverage.json, coverage.md and coverage.png")
    args = parser.parse_args()
    network = cpsmc.load_scenario(cpsmc.paper_scenario_path()).network
    chains = []
    for steps in (300, 1000, 3000, 10_000, 30_000):
        chains.append(chain_coverage(network, steps, args.refits, args.seed))
        print(json.dumps(chains[-1]), flush=True)
    radius = radius_coverage(3000, args.radius_refits, args.draws, args.seed)
    print(json.dumps(radius), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = {"level": 0.95, "chains": chains, "radius": radius}
    (out / "coverage.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [row["steps"] for row in chains]
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=150)
    for key, label in (
        ("joint", "joint 95 % set (Bonferroni)"),
        ("per_entry_product", "each entry's 95 % interval"),
    ):
        values = np.array([row[key] for row in chains])
        bounds = np.array([row[f"{key}_interval"] for row in chains])
        ax.errorbar(
            steps,
            values,
            yerr=[values - bounds[:, 0], bounds[:, 1] - values],
            marker="o",
            capsize=3,
            label=label,
        )
    ax.axhline(0.95, color="k", lw=0.8, ls="--", label="stated level 0.95")
    ax.set(xscale="log", xlabel="trace length per link (steps)", ylabel="both true chains inside",
           title=f"Coverage over {args.refits} refits of the paper's chains (Wilson 95 % intervals)")  # fmt: skip
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "coverage.png")
    text = [
        "# Coverage of the fitted chains' credible sets",
        "",
        f"Written by `python benchmarks/coverage.py --refits {args.refits} --out docs/bench` (numbers: "
        "[coverage.json](coverage.json)). Both true chains of the paper inside the set, over refits on fresh "
        "traces, with Wilson 95 % intervals:",
        "",
        "| steps per link | joint 95 % set | interval | each entry's 95 % interval | interval |",
        "|---|---|---|---|---|",
    ]
    for row in chains:
        text.append(
            f"| {row['steps']} | {row['joint']:.3f} | [{row['joint_interval'][0]:.3f}, {row['joint_interval'][1]:.3f}] | "
            f"{row['per_entry_product']:.3f} | [{row['per_entry_product_interval'][0]:.3f}, "
            f"{row['per_entry_product_interval'][1]:.3f}] |"
        )
    text += [
        "",
        "![coverage](coverage.png)",
        "",
        f"The spectral radius's 95 % credible interval from {radius['draws']} posterior draws held the true "
        f"radius ({radius['true_radius']:.4f}) in {radius['coverage']:.3f} of {radius['refits']} refits on "
        f"{radius['steps']} steps per link ([{radius['coverage_interval'][0]:.3f}, {radius['coverage_interval'][1]:.3f}]).",
    ]
    (out / "coverage.md").write_text("\n".join(text) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
