"""The in-fidelity test (|Q_d - Q_{d-1}| <= beta decides the heuristic) and a non-identity rho."""
import numpy as np
import pytest
from fakes import Chain

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings


def learner(high_reward: float, beta: float, rho=None, fidelity_check=True):
    # low: chain with reward 0; high: the same chain paying high_reward per step.
    low = Chain("low", end=6, n_actions=2)
    high = Chain("high", end=6, n_actions=2, rewards={t: [high_reward, high_reward] for t in range(6)})
    kwargs = {} if rho is None else {"rho": rho}
    settings = LearnerSettings(epsilon=1.0, delta=0.5, m_known=2, m_unknown=2, beta=beta,
                               fidelity_check=fidelity_check)
    return MFRLFalsify([low, high], ["low", "high"], settings, seed=0, **kwargs)


def run_until_high_knows_something(l, n=30):
    for _ in range(n):
        l.evaluate_state((0,))
        if l.K.levels[1].known_mask(len(l.K.states)).any():
            return
    raise AssertionError("high fidelity never learned a pair")


def unknown_values_at_high(l):
    rows = len(l.K.states)
    q1 = l.plan(1)[:rows]
    unknown = ~(l.K.source(1) >= 0)
    return q1, unknown, rows


def test_fidelities_that_agree_pass_lower_values_up():
    l = learner(high_reward=0.0, beta=1.0)
    run_until_high_knows_something(l)
    q1, unknown, rows = unknown_values_at_high(l)
    assert l.in_fidelity[1]
    assert unknown.any()
    np.testing.assert_allclose(q1[unknown], l.Q[0][:rows][unknown] + 1.0)


def test_fidelities_that_differ_by_more_than_beta_fall_back_to_r_max():
    # Q differs by about 50 / (1 - gamma) on known pairs: far more than beta = 1
    l = learner(high_reward=50.0, beta=1.0)
    run_until_high_knows_something(l)
    q1, unknown, rows = unknown_values_at_high(l)
    assert not l.in_fidelity[1] and l.gap[1] > 1.0
    assert unknown.any()
    np.testing.assert_allclose(q1[unknown], 1000.0)  # R_max / (1 - gamma) = 50 / 0.05
    # the same learner with a loose beta stays in fidelity
    l2 = learner(high_reward=50.0, beta=5000.0)
    run_until_high_knows_something(l2)
    unknown_values_at_high(l2)
    assert l2.in_fidelity[1]


def test_fidelity_check_can_be_turned_off():
    l = learner(high_reward=50.0, beta=1.0, fidelity_check=False)
    run_until_high_knows_something(l)
    q1, unknown, rows = unknown_values_at_high(l)
    assert l.in_fidelity[1]
    np.testing.assert_allclose(q1[unknown], l.Q[0][:rows][unknown] + 1.0)


def test_the_gap_does_not_see_its_own_optimism():
    # identical fidelities: Delta must be ~0 however large beta is (not ~gamma * beta)
    for beta in (10.0, 1000.0):
        l = learner(high_reward=0.0, beta=beta)
        run_until_high_knows_something(l)
        l.plan(1)
        assert l.gap[1] == pytest.approx(0.0, abs=1e-6)


def test_a_non_identity_rho_is_used_for_the_heuristic_and_grows_the_state_index():
    # rho maps state t of the high fidelity to a coarse state 200 + t // 2 of the low one
    # (idempotent on those), which low never visits: new states appear while planning,
    # and the state arrays must grow under the planner's feet (past the initial 64 rows).
    def rho(d, s):
        return s if s[0] >= 200 else (200 + s[0] // 2,)

    low, high = Chain("low", end=60, size=400), Chain("high", end=60, size=400)
    settings = LearnerSettings(epsilon=1.0, delta=0.5, m_known=2, m_unknown=2, t_max=60)
    l = MFRLFalsify([low, high], ["low", "high"], settings, seed=0, rho=rho)
    # two iterations: low learns the chain; high learns a few pairs and leaves most unknown
    result = l.search((0,), 2)
    assert len(l.K.states) > 64 and result.iterations == 2
    q1 = l.plan(1)
    rows = len(l.K.states)
    high_states = [i for i, s in enumerate(l.K.states.states) if s[0] < 200]
    unknown = [(i, a) for i in high_states for a in range(l.A) if l.K.source(1)[i, a] < 0]
    assert unknown
    # low never visits the coarse states: Q0 there is R_max / (1 - gamma) = 1 / 0.05 = 20,
    # so each unknown high pair is worth 20 + beta = 1270 - and not Q0 of the high state
    # itself, which low did visit and values lower (reward 0 along the chain)
    for i, a in unknown:
        assert q1[i, a] == pytest.approx(1270.0)
    visited = [i for i, a in unknown if l.K.levels[0].count[i].any()]
    assert visited and all(l.Q[0][i, 0] < 20.0 for i in visited)
    assert rows <= 128 and q1.shape == (128, 1)  # grown once: 64 -> 128 rows
