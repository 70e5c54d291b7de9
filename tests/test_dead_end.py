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


N, E, S, W = range(4)


def _next_states(g: GridWorld, state, action) -> list:
    return [t.next_state for t in g.possible_steps(state, action)]


def test_possible_steps_list_the_outcomes_a_puddle_allows():
    """Default 4x4 grid, goal (3, 3), puddles (1, 1), (1, 2), (2, 1), (2, 2). Outcomes come SUT
    move first, held (0, 0) before a move in sorted order, then the adversary's the same way.

    - SUT (1, 1) in a puddle heads N to (1, 2) (N and E both get closer, N first); the
      adversary (3, 0), on dry land, goes N to (3, 1): the SUT may be held -> 2 outcomes.
    - SUT (0, 3) on dry land heads E to (1, 3); the adversary (2, 2) in a puddle goes E to
      (3, 2) or is held -> 2 outcomes.
    - both in puddles, SUT (1, 1) heads N, the adversary (2, 2) goes N to (2, 3) -> 4.
    - neither in a puddle: SUT (0, 0) heads N, the adversary (3, 3) goes S -> 1.
    """
    hi = GridWorld("high")
    assert _next_states(hi, (1, 1, 3, 0), N) == [(1, 1, 3, 1), (1, 2, 3, 1)]
    assert _next_states(hi, (0, 3, 2, 2), E) == [(1, 3, 2, 2), (1, 3, 3, 2)]
    assert _next_states(hi, (1, 1, 2, 2), N) == [(1, 1, 2, 2), (1, 1, 2, 3), (1, 2, 2, 2), (1, 2, 2, 3)]
    assert _next_states(hi, (0, 0, 3, 3), S) == [(0, 1, 3, 2)]
    # low fidelity: puddles hold nobody, one outcome each
    lo = GridWorld("low")
    assert _next_states(lo, (1, 1, 2, 2), N) == [(1, 2, 2, 3)]
    assert _next_states(lo, (0, 3, 2, 2), E) == [(1, 3, 3, 2)]


def test_possible_steps_with_puddle_success_0_and_1():
    """puddle_success 1: a puddle lets every move through (one outcome, as in low fidelity);
    0: it holds every agent in it (one outcome: both held, or only the dry one moves)."""
    sure = GridWorld("high", puddle_success=1.0)
    assert _next_states(sure, (1, 1, 2, 2), N) == [(1, 2, 2, 3)]
    stuck = GridWorld("high", puddle_success=0.0)
    assert _next_states(stuck, (1, 1, 2, 2), N) == [(1, 1, 2, 2)]
    assert _next_states(stuck, (1, 1, 3, 0), N) == [(1, 1, 3, 1)]  # the SUT held, the adversary moves
    assert _next_states(stuck, (0, 3, 2, 2), E) == [(1, 3, 2, 2)]  # the adversary held, the SUT moves
    assert _next_states(GridWorld("high", puddle_success=0.5), (1, 1, 2, 2), N) == _next_states(
        GridWorld("high"), (1, 1, 2, 2), N)  # any success strictly between 0 and 1: move or be held


def test_possible_steps_mark_the_failure_outcome_with_the_adversary_adjacent():
    """SUT (1, 1) in a puddle heads N to (1, 2); the adversary (1, 3), next to that cell, goes S
    into it. If the SUT moves they meet (+50, distance 0); if it is held they do not (the
    adversary ends in the puddle (1, 2): distance 1, -5)."""
    held, moved = GridWorld("high").possible_steps((1, 1, 1, 3), S)
    assert (held.next_state, held.failure, held.terminal, held.reward) == ((1, 1, 1, 2), False, False, -1.0 - 5.0)
    assert (moved.next_state, moved.failure, moved.terminal, moved.reward) == ((1, 2, 1, 2), True, True, 50.0 - 5.0)


def test_puddle_success_decides_the_dead_ends_of_high_fidelity():
    """puddle_success 1 makes high fidelity's dead ends those of low fidelity: (1, 1, 0, 0) is a
    dead end (the SUT, never held, outruns the adversary: see the low-fidelity test above), while
    at the default 0.2 the SUT may be held there. puddle_success 0 makes a puddle a trap: 3x3
    grid, goal (2, 2), puddle (1, 1), SUT (0, 0), adversary (1, 1). The SUT heads N to (0, 1)
    (N and E tie), and the adversary's W would meet it - if the puddle lets it go (0.2: it may).
    At 0 the adversary never leaves (1, 1), and the SUT never steps into its cell: a dead end."""
    assert GridWorld("high", puddle_success=1.0).dead_end((1, 1, 0, 0))
    assert not GridWorld("high").dead_end((1, 1, 0, 0))
    small = dict(size=3, goal=(2, 2), puddles=[(1, 1)])
    assert not GridWorld("high", **small).dead_end((0, 0, 1, 1))
    assert GridWorld("high", puddle_success=0.0, **small).dead_end((0, 0, 1, 1))


def test_a_failure_that_needs_the_adversary_to_wait_and_the_horizon_to_cover_two_steps():
    """4x4, goal (3, 3), no puddles, low fidelity; SUT (1, 0), adversary (1, 1).

    Step 1: the SUT's N is blocked by the adversary, E to (2, 0) gets closer (5 -> 4): it
    goes E. No adversary move reaches (2, 0). Step 2: from (2, 0) the SUT heads N to (2, 1)
    (N and E tie at 3) unless the adversary stands there. The adversary meets it only by
    *staying* at (1, 1) in step 1, then stepping E into (2, 1): from (2, 1) it would block the
    N (the SUT goes E to (3, 0), out of reach); from (1, 0), (1, 2) or (0, 1) the cell (2, 1)
    is two moves away. So: a failure in exactly 2 steps, and only with the stay action.
    """
    open_grid = dict(size=4, goal=(3, 3), puddles=[])
    two, one = GridWorld("low", horizon=2, **open_grid), GridWorld("low", horizon=1, **open_grid)
    state = (1, 0, 1, 1)
    assert not two.dead_end(state) and two.admissible_start(state) is True
    assert one.dead_end(state) and one.admissible_start(state) is False
    # the trace itself: stay, then E
    t = two.sample(state, STAY, 0)
    assert (t.next_state, t.terminal) == ((2, 0, 1, 1), False)
    t = two.sample(t.next_state, E, 0)
    assert (t.next_state, t.failure) == ((2, 1, 2, 1), True)


def test_states_on_the_last_row_and_column_can_be_no_dead_ends():
    """Default low grid (goal (3, 3)). SUT (3, 0) heads N to (3, 1), the adversary (3, 2) steps
    S into it; SUT (0, 3) heads E to (1, 3), the adversary (2, 3) steps W into it: one step each."""
    lo = GridWorld("low", horizon=1)
    for state, action in (((3, 0, 3, 2), S), ((0, 3, 2, 3), W)):
        assert not lo.dead_end(state), state
        assert lo.sample(state, action, 0).failure, state
    # SUT (3, 2) one step from its goal, the adversary (0, 0) far: a dead end
    assert lo.dead_end((3, 2, 0, 0)) and GridWorld("low").dead_end((3, 2, 0, 0))
