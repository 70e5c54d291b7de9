"""Baselines: random search and unidirectional MF, and one sample accounting for all."""
import numpy as np
import pytest

from mfrl.learner.baselines import RandomSearch, UnidirectionalMF, make_baseline
from mfrl.learner.campaign.build import make_learner
from mfrl.learner.campaign.config import parse_config
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import ConfigError
from mfrl.services.gridworld import GridWorld

S0 = (0, 0, 3, 0)


class Counting:
    """A simulator that counts every sample call (the ground truth of sample accounting)."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0

    def info(self):
        return self.inner.info()

    def reset(self, seed):
        return self.inner.reset(seed)

    def sample(self, state, action, seed):
        self.calls += 1
        return self.inner.sample(state, action, seed)


def campaign(algorithm, r_inc=0.0, seed=3):
    fids = [{"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
            {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}]
    return parse_config({"algorithm": algorithm, "iterations": 150, "seed": seed, "initial_state": list(S0),
                         "learner": {"r_inc": r_inc}, "fidelities": fids})


def run_counted(algorithm, r_inc=0.0, iterations=150):
    sims = [Counting(GridWorld("low")), Counting(GridWorld("high"))]
    learner = make_learner(campaign(algorithm, r_inc), sims)
    result = learner.search(S0, iterations)
    return learner, result, sims


@pytest.mark.parametrize("algorithm", ["sf", "mf", "unidirectional", "random"])
@pytest.mark.parametrize("r_inc", [0.0, 5.0])
def test_every_algorithm_counts_every_simulator_call_the_same_way(algorithm, r_inc):
    learner, result, (low, high) = run_counted(algorithm, r_inc)
    # high fidelity: search samples + plausibility samples are every call, nothing more, nothing less
    assert result.samples["high"] + result.plausibility_samples == high.calls > 0
    assert learner.high_fidelity_samples == high.calls
    # low fidelity: only the algorithms that use it call it, and every call is counted
    assert result.samples.get("low", 0) == low.calls
    if algorithm in ("sf", "random"):
        assert low.calls == 0 and list(result.samples) == ["high"]
    else:
        assert low.calls > 0
    # the per-iteration log is cumulative and ends at the totals
    last = result.log[-1]
    assert last.samples == result.samples and last.plausibility_samples == result.plausibility_samples
    for a, b in zip(result.log, result.log[1:]):
        assert all(b.samples[k] >= a.samples[k] for k in a.samples)
        assert b.distinct_failures >= a.distinct_failures
    # the first plausible failure, read off the log: the first iteration that ends with one;
    # no sample is drawn between the check that finds it and that iteration's log line
    first = next(r for r in result.log if r.plausible_failures)
    assert result.first_failure_iteration == first.iteration
    assert result.first_failure_high_fidelity_samples == first.samples["high"] + first.plausibility_samples
    assert first.failures >= 1 and all(r.plausible_failures == 0 for r in result.log[: first.iteration - 1])


def test_random_search_acts_uniformly_in_high_fidelity_and_learns_nothing():
    learner, result, (low, high) = run_counted("random", iterations=400)
    assert isinstance(learner, RandomSearch) and result.algorithm == "random"
    assert result.plausibility_samples == 0  # every step is a high-fidelity sample already
    assert all(f.plausible for f in result.failures) and result.failures
    steps = [s for f in result.failures for s in f.steps]
    assert {s.fidelity for s in steps} == {"high"}
    assert all(len(f.steps) <= learner.settings.t_max for f in result.failures)
    assert len(learner.K.states) == 0 and learner.replans == 0  # no knowledge, no planning
    # actions uniform over the 5 moves: each within 4 standard deviations of n/5
    actions = np.array([learner.action_seeds.next() % 5 for _ in range(5000)])
    counts = np.bincount(actions, minlength=5)
    assert np.all(np.abs(counts - 1000) < 4 * np.sqrt(5000 * 0.2 * 0.8))
    # and it is reproducible from its seed
    _, again, _ = run_counted("random", iterations=400)
    assert again.comparable() == result.comparable()


def test_unidirectional_moves_up_once_after_a_converged_low_fidelity_trajectory_and_never_comes_back():
    learner, result, _ = run_counted("unidirectional", iterations=1000)
    assert isinstance(learner, UnidirectionalMF)
    fid = [r.fidelity for r in result.log]
    assert "high" in fid
    up = fid.index("high")  # 0-based iteration index at whose end the learner is high
    assert all(f == "low" for f in fid[:up]) and all(f == "high" for f in fid[up:])
    assert result.log[up].converged  # the trajectory that triggered the switch was converged in low fidelity
    assert not any(r.converged for r in result.log[:up])
    assert learner.switch_iterations == [up + 1]
    low_after = {r.samples["low"] for r in result.log[up:]}
    assert len(low_after) == 1  # no low-fidelity sample after the switch
    # and the high fidelity kept learning
    assert result.log[-1].samples["high"] > result.log[up].samples["high"]


def test_unidirectional_plans_high_fidelity_with_low_fidelity_values_plus_beta():
    sims = [GridWorld("low"), GridWorld("high")]
    learner = UnidirectionalMF(sims, ["low", "high"], LearnerSettings(), seed=1)
    for _ in range(1000):
        if learner.d == 1:
            break
        learner.evaluate_state(S0)
    assert learner.d == 1
    rows = len(learner.K.states)
    unknown = ~learner.K.levels[1].known_mask(rows)
    q0, q1 = learner.Q[0][:rows], learner.Q[1][:rows]
    assert unknown.any()
    np.testing.assert_allclose(q1[unknown], q0[unknown] + learner.beta[0])


def test_baseline_construction_errors():
    with pytest.raises(ValueError, match="two simulators"):
        UnidirectionalMF([GridWorld("high")])
    with pytest.raises(ValueError, match="unknown baseline"):
        make_baseline("annealing", [GridWorld("high")], ["high"], LearnerSettings(), seed=0)
    with pytest.raises(ConfigError, match="at least two fidelities"):
        parse_config({"algorithm": "unidirectional",
                      "fidelities": [{"name": "high", "simulator": "gridworld"}]})
