"""The small loop the analysis tests and benchmarks share: a double integrator (T = 10 ms,
sliding pole 0.9, N = 6, M = 4, H = 0) over two copies of one 3-state delay chain."""

from __future__ import annotations

import cpsmc

#: The links' chain: tau_max = rho_max = 1.
CHAIN = [[0.7, 0.3, 0.0], [0.6, 0.3, 0.1], [0.8, 0.2, 0.0]]


def small_loop() -> tuple[cpsmc.Plant, cpsmc.Controller, cpsmc.Network]:
    """The plant, its PSMC controller and the network of two :data:`CHAIN` links."""
    T = 0.01
    plant = cpsmc.Plant.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
    law = cpsmc.PSMCLaw(
        cpsmc.PredictionModel(cpsmc.design_surface(plant, [0.9]), 6, 4),
        cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, T),
        H=0.0,
    )
    network = cpsmc.Network(cpsmc.DelayChain(1, 1, CHAIN), cpsmc.DelayChain(1, 1, CHAIN))
    return plant, cpsmc.Controller(law), network
