"""
# A constant disturbance: error feedback or integral action?

A constant load `w` on the double integrator leaves an offset between the position and
its setpoint. Two remedies are at hand: the paper's error feedback (18)-(20) (`H = I`),
which corrects the prediction by the errors it has seen, and an integral action, the
plant augmented with `z(k+1) = z(k) + C_r x(k) - r` and the surface designed on `[x; z]`
(`integral_augmentation`). At any equilibrium of the augmented loop `z` is constant, so
`C_r x = r`: only the integral action removes the offset, for a load on the input's
direction (matched) and for any other (unmatched). Error feedback shrinks the offset (by
a factor of about 500 for the matched load without delay, less than 2 for the unmatched
one) but removes neither; under the links the integral action leaves a zero-mean
fluctuation of about 1 cm that the random delays drive.
"""

# %%
import matplotlib.pyplot as plt
import numpy as np

import cpsmc

T, steps, r = 0.01, 3000, 1.0
plant = cpsmc.Plant.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
network = cpsmc.load_scenario(cpsmc.paper_scenario_path()).network
reaching = cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, T)


def law(model, poles, H):
    return cpsmc.PSMCLaw(cpsmc.PredictionModel(cpsmc.design_surface(model, poles), 12, 9), reaching, H=H)


def runs(w, link):
    """The position error of the three remedies under the load w, with or without the links."""
    setpoint = cpsmc.Reference(plant, [r], C_r=[[1.0, 0.0]])
    loads = np.tile(w, (steps, 1))
    out = {}
    for H in (0.0, 1.0):
        controller = cpsmc.Controller(law(plant, [0.9], H), reference=setpoint)
        result = cpsmc.simulate(
            controller,
            [0.0, 0.0],
            network=link,
            steps=steps,
            rng=1,
            options=cpsmc.LoopOptions(disturbance=loads),
        )
        out[f"H = {H:g}"] = result.x[:, 0] - r
    augmented = cpsmc.integral_augmentation(plant, [[1.0, 0.0]])
    controller = cpsmc.Controller(law(augmented, [0.95, 0.97], 0.0))
    # the setpoint enters the integrator as the augmented plant's disturbance -r
    loads = np.tile(np.r_[w, -r], (steps, 1))
    result = cpsmc.simulate(
        controller,
        [0.0, 0.0, 0.0],
        network=link,
        steps=steps,
        rng=1,
        options=cpsmc.LoopOptions(disturbance=loads),
    )
    out["integral"] = result.x[:, 0] - r
    return out


loads = {"matched": plant.B[:, 0] * 2.0, "unmatched": np.array([1e-3, 0.0])}
errors = {
    (kind, link): runs(w, network if link == "links" else None)
    for kind, w in loads.items()
    for link in ("no delay", "links")
}

# %%
# The offset: the mean error over the last 10 s (and its largest size there).
for (kind, link), by_remedy in errors.items():
    cells = [
        f"{name}: {e[-1000:].mean():+.1e} (max {np.abs(e[-1000:]).max():.0e})"
        for name, e in by_remedy.items()
    ]
    print(f"{kind:9s} {link:8s} " + " | ".join(cells))

# %%
fig, axes = plt.subplots(2, 2, figsize=(8, 5), sharex=True, sharey=True)
t = np.arange(steps + 1) * T
for ax, ((kind, link), by_remedy) in zip(axes.flat, errors.items(), strict=True):
    for name, e in by_remedy.items():
        ax.plot(t, e, lw=1.0, label=name)
    ax.set_title(f"{kind} load, {link}", fontsize=9)
    ax.set_ylim(-0.05, 0.05)
    ax.axhline(0.0, color="k", lw=0.5)
axes[0, 0].legend(fontsize=7)
for ax in axes[1]:
    ax.set_xlabel("t (s)")
for ax in axes[:, 0]:
    ax.set_ylabel("x1 - r (m)")
fig.tight_layout()
