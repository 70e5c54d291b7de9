"""The paper's third terminal condition in the grid world: a state from which failure can no longer occur."""
from __future__ import annotations

import pytest

from mfrl.services.cli import build_parser, build_simulator
from mfrl.services.gridworld import GridWorld

STAY = 4


def test_a_dead_end_of_low_fidelity_ends_the_trajectory_and_is_no_failure():
    # SUT at (1, 0) walks N to (1, 1), then N, N, E, E to its goal (3, 3); the adversary at
    # (0, 0) is always too far behind to step into the SUT's next cell: no failure can occur.
    t = GridWorld("low").sample((1, 0, 0, 0), STAY, seed=0)
    assert t.next_state == (1, 1, 0, 0)
    assert t.terminal and not t.failure and t.info["dead_end"]


def test_with_the_option_off_the_same_step_goes_on():
    t = GridWorld("low", dead_end_terminal=False).sample((1, 0, 0, 0), STAY, seed=0)
    assert t.next_state == (1, 1, 0, 0) and not t.terminal and "dead_end" not in t.info


def test_in_high_fidelity_a_puddle_may_hold_the_sut_so_the_same_state_is_no_dead_end():
    # (1, 1) is a puddle: the SUT may be held there while the adversary walks in.
    lo, hi = GridWorld("low"), GridWorld("high")
    assert lo.dead_end((1, 1, 0, 0)) and not hi.dead_end((1, 1, 0, 0))
    t = hi.sample((1, 0, 0, 0), STAY, seed=0)  # (1, 0) is no puddle: the SUT surely moves
    assert t.next_state == (1, 1, 0, 0) and not t.terminal


def test_a_state_with_a_reachable_failure_is_no_dead_end_and_the_horizon_counts():
    lo = GridWorld("low")
    assert not lo.dead_end((0, 0, 3, 0))  # the example's start: an interception is reachable
    # SUT (0, 0) moves N to (0, 1); the adversary at (0, 2) moves S into it: one step.
    assert not GridWorld("low", horizon=1).dead_end((0, 0, 0, 2))
    # The example's start needs more than one step.
    assert GridWorld("low", horizon=1).dead_end((0, 0, 3, 0))


def test_a_real_failure_stays_a_failure():
    t = GridWorld("low").sample((0, 0, 0, 2), 2, seed=0)  # adversary S into the SUT's next cell
    assert t.failure and t.terminal and "dead_end" not in t.info


@pytest.mark.parametrize("flag, expected", [([], True), (["--dead-end-terminal"], True),
                                            (["--no-dead-end-terminal"], False)])
def test_mfrl_sim_serve_gridworld_has_the_option(flag, expected):
    args = build_parser().parse_args(["serve", "gridworld", "--fidelity", "low", *flag])
    assert build_simulator(args).params.dead_end_terminal is expected


def test_the_services_declare_and_keep_it_across_the_wire(start_service, zenoh_session):
    from mfrl.protocol.client import RemoteSimulator

    on = start_service("gridworld", "--fidelity", "low", "--instance", "de-on")
    off = start_service("gridworld", "--fidelity", "low", "--no-dead-end-terminal", "--name", "grid-open",
                        "--instance", "de-off")
    session = zenoh_session(on.endpoint, off.endpoint)
    with_dead_ends = RemoteSimulator(session, "gridworld", "low")
    without = RemoteSimulator(session, "grid-open", "low")
    assert with_dead_ends.info().deterministic and without.info().deterministic
    assert with_dead_ends.sample((1, 0, 0, 0), STAY, 0).terminal
    assert not without.sample((1, 0, 0, 0), STAY, 0).terminal
