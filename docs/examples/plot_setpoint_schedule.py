"""
# Following a schedule of setpoints through the lossy links

A double integrator (position and velocity, input the force per mass) tracks a schedule
of positions over the paper's two Markov links. The `Reference` gives each row's steady
state `(x_s, u_s)` from `[A - I, B; C_r, 0] [x_s; u_s] = [0; r]`; the law regulates about
it, and the QP keeps the input limits in absolute units.
"""

# %%
import matplotlib.pyplot as plt
import numpy as np

import cpsmc

T = 0.01
plant = cpsmc.Plant.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
surface = cpsmc.design_surface(plant, [0.9])  # the sliding pole, in the z-plane
law = cpsmc.PSMCLaw(
    cpsmc.PredictionModel(surface, 12, 9), cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, T)
)
schedule = cpsmc.Reference(plant, [[0.0], [1.0], [-0.5]], times=[0.0, 0.5, 2.0], C_r=[[1.0, 0.0]])
network = cpsmc.load_scenario(cpsmc.paper_scenario_path()).network  # the paper's chains
trace = network.sample(300, 7)
limits = cpsmc.InputConstraints(1, u_min=-40.0, u_max=40.0)
controllers = {
    "closed form": cpsmc.Controller(law, reference=schedule),
    "QP, |u| <= 40": cpsmc.Controller(
        law, constraints=limits, solver=cpsmc.SolverConfig("daqp"), reference=schedule, name="QP"
    ),
}
results = {name: cpsmc.simulate(c, [0.0, 0.0], trace=trace) for name, c in controllers.items()}

# %%
# One record per row of the schedule: the 2 % settling time, the overshoot and the error
# left at the end of the row.
for name, result in results.items():
    for t in result.tracking:
        print(
            f"{name:14s} from {t.start:4.1f} s to {t.value:+.1f}: settling "
            f"{cpsmc.sim.metrics.format_time(t.settling_time)}, overshoot {t.overshoot:5.1f} %, "
            f"final error {t.final_error:+.1e}"
        )

# %%
fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
for name, result in results.items():
    axes[0].plot(result.t, result.x[:, 0], label=name)
    axes[1].step(result.t[:-1], result.u[:, 0], where="post", label=name)
axes[0].step(result.t, results["closed form"].r[:, 0], "k--", where="post", lw=0.8, label="reference")
axes[1].axhline(40.0, color="k", ls=":", lw=0.8)
axes[1].axhline(-40.0, color="k", ls=":", lw=0.8)
axes[0].set_ylabel("position x1 (m)")
axes[1].set_ylabel("u (m/s^2)")
axes[1].set_xlabel("t (s)")
axes[0].legend()
fig.tight_layout()
print("largest |u| of the QP:", float(np.abs(results["QP, |u| <= 40"].u).max()))
