"""Fidelity switching with a scripted two-fidelity fake, traced by hand.

Settings: m = 1 (epsilon 1, delta 0.5: one sample makes a pair known), m_known = 2,
m_unknown = 2, one action. Low fidelity: chain 0 -> 1 -> 2 -> 3 (terminal at 3).
High fidelity: chain 0 -> ... -> 6 (terminal at 6).
"""
from fakes import Chain

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings

SETTINGS = LearnerSettings(epsilon=1.0, delta=0.5, m_known=2, m_unknown=2, t_max=50)


def make():
    low, high = Chain("low", end=3), Chain("high", end=6)
    learner = MFRLFalsify([low, high], ["low", "high"], SETTINGS, seed=0)
    assert learner.m == 1
    return learner, low, high


def run_iteration(learner, low, high):
    low.calls.clear()
    high.calls.clear()
    traj = learner.evaluate_state((0,))
    return [(st.fidelity, st.state[0]) for st in traj.steps]


def test_switching_follows_the_rules_step_by_step():
    learner, low, high = make()

    # 1: everything unknown in low fidelity: sample low, m_u counts up, change_d set.
    assert run_iteration(learner, low, high) == [("low", 0), ("low", 1), ("low", 2)]
    assert (learner.d, learner.m_k, learner.m_u, learner.change_d) == (0, 0, 3, True)

    # 2: two known pairs in a row -> up (counters reset, change_d cleared); in high, pairs
    # 2 and 3 are unknown (m_u = 2) and become known (change_d set); at state 4 low does
    # not know (4, a) either -> down, and low samples the rest.
    assert run_iteration(learner, low, high) == [("low", 0), ("low", 1), ("high", 2), ("high", 3), ("low", 4)]
    assert (learner.d, learner.m_k, learner.m_u, learner.change_d) == (0, 0, 1, True)

    # 3: up again after two known; 2 and 3 are known in high (m_k 1, 2: no fidelity above);
    # 4 is unknown in high -> m_u 1, then 5 (m_u 1 < 2 at the check) is sampled in high.
    assert run_iteration(learner, low, high) == [("low", 0), ("low", 1), ("high", 2), ("high", 3),
                                                 ("high", 4), ("high", 5)]
    assert (learner.d, learner.m_k, learner.m_u, learner.change_d) == (1, 0, 2, True)

    # 4: at state 0, m_u = 2 and change_d are set, but low knows (0, a): no move down.
    assert run_iteration(learner, low, high) == [("high", t) for t in range(6)]
    assert (learner.d, learner.m_k, learner.m_u) == (1, 4, 0)
    assert learner.samples == [3 + 3 + 2, 2 + 4 + 6]  # per iteration: low 3, 3, 2, 0; high 0, 2, 4, 6


# change_d: test_mf_scenarios.test_no_move_down_until_a_pair_became_known_at_the_current_fidelity
# (with m = 2, where an unknown sample does not make its pair known, so change_d can stay false).


def test_single_fidelity_never_switches():
    sim = Chain("only", end=6)
    learner = MFRLFalsify([sim], None, SETTINGS, seed=0)
    for _ in range(5):
        learner.evaluate_state((0,))
    assert learner.d == 0 and learner.algorithm == "sf"
    assert {c[0] for c in sim.calls} == {"only"}
