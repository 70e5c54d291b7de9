"""isPlausible: a failure relying on a transition the high fidelity cannot make is rejected.

The draw mechanics (seeds, caching, rounds, budgets) are the same under both rules; tests of
them that judge partial scenarios (not ending in a failure) use the paper's literal rule
``transitions``. The confirmation rule ``failure`` (the default) has its own tests in
tests/test_confirmation.py."""
import numpy as np

from mfrl.learner.knowledge import Knowledge, StateIndex
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.plausibility import TransitionCheck, zigzag
from mfrl.learner.results import Step
from mfrl.learner.seeding import derived_seed
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition
from mfrl.services.gridworld import uniforms


class Teleport:
    """(t,): action 0 walks t -> t + 1, failure on reaching 3. Action 1 at t = 0 jumps
    straight to the failure state 9 in low fidelity only; in high it is a plain step.
    With ``coin`` set, high fidelity's action 0 at t = 1 succeeds with probability 0.3
    (else stays)."""

    def __init__(self, fidelity, coin=False):
        self.fidelity, self.coin = fidelity, coin
        self.calls = 0

    def info(self):
        return SimulatorInfo("teleport", self.fidelity, StateSpace(("t",), (0,), (9,)), 2, 0.0, 10.0)

    def reset(self, seed):
        return (0,)

    def sample(self, state, action, seed):
        self.calls += 1
        t = state[0]
        if action == 1 and t == 0 and self.fidelity == "low":
            nxt = 9
        elif self.coin and self.fidelity == "high" and t == 1 and action == 0:
            nxt = 2 if uniforms(seed, 1)[0] < 0.3 else 1
        else:
            nxt = min(t + 1, 9)
        failure = nxt in (3, 9)
        return Transition((nxt,), 10.0 if failure else 0.0, terminal=failure, failure=failure)


def checker(high, max_samples=20, rule="transitions"):
    states = StateIndex()
    for t in range(10):
        states.add((t,))
    knowledge = Knowledge(2, m=12, record_witnesses=True)
    return TransitionCheck(high, "high", knowledge, states, max_samples, seed=7, rule=rule), knowledge


def unconfirmed(check, steps):
    """The steps the check could not reproduce in D (empty: confirmed)."""
    return check.judge(steps).open_steps


def test_transition_impossible_in_high_fidelity_is_rejected():
    high = Teleport("high")
    check, _ = checker(high)
    teleport = [Step((0,), 1, (9,), 10.0, "low", failure=True)]
    assert unconfirmed(check, teleport) == [0]
    assert check.samples == 20  # it tried every allowed sample before rejecting
    genuine = [Step((0,), 0, (1,), 0.0, "low"), Step((1,), 0, (2,), 0.0, "low"),
               Step((2,), 0, (3,), 10.0, "low", failure=True)]
    assert unconfirmed(check, genuine) == []
    assert check.samples == 23  # one sample per deterministic transition


def test_zigzag_maps_ints_one_to_one_onto_non_negative_ints():
    assert [zigzag(x) for x in (0, -1, 1, -2, 2, -3, 3)] == [0, 1, 2, 3, 4, 5, 6]


def test_a_verdict_is_confirmed_exactly_when_it_has_a_witness():
    check, _ = checker(Teleport("high"), max_samples=2)
    bad = check.judge([Step((0,), 1, (9,), 10.0, "low", failure=True)])
    assert (bad.confirmed, bad.witness, bad.open_steps) == (False, None, [0])
    good = check.judge([Step((0,), 0, (1,), 0.0, "low")])
    assert good.confirmed is True and good.open_steps == [] and good.how == "steps"


def test_steps_sampled_or_observed_in_high_fidelity_cost_no_samples():
    high = Teleport("high")
    check, knowledge = checker(high)
    assert unconfirmed(check, [Step((0,), 1, (1,), 0.0, "high", seed=5)]) == []
    knowledge.update(4, 0, 5, 0.0, False, seed=11)  # high fidelity has seen (4) -0-> (5), with seed 11
    v = check.judge([Step((4,), 0, (5,), 0.0, "low")])
    assert v.open_steps == [] and v.witness.steps[0].seed == 11  # the witness cites the sample's seed
    assert check.samples == 0 and high.calls == 0


def test_a_step_of_high_fidelity_without_a_seed_is_no_evidence():
    """A witness must re-run: a high-fidelity step recorded without its seed (or D's knowledge
    updated without one) does not count, the check draws instead."""
    high = Teleport("high")
    check, knowledge = checker(high)
    knowledge.update(4, 0, 5, 0.0, False)
    assert unconfirmed(check, [Step((0,), 1, (1,), 0.0, "high"), Step((4,), 0, (5,), 0.0, "low")]) == []
    assert check.samples == 2


class Rare(Teleport):
    """High fidelity whose action 0 at t = 1 reaches 2 on its 4th call only (else stays);
    records the seeds it is asked with."""

    def __init__(self):
        super().__init__("high")
        self.seeds, self.rare_calls = [], 0

    def sample(self, state, action, seed):
        self.seeds.append(seed)
        if state == (1,) and action == 0:
            self.rare_calls += 1
            nxt = 2 if self.rare_calls == 4 else 1
            return Transition((nxt,), 0.0, terminal=False, failure=False)
        return super().sample(state, action, seed)


def test_rare_stochastic_transition_is_found_and_verdicts_are_cached():
    high = Rare()
    check, _ = checker(high)
    step = Step((1,), 0, (2,), 0.0, "low")
    assert unconfirmed(check, [step]) == []
    assert check.samples == 4  # draws 1, 1, 1, then 2
    assert unconfirmed(check, [step]) == [] and check.samples == 4  # cached draws: no new samples
    # the same pair with another next state reuses the draws: (1) was drawn, (3) never is
    assert unconfirmed(check, [Step((1,), 0, (1,), 0.0, "low")]) == [] and check.samples == 4
    assert unconfirmed(check, [Step((1,), 0, (3,), 0.0, "low")]) == [0] and check.samples == 20
    # seeds depend on (run seed, state, action, draw number) only: the k-th draw of (1, 0)
    # has the seed derived from (7, plausibility, zigzag(1) = 2, 0, k), whatever was asked before
    assert high.seeds[:4] == [derived_seed(7, "plausibility", 2, 0, k) for k in range(4)]
    assert len(set(high.seeds)) == 20
    other = Rare()
    check2, _ = checker(other)
    assert unconfirmed(check2, [Step((0,), 0, (1,), 0.0, "low"), step]) == [] and check2.samples == 5
    assert other.seeds == [derived_seed(7, "plausibility", 0, 0, 0)] + high.seeds[:4]


def test_plausibility_seeds_are_fixed_numbers():
    """derived_seed is numpy's SeedSequence([seed, stream, *key]) state word 0, shifted right once;
    these are its outputs (a change of derivation changes every remote run's results)."""
    words = [int(x) for x in np.random.SeedSequence([7, 2, 2, 0, 0]).generate_state(2, dtype=np.uint64)]
    assert derived_seed(7, "plausibility", 2, 0, 0) == words[0] >> 1
    assert derived_seed(7, "plausibility", 2, 0, 0) != derived_seed(7, "plausibility", 2, 0, 1)
    assert derived_seed(7, "plausibility", 2, 0, 0) != derived_seed(7, "search", 2, 0, 0)


def test_mf_search_keeps_genuine_failures_and_rejects_low_fidelity_artefacts():
    low, high = Teleport("low"), Teleport("high")
    learner = MFRLFalsify([low, high], ["low", "high"], LearnerSettings(epsilon=1.0, delta=0.5), seed=1)
    result = learner.search((0,), 40)
    verdicts = {tuple((s.state[0], s.action, s.next_state[0]) for s in f.steps): f.confirmed
                for f in result.scenarios}
    assert verdicts[((0, 1, 9),)] is False
    genuine = [k for k, ok in verdicts.items() if k[-1][2] == 3]
    assert genuine and all(verdicts[k] for k in genuine)
    # iteration 1 (by hand): all pairs unknown, Q0 = R_max / (1 - gamma) = 200 everywhere,
    # ties go to action 0: low walks 0 -> 1 -> 2 -> 3, a failure; checking it costs one
    # high-fidelity sample per step, all plausible: found at iteration 1 after 3 samples
    assert result.first_failure_iteration == 1
    assert result.first_failure_high_fidelity_samples == 3
    first = min(result.scenarios, key=lambda f: f.first_found_at_iteration)
    assert [(s.state[0], s.action, s.next_state[0]) for s in first.steps] == [(0, 0, 1), (1, 0, 2), (2, 0, 3)]
    # its witness: high fidelity's own transitions, each with the seed of the draw that gave it
    (w,) = [f.witness for f in result.failures if f.id == first.failure_id]
    assert [(s.state[0], s.action, s.next_state[0], s.fidelity) for s in w.steps] == [
        (0, 0, 1, "high"), (1, 0, 2, "high"), (2, 0, 3, "high")]
    assert [s.seed for s in w.steps] == [derived_seed(1, "plausibility", zigzag(t), 0, 0) for t in (0, 1, 2)]
    assert result.plausibility_samples == learner.plausibility.samples > 0


class Batched:
    """High fidelity as a table, ``table[(t, a)]`` the outcomes of its 1st, 2nd, ... draw (the
    last repeats); records each ``sample`` call as a state and each ``sample_batch`` call as
    its list of states."""

    def __init__(self, table):
        self.table, self.calls, self._n = table, [], {}

    def info(self):
        return SimulatorInfo("batched", "high", StateSpace(("t",), (0,), (9,)), 1, 0.0, 10.0)

    def _one(self, state, action):
        k = self._n[state, action] = self._n.get((state, action), 0) + 1
        outcomes = self.table[state[0], action]
        return Transition((outcomes[min(k, len(outcomes)) - 1],), 0.0, terminal=False, failure=False)

    def sample(self, state, action, seed):
        self.calls.append(state)
        return self._one(state, action)

    def sample_batch(self, states, actions, seeds):
        self.calls.append(list(states))
        return [self._one(s, a) for s, a in zip(states, actions)]


# lo's scenario 0 -> 1 -> 2 -> 3 failure, then (0, 0) -> 1 again; in high, (0, 0) gives 1 on its first
# draw, (1, 0) gives 5 then 2, (2, 0) always 7.
JUDGED = [Step((0,), 0, (1,), 0.0, "low"), Step((1,), 0, (2,), 0.0, "low"), Step((2,), 0, (3,), 10.0, "low", True),
          Step((0,), 0, (1,), 0.0, "low")]
TABLE = {(0, 0): [1], (1, 0): [5, 2], (2, 0): [7]}


def judging(budget_left, may_sample=lambda: True):
    high = Batched(TABLE)
    states = StateIndex()
    check = TransitionCheck(high, "high", Knowledge(1, m=1, record_witnesses=True), states, 3, seed=7,
                            may_sample=may_sample, budget_left=budget_left, rule="transitions")
    return check, high


def drawn(check):
    """The next states drawn so far, per pair."""
    return {pair: [d[0] for d in draws] for pair, draws in check._draws.items()}


def verdict(v):
    return v.open_steps, v.cut


def test_judge_draws_in_rounds_when_the_budget_covers_every_draw():
    """max 3 draws per pair, 3 pairs: at most 9 draws; a budget of exactly 9 covers them.
    Round 1: one draw of each pair, batched: (0,0) -> 1 (match), (1,0) -> 5, (2,0) -> 7.
    Round 2: (1,0) -> 2 (match), (2,0) -> 7, batched. Round 3: (2,0) alone -> 7 (one sample
    call). (2,0) has had its 3 draws: step 2 is implausible; 6 samples. Steps 0 and 3 share
    a pair: it is drawn once per round, not twice."""
    check, high = judging(lambda: 9)
    assert verdict(check.judge(JUDGED)) == ([2], False)
    assert high.calls == [[(0,), (1,), (2,)], [(1,), (2,)], (2,)]
    assert check.samples == 6
    assert drawn(check) == {((0,), 0): [(1,)], ((1,), 0): [(5,), (2,)], ((2,), 0): [(7,), (7,), (7,)]}


def test_judge_in_rounds_draws_nothing_for_a_step_observed_in_high_fidelity():
    """D's knowledge has observed (1,0) -> 2 (seed 42): that step is evidenced without a draw,
    so the rounds draw only (0,0) and (2,0): 1 + 3 samples, never (1,0)."""
    check, high = judging(lambda: 9)
    states = check.states
    for t in range(4):
        states.add((t,))
    check.knowledge.grow(4)
    check.knowledge.update(states.get((1,)), 0, states.get((2,)), 0.0, False, seed=42)
    v = check.judge(JUDGED)
    assert verdict(v) == ([2], False)
    assert all((1,) not in (c if isinstance(c, list) else [c]) for c in high.calls)
    assert check.samples == 4 and drawn(check) == {((0,), 0): [(1,)], ((2,), 0): [(7,), (7,), (7,)]}


def test_judge_goes_step_by_step_where_the_budget_could_cut_it_and_names_every_step_left():
    """A budget left of 8 < 9: one step at a time, with single samples. may_sample allows 2
    draws: step 0 (0,0) -> 1 plausible (1 draw); step 1 (1,0) -> 5 (2nd draw), then refused:
    steps 1, 2 and 3 are left undecided, and the budget cut the check."""
    check, high = judging(lambda: 8, may_sample=lambda: check.samples < 2)
    assert verdict(check.judge(JUDGED)) == ([1, 2, 3], True)
    assert high.calls == [(0,), (1,)] and check.samples == 2
    check, high = judging(lambda: 8)
    assert verdict(check.judge(JUDGED)) == ([2], False)  # not cut: the same verdict as in rounds
    assert high.calls == [(0,), (1,), (1,), (2,), (2,), (2,)]


def test_a_trusted_deterministic_high_fidelity_draws_once_per_pair():
    states = StateIndex()
    check = TransitionCheck(Batched(TABLE), "high", Knowledge(1, m=1), states, 3, seed=7, deterministic=True,
                            rule="transitions")
    assert check.max_samples == 1
    assert verdict(check.judge(JUDGED)) == ([1, 2], False) and check.samples == 3  # (1,0)'s one draw gives 5


def test_judge_counts_only_the_draws_a_pair_has_left_against_the_budget():
    """After the first scenario (draws: (0,0) 1 of 3, (1,0) 2, (2,0) 3), a second one asks
    (1,0) -> 2 (drawn already: no draw needed), (2,0) -> 8 (no draw left), (3,0) -> 4 and
    (4,0) -> 5 (3 left each): at most 0 + 0 + 3 + 3 = 6 draws, so a budget of 6 covers them
    and the check goes in rounds: one batch of (3,0) and (4,0), both matching. (2,0) -> 8
    is implausible; 6 + 2 samples. A budget of 5 could cut it: step by step."""
    budget = [9]
    check, high = judging(lambda: budget[0])
    assert verdict(check.judge(JUDGED)) == ([2], False)
    high.table.update({(3, 0): [4], (4, 0): [5]})
    budget[0] = 6
    second = [Step((1,), 0, (2,), 0.0, "low"), Step((2,), 0, (8,), 0.0, "low"), Step((3,), 0, (4,), 0.0, "low"),
              Step((4,), 0, (5,), 0.0, "low")]
    assert verdict(check.judge(second)) == ([1], False)
    assert high.calls[3:] == [[(3,), (4,)]] and check.samples == 8
    check, high = judging(lambda: budget[0])
    budget[0] = 9
    check.judge(JUDGED)
    high.table.update({(3, 0): [4], (4, 0): [5]})
    budget[0] = 5
    assert verdict(check.judge(second)) == ([1], False)
    assert high.calls[3:] == [(3,), (4,)]  # one sample call each: step by step


# -- width > 1 (the concurrent search): more draws a round, fewer round trips -----------------------

def test_a_wide_check_doubles_a_pairs_draws_a_round_and_comes_to_the_same_verdict():
    """Rare's (1,0) reaches 2 on its 4th draw. Width 1: four rounds of one draw. Width 8: rounds
    of 1, 2 and 4 draws (three round trips), the 4th draw matches; 3 draws past it are wasted.
    The draws' seeds are the pair's draws 0, 1, 2, ... as at width 1, so the witness is the same."""
    step = Step((1,), 0, (2,), 0.0, "low")
    narrow, wide = Rare(), Rare()
    check1, _ = checker(narrow)
    check8, _ = checker(wide)
    check8.width = 8
    v1, v8 = check1.judge([step]), check8.judge([step])
    assert v1.confirmed and v8.witness == v1.witness
    assert (check1.samples, check8.samples) == (4, 7)
    assert wide.seeds == [derived_seed(7, "plausibility", 2, 0, k) for k in range(7)]
    assert wide.seeds[:4] == narrow.seeds
    # an implausible step: every one of the 20 draws, in rounds of 1, 2, 4, 8 and the 5 left
    calls = []
    never = Rare()
    never.sample_batch = lambda states, actions, seeds: calls.append(len(states)) or [
        Rare.sample(never, s, a, z) for s, a, z in zip(states, actions, seeds)]
    check, _ = checker(never)
    check.width = 8
    assert check.judge([Step((1,), 0, (3,), 0.0, "low")]).open_steps == [0]
    assert check.samples == 20 and calls == [2, 4, 8, 5]  # (the first round's one draw: a plain sample call)


def test_a_wide_check_shares_its_width_among_the_pairs_still_open():
    """JUDGED at width 4, budget 9: round 1 one draw of each of 3 pairs; round 2 two pairs open,
    4 // 2 = 2 draws each ((1,0)'s 2nd matches, its 3rd is wasted; (2,0) 7, 7); then (2,0) has its 3."""
    check, high = judging(lambda: 9)
    check.width = 4
    assert verdict(check.judge(JUDGED)) == ([2], False)
    assert high.calls == [[(0,), (1,), (2,)], [(1,), (1,), (2,), (2,)]]
    assert drawn(check) == {((0,), 0): [(1,)], ((1,), 0): [(5,), (2,), (2,)], ((2,), 0): [(7,), (7,), (7,)]}


def test_prefetch_takes_the_judges_draws_at_once_and_they_then_draw_nothing():
    """Two scenarios found in one step of the concurrent search: JUDGED and one over (3,0) and
    (1,0). Width 1: the prefetch draws exactly what the two judges would, in rounds over both
    (3 batches instead of 3 + 1), and the judges draw nothing more, with the same verdicts."""
    other = [Step((3,), 0, (4,), 0.0, "low"), Step((1,), 0, (2,), 0.0, "low")]
    alone, high = judging(lambda: 20)
    high.table[3, 0] = [4]
    verdicts = [verdict(alone.judge(JUDGED)), verdict(alone.judge(other))]
    assert len(high.calls) == 4
    check, high = judging(lambda: 20)
    high.table[3, 0] = [4]
    check.prefetch([JUDGED, other])
    assert high.calls == [[(0,), (1,), (2,), (3,)], [(1,), (2,)], (2,)]
    n = check.samples
    assert [verdict(check.judge(JUDGED)), verdict(check.judge(other))] == verdicts == [([2], False), ([], False)]
    assert check.samples == n == alone.samples and drawn(check) == drawn(alone)


def test_prefetch_leaves_the_draws_to_the_judges_where_the_budget_could_cut_them():
    """At most 3 + 3 + 3 + 3 = 12 draws for the two scenarios, a budget of 11: no prefetch."""
    check, high = judging(lambda: 11)
    high.table[3, 0] = [4]
    check.prefetch([JUDGED, [Step((3,), 0, (4,), 0.0, "low")]])
    assert high.calls == [] and check.samples == 0
