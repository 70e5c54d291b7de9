"""Incremental planning (planning = "incremental", learner/sweeping.py) against full value iteration.

Prioritized sweeping must give the Q of full value iteration within the planner's accuracy:
each is within (2 and 1) x tol gamma / (1 - gamma) of the model's fixed point, so they differ by
at most 3 tol gamma / (1 - gamma) (learner/sweeping.py says why). Checked after every replan of
learners driven by random walks on random MDPs - pairs made known, pairs made unknown again by a
second outcome (learned determinism), shaping lowered, new states discovered on the way, two
fidelities - against value iteration warm-started from the same previous Q and started cold.
Then a whole MF search on the grid world finds the same confirmed failures either way.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from mfrl.learner import checkpoint
from mfrl.learner.campaign import build
from mfrl.learner.campaign.config import load_config, parse_config
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition

GAMMA, TOL = 0.95, 1e-6
BOUND = 3 * TOL * GAMMA / (1 - GAMMA)


class RandomMDP:
    """``n`` states (i,), ``n_actions`` actions; each pair has 1 to 3 outcomes (next state, terminal)
    drawn once from ``structure_seed``, the second and third rare, and one reward per outcome."""

    def __init__(self, fidelity: str, n: int, n_actions: int, structure_seed: int) -> None:
        rng = np.random.default_rng(structure_seed)
        self.fidelity, self.n, self.n_actions = fidelity, n, n_actions
        self.table = {}
        for s in range(n):
            for a in range(n_actions):
                k = int(rng.choice([1, 1, 2, 3]))
                nexts = rng.integers(0, n, size=k)
                terminal = rng.random(k) < 0.05
                rewards = np.round(rng.uniform(-5.0, 1.0, size=k), 2)
                probs = np.array([1.0] if k == 1 else [0.8] + [0.2 / (k - 1)] * (k - 1))
                self.table[(s, a)] = (nexts, terminal, rewards, probs)

    def info(self) -> SimulatorInfo:
        return SimulatorInfo("random-mdp", self.fidelity, StateSpace(("i",), (0,), (self.n - 1,)),
                             self.n_actions, -5.0, 1.0)

    def reset(self, seed: int) -> tuple[int, ...]:
        return (0,)

    def sample(self, state, action: int, seed: int) -> Transition:
        nexts, terminal, rewards, probs = self.table[(state[0], action)]
        j = int(np.random.default_rng(seed).choice(len(probs), p=probs))
        return Transition((int(nexts[j]),), float(rewards[j]), terminal=bool(terminal[j]), failure=False)


class Checked:
    """Wraps ``learner.plan``: after every replan, compares its Q with full value iteration started
    from the previous Q (warm) and from the optimistic initial Q (cold), on the same model."""

    def __init__(self, learner: MFRLFalsify) -> None:
        self.learner, self.plan = learner, learner.plan
        self.worst = 0.0
        self.greedy_checked = 0
        self.unknown_again = 0
        self.known_before = 0
        self.backups = []
        self.swept_at = [0] * learner.D  # sweeps per fidelity
        self.verdicts = set()  # the in-fidelity test's verdicts met on swept plans
        learner.plan = self  # type: ignore[method-assign]

    def full(self, d: int, q0: np.ndarray) -> np.ndarray:
        l = self.learner
        sweepers, saved = l.sweepers, l.Q[d]
        l.sweepers, l.Q[d] = [], q0
        try:
            return self.plan(d)
        finally:
            l.sweepers, l.Q[d] = sweepers, saved

    def __call__(self, d: int) -> np.ndarray:
        l = self.learner
        rows = len(l.K.states)
        known = int(l.K.levels[0].known_mask(rows).sum())
        self.unknown_again += known < self.known_before
        self.known_before = known
        q_prev = l._q(d).copy()
        swept = l.incremental_plans
        q = self.plan(d)
        if l.incremental_plans == swept:
            return q  # value iteration ran: nothing to compare
        self.backups.append(l.sweepers[d].backups)
        self.swept_at[d] += 1
        l.Q[d] = q
        swept_gap = (l.gap[d], l.in_fidelity[d])
        warm = self.full(d, q_prev)
        cold = self.full(d, np.full_like(q_prev, l._unknown_fill(d)))
        # the in-fidelity test's Delta, from its own swept Q, and its verdict (value iteration's
        # Delta just computed by ``full``)
        self.worst = max(self.worst, abs(swept_gap[0] - l.gap[d]))
        assert swept_gap[1] == l.in_fidelity[d]
        self.verdicts.add(l.in_fidelity[d])
        for ref in (warm, cold):
            diff = np.abs(q[:rows] - ref[:rows])
            self.worst = max(self.worst, float(diff.max()))
            # the greedy action may differ only where two actions tie within the accuracy
            top2 = np.sort(ref[:rows], axis=1)[:, -2:]
            clear = top2[:, 1] - top2[:, 0] > 2 * BOUND
            assert np.array_equal(q[:rows][clear].argmax(axis=1), ref[:rows][clear].argmax(axis=1))
            self.greedy_checked += int(clear.sum())
        return q


def walk(learner: MFRLFalsify, steps: int, seed: int, fidelities: list[int], shaping_every: int = 0) -> None:
    """Random walks from state (0,), sampling and learning; every ``shaping_every`` steps the shaping
    of a random known pair is lowered (as the marginal update does) and its fidelity replanned."""
    rng = np.random.default_rng(seed)
    K, s = learner.K, (0,)
    for i in range(steps):
        d = fidelities[i % len(fidelities)]
        si = K.index(s)
        _, sn, terminal, _ = learner.sample_and_learn(d, s, si, int(rng.integers(learner.A)))
        s = (0,) if terminal or rng.random() < 0.05 else K.states.states[sn]
        if shaping_every and i % shaping_every == 0:
            known = np.argwhere(K.levels[d].known_mask(len(K.states)))
            if len(known):
                ks, ka = known[rng.integers(len(known))]
                K.set_shaping(int(ks), int(ka), K.shaping[ks, ka] - float(rng.uniform(0.1, 3.0)))
                learner.Q[d] = learner.plan(d)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sweeping_gives_the_q_of_value_iteration_on_random_mdps(seed):
    sim = RandomMDP("only", 40, 3, structure_seed=seed)
    learner = MFRLFalsify([sim], settings=LearnerSettings(planning="incremental", learn_determinism=True,
                                                          gamma=GAMMA, vi_tolerance=TOL), seed=seed)
    check = Checked(learner)
    walk(learner, 3000, seed, [0], shaping_every=25)
    assert check.worst <= BOUND, check.worst
    # the comparison was not idle: sweeps ran, some went beyond their changed pair, pairs became
    # unknown again, states were discovered on the way, and the greedy actions were compared
    assert learner.incremental_plans >= 50 and max(check.backups) > 5
    assert check.unknown_again >= 1
    assert len(learner.K.states) > 20 and check.greedy_checked > 1000


@pytest.mark.parametrize("fidelity_check", [False, True])
def test_sweeping_above_the_lowest_fidelity(fidelity_check):
    """Two fidelities: d = 1 sweeps while Q_0 stands still, and falls back to value iteration when
    Q_0 was replanned (its heuristic Q_0 + beta moved). With the in-fidelity test, its Delta is
    swept too and must match value iteration's, verdict included; a change of verdict goes to
    value iteration (every unknown pair's heuristic changes), and both verdicts are met here."""
    sims = [RandomMDP("lo", 30, 3, structure_seed=5), RandomMDP("hi", 30, 3, structure_seed=6)]
    settings = LearnerSettings(planning="incremental", fidelity_check=fidelity_check, beta=5.0, gamma=GAMMA,
                               vi_tolerance=TOL, learn_determinism=True)
    learner = MFRLFalsify(sims, settings=settings, seed=3, known_samples=[2, None])
    check = Checked(learner)
    walk(learner, 3000, 3, [0] + [1] * 9, shaping_every=30)
    assert check.worst <= BOUND, check.worst
    assert check.swept_at[0] >= 20 and check.swept_at[1] >= 20
    assert learner.plans_of[1] > 3 * check.swept_at[1]  # (3 plans per swept one: it and its references)
    if fidelity_check:
        assert check.verdicts == {False, True}


def test_a_change_the_sweep_is_not_told_of_is_caught():
    """The comparison can fail: a shaping change written past the log (K.shaping directly) is not
    swept, and the Q then differs from value iteration's by the change."""
    sim = RandomMDP("only", 20, 2, structure_seed=9)
    learner = MFRLFalsify([sim], settings=LearnerSettings(planning="incremental", gamma=GAMMA,
                                                          vi_tolerance=TOL, epsilon=1.0), seed=0)
    walk(learner, 400, 0, [0])
    learner.Q[0] = learner.plan(0)
    si, a = map(int, np.argwhere(learner.K.levels[0].known_mask(len(learner.K.states)))[0])
    learner.K.shaping[si, a] -= 10.0  # not logged
    swept = learner.incremental_plans
    q = learner.plan(0).copy()
    assert learner.incremental_plans == swept + 1
    learner.sweepers = []
    assert np.abs(learner.plan(0) - q).max() > 1.0


def test_the_setting_is_validated_and_full_is_the_default():
    assert LearnerSettings().planning == "full"
    with pytest.raises(ValueError, match=r"^planning must be \"full\" or \"incremental\", got 'sweep'$"):
        LearnerSettings(planning="sweep")  # type: ignore[arg-type]
    data = load_config("examples/gridworld-mf.toml").to_dict()
    data["learner"]["planning"] = "sweep"
    with pytest.raises(ConfigError, match=r"'sweep' \(at config key 'learner.planning'\)"):
        parse_config(data, "test")


@pytest.mark.parametrize("case", ["optimism model", "rho"])
def test_changes_that_are_not_local_go_to_value_iteration(case):
    """optimism = "model" (every unknown pair's value is the mean of all V) never sweeps; above the
    lowest fidelity, a rho that is not the identity keeps d = 1 on value iteration (d = 0 sweeps)."""
    if case == "optimism model":
        sims = [RandomMDP("only", 30, 3, structure_seed=4)]
        settings = LearnerSettings(planning="incremental", optimism="model", gamma=GAMMA, vi_tolerance=TOL)
        fidelities, rho = [0], {}
    else:
        sims = [RandomMDP("lo", 30, 3, structure_seed=5), RandomMDP("hi", 30, 3, structure_seed=6)]
        settings = LearnerSettings(planning="incremental", beta=5.0, gamma=GAMMA, vi_tolerance=TOL)
        fidelities, rho = [0, 1, 1, 1, 1], {"rho": lambda d, state: state}  # the identity, but not identity_rho
    learner = MFRLFalsify(sims, settings=settings, seed=1, known_samples=[2] * len(sims), **rho)
    check = Checked(learner)
    walk(learner, 1500, 1, fidelities, shaping_every=30)
    assert learner.plans_of[-1] >= 20 and check.swept_at[-1] == 0 and not learner.sweepers[-1].valid
    if case == "rho":
        assert check.swept_at[0] >= 5


def _search(planning: str, profile: str, monkeypatch):
    """The grid world's MF search (1000 iterations) with ``planning``, in the file's (paper's) profile
    or the product's: its result, its confirmed failures' D paths and the learner."""
    made = []
    real = build.make_learner
    monkeypatch.setattr(build, "make_learner", lambda cfg, sims: made.append(real(cfg, sims)) or made[-1])
    data = tomllib.loads(Path("examples/gridworld-mf.toml").read_text())
    if profile == "product":
        data["learner"] = {"profile": "product"}
    data["learner"]["planning"] = planning
    data.pop("output")
    cfg = parse_config(data, "test")
    res = build.run_campaign(cfg, build.build_simulators(cfg))
    return res, [f.key for f in res.failures], made[0]


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["paper", "product"])
def test_a_whole_mf_search_finds_the_same_failures(profile, monkeypatch):
    """The grid world's MF search (examples/gridworld-mf.toml; both fidelities sweep, the high one
    with its in-fidelity test), in the paper's profile (greedy, the marginal
    update) and the product's (softmax, learned determinism, repeat penalty): the same confirmed
    failures in the same order, the same samples. (Sweeping's Q differs from value iteration's by
    up to 3 tol gamma / (1 - gamma), so a greedy tie or a softmax draw decided by less could part
    the runs; on these searches none does.)"""
    full, full_failures, full_learner = _search("full", profile, monkeypatch)
    inc, inc_failures, learner = _search("incremental", profile, monkeypatch)
    # full planning keeps no change log (nothing grows with the samples); incremental planning does
    assert not full_learner.K.shaped and not any(k.changed for k in full_learner.K.levels)
    assert learner.K.shaped and all(k.changed for k in learner.K.levels)
    assert learner.incremental_plans >= 0.9 * learner.replans  # swept: 266 of 270 and 827 of 830 replans
    assert len(full_failures) >= 20 and inc_failures == full_failures
    assert inc.samples == full.samples and inc.iterations == full.iterations


@pytest.mark.slow
def test_a_checkpointed_incremental_search_resumes_bit_for_bit(tmp_path):
    """The sweeping state (seen values, indexes, log cursors) is part of the checkpoint: stopped
    at iteration k and resumed by a fresh learner, the search ends as the uninterrupted one."""
    data = tomllib.loads(Path("examples/gridworld-mf.toml").read_text())
    data["learner"]["planning"] = "incremental"
    data["iterations"] = 240
    data.pop("output")
    cfg = parse_config(data, "test")

    def fresh():
        sims = build.build_simulators(cfg)
        return build.make_learner(cfg, sims), build.initial_state(cfg, sims)

    def comparable(result):
        return {k: v for k, v in result.to_dict().items() if k not in ("wall_time_s", "first_failure_wall_s")}

    learner, s0 = fresh()
    reference = comparable(learner.search(s0, cfg.iterations))
    assert learner.incremental_plans > 0
    for k in (17, 120):
        path = tmp_path / f"{k}.ck"
        learner, s0 = fresh()

        def boundary(final: bool) -> None:
            if learner.progress.iteration == k or final:
                checkpoint.save(path, learner, cfg.to_dict())

        learner.search(s0, cfg.iterations, should_stop=lambda: learner.progress.iteration >= k, on_boundary=boundary)
        assert learner.sweepers[0].valid
        resumed, s0 = fresh()
        checkpoint.restore(path, resumed, cfg.to_dict())
        assert resumed.sweepers[0].valid and resumed.sweepers[0].preds is not None
        assert comparable(resumed.search(s0, cfg.iterations, resume=True)) == reference, k
