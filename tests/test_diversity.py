"""Counting failures: scenarios three ways, confirmed failures once per D state path, with modes."""
from __future__ import annotations

from mfrl.learner.results import (ConfirmedFailure, FailureScenario, Reproduction, SearchResult, Step, Witness,
                                  diversity, failure_diversity, modes)
from mfrl.learner.study.data import load_study
from mfrl.learner.study.db import StudyDB, TrialRow


def steps_of(states, actions, fidelity="high", mode=None):
    return [Step(s, a, sn, 0.0, fidelity, failure=k == len(actions) - 1, seed=k,
                 info={"mode": mode} if mode is not None and k == len(actions) - 1 else None)
            for k, (s, a, sn) in enumerate(zip(states, actions, states[1:]))]


def fail(states, actions, confirmed=True):
    return FailureScenario(steps_of(states, actions), 1, confirmed=confirmed)


def confirmed(i, states, actions, mode=None, tries=0, again=0):
    return ConfirmedFailure(i, Witness("high", "generative", steps_of(states, actions, mode=mode)), 1, 1, "sampled",
                            reproduction=Reproduction(tries, again))


A, B, C, D, E = (0,), (1,), (2,), (3,), (4,)
SCENARIOS = [
    fail([A, B, C], [0, 0]),
    fail([A, B, C], [1, 0]),  # same states, other actions: a new sequence, the same path
    fail([A, D, C], [0, 0]),  # another path to the same failure state
    fail([A, B, E], [0, 1]),  # another failure state
    fail([A, D, E], [1, 1], confirmed=False),
]


def test_scenarios_are_counted_three_ways():
    assert diversity(SCENARIOS[:4]) == {"sequences": 4, "paths": 3, "failure_states": 2}
    assert diversity(SCENARIOS) == {"sequences": 5, "paths": 4, "failure_states": 2}
    assert diversity([]) == {"sequences": 0, "paths": 0, "failure_states": 0}


def test_confirmed_failures_count_paths_failure_states_and_named_modes():
    fs = [confirmed(1, [A, B, C], [0, 0], mode="rear-end"), confirmed(2, [A, D, C], [0, 0], mode="rear-end"),
          confirmed(3, [A, B, E], [0, 1], mode="cut-in"), confirmed(4, [A, D, E], [1, 1])]
    assert failure_diversity(fs) == {"paths": 4, "failure_states": 2, "modes": 2}
    assert failure_diversity([]) == {"paths": 0, "failure_states": 0, "modes": 0}
    # a mode must be a non-empty str to count
    odd = [confirmed(5, [A, B], [0], mode=""), confirmed(6, [A, C], [0], mode=3)]  # type: ignore[arg-type]
    assert [f.mode for f in odd] == [None, None] and failure_diversity(odd)["modes"] == 0


def test_modes_pool_their_failures_reruns_most_likely_first():
    """rear-end: failures 1 and 2, re-runs 3/3 and 1/3 pooled: 4 of 6; cut-in: failure 3, 2 of 2.
    Wilson lower bounds (z = 1.96): 4 of 6 -> 0.299993, 2 of 2 -> 0.342380: cut-in first."""
    fs = [confirmed(1, [A, B, C], [0, 0], "rear-end", 3, 3), confirmed(2, [A, D, C], [0, 0], "rear-end", 3, 1),
          confirmed(3, [A, B, E], [0, 1], "cut-in", 2, 2), confirmed(4, [A, D, E], [1, 1], None, 5, 5)]
    got = modes(fs)
    assert [(m["mode"], m["failures"], m["ids"], m["reproduction"]["tries"], m["reproduction"]["failures"])
            for m in got] == [("cut-in", 1, [3], 2, 2), ("rear-end", 2, [1, 2], 6, 4)]
    assert got[0]["reproduction"]["wilson95"][0] == 0.34238
    assert got[1]["reproduction"]["wilson95"][0] == 0.299993


def result() -> SearchResult:
    fs = [confirmed(1, [A, B, C], [0, 0], tries=3, again=1), confirmed(2, [A, D, C], [0, 0], tries=3, again=3)]
    return SearchResult(algorithm="sf", iterations=1, seed=0, initial_state=A, fidelities=["high"],
                        samples={"high": 10}, plausibility_samples=0, scenarios=SCENARIOS, failures=fs,
                        first_failure_high_fidelity_samples=1, first_failure_iteration=1, log=[])


def test_results_report_scenarios_and_confirmed_failures_apart_most_likely_first():
    d = result().to_dict()
    assert d["scenario_diversity"] == {"sequences": 5, "paths": 4, "failure_states": 2}
    assert d["diversity"] == {"paths": 2, "failure_states": 1, "modes": 0}
    assert (d["n_scenarios"], d["n_confirmed_scenarios"], d["n_failures"]) == (5, 4, 2)
    assert [f["id"] for f in d["failures"]] == [2, 1]  # 3 of 3 is more likely than 1 of 3
    assert d["failures"][0]["reproduction"] == {"tries": 3, "failures": 3, "rate": 1.0, "wilson95": [0.438503, 1.0]}


def test_the_search_log_counts_confirmed_failures_and_failure_states():
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.services.gridworld import GridWorld

    r = MFRLFalsify([GridWorld("high")], ["high"], seed=1, algorithm="sf").search((0, 0, 3, 0), 300)
    last, final = r.log[-1], r.to_dict()["diversity"]
    assert (last.confirmed, last.confirmed_failure_states, last.confirmed_modes) == \
        (final["paths"], final["failure_states"], final["modes"])
    assert final["paths"] >= final["failure_states"] >= 1 and final["modes"] == final["failure_states"]
    assert all(a.confirmed <= b.confirmed for a, b in zip(r.log, r.log[1:]))


def test_the_study_database_keeps_the_counts(tmp_path):
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.services.gridworld import GridWorld

    r = MFRLFalsify([GridWorld("high")], ["high"], seed=1, algorithm="sf").search((0, 0, 3, 0), 60)
    with StudyDB(tmp_path / "s.sqlite") as db:
        sid, _ = db.get_or_create_study("s", {"study": {"name": "s", "iterations": 60}}, "h", 0, {})
        db.ensure_trials(sid, [TrialRow("sf/r_inc=0/0", "sf", 0.0, 0, (0, 0, 3, 0), 1)])
        db.write_trial(sid, "sf/r_inc=0/0", r)
        row = db.trials(sid)[0]
        st = load_study(db, sid)
        back = db.read_trial(sid, "sf/r_inc=0/0")
    final = r.to_dict()["diversity"]
    assert (row["confirmed_failures"], row["confirmed_failure_states"], row["confirmed_modes"]) == \
        (final["paths"], final["failure_states"], final["modes"])
    arm = st.arm("sf", 0.0)
    assert (arm.failures[0, -1], arm.paths[0, -1], arm.places[0, -1]) == \
        (final["paths"], final["paths"], final["failure_states"])
    assert back.to_dict()["failures"] == r.to_dict()["failures"]  # witnesses and modes survive the database
    assert back.to_dict()["scenarios"] == r.to_dict()["scenarios"]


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
    assert arm.hf[0, -1] == 400 and arm.paths[0, -1] == r.log[-1].confirmed
    assert not arm.converged[0, r.iterations:].any()
