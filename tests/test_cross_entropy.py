"""The cross-entropy baseline: the elite update on a scripted objective, determinism per seed."""
from __future__ import annotations

import numpy as np
import pytest

from mfrl.learner.baselines import CrossEntropy, make_baseline
from mfrl.learner.campaign.build import make_learner
from mfrl.learner.campaign.config import parse_config
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition
from mfrl.services.gridworld import GridWorld


def test_the_elite_update_by_hand():
    P = np.full((3, 2), 0.5)
    generation = [(1.0, [0, 0]), (5.0, [1, 0]), (3.0, [1, 1]), (0.0, [0, 1, 1])]
    new = CrossEntropy.elite_update(P, generation, n_elite=2, alpha=0.5)
    # elite: returns 5 and 3 -> step 0 actions [1, 1], step 1 [0, 1]; nobody elite reached step 2
    assert new.tolist() == [[0.25, 0.75], [0.5, 0.5], [0.5, 0.5]]
    tie = CrossEntropy.elite_update(P, [(1.0, [0]), (1.0, [1])], n_elite=1, alpha=1.0)
    assert tie[0].tolist() == [1.0, 0.0]  # ties go to the earlier trajectory


class Script:
    """States (t,); reward 1 when the action equals TARGET[t], else 0; ends after len(TARGET) steps."""

    TARGET = [2, 0, 1, 2, 1]

    def info(self) -> SimulatorInfo:
        return SimulatorInfo("script", "high", StateSpace(("t",), (0,), (9,)), 3, 0.0, 1.0)

    def reset(self, seed: int):
        return (0,)

    def sample(self, state, action, seed) -> Transition:
        t = state[0]
        return Transition((t + 1,), float(action == self.TARGET[t]), terminal=t + 1 == len(self.TARGET), failure=False)


def test_cross_entropy_learns_the_scripted_sequence():
    ce = CrossEntropy(Script(), settings=LearnerSettings(t_max=5, ce_population=30, ce_elite_fraction=0.2,
                                                          ce_smoothing=0.7), seed=4)
    ce.search((0,), 30 * 12)
    assert ce.generations == 12
    assert all(ce.P[t, a] > 0.9 for t, a in enumerate(Script.TARGET))
    assert np.allclose(ce.P.sum(axis=1), 1.0)


def test_cross_entropy_is_deterministic_per_seed_and_differs_between_seeds():
    def once(seed):
        r = CrossEntropy(GridWorld("high"), "high", LearnerSettings(), seed=seed).search((0, 0, 3, 0), 120)
        d = r.comparable()
        d.pop("versions")
        return d

    assert once(3) == once(3)
    assert once(3)["log"] != once(4)["log"]
    assert once(3)["algorithm"] == "cross-entropy" and once(3)["plausibility_samples"] == 0


def test_cross_entropy_from_a_config_uses_the_highest_fidelity_and_its_keys():
    cfg = parse_config({"algorithm": "cross-entropy", "learner": {"ce_population": 7, "ce_elite_fraction": 0.3},
                        "fidelities": [{"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
                                       {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}]})
    from mfrl.learner.campaign.build import build_simulators

    ce = make_learner(cfg, build_simulators(cfg))
    assert isinstance(ce, CrossEntropy) and ce.names == ["high"] and ce.population == 7 and ce.n_elite == 3
    with pytest.raises(ValueError, match="ce_elite_fraction"):
        LearnerSettings(ce_elite_fraction=0.0)
    assert isinstance(make_baseline("cross-entropy", [GridWorld("high")], ["high"], LearnerSettings(), 0), CrossEntropy)
