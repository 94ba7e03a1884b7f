"""``SeedSequence(seed).generate_state(1, uint64)`` of many integer seeds at once.

The compiled engine seeds each run's generator with the first 64-bit word of its seed's
:class:`numpy.random.SeedSequence` (SPEC 7). Built one by one that costs about 40 us a
seed, as long as the whole compiled batch of a thousand runs; here it is the same
arithmetic (numpy's hash mixing of the entropy into a pool of four 32-bit words, then
the words drawn from the pool), done on every seed at once. Seeds of one 32-bit word
(0 <= seed < 2**32) take this path; any other seed, a SeedSequence among them, is built
by numpy itself. ``tests/test_batch.py`` compares both for many seeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["first_words"]

_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_POOL = 4
_MASK = 0xFFFFFFFF


def _pool(entropy: np.ndarray) -> np.ndarray:
    """The pools ``(4, R)`` of one-word entropies ``entropy`` ``(R,)`` (uint64 holding
    uint32 values: products are reduced modulo 2**32 by hand)."""
    const = _INIT_A

    def hashmix(value: np.ndarray) -> np.ndarray:
        nonlocal const
        value = value ^ const
        const = (const * _MULT_A) & _MASK
        value = (value * const) & _MASK
        return value ^ (value >> 16)

    zero = np.zeros_like(entropy)
    mixer = [hashmix(entropy if i == 0 else zero) for i in range(_POOL)]
    for src in range(_POOL):
        for dst in range(_POOL):
            if src != dst:
                hashed = hashmix(mixer[src])
                result = (_MIX_L * mixer[dst] - _MIX_R * hashed) & _MASK
                mixer[dst] = result ^ (result >> 16)
    return np.stack(mixer)


def first_words(seeds: Sequence[Any]) -> np.ndarray:
    """``SeedSequence(s).generate_state(1, np.uint64)[0]`` for each seed, as ``(R,)`` uint64.

    Parameters
    ----------
    seeds : sequence of int or numpy.random.SeedSequence
        One seed per run.
    """
    words = np.empty(len(seeds), dtype=np.uint64)
    small = [
        i
        for i, s in enumerate(seeds)
        if isinstance(s, (int, np.integer)) and not isinstance(s, bool) and 0 <= int(s) <= _MASK
    ]
    rest = sorted(set(range(len(seeds))) - set(small))
    if small:
        pool = _pool(np.array([int(seeds[i]) for i in small], dtype=np.uint64))
        const, state = _INIT_B, []
        for i in range(2):  # two 32-bit words, from the pool in turn: one uint64, low word first
            value = pool[i % _POOL] ^ const
            const = (const * _MULT_B) & _MASK
            value = (value * const) & _MASK
            state.append(value ^ (value >> 16))
        words[small] = state[0] | (state[1] << np.uint64(32))
    for i in rest:
        sequence = (
            seeds[i] if isinstance(seeds[i], np.random.SeedSequence) else np.random.SeedSequence(seeds[i])
        )
        words[i] = sequence.generate_state(1, np.uint64)[0]
    return words
