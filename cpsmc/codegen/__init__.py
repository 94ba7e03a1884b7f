"""Generated C99 of the loop: the sequence function, the closed loop on a delay trace, the
actuator and the batch entry (:mod:`~cpsmc.codegen.c_loop`); the build-and-cache helper
shared by every compiled artifact (:mod:`~cpsmc.codegen.build`); the compiled engine
behind ``simulate_batch(engine="c")`` (:mod:`~cpsmc.codegen.compiled`); and the embedded
constrained step from OSQP's code generation (:mod:`~cpsmc.codegen.embedded`).

May import: :mod:`cpsmc.model`, :mod:`cpsmc.network`, :mod:`cpsmc.qp` and
:mod:`cpsmc.control`.
"""

from __future__ import annotations

from .c_loop import GeneratedCode, generate

__all__ = ["GeneratedCode", "generate"]
