"""Exploration for diversity, beyond the paper: a stochastic action choice over Q_d.

Algorithm 1 acts greedily on Q_d. With ``temperature`` T > 0 the learner instead draws
action a with probability

    p(a) = exp(Q_d(s, a) / T) / sum_b exp(Q_d(s, b) / T)

(a softmax; Q values are shifted by their maximum first, which changes nothing but the
rounding). T = 0 is exactly the paper's greedy choice - ``greedy``, ties to the lowest
index - and draws no random number, so a run at T = 0 is bit-identical to the paper's.
The draws come from the run seed's own "explore" stream (``learner.seeding``), never from
the stream that seeds the simulators' samples.
"""
from __future__ import annotations

import numpy as np

from mfrl.learner.planner import greedy
from mfrl.learner.seeding import STREAMS


def softmax(q_row: np.ndarray, temperature: float) -> np.ndarray:
    """The action probabilities of one Q row at ``temperature`` > 0."""
    z = (q_row - np.max(q_row)) / temperature
    p = np.exp(z)
    return p / p.sum()


class ActionChoice:
    """Greedy at temperature 0 (the paper), softmax over Q_d above it, seeded from the run seed."""

    def __init__(self, temperature: float, seed: int) -> None:
        if temperature < 0:
            raise ValueError(f"temperature must be non-negative, got {temperature}")
        self.temperature = temperature
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, STREAMS["explore"]])))

    def __call__(self, q_row: np.ndarray) -> int:
        if self.temperature == 0:
            return greedy(q_row)
        return int(self._rng.choice(len(q_row), p=softmax(q_row, self.temperature)))
