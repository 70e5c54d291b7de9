"""Every resource budgeted: the LF budget (samples of all lower fidelities) and the wall-clock
budget stop the run at their limit with their own ``stopped_on`` reason, like the HF budget."""
from __future__ import annotations

import json

import pytest

from mfrl.learner import mfrl as mfrl_module
from mfrl.learner.baselines import RandomSearch
from mfrl.learner.campaign.cli import main
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.services.gridworld import GridWorld
from test_baselines import Counting  # counts every sample call

S0 = (0, 0, 3, 0)
SETTINGS = LearnerSettings(r_inc=1.0)


def mf(**budgets):
    low, high = Counting(GridWorld("low")), Counting(GridWorld("high"))
    return MFRLFalsify([low, high], ["low", "high"], SETTINGS, seed=3, **budgets), low, high


@pytest.mark.parametrize("budget", [1, 57, 733])
def test_the_lf_budget_is_spent_exactly_and_stops_the_run(budget):
    l, low, _high = mf(lf_budget=budget)
    r = l.search(S0, 100_000)
    assert r.stopped_on == "lf_budget" and r.lf_budget == budget
    assert low.calls == budget == r.samples["low"]
    assert r.to_dict()["lf_budget"] == budget


def test_an_lf_budget_alone_allows_no_iteration_limit():
    l, low, _high = mf(lf_budget=200)
    r = l.search(S0, None)
    assert r.stopped_on == "lf_budget" and low.calls == 200


def test_whichever_budget_comes_first_stops_the_run():
    l, low, high = mf(lf_budget=10**6, hf_budget=40)
    r = l.search(S0, None)
    assert r.stopped_on == "hf_budget" and high.calls == 40 and low.calls < 10**6


class FakeClock:
    """perf_counter() that advances ``tick`` seconds on every call: wall time without waiting."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick = 1000.0, tick

    def __call__(self) -> float:
        self.now += self.tick
        return self.now


@pytest.mark.parametrize("algorithm", ["mf", "random"])
def test_the_time_budget_stops_the_run_with_its_reason(monkeypatch, algorithm):
    clock = FakeClock(0.001)
    monkeypatch.setattr(mfrl_module.time, "perf_counter", clock)
    if algorithm == "mf":
        l, _low, high = mf(time_budget_s=2.0)
    else:
        high = Counting(GridWorld("high"))
        l = RandomSearch(high, "high", SETTINGS, seed=3, time_budget_s=2.0)
    r = l.search(S0, None)
    assert r.stopped_on == "time_budget" and r.time_budget_s == 2.0
    assert 2.0 <= r.wall_time_s < 2.0 + 0.1  # stopped within a few clock reads of the limit
    assert 0 < sum(l.samples) < 2.0 / 0.001  # it did search, and stopped long before 2,000 clock reads


def test_a_zero_time_budget_samples_nothing():
    l, low, high = mf(time_budget_s=0.0)
    r = l.search(S0, 10)
    assert r.stopped_on == "time_budget" and low.calls == high.calls == 0 and r.iterations == 0


def test_negative_budgets_are_refused():
    for key in ("lf_budget", "time_budget_s"):
        with pytest.raises(ValueError, match=key):
            mf(**{key: -1})


def test_command_line_lf_and_time_budgets(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text('algorithm = "mf"\niterations = 100000\ninitial_state = [0, 0, 3, 0]\n'
                    '[[fidelities]]\nname = "low"\nsimulator = "gridworld"\noptions = { fidelity = "low" }\n'
                    '[[fidelities]]\nname = "high"\nsimulator = "gridworld"\noptions = { fidelity = "high" }\n'
                    '[zenoh]\nlisten = ["tcp/127.0.0.1:0"]\n')
    out = tmp_path / "r.json"
    assert main(["run", str(path), "--lf-budget", "90", "--json", str(out), "--quiet"]) == 0
    result = json.loads(out.read_text())
    assert result["stopped_on"] == "lf_budget" and result["samples"]["low"] == 90
    assert "stopped on the LF budget of 90 samples" in capsys.readouterr().out
    assert main(["run", str(path), "--time-budget", "0", "--json", str(out), "--quiet"]) == 0
    result = json.loads(out.read_text())
    assert result["stopped_on"] == "time_budget" and result["iterations"] == 0
    assert "stopped on the time budget of 0 s" in capsys.readouterr().out
