"""Knowledge K: what the learner knows about each fidelity's model, and how well.

For every fidelity d and state-action pair (s, a) the learner keeps the sample count, the
count of each observed outcome (next state, terminal) - normalised, these are T-hat - and
a running average of the reward (R-hat). A pair is *known* once its count reaches the
KWIK threshold ``m`` of its fidelity; until then it is unknown (the KWIK "bottom"). The
threshold may differ per fidelity (a deterministic one needs a single sample).

**Learned determinism** (``m_single``, beyond the paper): a pair whose samples so far all gave
one outcome - the same next state, terminal flag, failure flag and reward - is known after
``m_single`` = ceil(ln(1/delta) / epsilon) samples (``single_outcome_threshold``) instead of m.
It stays *watched*: its samples are still learned until it has m of them, and the sample that
shows a second outcome (or reward) makes it unknown again, back to the full threshold m - the
learner replans the fidelity on the spot (``MFRLFalsify.learn``), so every value built on the
single outcome is recomputed from the model with the pair unknown (optimistic).

The highest fidelity's knowledge also keeps, for each distinct outcome (pair, next state,
terminal, failure) it observed, the seed and reward of its first sample and the info of a
failing one (``witnesses``): evidence a failure check can cite, so that a failure confirmed
from D's knowledge still has a witness that re-runs.

The knowledge-based shaping term of the marginal update (the KMDP's R(s, a, K)) lives in
``KnowledgeBase.shaping``, apart from the learned reward, so later samples never average
it away; the repeat penalty (``repeat_penalty``, learner/mfrl.py) lowers the same term.
``KnowledgeBase.failure_paths`` counts, per pair, the distinct confirmed failure paths through it.

States are indexed as they are discovered (``StateIndex``); arrays grow with them, so
planning works on the explored part of the state space only (the paper's S-hat).
"""
from __future__ import annotations

import math

import numpy as np

from mfrl.protocol.simulator import State


def single_outcome_threshold(epsilon: float, delta: float) -> int:
    """Samples after which a pair that gave one outcome every time is known: ceil(ln(1/delta) / epsilon).

    If the pair had another outcome (or reward) of total probability at least epsilon, n
    independent samples would all miss it with probability (1 - epsilon)^n <= exp(-epsilon n),
    which is at most delta once n >= ln(1/delta) / epsilon. So after that many identical
    outcomes, with confidence at least 1 - delta, the unseen outcomes weigh less than epsilon:
    T-hat (mass 1 on the one outcome) is within epsilon of T, the accuracy the Hoeffding
    threshold asks for. With the paper's epsilon = 0.25, delta = 0.5: ceil(2.77) = 3 (against
    m = 12). A single sample of another outcome refutes it (back to m).
    """
    if not 0.0 < epsilon:
        raise ValueError(f"epsilon must be positive, got {epsilon}")
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must be in (0, 1), got {delta}")
    return max(1, math.ceil(math.log(1.0 / delta) / epsilon))


def known_threshold(epsilon: float, delta: float) -> int:
    """KWIK known threshold m(epsilon, delta) from the Hoeffding bound.

    For n i.i.d. samples of a quantity bounded in [0, 1] (here each outcome indicator,
    whose mean is T(s'|s, a), and the reward rescaled to [0, 1]),
    P(|mean - expectation| >= epsilon) <= 2 exp(-2 n epsilon^2). Asking this to be at most
    delta gives

        m = ceil( ln(2 / delta) / (2 epsilon^2) ).

    With the paper's epsilon = 0.25, delta = 0.5: m = ceil(ln 4 / 0.125) = 12.
    """
    if not 0.0 < epsilon:
        raise ValueError(f"epsilon must be positive, got {epsilon}")
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must be in (0, 1), got {delta}")
    return max(1, math.ceil(math.log(2.0 / delta) / (2.0 * epsilon**2)))


class StateIndex:
    """States in order of discovery: tuple -> row index, and back."""

    def __init__(self) -> None:
        self._index: dict[State, int] = {}
        self.states: list[State] = []

    def __len__(self) -> int:
        return len(self.states)

    def __contains__(self, state: State) -> bool:
        return state in self._index

    def get(self, state: State) -> int | None:
        return self._index.get(state)

    def add(self, state: State) -> int:
        """The index of ``state``, adding it if new."""
        i = self._index.get(state)
        if i is None:
            i = self._index[state] = len(self.states)
            self.states.append(state)
        return i


def _grown(a: np.ndarray, rows: int, fill: float | int = 0) -> np.ndarray:
    out = np.full((rows, *a.shape[1:]), fill, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


class Knowledge:
    """K_d for one fidelity: counts, outcome counts and reward averages per pair.

    Outcomes are stored flat (one slot per distinct (pair, next state, terminal)), which
    is the sparse transition model value iteration consumes without a Python loop.
    """

    def __init__(self, n_actions: int, m: int, capacity: int = 64, record_witnesses: bool = False,
                 m_single: int | None = None) -> None:
        """``m``: the known threshold; ``m_single`` (< m, or None: off): the threshold of a pair
        whose samples all gave one outcome (learned determinism)."""
        self.n_actions = n_actions
        self.m = m
        self.m_single = m_single if m_single is not None and m_single < m else None
        # (pair, next, terminal, failure) -> (seed, reward, info of a failure) of its first sample
        self.record_witnesses = record_witnesses
        self.witnesses: dict[tuple[int, int, bool, bool], tuple[int, float, dict | None]] = {}
        self.fresh: list[tuple[int, int, bool, bool]] = []  # witnesses added since the last ``take_fresh``
        self.count = np.zeros((capacity, n_actions), dtype=np.int64)
        self.reward_sum = np.zeros((capacity, n_actions), dtype=np.float64)
        self.first_reward = np.zeros((capacity, n_actions), dtype=np.float64)  # the reward of each pair's first sample
        self.first_failure = np.zeros((capacity, n_actions), dtype=bool)  # and its failure flag
        self.mixed = np.zeros((capacity, n_actions), dtype=bool)  # the pair gave two outcomes (or two rewards)
        self.noisy = False  # some pair of this fidelity gave two outcomes (or two rewards)
        self._slots: dict[tuple[int, int, bool], int] = {}
        self._by_pair: dict[int, list[int]] = {}
        self.out_pair = np.zeros(capacity, dtype=np.int64)  # flat pair s * A + a
        self.out_next = np.zeros(capacity, dtype=np.int64)
        self.out_terminal = np.zeros(capacity, dtype=bool)
        self.out_count = np.zeros(capacity, dtype=np.int64)
        self.n_outcomes = 0
        # flat pairs, one per sample of a pair known before or after it: the pairs whose planning
        # model may have changed (what incremental planning, learner/sweeping.py, replans from);
        # kept only while ``log_changes`` (set by incremental planning: nothing grows otherwise)
        self.changed: list[int] = []
        self.log_changes = False

    def grow(self, rows: int) -> None:
        if rows > self.count.shape[0]:
            self.count = _grown(self.count, rows)
            self.reward_sum = _grown(self.reward_sum, rows)
            self.first_reward = _grown(self.first_reward, rows)
            self.first_failure = _grown(self.first_failure, rows)
            self.mixed = _grown(self.mixed, rows)

    def known(self, s: int, a: int) -> bool:
        n = self.count[s, a]
        return bool(n >= self.m or (self.m_single is not None and n >= self.m_single and not self.mixed[s, a]))

    def known_mask(self, rows: int) -> np.ndarray:
        known = self.count[:rows] >= self.m
        if self.m_single is not None:
            known |= (self.count[:rows] >= self.m_single) & ~self.mixed[:rows]
        return known

    def watched(self, s: int, a: int) -> bool:
        """Known on a single outcome but short of m samples: its samples are still learned, and a
        second outcome makes it unknown again."""
        return self.m_single is not None and self.m_single <= self.count[s, a] < self.m and not self.mixed[s, a]

    def update(self, s: int, a: int, s_next: int, reward: float, terminal: bool, failure: bool = False,
               seed: int | None = None, info: dict | None = None) -> bool:
        """Add one sample of (s, a); return True if this sample made the pair known (a sample that
        makes a watched pair unknown again returns False: compare ``known`` before and after).

        ``failure``, ``seed`` and ``info`` are kept as evidence (``witnesses``) when this
        knowledge records witnesses and the sample has a seed."""
        pair = s * self.n_actions + a
        was_known = self.log_changes and self.known(s, a)
        if self.record_witnesses and seed is not None:
            evidence = (pair, s_next, bool(terminal), bool(failure))
            if evidence not in self.witnesses:
                self.witnesses[evidence] = (seed, reward, info if failure else None)
                self.fresh.append(evidence)
        key = (pair, s_next, bool(terminal))
        slot = self._slots.get(key)
        if self.count[s, a] == 0:
            self.first_reward[s, a], self.first_failure[s, a] = reward, failure
        elif slot is None or reward != self.first_reward[s, a] or bool(failure) != self.first_failure[s, a]:
            self.mixed[s, a] = True  # a second outcome: not deterministic
            self.noisy = True
        if slot is None:
            slot = self._slots[key] = self.n_outcomes
            self.n_outcomes += 1
            if slot >= self.out_pair.shape[0]:
                cap = 2 * self.out_pair.shape[0]
                self.out_pair = _grown(self.out_pair, cap)
                self.out_next = _grown(self.out_next, cap)
                self.out_terminal = _grown(self.out_terminal, cap)
                self.out_count = _grown(self.out_count, cap)
            self.out_pair[slot], self.out_next[slot], self.out_terminal[slot] = pair, s_next, terminal
            self._by_pair.setdefault(pair, []).append(slot)
        self.out_count[slot] += 1
        self.count[s, a] += 1
        self.reward_sum[s, a] += reward
        if self.log_changes and (was_known or self.known(s, a)):
            self.changed.append(pair)
        n = self.count[s, a]
        if self.m_single is not None and not self.mixed[s, a]:
            return bool(n == self.m_single)
        return bool(n == self.m)

    def observed(self, s: int, a: int, s_next: int) -> bool:
        """Has (s, a) -> s_next ever been sampled in this fidelity?"""
        pair = s * self.n_actions + a
        return (pair, s_next, False) in self._slots or (pair, s_next, True) in self._slots

    def witness(self, s: int, a: int, s_next: int, terminal: bool, failure: bool
                ) -> tuple[int, float, dict | None] | None:
        """(seed, reward, info) of the first sample of (s, a) that gave this outcome, or None."""
        return self.witnesses.get((s * self.n_actions + a, s_next, bool(terminal), bool(failure)))

    def take_fresh(self) -> list[tuple[int, int, bool, bool]]:
        """The outcomes witnessed since the last call (pair, next, terminal, failure)."""
        fresh, self.fresh = self.fresh, []
        return fresh

    def t_hat(self, s: int, a: int) -> dict[tuple[int, bool], float]:
        """T-hat(. | s, a) as {(next index, terminal): probability} (empty if never sampled)."""
        n = self.count[s, a]
        slots = self._by_pair.get(s * self.n_actions + a, [])
        return {(int(self.out_next[k]), bool(self.out_terminal[k])): self.out_count[k] / n for k in slots}

    def r_hat(self, rows: int) -> np.ndarray:
        """R-hat(s, a), the running average reward (0 where never sampled)."""
        n = self.count[:rows]
        return np.divide(self.reward_sum[:rows], n, out=np.zeros(n.shape), where=n > 0)

    def outcomes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(pair, next, terminal, count) arrays of every distinct observed outcome."""
        k = self.n_outcomes
        return self.out_pair[:k], self.out_next[:k], self.out_terminal[:k], self.out_count[:k]


class KnowledgeBase:
    """K over all fidelities (index 0 = lowest), the shared state index, and the shaping term."""

    def __init__(self, n_fidelities: int, n_actions: int, m: int | list[int],
                 m_single: list[int | None] | None = None) -> None:
        """``m``: the known threshold, one for every fidelity or one per fidelity (lowest first);
        ``m_single``: per fidelity, the threshold of a pair with a single outcome (None: off)."""
        ms = [m] * n_fidelities if isinstance(m, int) else list(m)
        if len(ms) != n_fidelities or any(k < 1 for k in ms):
            raise ValueError(f"need {n_fidelities} known thresholds of at least 1, got {m}")
        singles = list(m_single) if m_single is not None else [None] * n_fidelities
        if len(singles) != n_fidelities or any(k is not None and k < 1 for k in singles):
            raise ValueError(f"need {n_fidelities} single-outcome thresholds (None or at least 1), got {m_single}")
        self.states = StateIndex()
        self.n_actions = n_actions
        self.levels = [Knowledge(n_actions, k, record_witnesses=d == n_fidelities - 1, m_single=one)
                       for d, (k, one) in enumerate(zip(ms, singles))]
        self.shaping = np.zeros((64, n_actions))  # R_K(s, a): the marginal update's term
        self.shaped: list[int] = []  # flat pairs whose shaping changed, in order (set_shaping, while logging)
        # per pair, how many distinct confirmed failure paths pass through it (the repeat penalty's choice)
        self.failure_paths = np.zeros((64, n_actions), dtype=np.int64)

    @property
    def capacity(self) -> int:
        return self.shaping.shape[0]

    def index(self, state: State) -> int:
        """Row of ``state``, growing every array when a new state is discovered."""
        i = self.states.add(state)
        if i >= self.capacity:
            rows = 2 * self.capacity
            self.shaping = _grown(self.shaping, rows)
            self.failure_paths = _grown(self.failure_paths, rows)
            for k in self.levels:
                k.grow(rows)
        return i

    def set_shaping(self, s: int, a: int, value: float) -> None:
        """Set R_K(s, a), logging the pair for incremental planning (``log_changes``)."""
        self.shaping[s, a] = value
        if self.log_changes:
            self.shaped.append(s * self.n_actions + a)

    @property
    def log_changes(self) -> bool:
        """Whether every level logs the pairs whose model changed (incremental planning reads the logs)."""
        return all(k.log_changes for k in self.levels)

    @log_changes.setter
    def log_changes(self, on: bool) -> None:
        for k in self.levels:
            k.log_changes = on

    def known_at(self, d: int, s: int, a: int) -> bool:
        """Known at fidelity d: K_{d'} knows (s, a) for some d' >= d (information passed down)."""
        return any(k.known(s, a) for k in self.levels[d:])

    def source(self, d: int) -> np.ndarray:
        """For each pair, the highest fidelity d' >= d that knows it, or -1 (Alg. 1, plan)."""
        rows = len(self.states)
        src = np.full((rows, self.n_actions), -1, dtype=np.int64)
        for dd in range(d, len(self.levels)):
            src[self.levels[dd].known_mask(rows)] = dd
        return src
