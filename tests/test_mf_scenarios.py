"""Multi-fidelity planning and switching, traced by hand (every expected value in the docstrings).

Planning scenarios write knowledge into K directly (``teach``) and call ``plan(d)`` - low's
first, as in a search, where Q0 was planned before high learned its pairs (planned after,
Q0 would use high's model for them: knowledge is passed down). m = 1
(epsilon 1, delta 0.5), gamma = 0.5, R_max = 10 so R_max / (1 - gamma) = 20, two actions.
"T" is a terminal next state: a terminal outcome adds no future value. Switching
scenarios run ``evaluate_state`` on scripted chains (fakes.Chain, one action).
"""
import numpy as np
import pytest
from fakes import Chain, Scripted

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.planner import greedy
from mfrl.learner.results import Step
from mfrl.learner.settings import LearnerSettings

T = 99  # the terminal state of the planning scenarios


def planning_learner(beta=2.0, rho=None, n_fidelities=2):
    sims = [Scripted(name, {}, n_actions=2, reward_max=10.0) for name in ("lo", "mid", "hi")[-n_fidelities:]]
    settings = LearnerSettings(epsilon=1.0, delta=0.5, gamma=0.5, beta=beta)
    kwargs = {} if rho is None else {"rho": rho}
    learner = MFRLFalsify(sims, None, settings, seed=0, **kwargs)
    assert learner.m == 1 and learner.v_max == 20.0
    return learner


def teach(learner, d, s, a, s_next, reward):
    """One sample of (s, a) in fidelity d (m = 1: the pair is known); T is terminal."""
    K = learner.K
    K.levels[d].update(K.index((s,)), a, K.index((s_next,)), reward, s_next == T)


def rows(learner, *states):
    return [learner.K.index((s,)) for s in states]


def test_knowledge_passed_down_comes_from_the_highest_fidelity_that_knows_the_pair():
    """plan(0) uses, for each pair, the model of the highest fidelity that knows it.

    Low knows (0,0) -> 1 r 0, (0,1) -> T r 3, (1,a) -> T r 8, (2,a) -> T r 0;
    high knows (0,0) -> 2 r 1.
    With high's model for (0,0): Q0(0,0) = 1 + 0.5 * V(2) = 1 + 0.5 * 0 = 1, Q0(0,1) = 3
    -> action 1. With low's model for (0,0) it would be 0 + 0.5 * V(1) = 4 -> action 0.
    Q0(1) = (8, 8), Q0(2) = (0, 0); T has no known pair: 20 (R_max / (1 - gamma)).
    A second learner where low does not know (0,0) at all: passed down, Q0(0,0) = 1 as
    above -> action 1; not passed down it would be unknown, 20 -> action 0.
    """
    for low_knows_it in (True, False):
        learner = planning_learner()
        rows(learner, 0, 1, 2, T)
        if low_knows_it:
            teach(learner, 0, 0, 0, 1, 0.0)
        teach(learner, 0, 0, 1, T, 3.0)
        for a in (0, 1):
            teach(learner, 0, 1, a, T, 8.0)
            teach(learner, 0, 2, a, T, 0.0)
        teach(learner, 1, 0, 0, 2, 1.0)
        q0 = learner.plan(0)
        np.testing.assert_allclose(q0[:4], [[1, 3], [8, 8], [0, 0], [20, 20]], atol=1e-6)
        assert greedy(q0[0]) == 1
        np.testing.assert_allclose(q0[4:], 20.0)  # rows of states not seen yet: R_max / (1 - gamma)


def test_the_lower_fidelity_value_plus_beta_values_unknown_pairs():
    """plan(1): pairs unknown at high are valued Q0(s, a) + beta while the fidelities agree.

    Low knows (0,0) -> T r 2, (0,1) -> T r 0: Q0(0) = (2, 0), Q0(T) = (20, 20).
    High knows (0,0) -> T r 3. In-fidelity test: |3 - Q0(0,0)| = 1 <= beta = 2.
    Q1(0,0) = 3, Q1(0,1) = Q0(0,1) + 2 = 2 -> action 0 (with R_max / (1 - gamma) = 20 for
    the unknown pair it would be action 1). Q1(T) = 22; unseen rows 20 + 2 = 22.
    """
    learner = planning_learner()
    rows(learner, 0, T)
    teach(learner, 0, 0, 0, T, 2.0)
    teach(learner, 0, 0, 1, T, 0.0)
    learner.Q[0] = learner.plan(0)
    np.testing.assert_allclose(learner.Q[0][:2], [[2, 0], [20, 20]], atol=1e-6)
    teach(learner, 1, 0, 0, T, 3.0)
    q1 = learner.plan(1)
    assert learner.gap[1] == pytest.approx(1.0) and learner.in_fidelity[1]
    np.testing.assert_allclose(q1[:2], [[3, 2], [22, 22]], atol=1e-6)
    assert greedy(q1[0]) == 0
    np.testing.assert_allclose(q1[2:], 22.0)


def test_the_fidelity_gap_is_the_largest_absolute_difference():
    """Delta = max |Q1 - Q0| over the pairs high knows; above beta the heuristic is dropped.

    Low: (0,0) -> T r 2, (0,1) -> T r 0, (1,0) -> T r 6, (1,1) -> T r 0.
    High: (0,0) -> T r 3 (difference +1), (1,0) -> T r 1 (difference -5).
    Delta = max(|+1|, |-5|) = 5 (the smallest, or the signed largest, would be 1).
    beta = 2: 5 > 2, out of fidelity: unknown pairs 20, Q1(0) = (3, 20) -> action 1
    (in fidelity it would be (3, 0 + 2) -> action 0); Q1(1) = (1, 20).
    beta = 5: 5 <= 5, in fidelity: Q1(0) = (3, 0 + 5), Q1(1) = (1, 0 + 5), Q1(T) = 25.
    """
    for beta, expected, action in ((2.0, [[3, 20], [1, 20], [20, 20]], 1),
                                   (5.0, [[3, 5], [1, 5], [25, 25]], 1)):
        learner = planning_learner(beta=beta)
        rows(learner, 0, 1, T)
        for s, r in ((0, 2.0), (1, 6.0)):
            teach(learner, 0, s, 0, T, r)
            teach(learner, 0, s, 1, T, 0.0)
        learner.Q[0] = learner.plan(0)
        teach(learner, 1, 0, 0, T, 3.0)
        teach(learner, 1, 1, 0, T, 1.0)
        q1 = learner.plan(1)
        assert learner.gap[1] == pytest.approx(5.0)
        assert learner.in_fidelity[1] is (beta == 5.0)
        np.testing.assert_allclose(q1[:3], expected, atol=1e-6)
        assert greedy(q1[0]) == action
    # the case where the choice flips: beta = 2 but only the +1 pair known
    learner = planning_learner(beta=2.0)
    rows(learner, 0, 1, T)
    for s, r in ((0, 2.0), (1, 6.0)):
        teach(learner, 0, s, 0, T, r)
        teach(learner, 0, s, 1, T, 0.0)
    learner.Q[0] = learner.plan(0)
    teach(learner, 1, 0, 0, T, 3.0)
    q1 = learner.plan(1)
    assert learner.gap[1] == pytest.approx(1.0)
    np.testing.assert_allclose(q1[:2], [[3, 2], [8, 2]], atol=1e-6)
    assert greedy(q1[0]) == 0


def test_rho_maps_high_states_to_the_low_states_whose_values_they_borrow():
    """rho(1, (10 + i,)) = (i,): high's state 10 borrows Q0 of low's state 0.

    Low knows (0,0) -> T r 0, (0,1) -> T r 4, (10,0) -> T r 4, (10,1) -> T r 0.
    High knows nothing (Delta = 0, in fidelity). Q1(10) = Q0(rho(10)) + 2 = (0, 4) + 2
    = (2, 6) -> action 1; without rho it would be Q0(10) + 2 = (6, 2) -> action 0.
    """
    def rho(d, s):
        return (s[0] - 10,) if 10 <= s[0] < 20 else s

    learner = planning_learner(rho=rho)
    r0, r10, _ = rows(learner, 0, 10, T)
    teach(learner, 0, 0, 0, T, 0.0)
    teach(learner, 0, 0, 1, T, 4.0)
    teach(learner, 0, 10, 0, T, 4.0)
    teach(learner, 0, 10, 1, T, 0.0)
    learner.Q[0] = learner.plan(0)
    np.testing.assert_allclose(learner.Q[0][:3], [[0, 4], [4, 0], [20, 20]], atol=1e-6)
    q1 = learner.plan(1)
    np.testing.assert_allclose(q1[r10], [2, 6], atol=1e-6)
    np.testing.assert_allclose(q1[r0], [2, 6], atol=1e-6)
    assert greedy(q1[r10]) == 1
    assert len(learner.K.states) == 3  # rho added no state


def run(learner, sims):
    for sim in sims:
        sim.calls.clear()
    traj = learner.evaluate_state((0,))
    return [(st.fidelity, st.state[0]) for st in traj.steps]


def state(learner):
    return learner.d, learner.m_k, learner.m_u, learner.change_d


def three_fidelities(rho=None):
    lo, mid, hi = Chain("lo", end=3), Chain("mid", end=6), Chain("hi", end=9)
    settings = LearnerSettings(epsilon=1.0, delta=0.5, gamma=0.5, beta=[1.0, 2.0], m_known=2, m_unknown=2, t_max=50)
    kwargs = {} if rho is None else {"rho": rho}
    learner = MFRLFalsify([lo, mid, hi], None, settings, seed=0, **kwargs)
    assert learner.m == 1 and learner.v_max == 2.0  # R_max 1 (the chain's), gamma 0.5
    return learner, (lo, mid, hi)


def test_three_fidelities_switch_up_down_by_one_level_and_accumulate_the_unknown_fill():
    """Chains t -> t + 1 (one action, reward 0), terminal at 3 (lo), 6 (mid), 9 (hi);
    m = 1, m_known = m_unknown = 2, gamma 0.5, beta = (1, 2), R_max / (1 - gamma) = 2.

    Before anything is known, Q_d of every state is the unknown fill: 2 at lo,
    2 + 1 = 3 at mid, 3 + 2 = 5 at hi.

    1: lo samples 0, 1, 2 (all unknown: m_u = 3, each becomes known: change_d).
    2: lo 0, 1 known (m_k 1, 2) -> up to mid (change_d cleared); mid 2, 3 unknown
       (m_u 1, 2; learned: change_d); at 4: m_u = 2, change_d, lo does not know 4 -> down
       to lo, which samples 4 (m_u 1) and ends (4 >= 3).
    3: lo 0, 1 -> up to mid; mid knows 2, 3 (m_k 1, 2) -> up to hi; hi 4, 5 unknown
       (m_u 1, 2); at 6 mid does not know 6 -> down ONE level, to mid, which samples 6
       (m_u 1) and ends.
    Q values after 3 (each plan by hand, in order):
      plan(0) after lo learned 4 (states 0..5): Q0 = (0, 0, 0, 0, 0, 2), unseen rows 2.
      plan(1) on the move up in 3: mid knows 2 -> 3, 3 -> 4; lower = Q0; Delta = 0;
        Q1 = (1, 1, 0.5 * 0.5, 0.5 * 1, 1, 2 + 1) = (1, 1, .25, .5, 1, 3), unseen rows 3.
      plan(2) after hi learned 5 (states 0..6): lower = Q1 = (1, 1, .25, .5, 1, 3, 3) -
        state 6 is an unseen row of Q1, i.e. mid's fill 3; Delta = max(|.5 * .5 * 3 - 1|,
        |.5 * 3 - 3|) = 1.5 <= 2: Q2 = (3, 3, 2.25, 2.5, .5 * 2.5, .5 * 5, 3 + 2) =
        (3, 3, 2.25, 2.5, 1.25, 2.5, 5), unseen rows 5.
      plan(1) after mid learned 6 -> 7 terminal (states 0..7): lower = Q0 =
        (0, 0, 0, 0, 0, 2, 2, 2); every known pair 2..6 is worth 0 at mid, so
        Delta = max(|0 - 2| at 5 and 6) = 2 > beta = 1: out of fidelity, unknown pairs
        (states 0, 1, 7) take 2: Q1 = (2, 2, 0, 0, 0, 0, 0, 2), and the fill of mid
        is 2, of hi 2 + 2 = 4.
    Samples: lo 3 + 3 + 2, mid 2 + 3, hi 2.
    """
    learner, sims = three_fidelities()
    assert [learner.Q[d][0, 0] for d in range(3)] == [2.0, 3.0, 5.0]
    assert [learner._unknown_fill(d) for d in range(3)] == [2.0, 3.0, 5.0]

    assert run(learner, sims) == [("lo", 0), ("lo", 1), ("lo", 2)]
    assert state(learner) == (0, 0, 3, True)
    assert run(learner, sims) == [("lo", 0), ("lo", 1), ("mid", 2), ("mid", 3), ("lo", 4)]
    assert state(learner) == (0, 0, 1, True)
    assert run(learner, sims) == [("lo", 0), ("lo", 1), ("mid", 2), ("mid", 3), ("hi", 4), ("hi", 5), ("mid", 6)]
    assert state(learner) == (1, 0, 1, True)
    assert learner.samples == [8, 5, 2]
    # plans: 1: plan(0) x 3 (lo learned 0, 1, 2); 2: plan(1) up, x 2 (mid learned 2, 3), plan(0)
    # down, plan(0) (lo learned 4); 3: plan(1) up, plan(2) up, x 2 (hi learned 4, 5), plan(1)
    # down, plan(1) (mid learned 6): 3 + 5 + 6
    assert learner.replans == 14 and len(learner.plan_seconds) == 14

    assert [s[0] for s in learner.K.states.states] == list(range(8))
    np.testing.assert_allclose(learner.Q[0][:8, 0], [0, 0, 0, 0, 0, 2, 2, 2], atol=1e-6)
    np.testing.assert_allclose(learner.Q[1][:8, 0], [2, 2, 0, 0, 0, 0, 0, 2], atol=1e-6)
    np.testing.assert_allclose(learner.Q[2][:8, 0], [3, 3, 2.25, 2.5, 1.25, 2.5, 5, 5], atol=1e-6)
    np.testing.assert_allclose(learner.Q[1][8:, 0], 2.0)
    np.testing.assert_allclose(learner.Q[2][8:, 0], 5.0)
    assert learner.gap[1] == pytest.approx(2.0) and learner.gap[2] == pytest.approx(1.5)
    assert learner.in_fidelity[1:] == [False, True]
    assert [learner._unknown_fill(d) for d in range(3)] == [2.0, 2.0, 4.0]


def test_the_move_down_test_asks_the_lower_fidelity_about_rho_of_the_state():
    """As above, but rho(2, (6,)) = (3,), which mid knows: at 6 in iteration 3 there is no
    move down; hi samples 6 (m_u 3); at 7 (rho(7) = 7, unknown at mid) it moves down to
    mid, which samples 7 and ends (7 >= 6)."""
    learner, sims = three_fidelities(rho=lambda d, s: (3,) if (d, s) == (2, (6,)) else s)
    run(learner, sims)
    run(learner, sims)
    assert run(learner, sims) == [("lo", 0), ("lo", 1), ("mid", 2), ("mid", 3), ("hi", 4), ("hi", 5),
                                  ("hi", 6), ("mid", 7)]
    assert state(learner) == (1, 0, 1, True)


@pytest.mark.parametrize("convergence", ["met", "end"])
def test_no_move_down_until_a_pair_became_known_at_the_current_fidelity(convergence):
    """change_d gates the move down. m = 2 (epsilon 0.7: ceil(ln 4 / 0.98) = 2),
    m_known = 1, m_unknown = 2; lo ends at 2, hi at 6.

    1: lo 0, 1 unknown, each now sampled once (nothing known yet): m_u 2, change_d false.
    2: lo 0, 1 unknown, both become known: m_u 4, change_d true.
    3: lo 0 known -> up (change_d cleared); hi samples 1 .. 5, all unknown, none known
       after one sample: from 3 on m_u >= 2 and lo does not know the pair, but change_d
       is false: no move down (without the change_d condition: down at 3).
    4: hi 0 (m_u 6), hi 1 becomes known: change_d; at 2, m_u 7 >= 2, lo does not know
       2 -> down to lo, which samples 2 (m_u 1) and ends.
    Converged ("met": every pair known when met): never - each trajectory meets an
    unknown pair. At the end ("end", each pair known at the fidelity that sampled it):
    only 2 (lo 0 and 1 were learned during it); in 3 hi 1 .. 5, in 4 hi 0 and lo 2 have
    one sample each. Switching does not depend on the convergence test.
    """
    lo, hi = Chain("lo", end=2), Chain("hi", end=6)
    settings = LearnerSettings(epsilon=0.7, delta=0.5, m_known=1, m_unknown=2, t_max=50, convergence=convergence)
    learner = MFRLFalsify([lo, hi], None, settings, seed=0)
    assert learner.m == 2
    converged = []

    def step():
        traj = learner.evaluate_state((0,))
        converged.append(traj.converged)
        return [(st.fidelity, st.state[0]) for st in traj.steps]

    assert step() == [("lo", 0), ("lo", 1)]
    assert state(learner) == (0, 0, 2, False)
    assert step() == [("lo", 0), ("lo", 1)]
    assert state(learner) == (0, 0, 4, True)
    assert step() == [("lo", 0)] + [("hi", t) for t in range(1, 6)]
    assert state(learner) == (1, 0, 5, False)
    assert step() == [("hi", 0), ("hi", 1), ("lo", 2)]
    assert state(learner) == (0, 0, 1, True)
    assert converged == ([False, False, False, False] if convergence == "met" else [False, True, False, False])


def test_the_marginal_update_reads_the_current_fidelitys_q():
    """At high fidelity, the pair to lower is the one with the widest gap in Q1, not Q0.

    Low: (0, a) -> T r (5, 0), (1, a) -> T r (1, 0): Q0 gaps 5 at 0, 1 at 1.
    High (planned after): (0, a) -> T r (1, 0), (1, a) -> T r (4, 0): Q1 gaps 1 and 4.
    marginalUpdate on a trajectory through 0 and 1 (action 0) at high lowers (1, 0) by
    R_inc = 1 and replans: Q1(1, 0) = 4 - 1 = 3.
    """
    learner = planning_learner()
    learner.settings = LearnerSettings(epsilon=1.0, delta=0.5, gamma=0.5, beta=2.0, r_inc=1.0)
    rows(learner, 0, 1, T)
    for s, r in ((0, 5.0), (1, 1.0)):
        teach(learner, 0, s, 0, T, r)
        teach(learner, 0, s, 1, T, 0.0)
    learner.Q[0] = learner.plan(0)
    for s, r in ((0, 1.0), (1, 4.0)):
        teach(learner, 1, s, 0, T, r)
        teach(learner, 1, s, 1, T, 0.0)
    learner.Q[1] = learner.plan(1)
    learner._switch(1)
    np.testing.assert_allclose(learner.Q[1][:2], [[1, 0], [4, 0]], atol=1e-6)
    f = [Step((0,), 0, (1,), 1.0, "hi"), Step((1,), 0, (T,), 4.0, "hi")]
    assert learner.marginal_update(f) == ((1,), 0)
    assert learner.K.shaping[1, 0] == -1.0 and learner.K.shaping.sum() == -1.0
    np.testing.assert_allclose(learner.Q[1][:2], [[1, 0], [3, 0]], atol=1e-6)
    np.testing.assert_allclose(learner.Q[0][:2], [[5, 0], [1, 0]], atol=1e-6)  # Q0 not replanned


def test_value_iteration_cut_short_is_counted_and_warned_about_once():
    """vi_max_sweeps = 1 on the chain 0 -> 1 -> 2 -> 3 (terminal), gamma 0.95, R_max 1: each
    plan starts the newly known pair at its old value 20 and one sweep moves it (to 19, 19,
    then 0): all three plans stop unconverged; one warning."""
    import warnings

    sim = Chain("only", end=3)
    learner = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5, vi_max_sweeps=1), seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        learner.evaluate_state((0,))
    assert learner.replans == 3 and learner.vi_unconverged == 3
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and messages[0].startswith("value iteration stopped after 1 sweeps with residual 1 ")
    assert "raise vi_max_sweeps" in messages[0]
