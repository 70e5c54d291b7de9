"""Marginal update: exactly the pair with the largest best-versus-second-best gap, by R_inc."""
import numpy as np
import pytest
from fakes import Chain

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.planner import marginal
from mfrl.learner.settings import LearnerSettings

# Two actions that both move t -> t + 1; action 0 pays more. The Q gap at a state is the
# reward difference (both actions share the future): 1 at t = 0, 5 at t = 1, 2 at t = 2.
REWARDS = {0: [1.0, 0.0], 1: [5.0, 0.0], 2: [2.0, 0.0]}


def trained(r_inc):
    sim = Chain("only", end=3, n_actions=2, rewards=REWARDS)
    learner = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5, r_inc=r_inc, gamma=0.9), seed=3)
    # Optimism visits every pair once (m = 1); after that the greedy trajectory is known.
    for _ in range(10):
        traj = learner.evaluate_state((0,))
    return learner, sim, traj


def test_marginal_update_lowers_exactly_the_widest_gap_by_r_inc():
    learner, sim, traj = trained(r_inc=0.0)  # no automatic updates while training
    assert traj.converged and [st.action for st in traj.steps] == [0, 0, 0]
    index = learner.K.states.get
    q_before = learner.Q[0][: len(learner.K.states)].copy()
    r_hat_before = learner.K.levels[0].r_hat(len(learner.K.states)).copy()

    learner.settings = LearnerSettings(epsilon=1.0, delta=0.5, r_inc=0.75, gamma=0.9)
    target = learner.marginal_update(traj.steps)

    assert target == ((1,), 0)
    shaping = learner.K.shaping[: len(learner.K.states)]
    expected = np.zeros_like(shaping)
    expected[index((1,)), 0] = -0.75
    assert np.array_equal(shaping, expected)
    # the learned reward is untouched: the shaping term lives apart from R-hat
    assert np.array_equal(learner.K.levels[0].r_hat(len(learner.K.states)), r_hat_before)
    # and Q was replanned: the pair dropped by R_inc, its predecessor by gamma * R_inc
    q_after = learner.Q[0][: len(learner.K.states)]
    assert q_after[index((1,)), 0] == pytest.approx(q_before[index((1,)), 0] - 0.75)
    assert q_after[index((0,)), 0] == pytest.approx(q_before[index((0,)), 0] - 0.9 * 0.75)
    assert q_after[index((2,)), 0] == pytest.approx(q_before[index((2,)), 0])


def test_marginal_update_fires_once_per_converged_trajectory_and_never_otherwise():
    sim = Chain("only", end=3, n_actions=2, rewards=REWARDS)
    learner = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5, r_inc=0.5, gamma=0.9), seed=3)
    fired = 0
    for _ in range(30):
        before = learner.K.shaping.copy()
        traj = learner.evaluate_state((0,))
        changed = np.flatnonzero(learner.K.shaping != before)
        if traj.converged and changed.size:
            # exactly one pair, lowered by exactly R_inc
            assert changed.size == 1 and (before - learner.K.shaping).flat[changed[0]] == pytest.approx(0.5)
            fired += 1
        elif traj.converged:
            # no update only once no state of the trajectory has a positive gap left
            q = learner.Q[0]
            assert all(marginal(q[learner.K.states.get(st.state)]) <= 0 for st in traj.steps)
        else:
            assert changed.size == 0
    # gaps 1 + 5 + 2 shrink by 0.5 per update: 16 updates, then none is left to erode
    assert fired == 16
    learner0, _, _ = trained(r_inc=0.0)
    assert not learner0.K.shaping.any()
    assert learner0.replans == 6  # one plan per pair learned (3 states x 2 actions), none for updates


def test_converged_means_every_pair_known_when_met_unless_configured_otherwise():
    # the first greedy trajectory meets three unknown pairs, which its own samples make
    # known (m = 1): converged at its end, but not when met.
    for mode, expected in (("met", False), ("end", True)):
        sim = Chain("only", end=3)
        learner = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5, convergence=mode), seed=0)
        assert learner.evaluate_state((0,)).converged is expected, mode
        assert learner.evaluate_state((0,)).converged is True  # now every pair was known when met


def test_no_update_when_no_state_has_a_gap():
    sim = Chain("only", end=3, n_actions=2)  # all rewards 0: every gap is 0
    learner = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5, r_inc=0.0), seed=0)
    for _ in range(10):
        traj = learner.evaluate_state((0,))
    assert traj.converged
    learner.settings = LearnerSettings(epsilon=1.0, delta=0.5, r_inc=1.0)
    assert learner.marginal_update(traj.steps) is None
    assert not learner.K.shaping.any()


def test_a_bounded_marginal_update_stops_at_the_bound_and_moves_on():
    # gaps 1, 5, 2 at t = 0, 1, 2 (see REWARDS); R_inc 0.75, bound 1: (1, 0) goes to -0.75, then to
    # -1 (not -1.5), then is passed over for the next-widest gap, (2, 0)
    learner, _, traj = trained(r_inc=0.0)
    learner.settings = LearnerSettings(epsilon=1.0, delta=0.5, r_inc=0.75, r_inc_max=1.0, gamma=0.9)
    index = learner.K.states.get
    assert learner.marginal_update(traj.steps) == ((1,), 0)
    assert learner.K.shaping[index((1,)), 0] == -0.75
    assert learner.marginal_update(traj.steps) == ((1,), 0)
    assert learner.K.shaping[index((1,)), 0] == -1.0
    assert learner.marginal_update(traj.steps) == ((2,), 0)
    assert learner.K.shaping[index((2,)), 0] == -0.75 and learner.K.shaping.sum() == -1.75
