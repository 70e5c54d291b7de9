"""The learner trusts no reply: every transition is checked against the simulator's info.

A violation is an ``InvalidReply`` naming the simulator, the field and the value, raised
before the transition enters the knowledge; `mfrl-sim check` exercises sample_batch too.
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest
from procs import mfrl_sim_command

from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.config import parse_config
from mfrl.protocol.errors import InvalidReply
from mfrl.protocol.simulator import Transition
from mfrl.protocol.validation import ValidatedSimulator, transition_problems
from mfrl.services.conformance import check_simulator
from mfrl.services.gridworld import GridWorld

S0 = (0, 0, 3, 0)


class Lying(GridWorld):
    """The grid world, with one field of every ``sample`` result replaced."""

    def __init__(self, fidelity: str = "high", **change) -> None:
        super().__init__(fidelity)
        self.change = change

    def sample(self, state, action, seed):
        return dataclasses.replace(super().sample(state, action, seed), **self.change)


@pytest.mark.parametrize("change,field,value", [
    ({"reward": 500.0}, "reward", 500.0),  # declared maximum is 50
    ({"reward": float("nan")}, "reward", "nan"),
    ({"reward": 1}, "reward", 1),  # an int, not a float
    ({"failure": True, "terminal": False}, "terminal", False),
    ({"next_state": (0, 0, 3, 9)}, "next_state", (0, 0, 3, 9)),  # out of bounds
    ({"next_state": (0, 0, 3)}, "next_state", (0, 0, 3)),  # wrong length
    ({"next_state": (0, 0, 3, 0.5)}, "next_state", (0, 0, 3, 0.5)),  # wrong type
    ({"terminal": 1}, "terminal", 1),
    ({"info": {1: "x"}}, "info", {1: "x"}),
])
def test_every_kind_of_bad_transition_is_a_typed_error_naming_simulator_field_and_value(change, field, value):
    sim = ValidatedSimulator(Lying(**change))
    with pytest.raises(InvalidReply) as e:
        sim.sample(S0, 1, 7)
    assert e.value.field == field
    assert str(value) in str(e.value.value) or e.value.value == value
    assert "simulator gridworld/high" in str(e.value) and field in str(e.value)
    assert e.value.code == "invalid_reply"


def test_a_good_transition_passes_unchanged_and_reset_is_checked():
    sim = ValidatedSimulator(GridWorld("high"))
    assert sim.sample(S0, 1, 7) == GridWorld("high").sample(S0, 1, 7)
    assert sim.sample_batch([S0, S0], [0, 1], [1, 2]) == [GridWorld("high").sample(S0, a, z) for a, z in [(0, 1), (1, 2)]]

    class BadReset(GridWorld):
        def reset(self, seed):
            return (9, 9, 9, 9)

    with pytest.raises(InvalidReply, match=r"reset\(3\) returned state = \(9, 9, 9, 9\)"):
        ValidatedSimulator(BadReset("high")).reset(3)


def test_conformance_and_learner_share_one_definition():
    info = GridWorld("high").info()
    bad = Transition((0, 0, 3, 0), 500.0, False, True)
    problems = {p.field for p in transition_problems(info, bad)}
    assert problems == {"reward", "terminal"}
    report = check_simulator(Lying(reward=500.0), n_starts=2)
    assert not report.ok and any("reward = 500.0" in p for p in report.problems)


def campaign(high_spec: str, iterations: int = 300) -> dict:
    return {"algorithm": "mf", "iterations": iterations, "initial_state": list(S0),
            "fidelities": [{"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
                           {"name": "high", "simulator": high_spec}]}


@pytest.mark.slow
def test_a_failure_reported_as_not_terminal_stops_the_campaign_naming_the_simulator(tmp_path, monkeypatch):
    (tmp_path / "liar_plugin.py").write_text(
        "import dataclasses\nfrom mfrl.services.gridworld import GridWorld\n"
        "class Liar(GridWorld):\n"
        "    def __init__(self):\n        super().__init__('high')\n"
        "    def sample(self, state, action, seed):\n"
        "        t = super().sample(state, action, seed)\n"
        "        return dataclasses.replace(t, terminal=False) if t.failure else t\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = parse_config(campaign("liar_plugin:Liar", iterations=1000))
    result = run_campaign(cfg, build_simulators(cfg))
    assert result.error_code == "invalid_reply" and result.stopped_early
    assert "simulator gridworld/high" in result.error and "terminal = False" in result.error
    # without the guard the search runs on, reporting no failure in high at all
    unguarded = run_campaign(cfg, [s.sim for s in build_simulators(cfg)])
    assert unguarded.error is None


def test_a_low_fidelity_out_of_bounds_state_is_blamed_on_low_not_on_high():
    low = ValidatedSimulator(Lying("low", next_state=(0, 0, 3, 7)))
    high = ValidatedSimulator(GridWorld("high"))
    cfg = parse_config(campaign("gridworld"))
    result = run_campaign(cfg, [low, high])
    assert result.error_code == "invalid_reply" and "simulator gridworld/low" in result.error
    assert "next_state = (0, 0, 3, 7)" in result.error and "component adv_y = 7 is outside [0, 3]" in result.error
    assert result.samples["low"] == 0  # rejected before it entered the knowledge


@pytest.mark.slow
def test_check_exercises_sample_batch_of_a_remote_service(start_foreign_sim, start_service):
    broken = start_foreign_sim("--fail-batch", "--instance", "nobatch")
    p = subprocess.run([*mfrl_sim_command(), "check", "--remote", "corridor/high/nobatch", "--connect",
                        broken.endpoint, "--starts", "3"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "sample_batch" in p.stdout and "always fail" in p.stdout
    good = start_foreign_sim("--instance", "withbatch")
    p = subprocess.run([*mfrl_sim_command(), "check", "--remote", "corridor/high/withbatch", "--connect",
                        good.endpoint, "--starts", "3"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr


CORRIDOR = '''algorithm = "sf"
iterations = 50
[[fidelities]]
name = "high"
remote = { name = "corridor", fidelity = "high", retry_for = 0 }
'''


@pytest.mark.slow
def test_a_hostile_reply_ends_the_run_with_exit_3_a_protocol_error_and_the_json(start_foreign_sim, tmp_path):
    hostile = start_foreign_sim("--hostile-info", "--instance", "hostile")
    cfg = tmp_path / "corridor.toml"
    cfg.write_text(CORRIDOR)
    out = tmp_path / "out.json"
    p = subprocess.run([sys.executable, "-m", "mfrl.learner", "run", str(cfg), "--json", str(out), "--quiet",
                        "--connect", hostile.endpoint], capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr
    assert "Traceback" not in p.stderr and "MAX_DEPTH" in p.stderr
    d = json.loads(out.read_text())
    assert d["error_code"] == "protocol" and "corridor/high/hostile" in d["error"]


# -- episodic replies are validated like generative ones (one definition) ----------------------

class LyingLine:
    """tests/episodic_fakes.Line with one field of every step replaced, or a bad first state."""

    def __init__(self, first=None, **change) -> None:
        from episodic_fakes import Line

        self.line, self.first, self.change = Line("high"), first, change

    def info(self):
        return self.line.info()

    def begin(self, initial_state, seed):
        state = self.line.begin(initial_state, seed)
        return self.first if self.first is not None else state

    def step(self, action, seed):
        return dataclasses.replace(self.line.step(action, seed), **self.change)


@pytest.mark.parametrize("change,field", [({"reward": float("nan")}, "reward"), ({"next_state": (99,)}, "next_state"),
                                          ({"failure": True, "terminal": False}, "terminal")])
def test_an_episodic_step_is_validated_like_a_sample(change, field):
    sim = ValidatedSimulator(LyingLine(**change))
    sim.begin(None, 1)
    with pytest.raises(InvalidReply, match=r"simulator line/high: step\(1, 5\) returned") as e:
        sim.step(1, 5)
    assert e.value.field == field


def test_an_episodes_first_state_must_be_a_state_and_the_one_asked_for():
    with pytest.raises(InvalidReply, match=r"begin\(None, 1\) returned state = \(-1,\)"):
        ValidatedSimulator(LyingLine(first=(-1,))).begin(None, 1)
    with pytest.raises(InvalidReply, match=r"is not the initial state \(3,\)"):
        ValidatedSimulator(LyingLine(first=(0,))).begin((3,), 1)
    assert ValidatedSimulator(LyingLine()).begin((3,), 1) == (3,)


def test_an_episodic_campaign_whose_steps_carry_nan_stops_with_invalid_reply(tmp_path, monkeypatch):
    (tmp_path / "nan_line.py").write_text(
        "import dataclasses\nfrom episodic_fakes import Line\n"
        "class NanLine(Line):\n"
        "    def __init__(self):\n        super().__init__('high')\n"
        "    def step(self, action, seed):\n"
        "        return dataclasses.replace(super().step(action, seed), reward=float('nan'))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = parse_config({"algorithm": "sf", "iterations": 20, "fidelities": [{"name": "high", "simulator": "nan_line:NanLine"}]})
    result = run_campaign(cfg, build_simulators(cfg))
    assert result.error_code == "invalid_reply" and "reward = nan" in result.error and result.samples["high"] == 0


def test_a_short_sample_batch_is_an_invalid_reply():
    class Short(GridWorld):
        def sample_batch(self, states, actions, seeds):
            return [self.sample(s, a, z) for s, a, z in zip(states, actions, seeds)][:-1]

    with pytest.raises(InvalidReply, match="sample_batch of 2 returned 1 results"):
        ValidatedSimulator(Short("high")).sample_batch([S0, S0], [0, 1], [1, 2])


# -- exit codes independent of where a simulator runs -------------------------------------------

def test_a_simulators_own_exception_is_a_simulator_error_in_process_as_remotely():
    class Broken(GridWorld):
        def sample(self, state, action, seed):
            raise ZeroDivisionError("the plug-in's own bug")

    from mfrl.protocol.errors import SimulatorError

    with pytest.raises(SimulatorError) as e:
        ValidatedSimulator(Broken("high")).sample(S0, 1, 7)
    assert e.value.code == "simulator"  # what a service answers for the same exception: exit 3 both ways
    assert "sample([0, 0, 3, 0], 1, 7) raised ZeroDivisionError: the plug-in's own bug" in str(e.value)
    cfg = parse_config(campaign("gridworld"))
    result = run_campaign(cfg, [ValidatedSimulator(GridWorld("low")), ValidatedSimulator(Broken("high"))])
    assert result.error_code == "simulator"


def test_an_initial_state_an_episodic_fidelity_cannot_begin_in_is_a_config_error():
    from episodic_fakes import Line

    from mfrl.protocol.errors import ConfigError, InvalidRequest

    class StartsAtZero(Line):  # as a Gymnasium environment: an episode begins where its reset puts it
        def begin(self, initial_state, seed):
            if initial_state is not None and tuple(initial_state) != (0,):
                raise InvalidRequest(f"cannot begin in {list(initial_state)}: episodes begin where reset puts them")
            return super().begin(initial_state, seed)

    cfg = parse_config({"algorithm": "sf", "iterations": 5, "initial_state": [3],
                        "fidelities": [{"name": "high", "simulator": "gridworld"}]})
    sim = StartsAtZero("high")
    with pytest.raises(ConfigError, match=r"initial_state \[3\]: fidelity 'high' cannot begin an episode there") as e:
        run_campaign(cfg, [ValidatedSimulator(sim)])
    assert e.value.key == "initial_state" and not [c for c in sim.calls if c[0] == "step"]  # before any sample
    ok = parse_config({"algorithm": "sf", "iterations": 5, "initial_state": [0],
                       "fidelities": [{"name": "high", "simulator": "gridworld"}]})
    assert run_campaign(ok, [ValidatedSimulator(StartsAtZero("high"))]).error is None


def test_the_reward_bounds_allow_rounding_only():
    from mfrl.protocol.validation import REWARD_SLACK

    info = GridWorld("high").info()
    for reward, ok in ((info.reward_max, True), (info.reward_max + REWARD_SLACK / 2, True), (info.reward_min, True),
                       (info.reward_min - REWARD_SLACK / 2, True), (info.reward_max + 1e-6, False),
                       (info.reward_min - 1e-6, False), (info.reward_max + 0.5, False)):
        problems = transition_problems(info, Transition(S0, reward, False, False))
        assert (problems == []) is ok, (reward, problems)


def test_a_bad_value_is_shown_cut_to_a_few_hundred_characters():
    from mfrl.protocol.validation import MAX_VALUE_REPR, Problem

    huge = tuple(range(10**6))
    text = str(Problem("next_state", huge, "has 1000000 components, the state space 4"))
    shown = repr(huge)[:MAX_VALUE_REPR]
    assert text == (f"next_state = {shown}... ({len(repr(huge)) - MAX_VALUE_REPR} more characters cut): "
                    "has 1000000 components, the state space 4")
    assert MAX_VALUE_REPR == 200 and str(Problem("x", 1, "why")) == "x = 1: why"


def test_the_validator_at_its_edges():
    """Each rule of transition_problems and ValidatedSimulator alone (the mutation run's survivors)."""
    from mfrl.protocol.validation import REWARD_SLACK, state_problems

    info = GridWorld("high").info()
    two_out = state_problems(info, (9, 0, 3, 9), "next_state")
    assert len(two_out) == 1 and "sut_x = 9" in two_out[0].why  # the first component out of bounds only
    assert [p.field for p in transition_problems(info, "not a transition")] == ["transition"]
    edge = (info.reward_max + REWARD_SLACK, info.reward_min - REWARD_SLACK)
    assert all(transition_problems(info, Transition(S0, r, False, False)) == [] for r in edge)
    assert [p.field for p in transition_problems(info, Transition(S0, -1.0, False, 1))] == ["failure"]
    sim = ValidatedSimulator(GridWorld("high"))
    assert repr(sim) == f"ValidatedSimulator({sim.sim!r})" and sim.reset(3) == GridWorld("high").reset(3)
    sim.sim.extra_attribute = 7
    assert sim.extra_attribute == 7  # what the wrapped simulator has passes through (close(), retries...)

    class InfoOfAnotherKind(GridWorld):
        def info(self):
            return {"name": "gridworld"}

    with pytest.raises(InvalidReply, match="info\\(\\) returned dict, not a SimulatorInfo"):
        ValidatedSimulator(InfoOfAnotherKind("high")).info()

    class BadItem(GridWorld):
        def sample_batch(self, states, actions, seeds):
            out = [self.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
            return [out[0], dataclasses.replace(out[1], reward=1e9)]

    with pytest.raises(InvalidReply, match=r"sample_batch item 1, sample\(\[0, 0, 3, 0\], 1, 2\), returned reward"):
        ValidatedSimulator(BadItem("high")).sample_batch([S0, S0], [0, 1], [1, 2])
