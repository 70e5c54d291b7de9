"""search(s, n) around Algorithm 1: the caller's hooks, errors, wall times, the HF budget's
accounting and the episodes it ends, on scripted fidelities traced by hand.

Chain: one fidelity, states (t,), 0 -> 1 -> 2 -> 3 failure: 3 samples a trajectory; m = 1.
"""
import logging
import time

from episodic_fakes import Tape
from fakes import Chain, Scripted

from mfrl.learner.mfrl import MFRLFalsify, SearchProgress
from mfrl.learner.settings import LearnerSettings

SETTINGS = LearnerSettings(epsilon=1.0, delta=0.5)


def chain_learner(**kw):
    return MFRLFalsify([Chain("only", end=3, failure_at=3)], None, SETTINGS, seed=0, **kw)


def test_on_boundary_is_called_after_every_iteration_and_once_at_the_end():
    calls = []
    result = chain_learner().search((0,), 3, on_iteration=lambda r: calls.append(r.iteration),
                                    on_boundary=calls.append)
    assert calls == [1, False, 2, False, 3, False, True]
    assert (result.stopped_on, result.error) == ("iterations", None)


def test_a_hook_that_fails_stops_the_search_and_keeps_the_result():
    """on_iteration raises at iteration 2: that iteration is in the log (it was whole), the
    search stops there with the error, and on_boundary(True) is not called."""
    boundaries = []

    def on_iteration(record):
        if record.iteration == 2:
            raise RuntimeError("disk full")

    result = chain_learner().search((0,), 5, on_iteration=on_iteration, on_boundary=boundaries.append)
    assert (result.iterations, result.stopped_on, result.stopped_early) == (2, "error", True)
    assert (result.error, result.error_code) == ("RuntimeError [internal]: disk full", "internal")
    assert boundaries == [False] and result.samples == {"only": 6}


def test_a_final_checkpoint_that_fails_is_the_search_error():
    def on_boundary(final):
        if final:
            raise OSError("read-only file system")

    result = chain_learner().search((0,), 2, on_boundary=on_boundary)
    assert result.iterations == 2 and result.error == "OSError [internal]: read-only file system"
    assert result.error_code == "internal"


def test_an_internal_error_is_logged_in_full_and_a_simulator_error_is_not(caplog):
    class Broken(Chain):
        def sample(self, state, action, seed):
            raise ZeroDivisionError("a bug")

    caplog.set_level(logging.ERROR, logger="mfrl.learner")
    result = MFRLFalsify([Broken("only", end=3)], None, SETTINGS).search((0,), 3)
    assert result.error == "ZeroDivisionError [internal]: a bug" and result.iterations == 0
    (rec,) = caplog.records
    assert rec.getMessage() == "iteration 1 failed with an internal error" and rec.exc_info[0] is ZeroDivisionError
    caplog.clear()
    refused = MFRLFalsify([Scripted("only", {}, n_actions=1)], None, SETTINGS).search((0,), 3)
    assert refused.error == "InvalidRequest [invalid_request]: scripted only: no outcome for (0, 0)"
    assert caplog.records == []


def test_a_check_cut_short_by_a_simulator_error_keeps_the_scenario_with_every_step_undecided():
    """lo: 0 -> 1 -> 2 failure. hi knows only (0, 0): the check's draw of (1, 0) is refused,
    which stops the search; the scenario is kept, implausible, unchecked, steps 0 and 1
    undecided."""
    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}, n_actions=1)
    hi = Scripted("hi", {(0, 0): [(1, 0.0)]}, n_actions=1)
    result = MFRLFalsify([lo, hi], None, SETTINGS, seed=0).search((0,), 3)
    assert result.stopped_on == "error" and result.error_code == "invalid_request"
    (f,) = result.scenarios
    assert (f.confirmed, f.unchecked, f.unconfirmed_steps, f.first_found_at_iteration) == (False, True, [0, 1], 1)


def test_wall_times_are_measured_inside_the_search_and_carry_over_a_resume():
    """The wall times lie within the caller's own measurement of the call; a resumed search
    counts the time its progress records (here set to 1000 s, as a checkpoint would)."""
    learner = chain_learner()
    seen = []
    t0 = time.perf_counter()
    first = learner.search((0,), 4, on_iteration=seen.append, should_stop=lambda: len(seen) == 2)
    outside = time.perf_counter() - t0
    assert 0.0 < first.first_failure_wall_s <= first.wall_time_s <= outside
    assert 0.0 < learner.progress.elapsed_s <= first.wall_time_s  # recorded at the end of iteration 2
    learner.progress.elapsed_s = 1000.0
    t0 = time.perf_counter()
    rest = learner.search((0,), 4, resume=True)
    assert 1000.0 <= rest.wall_time_s <= 1000.0 + time.perf_counter() - t0
    assert 1000.0 <= learner.progress.elapsed_s <= rest.wall_time_s
    assert SearchProgress((0,), 4).elapsed_s == 0.0


def test_a_resume_without_progress_is_a_fresh_search():
    result = chain_learner().search((0,), 2, resume=True)
    assert result.iterations == 2 and [r.iteration for r in result.log] == [1, 2]


def test_plan_times_are_measured_per_plan():
    learner = chain_learner()
    t0 = time.perf_counter()
    learner.Q[0] = learner.plan(0)
    assert len(learner.plan_seconds) == 1 and 0.0 <= learner.plan_seconds[0] <= time.perf_counter() - t0
    assert learner.replans == 1


def test_the_budget_left_counts_search_and_plausibility_samples():
    learner = chain_learner(hf_budget=10)
    assert learner.hf_budget_left() == 10 and learner.hf_sample_allowed() and learner.last_seed is None
    learner.samples[-1], learner.plausibility.samples = 3, 4
    assert learner.high_fidelity_samples == 7 and learner.hf_budget_left() == 3
    learner.samples[-1] = 6
    assert learner.hf_budget_left() == 0 and not learner.hf_sample_allowed()
    assert chain_learner().hf_budget_left() == float("inf")


# -- episodes the search ends ---------------------------------------------------------------

def test_each_trajectory_ends_its_episode_before_its_failure_is_checked():
    """lo and hi both episodic, one call log. lo: 0 -> 1 -> 2 failure, found in lo; the search
    ends lo's episode, then checks the failure by replaying it in hi (0 -> 1 -> 2 failure
    there too: plausible after 2 samples), which begins and ends its own episode."""
    log = []
    lo = Tape("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}, log=log)
    hi = Tape("hi", {(0, 0): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")]}, log=log)
    result = MFRLFalsify([lo, hi], None, LearnerSettings(epsilon=1.0, delta=0.5, m_unknown=5), seed=0).search((0,), 1)
    assert [c[:2] for c in log] == [("lo", "begin"), ("lo", "step"), ("lo", "step"), ("lo", "end"),
                                    ("hi", "begin"), ("hi", "step"), ("hi", "step"), ("hi", "end")]
    assert result.scenarios[0].confirmed and result.plausibility_samples == 2


def test_a_trajectory_the_budget_cuts_has_its_episode_ended():
    """lo generative 0 -> 1 -> 2 -> 3 (end); hi episodic 0 -> 1 -> 5; m_known 2, hf_budget 1.
    Iteration 2 moves up after 2 known lo steps and replays them in hi: the first replayed
    step is the 1 high-fidelity sample allowed, the second is refused; the search stops on the
    budget and ends hi's open episode."""
    lo = Scripted("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 0.0, "end")]}, n_actions=1)
    hi = Tape("hi", {(0, 0): [(1, 0.0)], (1, 0): [(5, 0.0)]})
    settings = LearnerSettings(epsilon=1.0, delta=0.5, m_known=2, m_unknown=5)
    result = MFRLFalsify([lo, hi], None, settings, seed=0, hf_budget=1).search((0,), 5)
    assert (result.stopped_on, result.iterations, result.samples) == ("hf_budget", 1, {"lo": 5, "hi": 1})
    assert [c[0] for c in hi.calls] == ["begin", "step", "end"]
