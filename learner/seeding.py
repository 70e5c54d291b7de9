"""Seeds for every sample, derived from the run's seed alone.

The learner passes a seed with every ``sample`` call, so a simulator's randomness - local
or remote - is a function of the run seed, and the same seed gives the same run.
"""
from __future__ import annotations

import numpy as np

STREAMS = {"search": 1, "plausibility": 2, "reset": 3, "baseline": 4, "trial": 5, "explore": 6,
           "assess": 7, "gallery": 8}  # assess, gallery: fresh-seed replays of confirmed failures (benchmark, pictures)
_BLOCK = 4096


class SeedStream:
    """An endless, reproducible sequence of 63-bit seeds for one purpose of one run."""

    def __init__(self, seed: int, stream: str) -> None:
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, STREAMS[stream]])))
        self._block: list[int] = []
        self._pos = 0

    def next(self) -> int:
        if self._pos == len(self._block):
            self._block = self._rng.integers(0, 2**63, size=_BLOCK, dtype=np.int64).tolist()
            self._pos = 0
        z = self._block[self._pos]
        self._pos += 1
        return z


def derived_seed(seed: int, stream: str, *key: int) -> int:
    """A seed that depends only on (seed, stream, key): order of calls does not matter."""
    words = [seed, STREAMS[stream], *key]
    if any(w < 0 for w in words):
        raise ValueError("seeds and keys must be non-negative")
    return int(np.random.SeedSequence(words).generate_state(2, dtype=np.uint64)[0] >> np.uint64(1))
