import numpy as np
import pytest

from mfrl.learner.planner import PlannerSettings, PlanningModel, greedy, marginal, value_iteration


def random_mdp(rng, S, A, terminal_p=0.1):
    pair, nxt, prob, term = [], [], [], []
    for p in range(S * A):
        k = rng.integers(1, 4)
        targets = rng.choice(S, size=k, replace=False)
        w = rng.random(k)
        w /= w.sum()
        for j, pj in zip(targets, w):
            pair.append(p)
            nxt.append(j)
            prob.append(pj)
            term.append(rng.random() < terminal_p)
    return PlanningModel(
        n_states=S, n_actions=A, known=np.ones((S, A), bool), reward=rng.normal(size=(S, A)) * 5,
        heuristic=np.full((S, A), 1e9), out_pair=np.array(pair), out_next=np.array(nxt),
        out_prob=np.array(prob), out_terminal=np.array(term))


def policy_evaluation(model, policy, gamma):
    """Exact V of a deterministic policy: solve (I - gamma P_pi) V = R_pi."""
    S, A = model.n_states, model.n_actions
    P = np.zeros((S, S))
    for p, j, pr, t in zip(model.out_pair, model.out_next, model.out_prob, model.out_terminal):
        s, a = divmod(int(p), A)
        if a == policy[s] and not t:
            P[s, j] += pr
    R = model.reward[np.arange(S), policy]
    return np.linalg.solve(np.eye(S) - gamma * P, R)


@pytest.mark.parametrize("seed", range(8))
def test_value_iteration_matches_exact_policy_evaluation(seed):
    rng = np.random.default_rng(seed)
    S, A, gamma = int(rng.integers(2, 9)), int(rng.integers(1, 4)), 0.9
    model = random_mdp(rng, S, A)
    res = value_iteration(model, None, PlannerSettings(gamma=gamma, tolerance=1e-10))
    assert res.converged
    policy = np.array([greedy(res.q[s]) for s in range(S)])
    v = policy_evaluation(model, policy, gamma)
    assert np.allclose(res.q.max(axis=1), v, atol=1e-7)
    # No other action improves on the greedy policy's values (one-step lookahead with exact V).
    future = np.zeros(S * A)
    for p, j, pr, t in zip(model.out_pair, model.out_next, model.out_prob, model.out_terminal):
        if not t:
            future[p] += pr * v[j]
    q_exact = model.reward + gamma * future.reshape(S, A)
    assert np.all(q_exact <= v[:, None] + 1e-7)


def test_golden_values_on_a_hand_worked_corridor():
    """Corridor 0 - 1 - 2, actions (left, right), gamma 0.9, +1 on entering the goal 2 (terminal).

    By hand: Q(1, right) = 1, V(1) = 1; Q(0, right) = 0.9 V(1) = 0.9 = V(0);
    Q(0, left) = 0.9 V(0) = 0.81 (a left move at the wall stays); Q(1, left) = 0.9 V(0) = 0.81.
    The goal state 2 has no known pair: it keeps its heuristic, which no backup may use.
    """
    S, A = 3, 2
    known = np.array([[True, True], [True, True], [False, False]])
    reward = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    # pair index s * 2 + a: (0,L)->0, (0,R)->1, (1,L)->0, (1,R)->2 terminal
    model = PlanningModel(S, A, known, reward, heuristic=np.full((S, A), 123.0),
                          out_pair=np.array([0, 1, 2, 3]), out_next=np.array([0, 1, 0, 2]),
                          out_prob=np.ones(4), out_terminal=np.array([False, False, False, True]))
    res = value_iteration(model, None, PlannerSettings(gamma=0.9, tolerance=1e-12))
    assert res.q[:2] == pytest.approx(np.array([[0.81, 0.9], [0.81, 1.0]]), abs=1e-9)
    assert res.q[2] == pytest.approx([123.0, 123.0])


def test_unknown_pairs_keep_their_optimistic_value_and_pull_the_policy():
    # State 0: action 0 is known and leads to itself with reward 1; action 1 is unknown (H = 50).
    model = PlanningModel(1, 2, np.array([[True, False]]), np.array([[1.0, 0.0]]),
                          heuristic=np.array([[0.0, 50.0]]), out_pair=np.array([0]), out_next=np.array([0]),
                          out_prob=np.ones(1), out_terminal=np.array([False]))
    res = value_iteration(model, None, PlannerSettings(gamma=0.5, tolerance=1e-12))
    # Q(0, 0) = 1 + 0.5 * max(Q(0, 0), 50) = 26
    assert res.q[0] == pytest.approx([26.0, 50.0])
    assert greedy(res.q[0]) == 1


def test_warm_start_reaches_the_same_fixed_point_in_fewer_sweeps():
    rng = np.random.default_rng(42)
    model = random_mdp(rng, 30, 4)
    settings = PlannerSettings(gamma=0.95, tolerance=1e-9)
    cold = value_iteration(model, None, settings)
    warm = value_iteration(model, cold.q + 1e-6, settings)
    assert np.allclose(cold.q, warm.q, atol=1e-7)
    assert warm.sweeps < cold.sweeps


def test_marginal_is_best_minus_second_best():
    # best - second = 1, second - lowest = 3, best - lowest = 4: only the first is right
    assert marginal(np.array([1.0, 5.0, 4.0])) == pytest.approx(1.0)
    assert marginal(np.array([4.0, 1.0, 5.0])) == pytest.approx(1.0)
    assert marginal(np.array([-3.0, -1.0, -2.0])) == pytest.approx(1.0)
    assert marginal(np.array([4.0, 4.0])) == 0.0
    assert marginal(np.array([7.0])) == 0.0
