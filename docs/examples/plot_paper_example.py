"""
# The paper's example: PSMC, #1 and #2 under two Markov links

The three controllers of the paper's Sec. IV on its third-order plant, over the two
Markov chains of its example (delays up to 2 steps and up to 2 consecutive dropouts on
each link), on one draw of the links: PSMC (the chattering-free reaching law and the
compensator that applies entry `d(k)` of the newest sequence), #1 (the same law, entry 0
held) and #2 (the classic reaching law (11) with the compensator).
"""

# %%
# The shipped scenario holds the plant, the surface, the law and the chains.
import matplotlib.pyplot as plt
import numpy as np

import cpsmc

scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
trace = scenario.network.sample(scenario.steps, 2019)  # one draw, shared by the three
results = {
    name: scenario.simulate(controller, trace=trace)
    for name, controller in scenario.paper_controllers().items()
}
for name, result in results.items():
    m = result.metrics
    print(
        f"{name:5s} settling {cpsmc.sim.metrics.format_time(m.settling_time)}, "
        f"TV(u) {m.tv_u:.4g}, tail |s| {m.s_tail_amplitude:.3g}"
    )

# %%
# The states and the sliding variables: #1 ignores the delay it could compensate, #2
# chatters in its band.
fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
for name, result in results.items():
    axes[0].plot(result.t, np.linalg.norm(result.x, axis=1), label=name)
    axes[1].plot(result.t, np.abs(result.s).max(axis=1), label=name)
axes[0].set_ylabel("|x(k)|")
axes[1].set_ylabel("max |s_i(k)|")
axes[1].set_yscale("log")
axes[1].set_xlabel("t (s)")
axes[0].legend()
fig.tight_layout()
