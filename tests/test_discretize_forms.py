"""The forms a discretisation is given in: a negative bound on the command line, a TOML list (issue 19)."""
from __future__ import annotations

import tomllib

import pytest

pytest.importorskip("gymnasium")

from mfrl.learner.campaign.build import build_simulators  # noqa: E402
from mfrl.learner.campaign.config import parse_config  # noqa: E402
from mfrl.protocol.errors import ConfigError  # noqa: E402
from mfrl.services.cli import attach_negative_values, build_parser, build_simulator  # noqa: E402
from mfrl.services.discretize import Bins, as_discretizer  # noqa: E402

MOUNTAIN_CAR = ["--gym", "MountainCar-v0", "--reward-min", "-1", "--reward-max", "0", "--failure-info-key", "x"]


@pytest.mark.parametrize("given", [["--discretize", "-1.2:0.6:10,-0.07:0.07:10"],
                                   ["--discretize=-1.2:0.6:10,-0.07:0.07:10"]])
def test_a_negative_low_bound_is_accepted_on_the_command_line(given):
    args = build_parser().parse_args(attach_negative_values(["check", *MOUNTAIN_CAR, *given]))
    info = build_simulator(args).info()
    assert info.discretization["low"] == [-1.2, -0.07] and info.discretization["bins"] == [10, 10]


def test_only_values_that_look_like_numbers_are_attached():
    assert attach_negative_values(["--discretize", "-.5:1:2", "--verbose"]) == ["--discretize=-.5:1:2", "--verbose"]
    # an option after --discretize stays an option (argparse then says the value is missing)
    assert attach_negative_values(["--discretize", "--verbose"]) == ["--discretize", "--verbose"]
    assert attach_negative_values(["--reward-min", "-1"]) == ["--reward-min", "-1"]


def campaign(discretize: str) -> dict:
    return tomllib.loads(f"""
algorithm = "sf"
iterations = 2
[[fidelities]]
name = "high"
simulator = "gym"
options = {{ env_id = "MountainCar-v0", reward_range = [-1, 0], failure = {{ info_key = "x" }}, discretize = {discretize} }}
""")


@pytest.mark.parametrize("form", ["[[-1.2, 0.6, 10], [-0.07, 0.07, 10]]", '["-1.2:0.6:10", "-0.07:0.07:10"]',
                                  '"-1.2:0.6:10,-0.07:0.07:10"'])
def test_discretize_as_a_toml_list_or_string(form):
    (sim,) = build_simulators(parse_config(campaign(form)))
    assert sim.info().discretization == Bins([-1.2, -0.07], [0.6, 0.07], [10, 10]).describe()


@pytest.mark.parametrize("bad, says", [("[[-1.2, 0.6], [-0.07, 0.07, 10]]", "dimension 0"),
                                       ("[[-1.2, 0.6, 2.5]]", "whole number of bins"),
                                       ("12", "not a discretisation"),
                                       ("[[0.6, -1.2, 10]]", "low < high")])
def test_a_bad_discretize_value_is_a_config_error_naming_it(bad, says):
    with pytest.raises(ConfigError, match=says) as e:
        build_simulators(parse_config(campaign(bad)))
    assert "AttributeError" not in str(e.value)


def test_as_discretizer_keeps_a_ready_one():
    bins = Bins([0.0], [1.0], [4])
    assert as_discretizer(bins) is bins
