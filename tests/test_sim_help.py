"""``mfrl-sim serve KIND --help`` shows that simulator's options alone (issue 19)."""
from __future__ import annotations

import pytest

from mfrl.services.cli import build_parser, main


def help_of(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    return " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("command", ["serve", "check"])
def test_each_simulator_kind_has_its_own_help(capsys, command):
    highway = help_of(capsys, command, "highway")
    assert "--lanes" in highway and "--initial-state I,J,..." in highway
    assert "SX,SY,AX,AY" not in highway and "--size" not in highway and "--gym-kwargs" not in highway
    gridworld = help_of(capsys, command, "gridworld")
    assert "--initial-state SX,SY,AX,AY" in gridworld and "--puddles" in gridworld and "--lanes" not in gridworld
    gym = help_of(capsys, command, "--gym", "CartPole-v1")
    assert "--discretize" in gym and "--lanes" not in gym and "--puddles" not in gym
    plain = help_of(capsys, command)
    assert "--lanes" not in plain and "--puddles" not in plain and "--discretize" not in plain
    assert f"mfrl-sim {command} highway --help" in plain


def test_hidden_options_still_parse():
    args = build_parser().parse_args(["serve", "gridworld", "--fidelity", "low", "--initial-state", "0,0,3,0",
                                      "--size", "5"])
    assert args.initial_state == (0, 0, 3, 0) and args.size == 5
    args = build_parser().parse_args(["serve", "highway", "--fidelity", "low", "--lanes", "2"])
    assert args.lanes == 2
