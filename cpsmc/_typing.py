"""Type aliases every layer uses (private helper at the bottom of the layers).

Arrays are ``numpy.typing`` arrays; ``ArrayLike`` is what a function accepts and turns
into a float array itself (lists, tuples, arrays).
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["ArrayLike", "FloatArray", "IntArray", "BoolArray", "Seed"]

ArrayLike: TypeAlias = npt.ArrayLike
FloatArray: TypeAlias = npt.NDArray[np.floating]
IntArray: TypeAlias = npt.NDArray[np.integer]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
#: What a function that draws random numbers takes (SPEC 7).
Seed: TypeAlias = "int | np.integer | np.random.SeedSequence | np.random.Generator | None"
