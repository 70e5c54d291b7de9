"""The budgeted benchmark's new domains (services/pursuit.py, services/lock.py, the crossing's
new options): their models, and ``possible_steps`` agreeing with ``sample`` (what the exact
failure-space count relies on)."""
from __future__ import annotations

import random

import pytest

from mfrl.protocol.errors import InvalidRequest
from mfrl.services.crossing import Crossing
from mfrl.services.gridworld import GridWorld
from mfrl.services.lock import COMBINATION, Lock
from mfrl.services.pursuit import Pursuit


def walk_states(sim, start, n: int, seed: int) -> list:
    """States met by random walks from ``start`` (live ones only)."""
    rng = random.Random(seed)
    out, s = [], start
    for i in range(n):
        out.append(s)
        t = sim.sample(s, rng.randrange(sim.info().n_actions), rng.randrange(2**32))
        s = start if t.terminal else t.next_state
    return out


@pytest.mark.parametrize("sim, start", [
    (Pursuit("high"), Pursuit("high").reset(0)), (Pursuit("low"), Pursuit("low").reset(0)),
    (Crossing("high", lanes=3, run=True), (0, 2, 0)), (Crossing("mid"), (0, 2, 0)),
    (GridWorld("high"), (0, 0, 3, 0)), (Lock("low"), (0,)),
])
def test_every_sampled_transition_is_a_possible_step(sim, start):
    for s in walk_states(sim, start, 300, seed=1):
        for a in range(sim.info().n_actions):
            possible = {(t.next_state, t.reward, t.terminal, t.failure) for t in sim.possible_steps(s, a)}
            for seed in range(12):
                t = sim.sample(s, a, seed)
                assert (t.next_state, t.reward, t.terminal, t.failure) in possible, (s, a, seed)


def test_the_lock_opens_on_its_combination_only_and_low_is_wrong_at_position_6():
    high, low = Lock("high"), Lock("low")
    s = (0,)
    for k, digit in enumerate(COMBINATION):
        t = high.sample(s, digit, 0)
        s = t.next_state
    assert t.failure and t.info["mode"] == "opened" and s == (10,)
    s = (0,)
    for digit in COMBINATION[:6]:
        s = low.sample(s, digit, 0).next_state
    t = low.sample(s, COMBINATION[6], 0)
    assert t.next_state == (0,) and t.info["reset"]  # the specification's digit at 6 is another one
    assert low.sample(s, (COMBINATION[6] + 1) % 4, 0).next_state == (7,)
    with pytest.raises(InvalidRequest):
        high.sample((10,), 0, 0)  # an open lock is no state to act from


def test_pursuit_captures_name_their_catcher_and_high_fidelity_is_noisy():
    p = Pursuit("low")
    modes = set()
    for s in walk_states(p, p.reset(0), 3000, seed=2):
        for a in range(5):
            t = p.sample(s, a, 0)
            if not t.failure:
                continue
            ex, ey, px, py, cx, cy, r = t.next_state
            catcher = {"caught by the pursuer": (px, py), "caught by the chaser": (cx, cy),
                       "caught by the patroller": p.loop[r]}[t.info["mode"]]
            swapped = catcher == s[:2]  # the catcher went where the evader was, the evader where it was
            assert t.terminal and t.reward > 0 and (catcher == (ex, ey) or swapped)
            modes.add(t.info["mode"])
    assert {"caught by the pursuer", "caught by the chaser"} <= modes  # (the evader sees the patroller coming)
    assert p.info().deterministic and not Pursuit("high").info().deterministic
    high = Pursuit("high")
    s0 = high.reset(0)
    outcomes = {high.sample(s0, 4, seed).next_state for seed in range(200)}
    assert len(outcomes) > 1  # the chaser hesitates (or the evader is blind) on some seeds


def test_pursuit_rewards_scale_exactly():
    a, b = Pursuit("high"), Pursuit("high", reward_scale=10.0)
    s = a.reset(0)
    for act in range(5):
        for seed in range(5):
            ta, tb = a.sample(s, act, seed), b.sample(s, act, seed)
            assert tb.next_state == ta.next_state and tb.reward == pytest.approx(10 * ta.reward)
    assert b.info().reward_max == 10 * a.info().reward_max and b.info().reward_min == 10 * a.info().reward_min


def test_the_crossing_can_hide_its_determinism_and_grow():
    assert Crossing("low").info().deterministic
    assert not Crossing("low", declare_deterministic=False).info().deterministic
    big = Crossing("low", lanes=3, run=True, crosswalk=40, v_max=8)
    assert big.info().n_actions == 5 and big.info().state_space.high == (48, 8, 4)
    with pytest.raises(ValueError, match="lanes"):
        Crossing("low", lanes=0)
