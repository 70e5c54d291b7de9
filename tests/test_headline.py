"""The headline metrics of a search, exactly, on scripted fidelities traced by hand.

Both fidelities are one-action chains (0) -> (1) -> ...; m = 1, m_known = 1,
m_unknown = 2, at most one plausibility sample per transition. The high fidelity's pair
(1, 0) answers from a script, one outcome per call (search and plausibility calls alike).
"""
from dataclasses import asdict

import pytest
from fakes import Chain, Scripted

from mfrl.learner.baselines import RandomSearch, UnidirectionalMF
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.results import IterationRecord
from mfrl.learner.seeding import SeedStream
from mfrl.learner.settings import LearnerSettings

SETTINGS = LearnerSettings(epsilon=1.0, delta=0.5, m_known=1, m_unknown=2, plausibility_samples=1)
LOW = {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}


def search(high_script, n):
    lo = Scripted("lo", LOW, n_actions=1)
    hi = Scripted("hi", {(0, 0): [(1, 0.0)], (1, 0): high_script}, n_actions=1)
    learner = MFRLFalsify([lo, hi], None, SETTINGS, seed=0)
    return learner.search((0,), n), hi


def record(i, lo, hi, plaus, failures, distinct, plausible, fidelity, failed, paths=None, places=None):
    """paths, places: the plausible failures' distinct state paths and failure states (default: as many
    as plausible failures, each scenario here ending its own path in its own state)."""
    return IterationRecord(iteration=i, samples={"lo": lo, "hi": hi}, plausibility_samples=plaus,
                           failures=failures, distinct_failures=distinct, plausible_failures=plausible,
                           fidelity=fidelity, converged=False, failed=failed,
                           plausible_paths=plausible if paths is None else paths,
                           plausible_failure_states=plausible if places is None else places)


def path(f):
    return [(st.state[0], st.next_state[0], st.fidelity) for st in f.steps]


def test_first_plausible_failure_is_counted_after_an_implausible_one():
    """hi's (1, 0) answers (3) terminal, then (4) failure.

    1: lo 0 -> 1 -> 2 failure (m_u 2). Plausibility: hi(0, 0) -> 1 as claimed (1 sample);
       hi(1, 0) -> 3, not 2 (1 sample, the most allowed): implausible at step 1; no
       first-failure figures.
    2: lo 0 is known -> up to hi; hi(1, 0) -> 4 failure: a new scenario; its step 0 is
       plausible from the cached draw (no sample), step 1 was sampled in hi: plausible.
       First plausible failure: iteration 2, hi samples 1 + plausibility samples 2 = 3.
    End of search: hi never observed 1 -> 2: scenario 1 stays implausible.
    """
    result, hi = search([(3, 0.0, "end"), (4, 10.0, "fail")], 2)
    assert result.first_failure_iteration == 2
    assert result.first_failure_high_fidelity_samples == 3
    assert result.samples == {"lo": 3, "hi": 1} and result.plausibility_samples == 2
    assert len(hi.calls) == 3
    first, second = result.failures
    assert path(first) == [(0, 1, "lo"), (1, 2, "lo")]
    assert (first.plausible, first.implausible_steps, first.first_found_at_iteration, first.times_found) == (
        False, [1], 1, 1)
    assert path(second) == [(0, 1, "lo"), (1, 4, "hi")]
    assert (second.plausible, second.implausible_steps, second.first_found_at_iteration, second.times_found) == (
        True, [], 2, 1)
    assert result.log == [record(1, 2, 0, 2, 1, 1, 0, "lo", True), record(2, 3, 1, 2, 2, 2, 1, "hi", True)]
    d = result.to_dict(with_log=False)
    assert (d["high_fidelity_samples_total"], d["n_failures"], d["n_plausible_failures"], d["iterations"]) == (3, 2, 1, 2)
    seeds = SeedStream(0, "search")
    z = [seeds.next() for _ in range(4)]  # lo, lo (iteration 1), lo, hi (iteration 2)
    assert d["failures"][1] == {
        "plausible": True, "first_found_at_iteration": 2, "times_found": 1, "implausible_steps": [],
        "unchecked": False, "fidelities": ["hi", "lo"],
        "steps": [{"state": [0], "action": 0, "next_state": [1], "reward": 0.0, "fidelity": "lo", "seed": z[2]},
                  {"state": [1], "action": 0, "next_state": [4], "reward": 10.0, "fidelity": "hi", "seed": z[3]}]}
    assert "log" not in d and len(result.to_dict()["log"]) == 2
    assert result.to_dict()["log"][1] == asdict(result.log[1])


def test_the_end_of_search_recheck_accepts_a_transition_high_fidelity_learned_later():
    """hi's (1, 0) answers (3) terminal, then (2) failure, then (3) again.

    1: as above: lo's failure 0 -> 1 -> 2 is implausible (hi's one draw gave 3).
    2: up to hi; hi(1, 0) -> 2 failure, unknown there, so hi's knowledge records 1 -> 2.
       Same (s, a, s') sequence as scenario 1: times_found 2, no new check.
    3: hi(0, 0) unknown (m_u 2); at 1 low knows (1, 0): no move down; hi(1, 0) -> 3:
       no failure.
    End of search: the recheck finds 1 -> 2 in hi's knowledge: scenario 1 is plausible,
    and the first-failure figures are those at the end: iteration 3, hi samples 3 +
    plausibility samples 2 = 5.
    """
    result, _ = search([(3, 0.0, "end"), (2, 10.0, "fail")], 3)
    assert len(result.failures) == 1
    (f,) = result.failures
    assert path(f) == [(0, 1, "lo"), (1, 2, "lo")]
    assert (f.plausible, f.implausible_steps, f.first_found_at_iteration, f.times_found) == (True, [], 1, 2)
    assert result.first_failure_iteration == 3
    assert result.first_failure_high_fidelity_samples == 5
    assert result.samples == {"lo": 3, "hi": 3} and result.plausibility_samples == 2
    assert result.log == [record(1, 2, 0, 2, 1, 1, 0, "lo", True), record(2, 3, 1, 2, 2, 1, 0, "hi", True),
                          record(3, 3, 3, 2, 2, 1, 0, "hi", False)]


@pytest.mark.xfail(strict=True, reason="a scenario first judged implausible stays so when it is found again with "
                                       "every step sampled in fidelity D, if D's knowledge did not record the "
                                       "transition (the pair was already known there)")
def test_a_failure_found_again_in_the_highest_fidelity_is_plausible():
    """hi's (1, 0) answers (3) terminal, (3) again, then (2) failure.

    1: lo's failure 0 -> 1 -> 2 is implausible (hi's one draw gave 3).
    2: up to hi; hi(1, 0) -> 3, learned (known from now on).
    3: hi(0, 0) (learned), hi(1, 0) -> 2 failure: every step sampled in hi, the same
       (s, a, s') sequence as scenario 1 - so the scenario is plausible in hi (rule 1).
    """
    result, _ = search([(3, 0.0, "end"), (3, 0.0, "end"), (2, 10.0, "fail")], 3)
    (f,) = result.failures
    assert f.times_found == 2
    assert f.plausible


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
    (f,) = result.failures
    assert f.times_found == 4 and f.first_found_at_iteration == 1
    # single fidelity: every step was sampled in D, no plausibility sample, found at once
    assert (result.first_failure_iteration, result.first_failure_high_fidelity_samples) == (1, 3)
    assert result.plausibility_samples == 0 and result.samples == {"only": 12}
    assert [r.converged for r in result.log] == [False, True, True, True]
