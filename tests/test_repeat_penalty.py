"""The repeat penalty (``repeat_penalty``, learner/mfrl.py): a failure path found again lowers the
reward of its pair that the fewest confirmed failure paths share, never below one reward unit,
and never a pair every confirmed path shares. Each test fails without the mechanism or with a
different choice of pair."""
from __future__ import annotations

import numpy as np

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.results import Step
from mfrl.learner.settings import LearnerSettings, profile_settings
from fakes import Scripted

# two failure paths from state 0: 0 -a0-> 1 -> fail (2), 0 -a1-> 3 -> fail (2); any action at 1 or 3 fails
TWO_PATHS = {(0, 0): [(1, 0.0)], (0, 1): [(3, 0.0)],
             (1, 0): [(2, 10.0, "fail")], (1, 1): [(2, 10.0, "fail")],
             (3, 0): [(2, 10.0, "fail")], (3, 1): [(2, 10.0, "fail")]}
# one failure path: both actions from 0 lead to 1, where both fail
ONE_PATH = {(0, 0): [(1, 0.0)], (0, 1): [(1, 0.0)], (1, 0): [(2, 10.0, "fail")], (1, 1): [(2, 10.0, "fail")]}


def searched(table: dict, iterations: int, **overrides) -> MFRLFalsify:
    l = MFRLFalsify([Scripted("only", table, reward_max=10.0)], ["only"], profile_settings("product", **overrides),
                    algorithm="sf", seed=3)
    l.search((0,), iterations)
    return l


def test_a_failure_path_found_again_stops_paying_at_its_own_pair():
    l = searched(TWO_PATHS, 200)
    paths = {tuple(s.state[0] for s in f.witness.steps) for f in l.progress.by_id}
    assert paths == {(0, 1), (0, 3)}  # both failure paths confirmed (states before each step)
    shaped = {(int(l.K.states.states[s][0]), int(a)) for s, a in zip(*np.nonzero(l.K.shaping[: len(l.K.states)]))}
    assert shaped and shaped <= {(0, 0), (0, 1), (1, 0), (1, 1), (3, 0), (3, 1)}
    # the first steps (0, a) lead each to its own path: the latest fewest-shared pair is the failing one
    assert all(s in (1, 3) for s, _ in shaped)
    assert l.K.shaping.min() >= -1.0  # at most one reward unit (relative units: the largest |reward| is 1)
    off = searched(TWO_PATHS, 200, repeat_penalty=0.0)
    assert not off.K.shaping.any()


def test_the_penalty_is_bounded_by_one_reward_unit():
    l = searched(TWO_PATHS, 1500, repeat_penalty=0.3)
    assert l.K.shaping.min() == -1.0  # reached the floor, not below (0.3 x 4 would be -1.2)


def test_a_pair_every_confirmed_path_shares_is_left_alone():
    l = searched(ONE_PATH, 200)
    assert len(l.progress.by_id) == 1 and l.progress.by_id[0].times_found > 10  # found again and again
    assert not l.K.shaping.any()  # lowering it would lower every failure alike


def test_the_fewest_shared_pair_is_chosen():
    l = searched(TWO_PATHS, 1)
    s0, s1 = l.K.index((0,)), l.K.index((1,))
    l.K.failure_paths[:] = 0
    l.K.failure_paths[s0, 0], l.K.failure_paths[s1, 1] = 2, 1
    p = l.progress
    p.by_id.extend([None] * (3 - len(p.by_id)))  # three confirmed paths (only their number matters here)
    l.path_pairs[99] = {(s0, 0), (s1, 1)}  # the repeated path's own pairs, already counted
    steps = [Step((0,), 0, (1,), 0.0, "only", False, 1, None), Step((1,), 1, (2,), 10.0, "only", True, 2, None)]
    assert l.penalise_repeat(p, 99, steps) == (s1, 1)
    assert l.K.shaping[s1, 1] == -profile_settings("product").repeat_penalty and l.K.shaping[s0, 0] == 0.0
    l.K.failure_paths[s1, 1] = 3  # now every confirmed path (3) passes through (1, 1), 2 through (0, 0)
    assert l.penalise_repeat(p, 99, steps) == (s0, 0)
    l.K.failure_paths[s0, 0] = 3
    assert l.penalise_repeat(p, 99, steps) is None  # every pair shared by all: nothing lowered


def test_the_paper_profile_has_no_repeat_penalty():
    assert LearnerSettings().repeat_penalty == 0.0 and profile_settings("paper").repeat_penalty == 0.0
    assert profile_settings("product").repeat_penalty > 0
