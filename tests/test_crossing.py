"""The three-fidelity pedestrian crossing: the controller, the noise, the occlusion, conformance."""
import math

import pytest

from mfrl.protocol.errors import InvalidRequest
from mfrl.services.conformance import check_simulator
from mfrl.services.crossing import FIDELITIES, Crossing

WAIT, FORWARD, BACK = range(3)


@pytest.mark.parametrize("fidelity", FIDELITIES)
def test_every_fidelity_conforms(fidelity):
    for start in ((0, 2, 0), None):
        report = check_simulator(Crossing(fidelity, initial_state=start))
        assert report.ok, report


def test_low_fidelity_is_deterministic_and_mid_hesitates_at_the_configured_rate():
    low, mid = Crossing("low"), Crossing("mid", step_success=0.8)
    assert low.info().deterministic and not mid.info().deterministic
    assert {low.sample((0, 2, 0), FORWARD, seed).next_state for seed in range(300)} == {(0, 0, 1)}  # brakes from 2 to 0
    n = 20_000
    stepped = sum(mid.sample((0, 2, 0), FORWARD, seed).next_state[2] == 1 for seed in range(n))
    assert abs(stepped - 0.8 * n) < 4.5 * math.sqrt(n * 0.8 * 0.2)


def test_controller_brakes_for_a_pedestrian_on_the_road_and_creeps_near_a_waiting_one():
    low = Crossing("low")
    assert low.car_speed(0, 4, 1) == 2  # on the road: brake by 2
    assert low.car_speed(0, 1, 2) == 0
    assert low.car_speed(10, 4, 0) == 3  # waiting at the kerb within 8 cells: slow towards a creep
    assert low.car_speed(10, 0, 0) == 1
    assert low.car_speed(0, 2, 0) == 3  # waiting, but 14 cells away: speed up
    assert low.car_speed(10, 4, None) == 4  # nobody seen: keep (capped) speed


def test_the_van_hides_a_waiting_pedestrian_in_high_fidelity_only():
    # car 6 cells before the crosswalk at full speed, pedestrian waiting at the kerb
    for fidelity, expected in (("low", (11, 3, 0)), ("mid", (11, 3, 0)), ("high", (12, 4, 0))):
        t = Crossing(fidelity).sample((8, 4, 0), WAIT, 1)
        assert t.next_state == expected, fidelity
        assert t.info["occluded"] is (fidelity == "high")
    # close to the crosswalk (2 cells) the van no longer hides the pedestrian
    assert Crossing("high").sample((12, 1, 0), WAIT, 1).info["occluded"] is False


def test_stepping_out_in_front_of_the_fast_car_fails_and_passing_is_a_terminal_dead_end():
    sim = Crossing("low")
    fail = sim.sample((12, 4, 0), FORWARD, 0)  # brakes to 2, still enters the crosswalk with the pedestrian on it
    assert (fail.next_state, fail.failure, fail.terminal, fail.reward) == ((14, 2, 1), True, True, 50.0)
    safe = sim.sample((12, 4, 0), WAIT, 0)  # creeps at 3: passes with the pedestrian on the kerb
    assert (safe.next_state, safe.failure, safe.terminal, safe.reward) == ((15, 3, 0), False, True, -25.0)
    stop = sim.sample((10, 2, 1), WAIT, 0)  # pedestrian on the road, car slow and far enough: stops
    assert (stop.next_state, stop.failure, stop.terminal) == ((10, 0, 1), False, False)


def test_the_occluded_failure_is_reachable_in_high_fidelity_and_not_in_low():
    """Wait behind the van, then step out: high fidelity fails; the same actions in low do not."""
    actions = [WAIT, FORWARD, WAIT]
    outcomes = {}
    for fidelity in ("low", "high"):
        sim, s = Crossing(fidelity), (8, 4, 0)  # the car at full speed 6 cells before the crosswalk
        for a in actions:
            t = sim.sample(s, a, 3)  # seed 3: the pedestrian does not hesitate in high fidelity
            s = t.next_state
            if t.terminal:
                break
        outcomes[fidelity] = t.failure
    assert outcomes == {"low": False, "high": True}


def test_bad_states_and_actions_are_refused():
    sim = Crossing("high")
    with pytest.raises(InvalidRequest, match="car_x < 14"):
        sim.sample((14, 0, 0), WAIT, 0)  # past the crosswalk: terminal, never sampled from
    with pytest.raises(InvalidRequest, match="action"):
        sim.sample((0, 0, 0), 3, 0)
    with pytest.raises(ValueError, match="fidelity"):
        Crossing("medium")
