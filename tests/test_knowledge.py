import math

import pytest

from mfrl.learner.knowledge import Knowledge, KnowledgeBase, known_threshold


@pytest.mark.parametrize("epsilon, delta, expected", [
    (0.25, 0.5, 12),   # the paper's: ln(4) / 0.125 = 11.09
    (0.1, 0.05, 185),  # ln(40) / 0.02 = 184.4
    (0.5, 0.1, 6),     # ln(20) / 0.5 = 5.99
    (1.0, 0.5, 1),     # ln(4) / 2 = 0.69
])
def test_known_threshold_hand_computed(epsilon, delta, expected):
    assert known_threshold(epsilon, delta) == expected


def test_known_threshold_is_hoeffding():
    for eps in (0.05, 0.2, 0.3):
        for delta in (0.01, 0.2, 0.7):
            m = known_threshold(eps, delta)
            assert 2 * math.exp(-2 * m * eps**2) <= delta  # m samples suffice
            assert 2 * math.exp(-2 * (m - 1) * eps**2) > delta or m == 1  # m - 1 do not


@pytest.mark.parametrize("bad", [(0.0, 0.5), (0.25, 0.0), (0.25, 1.0)])
def test_known_threshold_rejects_bad_parameters(bad):
    with pytest.raises(ValueError):
        known_threshold(*bad)


def test_pair_turns_known_exactly_at_threshold():
    k = Knowledge(n_actions=2, m=12)
    for _ in range(11):
        assert k.update(0, 1, 1, -1.0, False) is False
        assert not k.known(0, 1)
    assert k.update(0, 1, 2, -3.0, True) is True
    assert k.known(0, 1)
    assert not k.known(0, 0)
    assert k.t_hat(0, 1) == {(1, False): 11 / 12, (2, True): 1 / 12}
    assert k.r_hat(1)[0, 1] == pytest.approx((11 * -1.0 - 3.0) / 12)


def test_knowledge_base_passes_knowledge_down_and_grows():
    kb = KnowledgeBase(n_fidelities=2, n_actions=2, m=1)
    rows = [kb.index((i,)) for i in range(200)]  # beyond the initial capacity
    assert rows == list(range(200)) and kb.capacity >= 200
    kb.levels[1].update(5, 0, 6, 0.0, False)  # known in high fidelity only
    assert kb.known_at(0, 5, 0) and kb.known_at(1, 5, 0)
    kb.levels[0].update(7, 1, 8, 0.0, False)  # known in low fidelity only
    assert kb.known_at(0, 7, 1) and not kb.known_at(1, 7, 1)
    src = kb.source(0)
    assert src[5, 0] == 1 and src[7, 1] == 0 and src[0, 0] == -1
    assert kb.source(1)[7, 1] == -1
    assert kb.shaping.shape[0] == kb.capacity and not kb.shaping.any()


def test_growing_past_the_first_capacity_keeps_every_row():
    kb = KnowledgeBase(n_fidelities=2, n_actions=2, m=3)
    for i in range(64):
        kb.index((i,))
    kb.levels[0].update(63, 1, 0, -2.0, False)  # the last row of the first 64
    kb.levels[1].update(0, 0, 63, 4.0, True)
    kb.shaping[63, 1] = -0.5
    assert kb.capacity == 64
    assert kb.index((64,)) == 64 and kb.capacity == 128  # doubled once
    for k in kb.levels:
        assert k.count.shape == (128, 2) and k.reward_sum.shape == (128, 2)
    assert kb.levels[0].count[63, 1] == 1 and kb.levels[0].reward_sum[63, 1] == -2.0
    assert kb.levels[1].count[0, 0] == 1 and kb.levels[1].reward_sum[0, 0] == 4.0
    assert kb.shaping[63, 1] == -0.5 and kb.shaping[64:].sum() == 0.0
    assert kb.levels[0].count[64:].sum() == 0
    assert kb.levels[1].t_hat(0, 0) == {(63, True): 1.0}


def test_outcome_slots_grow_past_their_first_capacity():
    k = Knowledge(n_actions=1, m=1000)
    for j in range(130):  # 130 distinct outcomes of one pair: slots grow 64 -> 128 -> 256
        k.update(0, 0, j, float(j), j % 2 == 0)
    assert k.n_outcomes == 130 and k.out_pair.shape[0] == 256
    pair, nxt, term, count = k.outcomes()
    assert list(nxt) == list(range(130)) and list(term) == [j % 2 == 0 for j in range(130)]
    assert count.tolist() == [1] * 130 and pair.tolist() == [0] * 130
    assert k.t_hat(0, 0)[(63, False)] == 1 / 130 and k.t_hat(0, 0)[(64, True)] == 1 / 130
    assert k.r_hat(1)[0, 0] == sum(range(130)) / 130
    assert k.observed(0, 0, 129) and not k.observed(0, 0, 130)
