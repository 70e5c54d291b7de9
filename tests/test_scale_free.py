"""The scale-free action choice: under ``reward_units = "relative"`` (the product's) every
reward-valued setting is in units of the largest announced |reward|, so a simulator whose
rewards are all scaled by a factor gets the very same search - the same actions, the same
samples, the same failures."""
from __future__ import annotations

from collections import Counter

import pytest

from mfrl.learner.mfrl import MFRLFalsify, reward_unit
from mfrl.learner.settings import profile_settings
from mfrl.services.pursuit import Pursuit

S0 = Pursuit("high").reset(0)


class Recording:
    """A simulator that records every (state, action) it is asked to sample."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, []

    def info(self):
        return self.inner.info()

    def reset(self, seed):
        return self.inner.reset(seed)

    def sample(self, state, action, seed):
        self.calls.append((state, action))
        return self.inner.sample(state, action, seed)


def run(scale: float, **overrides):
    sims = [Recording(Pursuit(f, reward_scale=scale)) for f in ("low", "high")]
    settings = profile_settings("product", t_max=20, **overrides)
    l = MFRLFalsify(sims, ["low", "high"], settings, seed=5)
    r = l.search(S0, 40)
    return [s.calls for s in sims], r


def frequencies(calls) -> Counter:
    return Counter(a for fidelity in calls for _s, a in fidelity)


def test_reward_unit_is_the_largest_announced_magnitude():
    assert reward_unit([Pursuit("low").info(), Pursuit("high").info()]) == 50.0
    assert reward_unit([Pursuit("low", reward_scale=10).info()]) == 500.0


@pytest.mark.parametrize("scale", [8.0, 0.25])
def test_scaled_rewards_give_identical_action_frequencies(scale):
    (calls1, r1), (calls2, r2) = run(1.0), run(scale)
    assert frequencies(calls1) == frequencies(calls2)
    assert calls1 == calls2  # the very same samples, in the same order
    assert [f.key for f in r1.failures] == [f.key for f in r2.failures]
    assert len(r1.failures) > 0
    assert r1.samples == r2.samples


def test_absolute_units_are_not_scale_free():
    # the same temperature (5, the earlier product's) in the simulator's reward units: x8 rewards
    # make the softmax eight times greedier, and the search differs
    absolute = dict(reward_units="absolute", beta=1250.0, temperature=5.0)
    (calls1, _r1), (calls2, _r2) = run(1.0, **absolute), run(8.0, **absolute)
    assert calls1 != calls2
