"""Core behaviours an independent mutation audit found unpinned (issue 16); each test fails on
the changed code the audit tried.

1. sample_and_learn asks "known at d or above" (a pair known higher up is not re-learned);
2. convergence = "end" judges each step at the fidelity it was sampled in;
3. the episodes' reset seed follows the run seed;
4. an episode begun with no step is ended all the same;
5. the exploration stream follows the run seed;
6. the check's concurrent rounds draw nothing for a transition high fidelity has observed
   (tests/test_plausibility.py, test_judge_in_rounds_draws_nothing_for_a_step_observed_in_high_fidelity).
"""
from __future__ import annotations

import numpy as np
from episodic_fakes import Tape
from fakes import Scripted

from mfrl.learner.episodes import Episodes
from mfrl.learner.exploration import ActionChoice
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.results import Step
from mfrl.learner.seeding import derived_seed
from mfrl.learner.settings import LearnerSettings

SETTINGS = LearnerSettings(epsilon=1.0, delta=0.5, m_known=5, m_unknown=5)
CHAIN = {(0, 0): [(1, 0.0)], (1, 0): [(2, 0.0, "end")]}


def two(**kw):
    lo, hi = Scripted("lo", CHAIN, n_actions=1), Scripted("hi", CHAIN, n_actions=1)
    settings = LearnerSettings(epsilon=1.0, delta=0.5, m_known=5, m_unknown=5, **kw)
    return MFRLFalsify([lo, hi], None, settings, seed=0), lo, hi


def test_a_pair_known_in_a_higher_fidelity_is_known_below_and_not_learned_there():
    """hi knows (0, 0) (one sample, m = 1); at d = 0 the learner samples lo from (0,) with
    action 0: the pair counts as known (met known: m_k 1) and lo's knowledge is not updated."""
    lrn, lo, hi = two()
    s0 = lrn.K.index((0,))
    lrn.K.levels[1].update(s0, 0, lrn.K.index((1,)), 0.0, False, seed=1)
    assert lrn.K.known_at(0, s0, 0) and not lrn.K.levels[0].known(s0, 0)
    step, _, _, known = lrn.sample_and_learn(0, (0,), s0, 0)
    assert known is True and step.fidelity == "lo" and lo.calls == [((0,), 0)]
    assert lrn.K.levels[0].count[s0, 0] == 0  # not re-learned in lo


def test_convergence_end_judges_each_step_at_the_fidelity_it_was_sampled_in():
    """A trajectory of one lo step whose pair lo knows but hi does not; the learner now in hi.
    Judged at its own fidelity (lo) the step is known: converged; judged at the current one
    (hi) it would not be."""
    lrn, _, _ = two(convergence="end")
    s0 = lrn.K.index((0,))
    lrn.K.levels[0].update(s0, 0, lrn.K.index((1,)), 0.0, False)
    lrn.d = 1
    f = [Step((0,), 0, (1,), 0.0, "lo")]
    assert lrn.is_converged(f, met_unknown=True) is True
    assert not lrn.K.known_at(1, s0, 0)
    assert lrn.is_converged([Step((0,), 0, (1,), 0.0, "hi")], met_unknown=False) is False


def test_the_episodes_begin_with_a_reset_seed_of_the_run_seed():
    tapes = [Tape("lo", CHAIN), Tape("hi", CHAIN)]
    seeds = {Episodes(tapes, seed).reset_seed for seed in (0, 1, 2)}
    assert len(seeds) == 3 and Episodes(tapes, 7).reset_seed == derived_seed(7, "reset")
    lo, hi = Tape("lo", CHAIN), Tape("hi", CHAIN)
    lrn = MFRLFalsify([lo, hi], None, SETTINGS, seed=5, begin_from_state=False)
    lrn.search((0,), 1)
    assert lo.calls[0] == ("begin", None, derived_seed(5, "reset"))


def test_an_episode_begun_without_a_step_is_ended():
    lo, hi = Tape("lo", CHAIN), Tape("hi", CHAIN)
    ep = Episodes([lo, hi], seed=0)
    ep.start(1, (0,))
    assert hi.calls == [("begin", None, derived_seed(0, "reset"))]
    ep.finish()
    assert hi.calls[-1] == ("end",) and lo.calls == []


def test_the_exploration_stream_follows_the_run_seed():
    row = np.zeros(5)
    choices = {seed: ActionChoice(1.0, seed) for seed in (0, 1)}
    draws = {seed: tuple(choose(row) for _ in range(40)) for seed, choose in choices.items()}
    assert draws[0] != draws[1]
    again = ActionChoice(1.0, 0)
    assert tuple(again(row) for _ in range(40)) == draws[0]
