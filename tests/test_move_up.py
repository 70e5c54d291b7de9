"""Moving up from a noisy fidelity (move_up = "settled", learner/mfrl.py).

The paper's rule moves up after m_known known pairs met in a row; a noisy middle fidelity's
sampled runs never give that. The product's rule also moves up once m_known pairs in a row
became known at d without moving max_a Q_d(s0, a). Each test fails without the rule, or with a
rule that fires where the start's value is still changing.
"""
from __future__ import annotations

import numpy as np

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings, profile_settings
from mfrl.services.crossing import Crossing


def undeclared_crossing() -> list[Crossing]:
    """examples/crossing/crossing-undeclared.toml's three fidelities, in-process: low deterministic,
    mid and high noisy (the pedestrian hesitates with probability 0.2), nothing declared."""
    return [Crossing(fidelity=f, lanes=3, run=True, crosswalk=40, v_max=8, declare_deterministic=False)
            for f in ("low", "mid", "high")]


def first_sampled(move_up: str, iterations: int, seed: int = 0) -> dict[str, int | None]:
    settings = profile_settings("product", move_up=move_up)
    result = MFRLFalsify(undeclared_crossing(), ["low", "mid", "high"], settings, seed=seed).search((0, 2, 0), iterations)
    return {f: next((i + 1 for i, rec in enumerate(result.log) if rec.samples[f] > 0), None) for f in result.samples}


def test_the_settled_rule_moves_up_from_the_noisy_middle_fidelity():
    # low is deterministic (the run rule moves up from it), mid noisy: only the settled rule leaves mid
    run = first_sampled("run", 1000)
    settled = first_sampled("settled", 1000)
    assert run["mid"] is not None and run["high"] is None  # the paper's rule: stuck in mid
    assert settled["mid"] == run["mid"]  # the same rule below: low has shown no noise
    assert settled["high"] is not None and settled["high"] <= 1000


class _Learner:
    """A three-fidelity learner on the crossing whose start's value at mid is set by hand."""

    def __init__(self) -> None:
        self.l = MFRLFalsify(undeclared_crossing(), ["low", "mid", "high"], profile_settings("product"), seed=0)
        self.l.search((0, 2, 0), 1)  # indexes s0 and sets the search's progress
        self.s0 = self.l.K.states.get((0, 2, 0))
        self.l.K.levels[1].noisy = True  # as after mid's first pair with two outcomes

    def learned_at_mid(self, value: float) -> int:
        """A pair became known at mid and the plan gave the start ``value``: the settled count after it."""
        self.l.Q[1][self.s0] = value
        self.l.count_settled(1)
        return self.l.settled[1]


def test_the_count_grows_only_while_the_start_value_stays():
    t = _Learner()
    accuracy = 2 * t.l.planner.tolerance * t.l.settings.gamma / (1 - t.l.settings.gamma)
    counts = [t.learned_at_mid(7.0) for _ in range(4)]
    assert counts == [0, 1, 2, 3]  # the first sets the reference; each unchanged one counts
    assert t.learned_at_mid(7.0 + 0.5 * accuracy) == 4  # within value iteration's accuracy: unchanged
    assert t.learned_at_mid(7.0 - 10 * accuracy) == 0  # the start's value moved: the count starts again
    assert t.learned_at_mid(6.9) == 0


def test_a_fidelity_that_showed_no_noise_keeps_the_run_rule_alone():
    t = _Learner()
    t.l.K.levels[1].noisy = False
    assert [t.learned_at_mid(7.0) for _ in range(12)] == [0] * 12


def test_a_middle_fidelity_whose_start_value_keeps_moving_never_settles():
    # every pair that becomes known lowers the start's value a little: however many, no move up
    t = _Learner()
    counts = [t.learned_at_mid(float(v)) for v in np.linspace(10.0, 9.0, 50)]
    assert max(counts) == 0
    assert t.l.settings.m_known == 10


def test_the_paper_profile_keeps_the_run_rule():
    assert LearnerSettings().move_up == "run" and profile_settings("paper").move_up == "run"
    assert profile_settings("product").move_up == "settled"
    l = MFRLFalsify(undeclared_crossing(), ["low", "mid", "high"], LearnerSettings(learn_determinism=True), seed=0)
    l.search((0, 2, 0), 30)
    assert l.settled == [0, 0, 0] and l.settled_value == [None, None, None]  # never counted
