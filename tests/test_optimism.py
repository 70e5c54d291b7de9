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
