"""Learned determinism: a pair with one outcome so far is known after ceil(ln(1/delta)/epsilon)
samples, unknown again (back to m) at a second outcome, and the learner replans on it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mfrl.learner.knowledge import Knowledge, known_threshold, single_outcome_threshold
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings, profile_settings
from fakes import Scripted


@pytest.mark.parametrize("epsilon, delta, expected", [
    (0.25, 0.5, 3),    # the paper's: ln(2) / 0.25 = 2.77
    (0.1, 0.05, 30),   # ln(20) / 0.1 = 29.96
    (0.01, 0.01, 461),  # ln(100) / 0.01 = 460.5
])
def test_single_outcome_threshold_hand_computed(epsilon, delta, expected):
    assert single_outcome_threshold(epsilon, delta) == expected


def test_single_outcome_threshold_is_the_bound():
    for eps in (0.05, 0.25, 0.4):
        for delta in (0.01, 0.2, 0.5):
            n = single_outcome_threshold(eps, delta)
            assert (1 - eps) ** n <= math.exp(-eps * n) <= delta  # an outcome of mass >= eps missed w.p. <= delta
            assert n == 1 or math.exp(-eps * (n - 1)) > delta  # n - 1 do not meet the bound


def feed(k: Knowledge, outcomes: list[tuple[int, float]]) -> list[bool]:
    """Feed (next state, reward) samples of pair (0, 0); return known after each."""
    out = []
    for nxt, reward in outcomes:
        k.update(0, 0, nxt, reward, False)
        out.append(k.known(0, 0))
    return out


def test_known_after_n_identical_outcomes_and_reverted_by_a_second():
    k = Knowledge(n_actions=1, m=12, m_single=3)
    assert feed(k, [(1, 0.0)] * 3) == [False, False, True]
    assert k.watched(0, 0)
    assert feed(k, [(1, 0.0)]) == [True]  # still one outcome: known, and still watched
    assert feed(k, [(2, 0.0)]) == [False]  # a second next state: unknown again
    assert not k.watched(0, 0)
    assert feed(k, [(1, 0.0)] * 6) == [False] * 6  # back to the full threshold: 11 samples so far
    assert feed(k, [(1, 0.0)]) == [True]  # the 12th
    assert k.t_hat(0, 0) == {(1, False): 11 / 12, (2, False): 1 / 12}


def test_a_second_reward_or_failure_flag_is_a_second_outcome():
    k = Knowledge(n_actions=1, m=12, m_single=3)
    assert feed(k, [(1, 0.0), (1, 0.0), (1, 0.0), (1, -1.0)]) == [False, False, True, False]
    k2 = Knowledge(n_actions=1, m=12, m_single=3)
    for _ in range(3):
        k2.update(0, 0, 1, 0.0, False)
    k2.update(0, 0, 1, 0.0, False, failure=True)
    assert not k2.known(0, 0)


def test_off_means_the_full_threshold():
    k = Knowledge(n_actions=1, m=12)
    assert feed(k, [(1, 0.0)] * 12) == [False] * 11 + [True]


def outcome_stream(rng: np.random.Generator, p_rare: float, n: int) -> list[tuple[int, float]]:
    return [(2 if rng.random() < p_rare else 1, 0.0) for _ in range(n)]


@pytest.mark.parametrize("p_rare, known_at_3_min, known_at_3_max", [
    (0.0, 1.0, 1.0),    # deterministic: always known after 3
    (0.01, 0.95, 1.0),  # nearly deterministic: almost always known after 3 (and reverted when the rare one shows)
    (0.5, 0.0, 0.35),   # noisy: 3 identical outcomes have probability 0.25
])
def test_deterministic_nearly_deterministic_and_noisy(p_rare, known_at_3_min, known_at_3_max):
    rng = np.random.default_rng(7)
    known3, wrong = 0, 0
    trials = 400
    for _ in range(trials):
        k = Knowledge(n_actions=1, m=12, m_single=3)
        stream = outcome_stream(rng, p_rare, 12)
        known = feed(k, stream)
        known3 += known[2]
        seen = set()
        for i, (nxt, _r) in enumerate(stream):  # known while short of m only while one outcome was seen
            seen.add(nxt)
            if i < 11:
                wrong += known[i] and len(seen) > 1
        assert known[-1]  # every pair is known at m
    assert known_at_3_min <= known3 / trials <= known_at_3_max
    assert wrong == 0


def test_the_bound_holds_for_an_outcome_of_mass_epsilon():
    # an unseen outcome of mass epsilon = 0.25 is missed by 3 samples w.p. 0.75^3 = 0.42 <= delta = 0.5
    rng = np.random.default_rng(11)
    trials = 4000
    fooled = sum(all(nxt == 1 for nxt, _ in outcome_stream(rng, 0.25, 3)) for _ in range(trials))
    assert fooled / trials <= 0.5
    assert abs(fooled / trials - 0.75 ** 3) < 0.03


def test_the_learner_replans_when_a_watched_pair_shows_a_second_outcome():
    # action 0 pays 0, action 1 pays 1 four times, then 5 with another next state: greedy takes 1
    # once both are known on a single outcome (after 3 samples each), and the 5th sample of 1 makes
    # it unknown again, so it is sampled on up to the full threshold m = 12.
    table = {(0, 0): [(1, 0.0, "end")], (0, 1): [(1, 1.0, "end")] * 4 + [(2, 5.0, "end")] + [(1, 1.0, "end")] * 20}
    settings = LearnerSettings(learn_determinism=True, t_max=1)

    def after(n: int) -> MFRLFalsify:
        l = MFRLFalsify([Scripted("only", table, reward_max=5.0)], ["only"], settings, algorithm="sf")
        l.search((0,), n)
        return l

    k = after(6).K.levels[0]
    assert (k.count[0, 0], k.count[0, 1]) == (3, 3) and k.known(0, 0) and k.known(0, 1)
    k = after(8).K.levels[0]
    assert k.count[0, 1] == 5 and not k.known(0, 1)  # the second outcome: unknown, Q replanned optimistic
    l = after(15)
    assert l.K.levels[0].count[0, 1] == 12 and l.K.levels[0].known(0, 1)
    assert l.K.levels[0].count[0, 0] == 3  # the optimism went back to pair (0, 1), not elsewhere
    paper = MFRLFalsify([Scripted("only", table, reward_max=5.0)], ["only"], LearnerSettings(t_max=1), algorithm="sf")
    paper.search((0,), 12)
    assert paper.K.levels[0].count[0, 0] == 12 and not paper.K.levels[0].known(0, 1)  # off: m for every pair


def test_product_profile_learns_determinism_and_paper_does_not():
    assert profile_settings("product").learn_determinism
    assert not profile_settings("paper").learn_determinism
    assert known_threshold(0.25, 0.5) == 12
