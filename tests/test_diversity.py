"""Failure diversity counted three ways: (s, a, s') sequences, state paths, failure states."""
from __future__ import annotations

from mfrl.learner.results import FailureScenario, SearchResult, Step, diversity
from mfrl.learner.study.data import load_study
from mfrl.learner.study.db import StudyDB, TrialRow


def fail(states, actions, plausible=True):
    steps = [Step(s, a, sn, 0.0, "high", failure=k == len(actions) - 1)
             for k, (s, a, sn) in enumerate(zip(states, actions, states[1:]))]
    return FailureScenario(steps, 1, plausible=plausible)


A, B, C, D, E = (0,), (1,), (2,), (3,), (4,)
FAILURES = [
    fail([A, B, C], [0, 0]),
    fail([A, B, C], [1, 0]),  # same states, other actions: a new sequence, the same path
    fail([A, D, C], [0, 0]),  # another path to the same failure state
    fail([A, B, E], [0, 1]),  # another failure state
    fail([A, D, E], [1, 1], plausible=False),
]


def test_three_counts_on_a_hand_built_list():
    assert diversity(FAILURES[:4]) == {"sequences": 4, "paths": 3, "failure_states": 2}
    assert diversity(FAILURES) == {"sequences": 5, "paths": 4, "failure_states": 2}
    assert diversity([]) == {"sequences": 0, "paths": 0, "failure_states": 0}


def result() -> SearchResult:
    return SearchResult(algorithm="sf", iterations=1, seed=0, initial_state=A, fidelities=["high"],
                        samples={"high": 10}, plausibility_samples=0, failures=FAILURES,
                        first_failure_high_fidelity_samples=1, first_failure_iteration=1, log=[])


def test_results_report_all_and_plausible_counts():
    d = result().to_dict()
    assert d["diversity"] == {"sequences": 5, "paths": 4, "failure_states": 2}
    assert d["plausible_diversity"] == {"sequences": 4, "paths": 3, "failure_states": 2}


def test_the_search_log_counts_paths_and_failure_states():
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.services.gridworld import GridWorld

    r = MFRLFalsify([GridWorld("high")], ["high"], seed=1, algorithm="sf").search((0, 0, 3, 0), 300)
    last, final = r.log[-1], r.to_dict()["plausible_diversity"]
    assert (last.plausible_failures, last.plausible_paths, last.plausible_failure_states) == \
        (final["sequences"], final["paths"], final["failure_states"])
    assert final["sequences"] >= final["paths"] >= final["failure_states"] >= 1
    assert all(a.plausible_paths <= b.plausible_paths for a, b in zip(r.log, r.log[1:]))


def test_the_study_database_keeps_the_three_counts(tmp_path):
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.services.gridworld import GridWorld

    r = MFRLFalsify([GridWorld("high")], ["high"], seed=1, algorithm="sf").search((0, 0, 3, 0), 60)
    with StudyDB(tmp_path / "s.sqlite") as db:
        sid, _ = db.get_or_create_study("s", {"study": {"name": "s", "iterations": 60}}, "h", 0, {})
        db.ensure_trials(sid, [TrialRow("sf/r_inc=0/0", "sf", 0.0, 0, (0, 0, 3, 0), 1)])
        db.write_trial(sid, "sf/r_inc=0/0", r)
        row = db.trials(sid)[0]
        st = load_study(db, sid)
    final = r.to_dict()["plausible_diversity"]
    assert (row["plausible_failures"], row["plausible_paths"], row["plausible_failure_states"]) == \
        (final["sequences"], final["paths"], final["failure_states"])
    arm = st.arm("sf", 0.0)
    assert (arm.failures[0, -1], arm.paths[0, -1], arm.places[0, -1]) == \
        (final["sequences"], final["paths"], final["failure_states"])


def test_a_trial_its_budget_ended_early_keeps_its_final_counts(tmp_path):
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.services.gridworld import GridWorld

    r = MFRLFalsify([GridWorld("high")], ["high"], seed=1, algorithm="sf", hf_budget=400).search((0, 0, 3, 0), 1000)
    assert r.stopped_on == "hf_budget" and r.iterations < 100
    with StudyDB(tmp_path / "s.sqlite") as db:
        sid, _ = db.get_or_create_study("s", {"study": {"name": "s", "iterations": 100}}, "h", 0, {})
        db.ensure_trials(sid, [TrialRow("sf/r_inc=0/0", "sf", 0.0, 0, (0, 0, 3, 0), 1)])
        db.write_trial(sid, "sf/r_inc=0/0", r)
        assert db.read_trial(sid, "sf/r_inc=0/0").stopped_on == "hf_budget"
        arm = load_study(db, sid).arm("sf", 0.0)
    assert arm.hf[0, -1] == 400 and arm.paths[0, -1] == r.log[-1].plausible_paths
    assert not arm.converged[0, r.iterations:].any()
