"""Episodic fidelities in a search, traced by hand (every expected value in the docstrings).

Scripted fidelities (fakes.Scripted, generative; episodic_fakes.Tape, episodic), one action,
states (t,). m = 1 (epsilon 1, delta 0.5: one sample makes a pair known), t_max = 10. z_k is
the k-th seed of the search's stream (SeedStream(seed, "search")); R is the run's reset seed.
"""
import pytest
from episodic_fakes import Tape
from fakes import Scripted

from mfrl.learner.episodes import Episodes
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.plausibility import EpisodeCheck
from mfrl.learner.results import Step
from mfrl.learner.seeding import SeedStream, derived_seed
from mfrl.learner.settings import LearnerSettings

LOW = {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 0.0, "end")]}
R = derived_seed(0, "reset")


def seeds(n, seed=0):
    stream = SeedStream(seed, "search")
    return [stream.next() for _ in range(n)]


def settings(**kw):
    return LearnerSettings(**{"epsilon": 1.0, "delta": 0.5, "m_known": 2, "m_unknown": 5, "t_max": 10, **kw})


def path(steps):
    return [(st.state[0], st.next_state[0], st.fidelity) for st in steps]


def up_learner(high_table, **kw):
    lo, hi = Scripted("lo", LOW, n_actions=1), Tape("hi", high_table)
    learner = MFRLFalsify([lo, hi], None, settings(**kw), seed=0)
    assert learner.m == 1
    return learner, lo, hi


HIGH_ELSEWHERE = {(0, 0): [(1, 0.0)], (1, 0): [(5, 0.0)], (5, 0): [(6, 10.0, "fail")]}


def test_a_switch_up_into_an_episodic_fidelity_replays_the_trajectory_there():
    """lo: 0 -> 1 -> 2 -> 3 (end); hi (episodic): 0 -> 1 -> 5 -> 6 (failure); m_known 2.

    1: lo 0 -> 1 -> 2 -> 3 (z0 z1 z2), every pair unknown (m_u 3); no failure.
    2: lo 0 -> 1 (z3), 1 -> 2 (z4), both known: m_k 2 -> up to hi, which is episodic and has
       taken none of the trajectory's 2 steps: begin hi in s0 with R, replay (0, z3), (0, z4):
       hi 0 -> 1 -> 5 (both unknown at hi, learned, counted: hi samples 2); these replace the
       trajectory's steps, which go on from 5 in hi: 5 -> 6 failure (z5, hi samples 3). The
       episode is ended. Every step is in hi: plausible without a sample. First failure:
       iteration 2, 3 high-fidelity samples. Not converged (unknown pairs met).
    3: starts in hi (d = 1): begin hi; 0 -> 1 -> 5 -> 6 (z6 z7 z8), every pair known:
       converged; the same scenario again (times found 2).
    """
    learner, lo, hi = up_learner(HIGH_ELSEWHERE)
    result = learner.search((0,), 3)
    z = seeds(9)
    assert lo.calls == [((0,), 0), ((1,), 0), ((2,), 0), ((0,), 0), ((1,), 0)]
    assert hi.calls == [("begin", (0,), R), ("step", 0, z[3]), ("step", 0, z[4]), ("step", 0, z[5]), ("end",),
                        ("begin", (0,), R), ("step", 0, z[6]), ("step", 0, z[7]), ("step", 0, z[8]), ("end",)]
    (f,) = result.scenarios
    assert path(f.steps) == [(0, 1, "hi"), (1, 5, "hi"), (5, 6, "hi")]
    assert [st.seed for st in f.steps] == [z[3], z[4], z[5]]
    assert [st.reward for st in f.steps] == [0.0, 0.0, 10.0]
    assert (f.confirmed, f.first_found_at_iteration, f.times_found, f.unconfirmed_steps) == (True, 2, 2, [])
    assert (result.first_failure_iteration, result.first_failure_high_fidelity_samples) == (2, 3)
    # the scenario is one episode of hi: its own witness, begun in s0 with R; found twice, one failure
    (w,) = result.failures
    assert (w.check, w.times_found, w.witness.kind, w.witness.begin_state, w.witness.begin_seed) == (
        "sampled", 2, "episodic", (0,), R)
    assert w.witness.steps == f.steps
    assert result.samples == {"lo": 5, "hi": 6} and result.plausibility_samples == 0
    assert [(r.samples, r.fidelity, r.converged, r.failed) for r in result.log] == [
        ({"lo": 3, "hi": 0}, "lo", False, False), ({"lo": 5, "hi": 3}, "hi", False, True),
        ({"lo": 5, "hi": 6}, "hi", True, True)]
    assert learner.K.levels[1].count[learner.K.index((1,)), 0] == 1  # learned at the replay; known after


def test_a_replay_that_ends_in_a_failure_ends_the_trajectory_there():
    """hi: 0 -> 1 -> 5 (failure). Iteration 2: lo 0 -> 1 -> 2 (known, z3 z4), up to hi; the
    replay of (0, z3), (0, z4) in hi ends in the failure at 5: the trajectory is those two hi
    steps, and it met unknown pairs (hi's, in the replay) only: not converged. Failure in hi:
    plausible; first failure at iteration 2 after 2 high-fidelity samples.
    With convergence = "end" both trajectories are converged (each pair is known at its end).
    """
    for convergence, converged in (("met", [False, False]), ("end", [True, True])):
        learner, lo, hi = up_learner({(0, 0): [(1, 0.0)], (1, 0): [(5, 10.0, "fail")]}, convergence=convergence)
        result = learner.search((0,), 2)
        z = seeds(5)
        (f,) = result.scenarios
        assert path(f.steps) == [(0, 1, "hi"), (1, 5, "hi")] and f.confirmed
        assert hi.calls == [("begin", (0,), R), ("step", 0, z[3]), ("step", 0, z[4]), ("end",)]
        assert (result.first_failure_iteration, result.first_failure_high_fidelity_samples) == (2, 2)
        assert [r.converged for r in result.log] == converged
        assert result.samples == {"lo": 5, "hi": 2}


def test_with_episodic_switch_end_the_trajectory_ends_at_the_switch():
    """As the first test, with episodic_switch = "end".

    2: lo 0 -> 1 -> 2 (z3 z4, known), up to hi: the trajectory ends there (2 lo steps, every
       pair known: converged); hi is not begun.
    3: starts in hi: begin hi; 0 -> 1 -> 5 -> 6 failure (z5 z6 z7, unknown: not converged).
       First failure: iteration 3, 3 high-fidelity samples.
    """
    learner, lo, hi = up_learner(HIGH_ELSEWHERE, episodic_switch="end")
    result = learner.search((0,), 3)
    z = seeds(8)
    assert hi.calls == [("begin", (0,), R), ("step", 0, z[5]), ("step", 0, z[6]), ("step", 0, z[7]), ("end",)]
    (f,) = result.scenarios
    assert path(f.steps) == [(0, 1, "hi"), (1, 5, "hi"), (5, 6, "hi")] and f.first_found_at_iteration == 3
    assert (result.first_failure_iteration, result.first_failure_high_fidelity_samples) == (3, 3)
    assert [(r.samples, r.fidelity, r.converged, r.failed) for r in result.log] == [
        ({"lo": 3, "hi": 0}, "lo", False, False), ({"lo": 5, "hi": 0}, "hi", True, False),
        ({"lo": 5, "hi": 3}, "hi", False, True)]


def test_episodes_begin_where_the_simulator_resets_them_unless_told_to_begin_from_the_state():
    """begin_from_state=False: hi's episodes begin at its own reset (begin(None, R)), and so do
    the replays; the trace is the first test's (the Tape resets to (0,) as well)."""
    lo, hi = Scripted("lo", LOW, n_actions=1), Tape("hi", HIGH_ELSEWHERE)
    result = MFRLFalsify([lo, hi], None, settings(), seed=0, begin_from_state=False).search((0,), 2)
    z = seeds(6)
    assert hi.calls == [("begin", None, R), ("step", 0, z[3]), ("step", 0, z[4]), ("step", 0, z[5]), ("end",)]
    assert result.first_failure_iteration == 2


def test_a_switch_down_into_an_episodic_fidelity_replays_the_trajectory_there():
    """lo (episodic): 0 -> 1 -> 2 -> 3 -> 4 (end); hi (generative): 0 -> 1 -> 2 -> 7 -> 8 (end);
    m_known 2, m_unknown 1.

    1: begin lo; lo 0 -> 1 -> 2 -> 3 -> 4 (z0..z3), unknown (m_u 4); lo's episode is ended.
    2: begin lo; 0 -> 1 (z4), 1 -> 2 (z5) known: up to hi (generative: no replay, change_d
       cleared); hi samples 2 -> 7 (z6): unknown, learned (change_d set, m_u 1). At 7:
       change_d, m_u 1 >= 1 and lo does not know (7, 0): down to lo, whose episode has taken
       2 of the trajectory's 3 steps: begin lo again, replay (0, z4), (0, z5), (0, z6):
       lo 0 -> 1 -> 2 -> 3 (known at lo; counted: lo samples 4 + 2 + 3). The trajectory is
       those three lo steps and goes on in lo's episode: 3 -> 4 end (z7). Not converged: hi's
       (2, 0) was unknown when met, before the replay (which met only known pairs).
       lo samples 10, hi 1.
    """
    lo = Tape("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 0.0)], (3, 0): [(4, 0.0, "end")]})
    hi = Scripted("hi", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(7, 0.0)], (7, 0): [(8, 0.0, "end")]},
                  n_actions=1)
    learner = MFRLFalsify([lo, hi], None, settings(m_unknown=1), seed=0)
    learner.episodes.start_state = (0,)
    z = seeds(8)
    first = learner.evaluate_state(learner.episodes.start(learner.d, (0,)))
    assert path(first.steps) == [(0, 1, "lo"), (1, 2, "lo"), (2, 3, "lo"), (3, 4, "lo")]
    learner.episodes.finish()
    lo.calls.clear()
    second = learner.evaluate_state(learner.episodes.start(learner.d, (0,)))
    assert path(second.steps) == [(0, 1, "lo"), (1, 2, "lo"), (2, 3, "lo"), (3, 4, "lo")]
    assert [st.seed for st in second.steps] == [z[4], z[5], z[6], z[7]]
    assert hi.calls == [((2,), 0)]
    assert lo.calls == [("begin", (0,), R), ("step", 0, z[4]), ("step", 0, z[5]),
                        ("begin", (0,), R), ("step", 0, z[4]), ("step", 0, z[5]), ("step", 0, z[6]), ("step", 0, z[7])]
    assert learner.samples == [10, 1] and learner.d == 0
    assert second.converged is False
    assert learner.episodes.history == [(0, z[4]), (0, z[5]), (0, z[6]), (0, z[7])]


def test_with_episodic_switch_end_a_switch_down_ends_the_trajectory():
    """As above with episodic_switch = "end": iteration 2 ends at the move down, at 7, with its
    three steps (lo 0 -> 1 -> 2, hi 2 -> 7); lo's episode is not replayed. d is lo's."""
    lo = Tape("lo", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 0.0)], (3, 0): [(4, 0.0, "end")]})
    hi = Scripted("hi", {(2, 0): [(7, 0.0)]}, n_actions=1)
    learner = MFRLFalsify([lo, hi], None, settings(m_unknown=1, episodic_switch="end"), seed=0)
    result = learner.search((0,), 2)
    assert result.error is None and result.samples == {"lo": 6, "hi": 1}
    assert [(r.fidelity, r.converged) for r in result.log] == [("lo", False), ("lo", False)]
    assert [c[0] for c in lo.calls] == ["begin"] + ["step"] * 4 + ["end", "begin", "step", "step", "end"]


def test_three_fidelities_replay_only_into_the_episodic_one():
    """lo and mid generative (0 -> 1 -> 2 -> 3 end), hi episodic (0 -> 1 -> 2 -> 3 -> 4 end);
    m_known 2. 1: lo 0 -> 1 -> 2 -> 3, unknown. 2: lo 0 -> 1 -> 2 known: up to mid, which is
    generative: no replay, mid samples 2 -> 3 (end). The trajectory keeps its lo steps; hi is
    never begun."""
    chain = {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0)], (2, 0): [(3, 0.0, "end")]}
    lo, mid = Scripted("lo", chain, n_actions=1), Scripted("mid", chain, n_actions=1)
    hi = Tape("hi", {(t, 0): [(t + 1, 0.0)] for t in range(4)})
    learner = MFRLFalsify([lo, mid, hi], None, settings(), seed=0)
    learner.episodes.start_state = (0,)
    learner.evaluate_state(learner.episodes.start(learner.d, (0,)))
    learner.episodes.finish()
    second = learner.evaluate_state(learner.episodes.start(learner.d, (0,)))
    assert path(second.steps) == [(0, 1, "lo"), (1, 2, "lo"), (2, 3, "mid")]
    assert learner.d == 1 and learner.samples == [5, 1, 0] and hi.calls == []


# -- Episodes and EpisodeCheck on their own ---------------------------------------------

def step_of(fidelity, t, nxt, failure=False):
    return Step((t,), 0, (nxt,), 10.0 if failure else 0.0, fidelity, failure, seed=None)


def test_episodes_step_replay_and_finish():
    """Two episodic fidelities; hi: 0 -> 1 -> 2 (end). lo takes (0, 11), (0, 12), (0, 13) in its
    episode; hi then needs a replay; the replay ends at hi's terminal step 2 of 3, which cuts
    the history to the 2 steps taken; finish ends both open episodes and clears the history."""
    lo = Tape("lo", {(t, 0): [(t + 1, 0.0)] for t in range(5)})
    hi = Tape("hi", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0, "end")]})
    ep = Episodes([lo, hi], seed=0)
    ep.start_state = (0,)
    assert ep.any and ep.episodic == [True, True] and ep.reset_seed == R
    s = ep.start(0, (9,))
    assert s == (0,) and lo.calls == [("begin", (0,), R)]
    for z in (11, 12, 13):
        s = ep.step(0, s, 0, z).next_state
    assert s == (3,) and ep.history == [(0, 11), (0, 12), (0, 13)]
    assert not ep.needs_replay(0) and ep.needs_replay(1)
    with pytest.raises(RuntimeError, match="fidelity 1's episode is not where the trajectory is"):
        ep.step(1, s, 0, 14)
    learned = []

    def learn(d, s, a, z, t):
        learned.append((d, s, a, z, t.next_state))
        return step_of("hi", s[0], t.next_state[0]), s != (0,)

    checked = []
    steps, s, terminal, unknown = ep.replay(1, learn, checked.append)
    assert (s, terminal, unknown) == ((2,), True, True)
    assert learned == [(1, (0,), 0, 11, (1,)), (1, (1,), 0, 12, (2,))] and checked == [1, 1]
    assert path(steps) == [(0, 1, "hi"), (1, 2, "hi")]
    assert ep.history == [(0, 11), (0, 12)] and not ep.needs_replay(1)
    ep.finish()
    assert lo.calls[-1] == ("end",) and hi.calls[-1] == ("end",) and ep.history == []
    assert ep.needs_replay(1)  # an episode not begun is begun by a replay (of nothing, here)


def test_a_replay_of_known_pairs_only_reports_none_unknown_and_goes_on_after_the_last_step():
    lo = Tape("lo", {(t, 0): [(t + 1, 0.0)] for t in range(5)})
    ep = Episodes([Scripted("g", {}, n_actions=1), lo], seed=0)
    assert ep.episodic == [False, True] and ep.any
    assert not Episodes([Scripted("g", {}, n_actions=1)] * 2, seed=0).any
    assert ep.start(0, (4,)) == (4,)  # a generative fidelity: the given state, nothing begun
    ep.history = [(0, 21), (0, 22)]
    steps, s, terminal, unknown = ep.replay(1, lambda d, s, a, z, t: (step_of("lo", s[0], t.next_state[0]), True))
    assert (s, terminal, unknown, len(steps)) == ((2,), False, False, 2)
    assert lo.calls == [("begin", None, R), ("step", 0, 21), ("step", 0, 22)]
    assert ep.step(1, s, 0, 23).next_state == (3,) and ep.history[-1] == (0, 23)


def test_a_generative_start_ends_the_open_episodes():
    lo = Tape("lo", {(0, 0): [(1, 0.0)]})
    ep = Episodes([lo, Scripted("g", {}, n_actions=1)], seed=0)
    ep.start(0, (0,))
    ep.step(0, (0,), 0, 5)
    assert ep.start(1, (0,)) == (0,) and lo.calls[-1] == ("end",) and ep.history == []


SCENARIO = [step_of("lo", 0, 1), step_of("lo", 1, 2), step_of("lo", 2, 3, failure=True)]


def replay_check(hi, ep, max_tries, seed, **kw):
    """The episodic check replaying the scenario's actions whatever hi does (mode open-loop)."""
    return EpisodeCheck(hi, "hi", lambda: (ep.start_state, ep.reset_seed), max_tries, seed, mode="open-loop", **kw)


def unconfirmed(checker, steps):
    return checker.judge(steps).open_steps


def test_replay_plausibility_tries_with_fresh_seeds_until_a_failure():
    """A lo scenario 0 -> 1 -> 2 -> 3 (failure). hi (episodic): 0 -> 1; (1, 0) -> 2, 2, 9 on its
    1st, 2nd, 3rd step (then again from the 1st); 2 -> 3 failure; 9 -> 10 end. max_tries 3.
    check 1, try 1: 0 -> 1 -> 2 -> 3 failure: plausible after 3 samples.
    check 2, try 1: the same (3 more samples: 6).
    check 3, try 1: 0 -> 1 -> 9 -> 10 end, no failure (3 samples); try 2: 0 -> 1 -> 2 (the 4th
    step of (1, 0) is its 1st outcome) -> 3 failure: plausible; 6 more samples: 12.
    Each try begins in the start state with R and ends its episode.
    """
    hi = Tape("hi", {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0), (2, 0.0), (9, 0.0)], (2, 0): [(3, 10.0, "fail")],
                     (9, 0): [(10, 0.0, "end")]})
    ep = Episodes([Scripted("lo", {}, n_actions=1), hi], seed=0)
    ep.start_state = (0,)
    checker = replay_check(hi, ep, max_tries=3, seed=4)
    assert unconfirmed(checker, SCENARIO) == [] and checker.samples == 3
    assert unconfirmed(checker, SCENARIO) == [] and checker.samples == 6
    v = checker.judge(SCENARIO)
    assert (v.open_steps, v.cut, v.how) == ([], False, "open-loop") and checker.samples == 12
    # the witness: try 2's episode, begun in (0,) with R, its own seeds
    assert (v.witness.begin_state, v.witness.begin_seed) == ((0,), R)
    assert [(st.state[0], st.next_state[0], st.seed) for st in v.witness.steps] == [
        (0, 1, derived_seed(4, "plausibility", 3, 0, 0, 0, 1, 0)), (1, 2, derived_seed(4, "plausibility", 3, 0, 0, 0, 1, 1)),
        (2, 3, derived_seed(4, "plausibility", 3, 0, 0, 0, 1, 2))]
    begins = [c for c in hi.calls if c[0] == "begin"]
    assert begins == [("begin", (0,), R)] * 4 and hi.calls.count(("end",)) == 4
    steps = [c[2] for c in hi.calls if c[0] == "step"]
    try0 = [derived_seed(4, "plausibility", 3, 0, 0, 0, 0, i) for i in range(3)]
    try1 = [derived_seed(4, "plausibility", 3, 0, 0, 0, 1, i) for i in range(3)]
    assert steps == try0 * 3 + try1  # seeds from (seed, actions, try, step): the same per try
    assert len(set(try0 + try1)) == 6
    assert not checker.evidence([SCENARIO]).confirmed  # a verdict without a sample: only for episodes of hi


def test_replay_plausibility_gives_up_after_max_tries_and_stops_at_a_terminal_step():
    """hi: 0 -> 1 -> 9 (end, no failure), every time. max_tries 2: two tries of 2 steps each
    (the third step is never taken: the episode ended at 9): implausible at the last step."""
    hi = Tape("hi", {(0, 0): [(1, 0.0)], (1, 0): [(9, 0.0, "end")]})
    ep = Episodes([Scripted("lo", {}, n_actions=1), hi], seed=0)
    checker = replay_check(hi, ep, max_tries=2, seed=4)
    assert unconfirmed(checker, SCENARIO) == [2] and checker.samples == 4
    assert [c[0] for c in hi.calls] == ["begin", "step", "step", "end"] * 2
    assert hi.calls[0] == ("begin", None, R)
    # a scenario partly sampled in hi is replayed all the same; one wholly in hi is not
    mixed = [Step((0,), 0, (1,), 0.0, "hi", seed=1), *SCENARIO[1:]]
    assert unconfirmed(checker, mixed) == [2] and checker.samples == 8
    wholly = [Step((0,), 0, (1,), 0.0, "hi", seed=1), Step((1,), 0, (9,), 10.0, "hi", True, seed=2)]
    assert unconfirmed(checker, wholly) == [] and checker.samples == 8
    # one without seeds cannot be re-run: it is not its own witness
    assert unconfirmed(checker, [step_of("hi", 0, 1), step_of("hi", 1, 9, failure=True)]) == [1]


def test_replay_plausibility_stops_when_the_budget_says_no():
    """may_sample allows 4 samples: try 1 (0 -> 1 -> 9 end) takes 2, try 2 takes 2, try 3 is
    refused before its first step: the check is cut, undecided at the last step; the episode
    is ended all the same."""
    hi = Tape("hi", {(0, 0): [(1, 0.0)], (1, 0): [(9, 0.0, "end")]})
    ep = Episodes([Scripted("lo", {}, n_actions=1), hi], seed=0)
    checker = replay_check(hi, ep, max_tries=5, seed=4, may_sample=lambda: checker.samples < 4)
    v = checker.judge(SCENARIO)
    assert (v.open_steps, v.cut) == ([2], True) and checker.samples == 4 and hi.calls[-1] == ("end",)
