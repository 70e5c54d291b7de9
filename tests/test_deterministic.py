"""Knowledge per fidelity: a deterministic fidelity knows a pair after one sample; known_samples overrides;
the conformance checker flags a false deterministic claim; the info field crosses the wire."""
from __future__ import annotations

import dataclasses

import msgpack
import pytest

from fakes import Chain
from mfrl.learner.campaign.build import build_simulators, make_learner
from mfrl.learner.campaign.config import parse_config
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings, profile_settings
from mfrl.protocol import messages as m
from mfrl.services.conformance import check_simulator
from mfrl.services.gridworld import GridWorld


class Claiming:
    """A simulator whose info claims ``deterministic`` (truthfully or not)."""

    def __init__(self, sim, deterministic: bool = True) -> None:
        self.sim, self.deterministic = sim, deterministic

    def info(self):
        return dataclasses.replace(self.sim.info(), deterministic=self.deterministic)

    def reset(self, seed):
        return self.sim.reset(seed)

    def sample(self, state, action, seed):
        return self.sim.sample(state, action, seed)


def test_a_trusted_deterministic_fidelity_knows_a_pair_after_one_sample():
    sims = [Claiming(Chain("low", end=5)), Chain("high", end=5)]
    l = MFRLFalsify(sims, settings=LearnerSettings(trust_deterministic=True))
    assert l.known_samples == [1, 12]
    step, si, terminal, known = l.sample_and_learn(0, (0,), l.K.index((0,)), 0)
    assert not known and l.K.levels[0].known(l.K.index((0,)), 0)
    assert not l.K.levels[1].known(l.K.index((0,)), 0)


def test_the_paper_profile_ignores_the_claim():
    sims = [Claiming(Chain("low", end=5)), Chain("high", end=5)]
    l = MFRLFalsify(sims, settings=LearnerSettings())
    assert l.known_samples == [12, 12]
    l.sample_and_learn(0, (0,), l.K.index((0,)), 0)
    assert not l.K.levels[0].known(0, 0)


def test_trusting_the_claim_is_a_setting_off_in_both_profiles():
    # the budgeted benchmark's selection chose m = 12 in deterministic fidelities too (README, product defaults)
    assert not profile_settings("product").trust_deterministic
    assert not profile_settings("paper").trust_deterministic
    assert profile_settings("product", trust_deterministic=True).trust_deterministic


def test_known_samples_overrides_both_the_claim_and_m():
    sims = [Claiming(Chain("low", end=9)), Chain("high", end=9)]
    l = MFRLFalsify(sims, settings=LearnerSettings(trust_deterministic=True), known_samples=[3, 2])
    assert l.known_samples == [3, 2]
    si = l.K.index((0,))
    for k in range(3):
        assert not l.K.levels[0].known(si, 0)
        l.sample_and_learn(0, (0,), si, 0)
    assert l.K.levels[0].known(si, 0)
    with pytest.raises(ValueError, match="known_samples"):
        MFRLFalsify(sims, known_samples=[0, None])


def test_known_samples_from_the_config_reach_the_learner():
    cfg = parse_config({"algorithm": "mf", "learner": {"profile": "paper"}, "fidelities": [
        {"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}, "known_samples": 2},
        {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}, "known_samples": 5}]})
    assert make_learner(cfg, build_simulators(cfg)).known_samples == [2, 5]
    cfg = parse_config({"algorithm": "sf", "fidelities": [
        {"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
        {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}, "known_samples": 4}]})
    assert make_learner(cfg, build_simulators(cfg)).known_samples == [4]


def test_trust_deterministic_in_a_config_makes_the_grid_worlds_low_fidelity_one_sample():
    cfg = parse_config({"algorithm": "mf", "learner": {"trust_deterministic": True}, "fidelities": [
        {"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
        {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}]})
    assert cfg.learner.profile == "product"
    assert make_learner(cfg, build_simulators(cfg)).known_samples == [1, 12]


def test_the_grid_world_says_which_fidelity_is_deterministic():
    assert GridWorld("low").info().deterministic
    assert not GridWorld("high").info().deterministic
    assert GridWorld("high", puddles=[]).info().deterministic
    assert GridWorld("high", puddle_success=1.0).info().deterministic


def test_the_checker_accepts_a_true_claim_and_flags_a_false_one():
    assert check_simulator(GridWorld("low")).ok
    report = check_simulator(Claiming(GridWorld("high")))
    assert not report.ok
    assert len(report.problems) == 1 and "deterministic" in report.problems[0]
    assert check_simulator(Claiming(GridWorld("high"), deterministic=False)).ok


def test_deterministic_high_fidelity_plausibility_draws_once_per_pair():
    sims = [GridWorld("low"), Claiming(GridWorld("high", puddles=[]))]
    l = MFRLFalsify(sims, settings=LearnerSettings(trust_deterministic=True))
    assert l.plausibility.max_samples == 1
    assert MFRLFalsify(sims, settings=LearnerSettings()).plausibility.max_samples == 20


def test_the_info_field_crosses_the_wire_and_old_services_decode_as_not_deterministic():
    info = GridWorld("low").info()
    assert m.decode_reply(m.encode_reply(m.InfoReply.from_info(info))).to_info().deterministic is True
    old = msgpack.unpackb(m.encode_reply(m.InfoReply.from_info(info)))
    del old["deterministic"]
    assert m.decode_reply(msgpack.packb(old)).to_info().deterministic is False
