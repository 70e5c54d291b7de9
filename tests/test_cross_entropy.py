"""The cross-entropy baseline: the elite update, ranking by robustness or return, determinism per seed."""
from __future__ import annotations

import numpy as np
import pytest
from procs import REPO

from mfrl.learner.baselines import Candidate, CrossEntropy, lowest_robustness, make_baseline
from mfrl.learner.campaign.build import make_learner
from mfrl.learner.campaign.config import parse_config
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition
from mfrl.services.gridworld import GridWorld


def test_the_elite_update_by_hand():
    P = np.full((3, 2), 0.5)
    generation = [Candidate([0, 0], 1.0), Candidate([1, 0], 5.0), Candidate([1, 1], 3.0), Candidate([0, 1, 1], 0.0)]
    new = CrossEntropy.elite_update(P, generation, n_elite=2, alpha=0.5)
    # elite: returns 5 and 3 -> step 0 actions [1, 1], step 1 [0, 1]; nobody elite reached step 2
    assert new.tolist() == [[0.25, 0.75], [0.5, 0.5], [0.5, 0.5]]
    tie = CrossEntropy.elite_update(P, [Candidate([0], 1.0), Candidate([1], 1.0)], n_elite=1, alpha=1.0)
    assert tie[0].tolist() == [1.0, 0.0]  # ties go to the earlier trajectory


def test_the_elite_is_the_lowest_robustness_then_the_return():
    generation = [Candidate([0], 9.0, 3.0), Candidate([1], -6.0, 0.0), Candidate([2], 1.0, 0.0), Candidate([3], 50.0, None)]
    # robustness first (0 beats 3 whatever the return), ties by the higher return; no robustness is farthest
    assert [c.actions for c in CrossEntropy.elite(generation, 3)] == [[2], [1], [0]]
    # a simulator that gives none: by return alone
    plain = [Candidate([0], 9.0), Candidate([1], -6.0), Candidate([2], 1.0)]
    assert [c.actions for c in CrossEntropy.elite(plain, 2)] == [[0], [2]]
    assert lowest_robustness(float("inf"), {"robustness": 2}) == 2.0
    assert lowest_robustness(4.0, {"robustness": 7.5}) == 4.0
    assert lowest_robustness(4.0, {}) is None and lowest_robustness(None, {"robustness": 1.0}) is None
    assert lowest_robustness(4.0, {"robustness": True}) is None and lowest_robustness(4.0, {"robustness": "x"}) is None


class Decoy:
    """States (t,) for t = 0..4; action 1 at every step reaches a failure at t = 4, and is paid -1 a step;
    action 0 is paid 0 and never fails; the failure pays 3. Return prefers action 0 (0 > -4 + 3);
    robustness (4 - the number of 1s so far) prefers 1."""

    def __init__(self, robustness: bool) -> None:
        self.robustness = robustness

    def info(self) -> SimulatorInfo:
        return SimulatorInfo("decoy", "high", StateSpace(("t", "ones"), (0, 0), (4, 4)), 2, -1.0, 3.0)

    def reset(self, seed: int):
        return (0, 0)

    def sample(self, state, action, seed) -> Transition:
        t, ones = state[0] + 1, state[1] + action
        failure = ones == 4
        info = {"robustness": float(4 - ones)} if self.robustness else {}
        return Transition((t, ones), 3.0 if failure else -float(action), terminal=t == 4, failure=failure, info=info)


@pytest.mark.parametrize("robustness", [True, False])
def test_cross_entropy_ranks_by_robustness_where_given_and_by_return_else(robustness):
    ce = CrossEntropy(Decoy(robustness), settings=LearnerSettings(t_max=4, ce_population=20, ce_elite_fraction=0.2,
                                                                  ce_smoothing=0.7), seed=1)
    result = ce.search((0, 0), 20 * 10)
    if robustness:  # the elite walks towards the failure and the distribution settles on it
        assert all(ce.P[t, 1] > 0.9 for t in range(4)) and result.failures
    else:  # by return the failure's sequence is the worst-paid: the distribution leaves it
        assert all(ce.P[t, 0] > 0.9 for t in range(4))


def test_the_generation_log_shows_the_distribution_collapsing_onto_the_failure():
    """One entry per finished generation, from that generation's trajectories and the P it was drawn from."""
    ce = CrossEntropy(Decoy(True), settings=LearnerSettings(t_max=4, ce_population=20, ce_elite_fraction=0.2,
                                                            ce_smoothing=0.7), seed=1)
    ce.search((0, 0), 20 * 10)
    log = ce.generation_log
    assert len(log) == ce.generations == 10
    first, last = log[0], log[-1]
    assert first["entropy"] == pytest.approx(np.log(2))  # drawn from the uniform P
    assert 0 <= last["entropy"] < 0.35 and last["distinct_sequences"] < first["distinct_sequences"] <= 16
    # the Decoy's robustness is 4 - (the number of 1s): the lowest over a trajectory, lowest of the generation
    assert last["lowest_robustness"] == 0.0 and first["lowest_robustness"] in (0.0, 1.0, 2.0)
    assert all(e["lowest_robustness"] <= e["median_robustness"] for e in log)
    summary = CrossEntropy.summary(np.full((2, 2), 0.5), [Candidate([0, 1], 0.0, 3.0), Candidate([0, 1], 0.0, 1.0),
                                                          Candidate([1, 1], 0.0, 2.0)])
    assert summary == {"lowest_robustness": 1.0, "median_robustness": 2.0, "distinct_sequences": 2,
                       "entropy": pytest.approx(np.log(2))}
    none = CrossEntropy.summary(np.array([[1.0, 0.0]]), [Candidate([0], 1.0, None)])
    assert none == {"lowest_robustness": None, "median_robustness": None, "distinct_sequences": 1, "entropy": 0.0}


@pytest.mark.slow
def test_cross_entropy_finds_the_grid_worlds_failure_in_every_seed():
    """issue 17: from examples/gridworld-mf.toml's start with the dead-end terminal on, ranking by
    return found no failure in 5 of 10 seeds (a two-step dead end out-pays every approach)."""
    from mfrl.learner.campaign.config import load_config

    cfg = load_config(REPO / "examples" / "gridworld-mf.toml")
    start = tuple(cfg.initial_state)
    assert GridWorld("high").params.dead_end_terminal
    found = []
    for seed in range(10):
        r = CrossEntropy(GridWorld("high"), "high", LearnerSettings(t_max=20), seed=seed).search(start, 300)
        found.append(r.first_failure_iteration is not None)
    assert all(found), found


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
