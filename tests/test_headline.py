"""The headline metrics of a search, exactly, on scripted fidelities traced by hand.

Both fidelities are one-action chains (0) -> (1) -> ...; m = 1, m_known = 1,
m_unknown = 2, at most one plausibility sample per transition. The high fidelity's pair
(1, 0) answers from a script, one outcome per call (search and plausibility calls alike).
A failure is confirmed only where hi itself gives each step with its flags (the last one
a failure); the paper's profile spends no reproduction re-runs.
"""
import dataclasses
import platform
from dataclasses import asdict
from importlib import metadata

import msgspec
import pytest
from fakes import Chain, Scripted

from mfrl.learner.baselines import RandomSearch, UnidirectionalMF
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.results import IterationRecord
from mfrl.learner.seeding import SeedStream, derived_seed
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import SimulatorUnavailable

SETTINGS = LearnerSettings(epsilon=1.0, delta=0.5, m_known=1, m_unknown=2, plausibility_samples=1)
LOW = {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}


def search(high_script, n):
    lo = Scripted("lo", LOW, n_actions=1)
    hi = Scripted("hi", {(0, 0): [(1, 0.0)], (1, 0): high_script}, n_actions=1)
    learner = MFRLFalsify([lo, hi], None, SETTINGS, seed=0)
    return learner.search((0,), n), hi


def record(i, lo, hi, plaus, failures, distinct, confirmed, fidelity, failed, places=None, rechecked=0):
    """places: the confirmed failures' distinct failure states (default: as many as confirmed
    failures, each here ending in its own state); every one is named by no mode."""
    return IterationRecord(iteration=i, samples={"lo": lo, "hi": hi}, plausibility_samples=plaus,
                           failures=failures, distinct_failures=distinct, confirmed=confirmed,
                           fidelity=fidelity, converged=False, failed=failed,
                           confirmed_failure_states=confirmed if places is None else places, rechecked=rechecked)


def path(f):
    return [(st.state[0], st.next_state[0], st.fidelity) for st in f.steps]


def test_first_confirmed_failure_is_counted_after_an_unconfirmed_one():
    """hi's (1, 0) answers (3) terminal, then (4) failure.

    1: lo 0 -> 1 -> 2 failure (m_u 2). Plausibility: hi(0, 0) -> 1 as claimed (1 sample);
       hi(1, 0) -> 3, not 2 (1 sample, the most allowed): implausible at step 1; no
       first-failure figures.
    2: lo 0 is known -> up to hi; hi(1, 0) -> 4 failure: a new scenario; its step 0 is
       confirmed by the cached draw (no sample), step 1 was sampled in hi: confirmed, failure 1,
       its witness hi's draw of (0, 0) (seed of draw 0 of (0, 0)) and hi's own step (z3).
       First confirmed failure: iteration 2, hi samples 1 + plausibility samples 2 = 3.
    End of search: hi never observed 1 -> 2: scenario 1 stays unconfirmed.
    """
    result, hi = search([(3, 0.0, "end"), (4, 10.0, "fail")], 2)
    assert result.first_failure_iteration == 2
    assert result.first_failure_high_fidelity_samples == 3
    assert result.samples == {"lo": 3, "hi": 1} and result.plausibility_samples == 2
    assert len(hi.calls) == 3
    first, second = result.scenarios
    assert path(first) == [(0, 1, "lo"), (1, 2, "lo")]
    assert (first.confirmed, first.unconfirmed_steps, first.first_found_at_iteration, first.times_found) == (
        False, [1], 1, 1)
    assert path(second) == [(0, 1, "lo"), (1, 4, "hi")]
    assert (second.confirmed, second.unconfirmed_steps, second.first_found_at_iteration, second.times_found) == (
        True, [], 2, 1)
    assert result.log == [record(1, 2, 0, 2, 1, 1, 0, "lo", True), record(2, 3, 1, 2, 2, 2, 1, "hi", True)]
    d = result.to_dict(with_log=False)
    assert (d["high_fidelity_samples_total"], d["n_scenarios"], d["n_failures"], d["iterations"]) == (3, 2, 1, 2)
    seeds = SeedStream(0, "search")
    z = [seeds.next() for _ in range(4)]  # lo, lo (iteration 1), lo, hi (iteration 2)
    assert d["scenarios"][1] == {
        "confirmed": True, "failure": 1, "first_found_at_iteration": 2, "confirmed_at_iteration": 2, "times_found": 1,
        "unconfirmed_steps": [],
        "unchecked": False, "begin_seed": None, "fidelities": ["hi", "lo"],
        "steps": [{"state": [0], "action": 0, "next_state": [1], "reward": 0.0, "fidelity": "lo", "seed": z[2]},
                  {"state": [1], "action": 0, "next_state": [4], "reward": 10.0, "fidelity": "hi", "seed": z[3],
                   "failure": True, "info": {}}]}
    assert d["failures"] == [{
        "id": 1, "mode": None, "reproduction": {"tries": 0, "failures": 0, "rate": None, "wilson95": [0.0, 1.0]},
        "confirmed_at_iteration": 2, "high_fidelity_samples": 3, "check": "steps", "times_found": 1,
        "failure_state": [4], "info": {},
        "witness": {"fidelity": "hi", "kind": "generative", "begin": None, "initial_state": [0], "steps": [
            {"state": [0], "action": 0, "next_state": [1], "reward": 0.0, "fidelity": "hi",
             "seed": derived_seed(0, "plausibility", 0, 0, 0)},
            {"state": [1], "action": 0, "next_state": [4], "reward": 10.0, "fidelity": "hi", "seed": z[3],
             "failure": True, "info": {}}]}}]
    assert "log" not in d and len(result.to_dict()["log"]) == 2
    assert result.to_dict()["log"][1] == asdict(result.log[1])


def test_a_failure_found_again_with_its_unconfirmed_step_sampled_in_high_fidelity_is_confirmed_then():
    """hi's (1, 0) answers (3) terminal, then (2) failure, then (3) again.

    1: as above: lo's failure 0 -> 1 -> 2 is unconfirmed (hi's one draw gave 3): step 1.
    2: up to hi; hi(1, 0) -> 2 failure. Same (s, a, s') sequence as scenario 1: times_found
       2, and its unconfirmed step (1 -> 2) was sampled in hi this time (rule 1): the
       scenario is confirmed from iteration 2 on, and the first-failure figures are those
       of iteration 2: hi samples 1 + plausibility samples 2 = 3.
    3: hi(0, 0) unknown (m_u 2); at 1 low knows (1, 0): no move down; hi(1, 0) -> 3:
       no failure.
    """
    result, _ = search([(3, 0.0, "end"), (2, 10.0, "fail")], 3)
    assert len(result.scenarios) == 1
    (f,) = result.scenarios
    assert path(f) == [(0, 1, "lo"), (1, 2, "lo")]
    assert (f.confirmed, f.unconfirmed_steps, f.first_found_at_iteration, f.times_found) == (True, [], 1, 2)
    (w,) = result.failures  # confirmed at iteration 2, from the draw of (0, 0) and hi's own step
    assert (w.confirmed_at_iteration, w.check, [st.fidelity for st in w.witness.steps]) == (2, "steps", ["hi"] * 2)
    assert f.unchecked is False
    assert result.first_failure_iteration == 2
    assert result.first_failure_high_fidelity_samples == 3
    assert result.samples == {"lo": 3, "hi": 3} and result.plausibility_samples == 2
    assert result.log == [record(1, 2, 0, 2, 1, 1, 0, "lo", True), record(2, 3, 1, 2, 2, 1, 1, "hi", True),
                          record(3, 3, 3, 2, 2, 1, 1, "hi", False)]


def test_a_failure_found_again_in_the_highest_fidelity_is_confirmed():
    """hi's (1, 0) answers (3) terminal, (3) again, then (2) failure.

    1: lo's failure 0 -> 1 -> 2 is unconfirmed (hi's one draw gave 3).
    2: up to hi; hi(1, 0) -> 3, learned (known from now on).
    3: hi(0, 0) (learned), hi(1, 0) -> 2 failure: every step sampled in hi, the same
       (s, a, s') sequence as scenario 1 - so the scenario is confirmed in hi (rule 1),
       its witness hi's own trajectory ("sampled").
    """
    result, _ = search([(3, 0.0, "end"), (3, 0.0, "end"), (2, 10.0, "fail")], 3)
    (f,) = result.scenarios
    assert f.times_found == 2
    assert f.confirmed
    (w,) = result.failures
    assert (w.check, w.confirmed_at_iteration) == ("sampled", 3)


@pytest.mark.parametrize("make", [
    lambda sims, s: MFRLFalsify(sims[-1:], None, s),
    lambda sims, s: MFRLFalsify(sims, None, s),
    lambda sims, s: UnidirectionalMF(sims, None, s),
    lambda sims, s: RandomSearch(sims[-1], None, s),
], ids=["sf", "mf", "unidirectional", "random"])
def test_a_trajectory_is_at_most_t_max_steps(make):
    sims = [Chain("lo", end=30), Chain("hi", end=30)]
    learner = make(sims, LearnerSettings(epsilon=1.0, delta=0.5, t_max=4))
    result = learner.search((0,), 3)
    assert [len(learner.evaluate_state((0,)).steps) for _ in range(3)] == [4, 4, 4]
    assert sum(result.samples.values()) == 3 * 4


def test_the_search_stops_when_asked_and_reports_every_iteration():
    sim = Chain("only", end=3, failure_at=3)
    learner = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5), seed=0)
    seen = []
    result = learner.search((0,), 10, on_iteration=seen.append, should_stop=lambda: len(seen) == 4)
    assert result.stopped_early and result.iterations == 4 and seen == result.log
    assert [r.failures for r in result.log] == [1, 2, 3, 4]
    (f,) = result.scenarios
    assert f.times_found == 4 and f.first_found_at_iteration == 1
    (w,) = result.failures
    assert (w.times_found, w.confirmed_at_iteration, w.check) == (4, 1, "sampled")
    # single fidelity: every step was sampled in D, no plausibility sample, found at once
    assert (result.first_failure_iteration, result.first_failure_high_fidelity_samples) == (1, 3)
    assert result.plausibility_samples == 0 and result.samples == {"only": 12}
    assert [r.converged for r in result.log] == [False, True, True, True]


class FailsOnce(Chain):
    """A chain whose ``n``-th sample raises SimulatorUnavailable once, then works again."""

    def __init__(self, n):
        super().__init__("only", end=3)
        self.n, self.count = n, 0

    def sample(self, state, action, seed):
        self.count += 1
        if self.count == self.n:
            raise SimulatorUnavailable("simulator chain/only/x did not answer")
        return super().sample(state, action, seed)


def test_the_search_stops_at_the_first_simulator_error():
    # 3 samples per trajectory: iterations 1 and 2 complete, the 8th sample (iteration 3) fails;
    # the simulator would answer again, but the search has stopped
    learner = MFRLFalsify([FailsOnce(8)], None, LearnerSettings(epsilon=1.0, delta=0.5), seed=0)
    result = learner.search((0,), 10)
    assert result.stopped_early and result.iterations == 2 and len(result.log) == 2
    assert result.error == "SimulatorUnavailable [unavailable]: simulator chain/only/x did not answer"
    assert result.samples == {"only": 7}


def test_timings_are_recorded_from_the_start_of_the_search():
    sim = Chain("only", end=3, failure_at=3)
    result = MFRLFalsify([sim], None, LearnerSettings(epsilon=1.0, delta=0.5)).search((0,), 3)
    assert 0.0 < result.first_failure_wall_s <= result.wall_time_s < 60.0
    none = MFRLFalsify([Chain("only", end=3)], None, LearnerSettings(epsilon=1.0, delta=0.5)).search((0,), 3)
    assert none.first_failure_wall_s is None and none.first_failure_iteration is None and none.failures == []
    assert 0.0 < none.wall_time_s < 60.0 and not none.stopped_early and none.error is None


def test_construction_checks_and_names():
    lo, hi = Chain("lo", end=3), Chain("hi", end=3, rewards={0: [7.0]})
    learner = MFRLFalsify([lo, hi])
    assert (learner.algorithm, learner.seed, learner.names, learner.D, learner.A) == ("mf", 0, ["lo", "hi"], 2, 1)
    assert learner.sims == [lo, hi]
    assert learner.r_max == 7.0 and learner.v_max == pytest.approx(7.0 / 0.05)  # the largest R_max of all fidelities
    assert learner.gap == [0.0, 0.0] and learner.in_fidelity == [True, True]
    assert (learner.d, learner.m_k, learner.m_u, learner.change_d, learner.replans, learner.vi_unconverged) == (
        0, 0, 0, False, 0, 0)
    assert learner.Q[0].shape == (64, 1) and learner.K.capacity == 64 and len(learner.K.levels) == 2
    assert MFRLFalsify([hi]).algorithm == "sf" and MFRLFalsify([lo, hi], algorithm="x").algorithm == "x"
    assert MFRLFalsify([lo, hi], ["a", "b"]).names == ["a", "b"]
    with pytest.raises(ValueError, match="at least one simulator"):
        MFRLFalsify([])
    with pytest.raises(ValueError, match=r"fidelity names must be distinct, got \['x', 'x'\]"):
        MFRLFalsify([lo, hi], ["x", "x"])
    with pytest.raises(ValueError, match=r"same number of actions, got \[1, 2\]"):
        MFRLFalsify([lo, Chain("hi", end=3, n_actions=2)])
    assert learner.is_converged([], False) is False


def test_results_round_and_compare_without_timings():
    from mfrl.learner.results import FailureScenario, SearchResult, Step, scenario_key, versions

    step = Step((0,), 0, (1,), 0.0, "x")
    assert step.failure is False and step.info is None
    f = FailureScenario([step, Step((1,), 1, (2,), 5.0, "y", failure=True)], 3, confirmed=True)
    assert f.times_found == 1 and f.unconfirmed_steps == [] and f.key == scenario_key(f.steps)
    assert f.key == (((0,), 0, (1,)), ((1,), 1, (2,))) and f.failure_id is None
    r = SearchResult(algorithm="mf", iterations=1, seed=4, initial_state=(0,), fidelities=["x", "y"],
                     samples={"x": 2, "y": 3}, plausibility_samples=4, scenarios=[f], failures=[],
                     first_failure_high_fidelity_samples=7, first_failure_iteration=1, log=[],
                     first_failure_wall_s=0.000123456, wall_time_s=1.23456789)
    assert (r.config, r.versions, r.stopped_early, r.error, r.check, r.simulators) == ({}, {}, False, None, {}, [])
    assert SearchResult("sf", 0, 0, (0,), ["y"], {"y": 0}, 0, [], [], None, None, []).wall_time_s == 0.0
    d = r.to_dict()
    assert (d["wall_time_s"], d["first_failure_wall_s"], d["high_fidelity_samples_total"]) == (1.2346, 0.0001, 7)
    assert d["log"] == [] and d["initial_state"] == [0] and (d["n_confirmed_scenarios"], d["n_failures"]) == (1, 0)
    c = r.comparable()
    assert set(d) - set(c) == {"wall_time_s", "first_failure_wall_s", "simulators"} and c["samples"] == {"x": 2, "y": 3}
    v = versions()
    assert v["python"] == platform.python_version() and v["mfrl-falsify"] == metadata.version("mfrl-falsify")
    assert set(v) == {"python", "platform", "mfrl-falsify", "numpy", "msgpack", "msgspec", "eclipse-zenoh",
                      "gymnasium", "highway-env"}


def test_versions_name_what_is_not_installed(monkeypatch):
    from mfrl.learner import results

    def version(dist):
        if dist == "msgpack":
            raise metadata.PackageNotFoundError(dist)
        return "1.2.3"

    monkeypatch.setattr(results.metadata, "version", version)
    v = results.versions()
    assert v["msgpack"] == "not installed" and v["numpy"] == "1.2.3"


def test_diversity_keys_and_defaults():
    from mfrl.learner.results import FailureScenario, Step, diversity, failure_state, path_key

    steps = [Step((0,), 1, (1,), 0.0, "x"), Step((1,), 0, (2,), 5.0, "x", failure=True)]
    assert path_key(steps) == ((0,), (1,), (2,)) and failure_state(steps) == (2,)
    other = [Step((0,), 0, (1,), 0.0, "x"), Step((1,), 1, (2,), 5.0, "x", failure=True)]  # same path, other actions
    fs = [FailureScenario(steps, 1, confirmed=True), FailureScenario(other, 2, confirmed=True)]
    assert fs[0].unchecked is False
    expected = {"sequences": 2, "paths": 1, "failure_states": 1}
    assert diversity(fs) == expected
    assert diversity(f for f in fs) == expected  # a generator is read once, for all three counts
    rec = IterationRecord(iteration=1, samples={}, plausibility_samples=0, failures=0, distinct_failures=0,
                          confirmed=0, fidelity="x", converged=False, failed=False)
    assert (rec.confirmed_failure_states, rec.confirmed_modes, rec.rechecked) == (0, 0, 0)


def test_budget_and_known_thresholds_are_checked():
    from mfrl.learner.knowledge import KnowledgeBase

    lo, hi = Chain("lo", end=3), Chain("hi", end=3)
    with pytest.raises(ValueError, match="hf_budget must be non-negative, got -1"):
        MFRLFalsify([lo, hi], hf_budget=-1)
    assert MFRLFalsify([lo, hi], hf_budget=0).search((0,), 3).iterations <= 3
    with pytest.raises(ValueError, match="known_samples lists 1 values for 2 fidelities"):
        MFRLFalsify([lo, hi], known_samples=[1])
    with pytest.raises(ValueError, match="known_samples must be at least 1, got 0"):
        MFRLFalsify([lo, hi], known_samples=[0, None])
    learner = MFRLFalsify([lo, hi], known_samples=[3, None])
    assert [k.m for k in learner.K.levels] == [3, learner.m]
    with pytest.raises(ValueError, match=r"need 2 known thresholds of at least 1, got \[1\]"):
        KnowledgeBase(2, 1, [1])
    with pytest.raises(ValueError, match=r"need 2 known thresholds of at least 1, got \[0, 1\]"):
        KnowledgeBase(2, 1, [0, 1])


class DetChain(Chain):
    """A chain whose info declares it deterministic."""

    def info(self):
        return dataclasses.replace(super().info(), deterministic=True)


def test_deterministic_fidelities_are_trusted_only_when_asked_and_only_their_own_claim():
    trust = LearnerSettings(trust_deterministic=True)
    lo_det, hi_det, lo, hi = DetChain("lo", end=3), DetChain("hi", end=3), Chain("lo", end=3), Chain("hi", end=3)
    learner = MFRLFalsify([lo, hi_det], settings=trust)
    assert [k.m for k in learner.K.levels] == [12, 1] and learner.plausibility.max_samples == 1
    learner = MFRLFalsify([lo_det, hi], settings=trust)  # the lowest fidelity's claim says nothing about D
    assert [k.m for k in learner.K.levels] == [1, 12] and learner.plausibility.max_samples == 20
    learner = MFRLFalsify([lo_det, hi_det])  # not trusted by default: the paper's thresholds
    assert [k.m for k in learner.K.levels] == [12, 12] and learner.plausibility.max_samples == 20


def test_the_unconverged_warning_comes_with_the_first_such_plan():
    import warnings

    learner = MFRLFalsify([Chain("only", end=1)], None, LearnerSettings(epsilon=1.0, delta=0.5, vi_max_sweeps=1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        learner.evaluate_state((0,))  # one step, one plan: (0) -> 1 terminal, from 20 to 0 in one sweep
    assert learner.vi_unconverged == 1 and [w.category for w in caught] == [RuntimeWarning]


def test_a_transition_high_fidelity_gives_without_the_failure_does_not_confirm_it():
    """hi's (1, 0) answers (3) terminal, then (2) terminal - no failure - then (4) failure.

    1: lo's failure 0 -> 1 -> 2 is unconfirmed: hi's one draw of (1, 0) gave 3 (2 draws).
    2: lo 0 -> 1 (known) -> up to hi; hi(1, 0) -> 2, terminal, no failure: hi learns 1 -> 2,
       but not as a failure - the paper's literal check would now call scenario 1 plausible;
       this one does not: hi never reported that failure. Nothing is confirmed; no figures.
    With n = 4: 3: hi 0 -> 1, 1 -> 4 failure (every step in hi: confirmed): first failure at
    iteration 3 after 3 + 2 = 5 high-fidelity samples; 4: hi 0 -> 1 -> 3 (end).
    """
    script = [(3, 0.0, "end"), (2, 0.0, "end"), (4, 10.0, "fail")]
    result, _ = search(script, 2)
    (f,) = result.scenarios
    assert path(f) == [(0, 1, "lo"), (1, 2, "lo")]
    assert (f.confirmed, f.unconfirmed_steps, f.times_found) == (False, [1], 1)
    assert result.failures == [] and result.first_failure_iteration is None
    assert [r.confirmed for r in result.log] == [0, 0]

    result, _ = search(script, 4)
    first, second = result.scenarios
    assert (first.confirmed, second.confirmed) == (False, True)
    assert path(second) == [(0, 1, "hi"), (1, 4, "hi")] and second.first_found_at_iteration == 3
    assert (result.first_failure_iteration, result.first_failure_high_fidelity_samples) == (3, 5)
    assert result.samples == {"lo": 3, "hi": 5} and result.plausibility_samples == 2
    assert [r.confirmed for r in result.log] == [0, 0, 1, 1]


TWO = {(0, 0): [(1, 0.0)], (0, 1): [(5, 0.0)], (5, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}


def test_an_unconfirmed_scenario_is_confirmed_when_high_fidelity_learns_its_step_and_the_log_says_so():
    """Two actions. lo: (0, a) -> 1 for both a, (1, 0) -> 2 failure. hi: (0, 0) -> 1, (0, 1) -> 5,
    (5, 0) -> 1, (1, 0) -> 3 on its first call, 2 failure after. m = 1, m_known 3, one draw
    per transition; the learner's choice is scripted: iteration 1 takes actions 0, 0, iteration
    2 takes 1, 0, 0 (in hi, where it moved up).

    1: lo 0 -0-> 1 -0-> 2 failure. Check: hi(0, 0) -> 1 (draw), hi(1, 0) -> 3: unconfirmed at
       step 1, watched (it needs hi's (1, 0) -> 2 as a failure).
    2: in hi: 0 -1-> 5 -0-> 1 -0-> 2 failure, every step hi's own: failure 1 (path 0, 5, 1, 2).
       hi's knowledge learned (1, 0) -> 2 failure (seed z): at the end of the iteration the
       watched scenario is re-judged without a sample: step 0 from the draw, step 1 from hi's
       knowledge - confirmed, a failure of its own (path 0, 1, 2), witness seeds (draw, z);
       the log of iteration 2 counts both failures and says 1 was rechecked.
    """
    class Choose:
        def __init__(self, actions):
            self.actions = list(actions)

        def __call__(self, q_row):
            return self.actions.pop(0)

    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (0, 1): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}, n_actions=2)
    hi = Scripted("hi", {**TWO, (1, 0): [(3, 0.0, "end"), (2, 10.0, "fail")]}, n_actions=2)
    learner = MFRLFalsify([lo, hi], None, msgspec.structs.replace(SETTINGS, m_known=10), seed=0)
    learner.choose = Choose([0, 0, 1, 0, 0])
    result = learner.search((0,), 2, should_stop=lambda: learner.progress.iteration == 1)
    assert [sc.confirmed for sc in result.scenarios] == [False] and result.failures == []
    learner._switch(1)  # move up by hand (as m_known pairs in a row would): the second trajectory runs in hi
    learner.change_d = False
    result = learner.search((0,), 2, resume=True)
    first, second = result.scenarios
    assert path(first) == [(0, 1, "lo"), (1, 2, "lo")] and path(second) == [(0, 5, "hi"), (5, 1, "hi"), (1, 2, "hi")]
    assert (first.confirmed, first.failure_id, second.confirmed, second.failure_id) == (True, 2, True, 1)
    one, two = result.failures
    assert (one.check, two.check, one.confirmed_at_iteration, two.confirmed_at_iteration) == (
        "sampled", "steps", 2, 2)
    assert [s.seed for s in two.witness.steps] == [derived_seed(0, "plausibility", 0, 0, 0), second.steps[2].seed]
    assert [(r.confirmed, r.rechecked) for r in result.log] == [(0, 0), (2, 1)]
    assert result.first_failure_iteration == 2


def test_a_budget_spent_at_the_end_of_an_iteration_starts_no_other():
    """As above, hf_budget 2: iteration 1 (lo 0 -> 1 -> 2 failure, 2 lo samples) spends the
    budget on its 2 plausibility draws; iteration 2 is not begun - no lo sample is taken (it
    would have begun with lo 0 -> 1 before hi refused). With hf_budget 3 iteration 2 runs
    (lo 0 -> 1, hi 1 -> 2: the 3rd high-fidelity sample) and iteration 3 is not begun."""
    for budget, iterations, samples in ((2, 1, {"lo": 2, "hi": 0}), (3, 2, {"lo": 3, "hi": 1})):
        lo = Scripted("lo", LOW, n_actions=1)
        hi = Scripted("hi", {(0, 0): [(1, 0.0)], (1, 0): [(3, 0.0, "end"), (2, 0.0, "end")]}, n_actions=1)
        result = MFRLFalsify([lo, hi], None, SETTINGS, seed=0, hf_budget=budget).search((0,), 10)
        assert (result.stopped_on, result.iterations, result.samples) == ("hf_budget", iterations, samples)
        assert result.plausibility_samples == 2 and len(lo.calls) == samples["lo"]


def test_a_stopped_search_resumes_where_it_stopped_and_only_as_the_same_search():
    """A one-fidelity chain 0 -> 1 -> 2 -> 3 (failure), 3 samples a trajectory. Stopped after 2
    of 4 iterations, resumed: iterations 3 and 4 follow (the log 1..4, the failure found 4
    times, first at iteration 1 after 3 samples). A resume as another search is refused; a
    search without resume starts afresh (log 1..2; its first failure after 12 + 3 samples)."""
    learner = MFRLFalsify([Chain("only", end=3, failure_at=3)], None, LearnerSettings(epsilon=1.0, delta=0.5), seed=0)
    seen = []
    first = learner.search((0,), 4, on_iteration=seen.append, should_stop=lambda: len(seen) == 2)
    assert (first.iterations, first.stopped_on) == (2, "signal")
    with pytest.raises(ValueError, match=r"cannot resume a search of 4 iterations from \[0\] as one of 5 from \[0\]"):
        learner.search((0,), 5, resume=True)
    with pytest.raises(ValueError, match=r"cannot resume a search of 4 iterations from \[0\] as one of 4 from \[1\]"):
        learner.search((1,), 4, resume=True)
    rest = learner.search((0,), 4, resume=True)
    assert (rest.iterations, rest.stopped_on, [r.iteration for r in rest.log]) == (4, "iterations", [1, 2, 3, 4])
    (f,) = rest.scenarios
    assert (f.times_found, f.first_found_at_iteration) == (4, 1) and rest.samples == {"only": 12}
    assert [(w.id, w.times_found) for w in rest.failures] == [(1, 4)]
    assert (rest.first_failure_iteration, rest.first_failure_high_fidelity_samples) == (1, 3)
    assert rest.wall_time_s >= first.wall_time_s  # the first session's time counts
    again = learner.search((0,), 2)
    assert (again.iterations, [r.iteration for r in again.log]) == (2, [1, 2])
    assert again.failures[0].times_found == 2 and again.first_failure_high_fidelity_samples == 15
