"""Observations as cells wherever they are binned: in the plug-in's process, in its service, or by
the learner for a service that leaves it to the learner (PROTOCOL.md 9.4; issue 19, item 6).

The same plug-in (tests/continuous_sim.py: real-valued observations) is served twice as real
`mfrl-sim serve` processes on 127.0.0.1, once binning itself and once leaving the bins to the
learner; the campaigns find the same thing as the in-process run.
"""
from __future__ import annotations

import json
import sys

import pytest
from continuous_sim import BINS, Wall
from procs import REPO, spawn

from mfrl.learner.campaign.build import build_simulators, learner_view, run_campaign
from mfrl.learner.campaign.config import parse_config
from mfrl.protocol.discretization import learner_binning_problems, learner_bins
from mfrl.protocol.errors import ConfigError, InvalidRequest
from mfrl.protocol.messages import UNSET, BeginReply, StepReply, decode_reply, encode_reply
from mfrl.services.discretize import Binned, Bins, LeftToLearner, parse_discretization

TESTS = REPO / "tests"


def campaign(fidelities: list[dict], out: str | None = None) -> dict:
    return {"algorithm": "mf", "iterations": 150, "seed": 3, "learner": {"t_max": 20},
            "fidelities": fidelities, **({"output": {"json": out}} if out else {})}


def test_binned_and_left_to_learner_declare_the_same_cells():
    cells = parse_discretization(BINS)
    here, left = Binned(Wall(), cells), LeftToLearner(Wall(), cells)
    assert here.info().state_space == left.info().state_space == cells.state_space
    assert here.info().discretization["binned_by"] == "service"
    assert left.info().discretization["binned_by"] == "learner" and learner_bins(left.info())
    assert not learner_bins(here.info())
    # the learner's side of LeftToLearner is Binned again: the same cells for the same seeds
    learner = Binned.for_learner(left)
    assert [learner.begin(None, s) for s in range(20)] == [here.begin(None, s) for s in range(20)]
    for a, seed in [(2, 1), (2, 2), (1, 3)]:
        assert learner.step(a, seed) == here.step(a, seed)
    with pytest.raises(InvalidRequest, match="cannot be an initial state"):
        here.begin((0, 0), 1)


def test_what_a_learner_cannot_bin_is_named():
    left = LeftToLearner(Wall(), parse_discretization(BINS)).info()
    import dataclasses

    function = dataclasses.replace(left, discretization={"method": "function", "function": "m:f", "binned_by": "learner"})
    assert "applies 'bins' only" in " ".join(learner_binning_problems(function))
    wrong_space = dataclasses.replace(left, state_space=Bins([0.0], [1.0], [3]).state_space)
    assert "state_space must be the cells' ranges" in " ".join(learner_binning_problems(wrong_space))
    generative = dataclasses.replace(left, kind="generative")
    with pytest.raises(ConfigError, match="only an episodic one"):
        learner_bins(generative)
    with pytest.raises(ConfigError, match="binned_by must be one of"):
        learner_bins(dataclasses.replace(left, discretization={**left.discretization, "binned_by": "nobody"}))


def test_an_observation_travels_in_begin_and_step_replies():
    reply = decode_reply(encode_reply(BeginReply(episode="e" * 32, state=(), observation=(1.5, -2.0))))
    assert reply.state == () and reply.observation == (1.5, -2.0)
    step = decode_reply(encode_reply(StepReply(next_state=(), reward=0.0, terminal=False, failure=False,
                                               observation=(0.25,))))
    assert step.to_transition().next_state == (0.25,)
    old = decode_reply(encode_reply(BeginReply(episode="e" * 32, state=(1, 2))))
    assert old.observation is UNSET  # a service that bins (or an old one) sends none
    assert b"observation" not in encode_reply(BeginReply(episode="e" * 32, state=(1, 2)))


def served(start_service, fidelity: str, *binning: str):
    return start_service("--plugin", "tests.continuous_sim:Wall", "--plugin-args", json.dumps({"fidelity": fidelity}),
                         "--fidelity", fidelity, "--name", "wall", "--discretize", BINS, *binning,
                         command=[sys.executable, "-m", "mfrl.services.cli", "serve"])


def in_process_result() -> dict:
    fidelities = [{"name": f, "simulator": "binned_wall:make", "options": {"fidelity": f}} for f in ("low", "high")]
    cfg = parse_config(campaign(fidelities))
    return json.loads(json.dumps(run_campaign(cfg, build_simulators(cfg)).to_dict()))


@pytest.fixture
def binned_wall(tmp_path, monkeypatch):
    """An in-process plug-in that bins with services/discretize.py (as a plug-in author would)."""
    (tmp_path / "binned_wall.py").write_text(
        "from continuous_sim import BINS, Wall\n"
        "from mfrl.services.discretize import Binned, parse_discretization\n"
        "def make(fidelity):\n    return Binned(Wall(fidelity), parse_discretization(BINS))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(TESTS))


@pytest.mark.slow
@pytest.mark.parametrize("who", ["service", "learner"])
def test_a_remote_campaign_finds_what_the_in_process_one_does_whoever_bins(who, start_service, binned_wall, tmp_path):
    services = [served(start_service, f, "--binned-by", who) for f in ("low", "high")]
    out = tmp_path / "r.json"
    fidelities = [{"name": f, "remote": {"name": "wall", "fidelity": f}} for f in ("low", "high")]
    toml = tmp_path / "c.toml"
    toml.write_text(_as_toml(campaign(fidelities, str(out))))
    cmd = [sys.executable, "-m", "mfrl.learner", "run", str(toml), "--quiet"]
    for s in services:
        cmd += ["--connect", s.endpoint]
    sp = spawn(cmd)
    assert sp.proc.wait(240) == 0, sp.text
    result = json.loads(out.read_text())
    assert [s["discretization"]["binned_by"] for s in result["simulators"]] == [who, who]
    assert result["samples"]["high"] > 0 and result["failures"], "the campaign should find the wall"
    remote, local = result, in_process_result()
    for key in ("samples", "failures", "initial_state", "iterations", "seed", "log"):
        assert remote[key] == local[key], key


def _as_toml(c: dict) -> str:
    lines = [f'algorithm = "{c["algorithm"]}"', f'iterations = {c["iterations"]}', f'seed = {c["seed"]}',
             "[learner]", f't_max = {c["learner"]["t_max"]}']
    for f in c["fidelities"]:
        r = f["remote"]
        lines += ["[[fidelities]]", f'name = "{f["name"]}"', f'remote = {{ name = "{r["name"]}", fidelity = "{r["fidelity"]}" }}']
    lines += ["[output]", f'json = "{c["output"]["json"]}"']
    return "\n".join(lines) + "\n"


def test_learner_view_leaves_a_binning_service_alone():
    here = Binned(Wall(), parse_discretization(BINS))
    assert learner_view(here) is here


def test_the_checker_sees_the_plugin_as_the_learner_does(monkeypatch, capsys):
    from mfrl.services.cli import main

    monkeypatch.syspath_prepend(str(TESTS))
    plugin = ["check", "--plugin", "continuous_sim:Wall", "--starts", "4"]
    assert main([*plugin, "--discretize", BINS]) == 0
    assert main([*plugin, "--discretize", BINS, "--binned-by", "learner"]) == 0
    assert main(plugin) == 1  # raw observations are not states
    assert "not a valid state" in capsys.readouterr().out
    assert main([*plugin, "--binned-by", "learner"]) == 2  # --binned-by needs --discretize
    assert "--binned-by is for --plugin with --discretize only" in capsys.readouterr().err
