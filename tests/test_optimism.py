"""Both optimism modes against a hand-worked tiny model.

Chain 0 -> 1 (one action, reward 0, known after one sample); state 1 unknown; R_max = 1,
gamma = 0.5, so R_max / (1 - gamma) = 2.

* optimism = "values" (fixed optimistic values): Q(1) = 2, Q(0) = 0 + 0.5 * 2 = 1.
* optimism = "model" (the paper's initial model: reward R_max, uniform over S-hat = {0, 1}):
  Q(1) = 1 + 0.5 * (Q(0) + Q(1)) / 2 and Q(0) = 0.5 * Q(1), so Q(1) = 1 / 0.625 = 1.6, Q(0) = 0.8.
"""
from __future__ import annotations

import numpy as np
import pytest

from fakes import Chain
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.planner import PlannerSettings, PlanningModel, value_iteration
from mfrl.learner.settings import LearnerSettings


def tiny(optimism: str) -> MFRLFalsify:
    sim = Chain("only", end=5, rewards={0: [0.0]})  # info: reward_max 1
    l = MFRLFalsify([sim], settings=LearnerSettings(gamma=0.5, optimism=optimism, vi_tolerance=1e-12),
                    known_samples=[1])
    l.sample_and_learn(0, (0,), l.K.index((0,)), 0)  # (0, 0) becomes known; plan(0) runs
    return l


@pytest.mark.parametrize("optimism, q0, q1", [("values", 1.0, 2.0), ("model", 0.8, 1.6)])
def test_plan_matches_the_hand_worked_values(optimism, q0, q1):
    l = tiny(optimism)
    assert l.K.states.states == [(0,), (1,)]
    assert l.Q[0][0, 0] == pytest.approx(q0, abs=1e-9)
    assert l.Q[0][1, 0] == pytest.approx(q1, abs=1e-9)


def test_the_planner_backs_up_uniform_pairs():
    # Two states, one action; state 0 known (reward 1, -> 1); state 1 modelled uniform with R_max 2.
    # x = Q(1) = 2 + 0.5 * (x + y) / 2, y = Q(0) = 1 + 0.5 * x  =>  x = 3.6, y = 2.8.
    model = PlanningModel(n_states=2, n_actions=1, known=np.array([[True], [False]]), reward=np.array([[1.0], [0.0]]),
                          heuristic=np.full((2, 1), 10.0), out_pair=np.array([0]), out_next=np.array([1]),
                          out_prob=np.array([1.0]), out_terminal=np.array([False]),
                          uniform=np.array([[False], [True]]), uniform_reward=2.0)
    q = value_iteration(model, None, PlannerSettings(gamma=0.5, tolerance=1e-12)).q
    assert q[:, 0] == pytest.approx([2.8, 3.6], abs=1e-9)
    import dataclasses

    q = value_iteration(dataclasses.replace(model, uniform=None), None, PlannerSettings(gamma=0.5, tolerance=1e-12)).q
    assert q[:, 0] == pytest.approx([6.0, 10.0], abs=1e-9)  # the fixed optimistic value instead


def test_with_three_fidelities_the_middle_one_in_fidelity_uses_the_lower_values_not_the_initial_model():
    """optimism = "model", fidelities lo, mid, hi; two actions, R_max 10, gamma 0.5, beta 2.

    lo knows (0,0) -> T r 2 and (0,1) -> T r 0 (T terminal); T's pairs are unknown: the
    initial model, R_max + gamma * mean V over S-hat = {0, T}: x = 10 + 0.5 (2 + x) / 2,
    x = 14. Q0 = (2, 0), (14, 14).
    mid knows (0,0) -> T r 3; |3 - Q0(0,0)| = 1 <= beta: mid and lo are in fidelity, so mid's
    unknown pairs take Q0 + beta (not the initial model): Q1 = (3, 2), (16, 16). Out of
    fidelity (Delta 11 > 2, when mid's (0,0) gives r 13) they take the initial model:
    Q1(0,1) = Q1(T, a) = y = 10 + 0.5 * (V1(0) + V1(T)) / 2 with V1(0) = max(13, y) and
    V1(T) = y: if y > 13, y = 10 + 0.5 y, y = 20 (> 13, so it is). Q1 = (13, 20), (20, 20).
    """
    from fakes import Scripted

    for r_mid, q1_row0, q1_t in ((3.0, [3.0, 2.0], 16.0), (13.0, [13.0, 20.0], 20.0)):
        sims = [Scripted(name, {}, n_actions=2, reward_max=10.0) for name in ("lo", "mid", "hi")]
        l = MFRLFalsify(sims, None, LearnerSettings(epsilon=1.0, delta=0.5, gamma=0.5, beta=2.0, optimism="model",
                                                    vi_tolerance=1e-12), seed=0)
        K = l.K
        s0, t = K.index((0,)), K.index((99,))
        K.levels[0].update(s0, 0, t, 2.0, True)
        K.levels[0].update(s0, 1, t, 0.0, True)
        l.Q[0] = l.plan(0)
        assert l.Q[0][[s0, t]] == pytest.approx(np.array([[2.0, 0.0], [14.0, 14.0]]), abs=1e-9)
        K.levels[1].update(s0, 0, t, r_mid, True)
        q1 = l.plan(1)
        assert l.in_fidelity[1] == (r_mid == 3.0)
        assert q1[s0] == pytest.approx(q1_row0, abs=1e-9) and q1[t] == pytest.approx([q1_t] * 2, abs=1e-9)
