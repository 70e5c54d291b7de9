"""Issue 16: a reported failure is one the highest fidelity itself produced, re-runs from its
witness bit for bit, carries its likelihood, and is counted once per high-fidelity state path.

Unit tests on scripted fidelities (tests/fakes.py, tests/episodic_fakes.py) and the grid world;
every expected value is traced by hand in the docstrings.
"""
from __future__ import annotations

import math

import pytest
from episodic_fakes import Tape
from fakes import Scripted

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.reproduction import fresh_seeds, reproduce, same_as_witness, witness_transitions
from mfrl.learner.results import Reproduction, Step, Witness, wilson
from mfrl.learner.seeding import derived_seed
from mfrl.learner.settings import LearnerSettings, profile_settings
from mfrl.services.gridworld import GridWorld

SETTINGS = LearnerSettings(epsilon=1.0, delta=0.5, m_known=1, m_unknown=2, plausibility_samples=3)


# -- the Wilson interval -----------------------------------------------------------------------

@pytest.mark.parametrize("k, n, lo, hi", [
    # z = 1.959964; centre (k + z^2/2) / (n + z^2), half-width z sqrt(k(n-k)/n + z^2/4) / (n + z^2)
    (0, 10, 0.0, 0.277533),   # the textbook values for 0 of 10 ...
    (10, 10, 0.722467, 1.0),  # ... 10 of 10 ...
    (5, 10, 0.236593, 0.763407),  # ... and 5 of 10
    (3, 3, 0.438503, 1.0),
    (1, 3, 0.061492, 0.792340),
    (0, 0, 0.0, 1.0),  # no try: nothing is known
])
def test_wilson_interval_against_hand_computed_values(k, n, lo, hi):
    got = wilson(k, n)
    assert got[0] == pytest.approx(lo, abs=1e-6) and got[1] == pytest.approx(hi, abs=1e-6)


def test_wilson_refuses_impossible_counts_and_reproduction_reports_it():
    with pytest.raises(ValueError, match="need 0 <= k <= n, got k=4, n=3"):
        wilson(4, 3)
    assert Reproduction(3, 1).to_dict() == {"tries": 3, "failures": 1, "rate": 0.333333,
                                            "wilson95": [0.061492, 0.79234]}


# -- the confirmation rule, both ways -------------------------------------------------------------

# lo calls (1) a failure; hi reaches (1) as well, but there it is not a failure: the episode
# goes on to (2), which is the failure in both.
LO = {(0, 0): [(1, 10.0, "fail")], (1, 0): [(2, 10.0, "fail")]}
HI = {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}


def learner(rule, n_iter=1, **kw):
    lo, hi = Scripted("lo", LO, n_actions=1), Scripted("hi", HI, n_actions=1)
    s = LearnerSettings(epsilon=1.0, delta=0.5, m_known=5, m_unknown=5, plausibility_samples=3, confirmation=rule, **kw)
    return MFRLFalsify([lo, hi], None, s, seed=0), hi


def test_a_failure_of_the_low_fidelity_that_high_fidelity_does_not_report_is_not_confirmed():
    """1: lo 0 -> 1, a failure in lo. The check draws hi(0, 0): (1), not terminal, no failure,
    on each of its 3 draws - it never gives the step as the scenario needs it (terminal, a
    failure): unconfirmed, no failure reported, 3 check samples."""
    lrn, hi = learner("failure")
    result = lrn.search((0,), 1)
    (sc,) = result.scenarios
    assert (sc.confirmed, sc.unconfirmed_steps, result.failures, result.plausibility_samples) == (False, [0], [], 3)
    assert result.check == {"fidelity": "hi", "kind": "generative", "max_samples": 3, "reproduction_tries": 0,
                            "rule": "failure"}


def test_the_papers_literal_transition_check_confirms_it_and_says_which_check_ran():
    """The same, rule "transitions": hi's first draw gives (1), the next state the scenario
    needs: plausible by the paper's reading, 1 check sample; the witness's last step is hi's
    own draw, not a failure - which the result shows - and the result names the rule."""
    lrn, hi = learner("transitions")
    result = lrn.search((0,), 1)
    (sc,) = result.scenarios
    assert (sc.confirmed, result.plausibility_samples) == (True, 1)
    (f,) = result.failures
    assert f.witness.steps[-1].failure is False and result.check["rule"] == "transitions"


def test_a_failure_high_fidelity_reports_is_confirmed_with_its_own_flags_and_info():
    """lo: 0 -> 1 -> 2 failure, the failing step's info {"mode": "m1"} from hi. hi gives
    (0, 0) -> (1) not terminal, (1, 0) -> (2) a failure with info mode "m1": confirmed; the
    failure's mode and info are hi's."""
    class WithMode(Scripted):
        def sample(self, state, action, seed):
            t = super().sample(state, action, seed)
            return t if not t.failure else type(t)(t.next_state, t.reward, True, True, {"mode": "m1", "gap_m": 0.5})

    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}, n_actions=1)
    hi = WithMode("hi", HI, n_actions=1)
    result = MFRLFalsify([lo, hi], None, SETTINGS, seed=0).search((0,), 1)
    (f,) = result.failures
    assert (f.mode, f.info, f.check) == ("m1", {"mode": "m1", "gap_m": 0.5}, "steps")
    assert result.to_dict()["modes"] == [{"mode": "m1", "failures": 1, "ids": [1], "reproduction": {
        "tries": 0, "failures": 0, "rate": None, "wilson95": [0.0, 1.0]}}]


def test_on_a_grid_whose_low_fidelity_calls_neighbours_failures_every_confirmed_failure_is_a_high_one():
    """Low fidelity: a failure when the agents are within distance 1; high: the same cell only.
    Every confirmed failure's witness ends in a high-fidelity failure and re-runs bit for bit;
    the paper's literal rule (the reference) confirms failures high fidelity does not report."""
    high = GridWorld("high")
    for rule, want_all in (("failure", True), ("transitions", False)):
        lrn = MFRLFalsify([GridWorld("low", failure_distance=1), high], ["low", "high"],
                          profile_settings("product", confirmation=rule, reproduction_tries=0), seed=2)
        result = lrn.search((0, 0, 3, 0), 300)
        assert result.failures
        real = [same_as_witness(f.witness, witness_transitions(high, f.witness)) for f in result.failures]
        assert all(real) if want_all else not all(real)


# -- witnesses ---------------------------------------------------------------------------------

def test_a_generative_witness_re_runs_bit_for_bit_and_fresh_seeds_measure_the_likelihood():
    """Grid world, high fidelity, product profile with 3 re-runs: every confirmed failure's
    witness gives the same transitions again; its 3 fresh re-runs are counted in the HF total
    (search + checks + re-runs = every call of the simulator)."""
    class Counting(GridWorld):
        calls = 0

        def sample(self, state, action, seed):
            Counting.calls += 1
            return super().sample(state, action, seed)

    high = Counting("high")
    lrn = MFRLFalsify([GridWorld("low"), high], ["low", "high"], profile_settings("product"), seed=4)
    result = lrn.search((0, 0, 3, 0), 200)
    assert result.failures and all(f.reproduction.tries == 3 for f in result.failures)
    assert Counting.calls == result.samples["high"] + result.plausibility_samples
    assert result.reproduction_samples > 0 and result.plausibility_samples > result.reproduction_samples
    for f in result.failures:
        assert same_as_witness(f.witness, witness_transitions(GridWorld("high"), f.witness))
        again = reproduce(GridWorld("high"), f.witness, 3, seed=4)
        assert (again.tries, again.failures) == (f.reproduction.tries, f.reproduction.failures)  # a function of the seed


def test_fresh_seeds_depend_on_the_seed_the_actions_and_the_try_only():
    w = Witness("hi", "generative", [Step((0,), 1, (1,), 0.0, "hi", seed=9), Step((1,), 0, (2,), 1.0, "hi", True, 8)])
    assert fresh_seeds(3, w, 0) == [derived_seed(3, "reproduction", 2, 1, 0, 0, i) for i in range(2)]
    assert fresh_seeds(3, w, 0) != fresh_seeds(3, w, 1) != fresh_seeds(4, w, 1)


def test_reproduction_re_runs_are_budgeted_and_a_cut_try_is_not_counted():
    """SF on a one-action chain 0 -> 1 -> 2 -> 3 failure (3 samples), 3 re-runs wanted, HF
    budget 7: the search's 3 samples find the failure, re-run 1 takes 3 (6 in all), re-run 2
    is cut after 1 sample (budget 7): 1 re-run counted, the search stopped on the budget."""
    from fakes import Chain

    s = LearnerSettings(epsilon=1.0, delta=0.5, reproduction_tries=3)
    result = MFRLFalsify([Chain("only", end=3, failure_at=3)], None, s, hf_budget=7).search((0,), 10)
    (f,) = result.failures
    assert (f.reproduction.tries, f.reproduction.failures, result.reproduction_samples) == (1, 1, 4)
    assert result.samples["only"] + result.plausibility_samples == 7 and result.stopped_on == "hf_budget"
    assert result.first_failure_high_fidelity_samples == 3  # taken when it was confirmed, before its re-runs


def test_two_action_strings_with_one_high_fidelity_trajectory_are_one_failure():
    """hi (SF): actions 0 and 1 both go 0 -> 1 -> 2 (failure): two (s, a, s') sequences, one
    state path. The learner's choice is scripted: 0, 0 then 1, 0: two scenarios, one failure
    found twice."""
    hi = Scripted("hi", {(0, 0): [(1, 0.0)], (0, 1): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}, n_actions=2)
    lrn = MFRLFalsify([hi], None, SETTINGS, seed=0)
    picks = iter([0, 0, 1, 0])
    lrn.choose = lambda q_row: next(picks)
    result = lrn.search((0,), 2)
    assert len(result.scenarios) == 2 and [sc.failure_id for sc in result.scenarios] == [1, 1]
    (f,) = result.failures
    assert f.times_found == 2 and result.to_dict()["diversity"]["paths"] == 1


# -- the check in an episodic highest fidelity ---------------------------------------------------

# lo: 0 -> 1 -> 2 -> 3 failure (action 0). hi (episodic): from 0, action 0 slips to 5 on its
# 1st, 3rd, ... call and reaches 1 on the 2nd, 4th, ...; from 5, action 1 leads to 6, a failure;
# action 0 from 5 ends the episode (7); 1 -> 2 -> 3 as in lo, 3 a failure.
HI_SLIP = {(0, 0): [(5, 0.0), (1, 0.0)], (5, 0): [(7, 0.0, "end")], (5, 1): [(6, 10.0, "fail")],
           (1, 0): [(2, 0.0)], (2, 0): [(3, 10.0, "fail")]}


def slip_learner(mode, policy):
    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 10.0, "fail")]}, n_actions=2)
    hi = Tape("hi", HI_SLIP, n_actions=2)
    s = LearnerSettings(epsilon=1.0, delta=0.5, m_known=10, m_unknown=10, plausibility_samples=1,
                        episodic_check=(mode,))
    lrn = MFRLFalsify([lo, hi], None, s, seed=0)
    lrn.check_policy = policy  # the learner's greedy choice, scripted
    lrn.plausibility.policy = policy
    return lrn, hi


def test_closed_loop_follows_the_scenario_then_the_learners_policy_where_high_fidelity_slips():
    """One try allowed. lo's scenario 0 -> 1 -> 2 -> 3 (actions 0, 0, 0). hi: 0 -0-> 5 (a slip,
    off the scenario's path), then the policy says 1: 5 -1-> 6, a failure of hi - confirmed, the
    witness hi's episode (0, 5, 6) with the actions taken (0, 1). Open-loop replays 0, 0, 0:
    0 -> 5 -> 7, the episode ends: unconfirmed."""
    lrn, hi = slip_learner("closed-loop", lambda state: 1)
    result = lrn.search((0,), 1)
    (f,) = result.failures
    assert f.check == "closed-loop"
    assert [(s.state[0], s.action, s.next_state[0]) for s in f.witness.steps] == [(0, 0, 5), (5, 1, 6)]
    assert (f.witness.begin_state, f.witness.begin_seed) == ((0,), derived_seed(0, "reset"))
    assert result.scenarios[0].confirmed and result.plausibility_samples == 2
    lrn, hi = slip_learner("open-loop", lambda state: 1)
    result = lrn.search((0,), 1)
    assert result.failures == [] and not result.scenarios[0].confirmed and result.plausibility_samples == 2


def test_an_episodic_witness_re_runs_bit_for_bit_and_a_policy_with_no_opinion_draws_its_action():
    """The closed-loop witness of the test above, re-run in a fresh hi: the same transitions
    (a fresh Tape answers its first (0, 0) with the slip again). A policy that knows nothing of a
    state (None) takes the action the step's seed draws."""
    lrn, _ = slip_learner("closed-loop", lambda state: 1)
    (f,) = lrn.search((0,), 1).failures
    assert same_as_witness(f.witness, witness_transitions(Tape("hi", HI_SLIP, n_actions=2), f.witness))
    lrn, hi = slip_learner("closed-loop", lambda state: None)
    lrn.search((0,), 1)
    z1 = derived_seed(0, "plausibility", 3, 0, 0, 0, 0, 1)  # try 0, step 1 of the scenario's 3 actions
    assert [c for c in hi.calls if c[0] == "step"][1] == ("step", z1 % 2, z1)


def test_the_learners_own_check_policy_is_greedy_on_q_of_the_fidelity_in_use():
    lrn = MFRLFalsify([GridWorld("low"), GridWorld("high")], ["low", "high"], SETTINGS, seed=0)
    assert lrn.check_policy((0, 0, 3, 0)) is None  # a state the learner never saw
    lrn.search((0, 0, 3, 0), 5)
    si = lrn.K.states.get((0, 0, 3, 0))
    q = lrn._q(lrn.d)[si]
    assert lrn.check_policy((0, 0, 3, 0)) == int(next(a for a in range(len(q)) if q[a] == q.max()))


def test_episodic_check_modes_are_validated():
    from mfrl.learner.plausibility import EpisodeCheck, TransitionCheck

    with pytest.raises(ValueError, match="episodic check mode must be one or more of"):
        EpisodeCheck(Tape("hi", {}), "hi", lambda: (None, 0), 1, 0, mode="sideways")
    with pytest.raises(ValueError, match="each once"):
        EpisodeCheck(Tape("hi", {}), "hi", lambda: (None, 0), 1, 0, mode=("steps", "steps"))
    with pytest.raises(ValueError, match="episodic_check must name one or more checks, each once"):
        LearnerSettings(episodic_check=())
    assert LearnerSettings().episodic_check == ("steps", "open-loop")
    with pytest.raises(ValueError, match="check rule must be one of"):
        TransitionCheck(Scripted("hi", {}), "hi", None, None, 1, 0, rule="vibes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="reproduction_tries must be non-negative"):
        LearnerSettings(reproduction_tries=-1)
    assert math.isclose(profile_settings("product").reproduction_tries, 3)


class SeedSlip:
    """An episodic fidelity whose randomness is its step seed (as the protocol asks): from 0,
    action 0 reaches 1 when the seed is even, else slips to 5 (which ends the episode); 1 -> 2;
    2 -> 3, a failure. Records every call."""

    def __init__(self):
        from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, StateSpace

        self._info = SimulatorInfo("slip", "hi", StateSpace(("t",), (0,), (9,)), 1, 0.0, 10.0, kind=EPISODIC)
        self.calls, self.x = [], None

    def info(self):
        return self._info

    def begin(self, initial_state, seed):
        self.calls.append(("begin",))
        self.x = 0
        return (0,)

    def step(self, action, seed):
        from mfrl.protocol.simulator import Transition

        self.calls.append(("step", seed))
        nxt = {0: 1 if seed % 2 == 0 else 5, 1: 2, 2: 3}[self.x]
        self.x = nxt
        return Transition((nxt,), 10.0 if nxt == 3 else 0.0, nxt in (3, 5), nxt == 3)

    def end(self):
        self.calls.append(("end",))


def test_step_by_step_tries_seeds_per_step_and_replays_the_kept_ones():
    """Mode "steps" (the default), 20 seeds per step; lo's scenario 0 -> 1 -> 2 -> 3 failure.
    Step 0 is tried with seeds n = 0, 1, ... (derived from (run seed, actions, step, n)) until
    one is even, k tries (each after a new begin but the first); steps 1 and 2 then come at once
    from the open episode: k + 2 samples; the witness: the kept seeds."""
    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 10.0, "fail")]}, n_actions=1)
    hi = SeedSlip()
    s = LearnerSettings(epsilon=1.0, delta=0.5, m_known=10, m_unknown=10)
    result = MFRLFalsify([lo, hi], None, s, seed=0).search((0,), 1)
    seeds = [[derived_seed(0, "plausibility", 3, 0, 0, 0, i, n) for n in range(20)] for i in range(3)]
    k = next(n for n, z in enumerate(seeds[0]) if z % 2 == 0) + 1
    (f,) = result.failures
    assert [(st.state[0], st.next_state[0], st.seed) for st in f.witness.steps] == [
        (0, 1, seeds[0][k - 1]), (1, 2, seeds[1][0]), (2, 3, seeds[2][0])]
    assert f.check == "steps" and result.plausibility_samples == k + 2
    assert [c[0] for c in hi.calls] == ["begin", "step", "end"] * (k - 1) + ["begin", "step", "step", "step", "end"]
    assert same_as_witness(f.witness, witness_transitions(SeedSlip(), f.witness))


def test_step_by_step_replays_the_kept_steps_before_each_new_seed():
    """Scenario 1 -> 2 -> 3 from a start at 1 is not this fake's; instead: the scenario
    0 -> 1 -> 2 -> 3 where lo's step 1 leads to 4 (impossible in hi): step 0 kept (k tries as
    above), then step 1 tried with its 20 seeds; after each miss the episode begins again and
    replays step 0 with its kept seed: k + 20 + 19 samples; unconfirmed at step 1."""
    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (1, 0): [(4, 10.0, "fail")]}, n_actions=1)
    hi = SeedSlip()
    s = LearnerSettings(epsilon=1.0, delta=0.5, m_known=10, m_unknown=10, episodic_check=("steps",))
    result = MFRLFalsify([lo, hi], None, s, seed=0).search((0,), 1)
    seeds0 = [derived_seed(0, "plausibility", 2, 0, 0, 0, n) for n in range(20)]
    k = next(n for n, z in enumerate(seeds0) if z % 2 == 0) + 1
    (sc,) = result.scenarios
    assert (sc.confirmed, sc.unconfirmed_steps) == (False, [1]) and result.failures == []
    assert result.plausibility_samples == k + 20 + 19
    replayed = [c[1] for c in hi.calls if c[0] == "step"][k:]  # after step 0 was kept
    assert replayed[1::2] == [seeds0[k - 1]] * 19  # before every new seed of step 1: step 0's kept seed
    # with the closed-loop check after it: hi's own failure 0 -> 1 -> 2 -> 3 (the policy has no
    # opinion: the only action) is confirmed that way; by default ("steps", "open-loop") the
    # scenario's two actions are replayed instead, which reach 2, not a failure: unconfirmed
    for modes, checks in ((("steps", "closed-loop"), ["closed-loop"]), (("steps", "open-loop"), [])):
        s = LearnerSettings(epsilon=1.0, delta=0.5, m_known=10, m_unknown=10, episodic_check=modes)
        result = MFRLFalsify([Scripted("lo", lo.table, n_actions=1), SeedSlip()], None, s, seed=0).search((0,), 1)
        assert [f.check for f in result.failures] == checks
    assert LearnerSettings().episodic_check == ("steps", "open-loop")


def test_step_by_step_on_a_stochastic_episodic_grid_is_a_real_failure_that_re_runs():
    """The grid world's high fidelity served episodic (EpisodicView): MF's failures confirmed
    step by step re-run bit for bit from their witnesses (begin where the campaign began)."""
    from mfrl.services.episodic import EpisodicView

    hi = EpisodicView(GridWorld("high"))
    lrn = MFRLFalsify([GridWorld("low"), hi], ["low", "high"], profile_settings("product"), seed=1)
    result = lrn.search((0, 0, 3, 0), 200)
    assert result.failures and result.check["modes"] == ["steps", "open-loop"]
    for f in result.failures:
        assert f.witness.kind == "episodic" and f.witness.begin_state == (0, 0, 3, 0)
        assert same_as_witness(f.witness, witness_transitions(EpisodicView(GridWorld("high")), f.witness))


def test_reproduction_tries_run_side_by_side_with_the_same_outcome():
    """Asked to (workers > 1) and with room in the budget, the tries of a generative D run in
    lockstep (each step of all of them in one sample_batch); the count is the one-by-one re-runs'
    (a function of the seed)."""
    class Batching(GridWorld):
        def __init__(self, fidelity):
            super().__init__(fidelity)
            self.batches, self.samples = [], 0

        def sample(self, state, action, seed):
            self.samples += 1
            return super().sample(state, action, seed)

        def sample_batch(self, states, actions, seeds):
            self.batches.append(len(states))
            return [self.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]

    lrn = MFRLFalsify([GridWorld("low"), GridWorld("high")], ["low", "high"], profile_settings("product"), seed=4)
    result = lrn.search((0, 0, 3, 0), 200)
    assert result.failures
    seen = set()
    for f in result.failures:
        sim = Batching("high")
        counted = []
        together = reproduce(sim, f.witness, 8, seed=4, counted=lambda: counted.append(1), together=True)
        one_by_one = reproduce(Batching("high"), f.witness, 8, seed=4, together=True, budget_left=lambda: 0)
        assert reproduce(Batching("high"), f.witness, 8, seed=4) == one_by_one  # (one by one unless asked)
        assert (together.tries, together.failures) == (one_by_one.tries, one_by_one.failures) and together.tries == 8
        assert 0 < len(sim.batches) <= len(f.witness.steps) and sim.batches[0] == 8  # a step of every try at once
        assert len(counted) == sim.samples  # (a step with one try left: a plain sample call)
        seen.add(together.failures)
    assert len(seen) > 1 or seen - {0, 8}  # (the tries' outcomes differ: they are fresh draws)
