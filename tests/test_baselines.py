"""Baselines: random search and unidirectional MF, and one sample accounting for all."""
import numpy as np
import pytest

from mfrl.learner.baselines import CrossEntropy, RandomSearch, UnidirectionalMF, make_baseline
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


@pytest.mark.slow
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
    # the first confirmed failure, read off the log: the first iteration that ends with one;
    # no sample is drawn between the check that finds it and that iteration's log line
    # (reproduction re-runs come after it: the result's figure is at most the log's)
    first = next(r for r in result.log if r.confirmed)
    assert result.first_failure_iteration == first.iteration
    assert result.first_failure_high_fidelity_samples <= first.samples["high"] + first.plausibility_samples
    assert first.failures >= 1 and all(r.confirmed == 0 for r in result.log[: first.iteration - 1])


def test_random_search_acts_uniformly_in_high_fidelity_and_learns_nothing():
    learner, result, (low, high) = run_counted("random", iterations=400)
    assert isinstance(learner, RandomSearch) and result.algorithm == "random"
    # every step is a high-fidelity sample already: nothing to check, only the reproduction re-runs
    assert result.plausibility_samples == result.reproduction_samples > 0
    assert all(f.confirmed for f in result.scenarios) and result.scenarios
    assert all(f.check == "sampled" for f in result.failures)  # its own trajectory is each failure's witness
    steps = [s for f in result.scenarios for s in f.steps]
    assert {s.fidelity for s in steps} == {"high"}
    assert all(len(f.steps) <= learner.settings.t_max for f in result.scenarios)
    assert len(learner.K.states) == 0 and learner.replans == 0  # no knowledge, no planning
    # actions uniform over the 5 moves: each within 4 standard deviations of n/5
    actions = np.array([learner.action_seeds.next() % 5 for _ in range(5000)])
    counts = np.bincount(actions, minlength=5)
    assert np.all(np.abs(counts - 1000) < 4 * np.sqrt(5000 * 0.2 * 0.8))
    # and it is reproducible from its seed
    _, again, _ = run_counted("random", iterations=400)
    assert again.comparable() == result.comparable()


@pytest.mark.slow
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


def test_unidirectional_traced_by_hand():
    """Chains 0 -> 1 -> 2 -> 3 (terminal) in both fidelities, one action, m = 1.

    1: low samples 0, 1, 2, all unknown when met: not converged.
    2: low again, every pair known: converged -> plan(1), up (trajectory 2).
    3: high samples 0, 1, 2, unknown there: not converged.
    4: converged in the highest fidelity: the marginal update (R_inc > 0), nothing else.
    """
    from fakes import Chain

    for r_inc in (0.0, 0.5):
        lo, hi = Chain("lo", end=3), Chain("hi", end=3)
        learner = UnidirectionalMF([lo, hi], None, LearnerSettings(epsilon=1.0, delta=0.5, r_inc=r_inc))
        assert learner.seed == 0 and learner.algorithm == "unidirectional"
        updates = []
        learner.marginal_update = lambda f: updates.append(len(f))
        trajectories = [learner.evaluate_state((0,)) for _ in range(4)]
        assert [[(st.fidelity, st.state[0]) for st in t.steps] for t in trajectories] == [
            [("lo", 0), ("lo", 1), ("lo", 2)]] * 2 + [[("hi", 0), ("hi", 1), ("hi", 2)]] * 2
        assert [t.converged for t in trajectories] == [False, True, False, True]
        assert learner.switch_iterations == [2] and learner.d == 1
        assert learner.samples == [6, 6] and learner.replans == 3 + 1 + 3
        assert updates == ([3] if r_inc > 0 else [])


def test_random_search_names_and_never_converges():
    from fakes import Chain

    sim = Chain("hi", end=4)
    learner = RandomSearch(sim)
    assert learner.seed == 0 and learner.names == ["hi"] and learner.algorithm == "random"
    assert RandomSearch(sim, "custom").names == ["custom"]
    result = learner.search((0,), 5)
    assert [r.converged for r in result.log] == [False] * 5 and result.samples == {"hi": 20}


def test_cross_entropy_defaults_elite_size_and_steps():
    from fakes import Chain

    from mfrl.learner.baselines import Candidate, CrossEntropy

    sim = Chain("hi", end=10)
    ce = CrossEntropy(sim, settings=LearnerSettings(t_max=3, ce_population=4))
    assert ce.seed == 0 and ce.algorithm == "cross-entropy" and ce.n_elite == 1  # ceil(0.2 * 4) = 1
    assert CrossEntropy(sim, settings=LearnerSettings(ce_population=25)).n_elite == 5
    result = ce.search((0,), 4)
    assert [len(f.steps) for f in result.scenarios] == [] and result.samples == {"hi": 12}
    assert [r.converged for r in result.log] == [False] * 4 and ce.generations == 1
    # the best trajectory may be the last one of a generation
    P = np.full((1, 2), 0.5)
    assert CrossEntropy.elite_update(P, [Candidate([0], 0.0), Candidate([1], 5.0)], n_elite=1, alpha=1.0).tolist() == [[0.0, 1.0]]


def test_unidirectional_with_three_fidelities_plans_the_next_one_up():
    """Chains 0 -> 1 -> 2 -> 3 (terminal) in lo, mid and hi, one action, m = 1, beta 2,
    R_max 1 and gamma 0.95: R_max / (1 - gamma) = 20.
    1: lo 0, 1, 2 unknown: not converged. 2: converged in lo: plan(1) and up to mid.
    Q0: (0, 0, 0) on 0, 1, 2 (rewards 0, 2 -> 3 terminal), 20 at 3 (no known pair).
    mid knows nothing (Delta = 0 <= beta): Q1 = Q0 + 2 = (2, 2, 2, 22). hi's Q2 keeps its
    initial fill 20 + 2 + 2 = 24.
    """
    from fakes import Chain

    sims = [Chain(name, end=3) for name in ("lo", "mid", "hi")]
    learner = UnidirectionalMF(sims, None, LearnerSettings(epsilon=1.0, delta=0.5, beta=2.0), seed=0)
    learner.evaluate_state((0,))
    assert learner.d == 0
    assert learner.evaluate_state((0,)).converged and learner.d == 1
    np.testing.assert_allclose(learner.Q[1][:4, 0], [2.0, 2.0, 2.0, 22.0], atol=1e-6)
    np.testing.assert_allclose(learner.Q[2][:4, 0], 24.0)


def test_make_baseline_runs_random_and_cross_entropy_on_the_highest_fidelity_only():
    from fakes import Chain

    lo, hi = Chain("lo", end=3), Chain("hi", end=3)
    for algorithm, cls in (("random", RandomSearch), ("cross-entropy", CrossEntropy)):
        b = make_baseline(algorithm, [lo, hi], ["lo", "hi"], LearnerSettings(), seed=0)
        assert type(b) is cls and b.sims == [hi] and b.names == ["hi"] and b.algorithm == algorithm
    u = make_baseline("unidirectional", [lo, hi], ["lo", "hi"], LearnerSettings(), seed=0)
    assert type(u) is UnidirectionalMF and u.sims == [lo, hi] and u.names == ["lo", "hi"]
