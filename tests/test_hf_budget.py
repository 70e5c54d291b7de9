"""The HF budget: never exceeded, and the run says it stopped on it, for every algorithm."""
from __future__ import annotations

import json

import pytest

from mfrl.learner.baselines import CrossEntropy, RandomSearch, UnidirectionalMF
from mfrl.learner.campaign.build import run_campaign
from mfrl.learner.campaign.cli import main
from mfrl.learner.campaign.config import parse_config
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import ConfigError
from mfrl.services.gridworld import GridWorld
from test_baselines import Counting  # counts every sample call

S0 = (0, 0, 3, 0)
SETTINGS = LearnerSettings(r_inc=1.0)


def learner(algorithm: str, budget: int):
    low, high = GridWorld("low"), Counting(GridWorld("high"))
    if algorithm == "mf":
        return MFRLFalsify([low, high], ["low", "high"], SETTINGS, seed=3, hf_budget=budget), high
    if algorithm == "sf":
        return MFRLFalsify([high], ["high"], SETTINGS, seed=3, algorithm="sf", hf_budget=budget), high
    if algorithm == "unidirectional":
        return UnidirectionalMF([low, high], ["low", "high"], SETTINGS, seed=3, hf_budget=budget), high
    if algorithm == "random":
        return RandomSearch(high, "high", SETTINGS, seed=3, hf_budget=budget), high
    return CrossEntropy(high, "high", SETTINGS, seed=3, hf_budget=budget), high


ALGORITHMS = ("mf", "sf", "unidirectional", "random", "cross-entropy")


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("budget", [37, 401])
def test_the_budget_is_spent_exactly_and_never_exceeded(algorithm, budget):
    l, high = learner(algorithm, budget)
    r = l.search(S0, 5000)
    assert r.stopped_on == "hf_budget" and r.hf_budget == budget
    assert high.calls == budget  # every call to the highest fidelity, search and plausibility
    assert r.samples["high"] + r.plausibility_samples == budget
    assert r.iterations < 5000
    hf = [rec.samples["high"] + rec.plausibility_samples for rec in r.log]
    assert all(h <= budget for h in hf) and hf == sorted(hf)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_without_an_iteration_limit_the_budget_ends_the_run(algorithm):
    l, high = learner(algorithm, 120)
    r = l.search(S0, None)
    assert r.stopped_on == "hf_budget" and high.calls == 120


def test_no_limit_at_all_is_refused():
    l = MFRLFalsify([GridWorld("high")], ["high"], SETTINGS)
    with pytest.raises(ValueError, match=r"needs a budget \(hf_budget, lf_budget or time_budget_s\)"):
        l.search(S0, None)


def test_an_iteration_limit_reached_first_says_so():
    l, high = learner("sf", 10**6)
    r = l.search(S0, 30)
    assert r.stopped_on == "iterations" and r.iterations == 30 and high.calls < 10**6


def test_a_plausibility_check_the_budget_cuts_leaves_the_scenario_unchecked():
    # MF's first failures come from low fidelity; their checks draw high-fidelity samples.
    l, high = learner("mf", 3)
    r = l.search(S0, 1000)
    assert r.stopped_on == "hf_budget" and high.calls == 3
    cut = [f for f in r.scenarios if f.unchecked]
    assert len(cut) == 1 and not cut[0].confirmed and cut[0].unconfirmed_steps
    assert r.to_dict()["scenarios"][r.scenarios.index(cut[0])]["unchecked"] is True


FIDELITIES = [{"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
              {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}]


def test_config_iterations_zero_needs_a_budget_and_then_means_no_limit():
    with pytest.raises(ConfigError, match="hf_budget"):
        parse_config({"iterations": 0, "fidelities": FIDELITIES})
    cfg = parse_config({"iterations": 0, "hf_budget": 150, "algorithm": "mf", "initial_state": list(S0),
                        "fidelities": FIDELITIES})
    from mfrl.learner.campaign.build import build_simulators

    r = run_campaign(cfg, build_simulators(cfg))
    assert r.stopped_on == "hf_budget" and r.samples["high"] + r.plausibility_samples == 150
    assert r.to_dict()["config"]["hf_budget"] == 150


def test_command_line_hf_budget(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text('algorithm = "cross-entropy"\niterations = 1000\ninitial_state = [0, 0, 3, 0]\n'
                    '[[fidelities]]\nname = "high"\nsimulator = "gridworld"\noptions = { fidelity = "high" }\n'
                    '[zenoh]\nlisten = ["tcp/127.0.0.1:0"]\n')
    out = tmp_path / "r.json"
    assert main(["run", str(path), "--hf-budget", "55", "--json", str(out), "--quiet"]) == 0
    result = json.loads(out.read_text())
    assert result["stopped_on"] == "hf_budget" and result["high_fidelity_samples_total"] == 55
    assert "stopped on the HF budget of 55" in capsys.readouterr().out


def test_a_study_passes_its_budget_to_every_trial():
    from mfrl.learner.study.runner import campaign_for, enumerate_trials, parse_study_config, run_trial

    cfg = parse_study_config({"study": {"trials": 1, "iterations": 500, "hf_budget": 90, "r_inc": [0.0],
                                        "algorithms": ["mf", "cross-entropy"]}, "fidelities": FIDELITIES})
    for spec in enumerate_trials(cfg):
        assert campaign_for(cfg, spec).hf_budget == 90
        r = run_trial(cfg, spec)
        assert r.stopped_on == "hf_budget" and r.samples["high"] + r.plausibility_samples == 90
