"""Exploration beyond the paper: the softmax choice, its seeding, and the bounded marginal update."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fakes import Chain
from golden.record_paper_runs import run
from mfrl.learner.exploration import ActionChoice, softmax
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.results import Step
from mfrl.learner.settings import LearnerSettings, profile_settings, resolve_profile

Q_ROW = np.array([0.0, 1.0, 2.0, 0.5, -1.0])


@pytest.mark.slow
@pytest.mark.parametrize("temperature", [0.5, 1.0, 5.0])
def test_softmax_frequencies_match_the_temperature_within_a_binomial_bound(temperature):
    n = 20_000
    choose = ActionChoice(temperature, seed=11)
    counts = np.bincount([choose(Q_ROW) for _ in range(n)], minlength=len(Q_ROW))
    z = sum(math.exp(q / temperature) for q in Q_ROW)
    for a, q in enumerate(Q_ROW):
        p = math.exp(q / temperature) / z  # worked out apart from the module's softmax
        assert abs(counts[a] - n * p) <= 4.5 * math.sqrt(n * p * (1 - p)) + 1, (a, counts[a], n * p)


def test_softmax_is_shift_invariant_and_stable_for_large_values():
    assert np.allclose(softmax(Q_ROW + 1e6, 2.0), softmax(Q_ROW, 2.0))
    assert softmax(np.array([1e308, 0.0]), 1.0).tolist() == [1.0, 0.0]


def test_temperature_zero_is_the_greedy_choice_and_draws_nothing():
    choose = ActionChoice(0.0, seed=1)
    state = choose._rng.bit_generator.state
    assert [choose(np.array(r)) for r in ([0.0, 3.0, 3.0], [5.0, 1.0], [-1.0, -1.0])] == [1, 0, 0]
    assert choose._rng.bit_generator.state == state


def test_a_positive_temperature_changes_the_run_and_is_reproducible_per_seed():
    paper = run("mf", 5.0, 0, 200)
    warm = LearnerSettings(r_inc=5.0, temperature=5.0)
    a, b = run("mf", 5.0, 0, 200, settings=warm), run("mf", 5.0, 0, 200, settings=warm)
    assert a == b
    assert a["log"] != paper["log"]


def learned_chain(r_inc: float, r_inc_max: float) -> tuple[MFRLFalsify, list[Step]]:
    """Chain 0 -> 1 -> 2 -> 3 (terminal), action 0 pays 1 and action 1 pays 0; every pair known."""
    sim = Chain("only", end=3, n_actions=2, rewards={t: [1.0, 0.0] for t in range(3)})
    l = MFRLFalsify([sim], settings=LearnerSettings(r_inc=r_inc, r_inc_max=r_inc_max), known_samples=[1])
    f = []
    for t in range(3):
        for a in (1, 0):
            step, *_ = l.sample_and_learn(0, (t,), l.K.index((t,)), a)
        f.append(step)
    return l, f


def test_the_bounded_marginal_update_stops_at_its_bound():
    l, f = learned_chain(r_inc=0.4, r_inc_max=1.0)
    targets = []
    for _ in range(30):
        target = l.marginal_update(f)
        assert l.K.shaping.min() >= -1.0
        if target is None:
            break
        targets.append(target)
    assert target is None and 3 <= len(targets) <= 9  # every pair of f reached its bound or indifference
    assert l.marginal_update(f) is None and l.K.shaping.min() >= -1.0


def test_the_paper_marginal_update_is_unbounded():
    l, f = learned_chain(r_inc=0.4, r_inc_max=0.0)
    for _ in range(30):
        assert l.marginal_update(f) is not None
    assert l.K.shaping.min() < -1.0


def test_profiles_paper_keeps_every_default_and_product_differs_in_one_place():
    assert profile_settings("paper") == LearnerSettings(profile="paper")
    product = profile_settings("product")
    assert product.profile == "product"
    assert resolve_profile({"profile": "product", "trust_deterministic": False})["trust_deterministic"] is False
    assert resolve_profile({}) == resolve_profile({"profile": "product"})
    assert resolve_profile({"profile": "paper", "gamma": 0.9}) == {"profile": "paper", "gamma": 0.9}
