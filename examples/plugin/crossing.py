"""An example simulator plug-in: a pedestrian (the adversary) crossing in front of a car.

The car (the system under test) drives towards a crossing; the learner moves the
pedestrian across the road's lanes and looks for a collision. State: (distance of the car to
the crossing, pedestrian's position: 0 the near kerb, 1..lanes the road, lanes + 1 the far
kerb). The car drives in the far lane. In low fidelity the car always keeps going; in high
fidelity its driver brakes (the car stays put this step) with probability ``brake`` while
the pedestrian is on the road.

    mfrl-sim check --plugin crossing:Crossing --plugin-args '{"lanes": 3}'
"""
from __future__ import annotations

import random

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition

WAIT, FORWARD, BACK = 0, 1, 2


class Crossing:
    """One fidelity (``low`` or ``high``) of the crossing."""

    def __init__(self, fidelity: str = "high", lanes: int = 2, distance: int = 4, brake: float = 0.5) -> None:
        if fidelity not in ("low", "high"):
            raise ValueError(f"fidelity must be low or high, got {fidelity!r}")
        if lanes < 1 or distance < 1 or not 0.0 <= brake <= 1.0:
            raise ValueError("need lanes >= 1, distance >= 1 and 0 <= brake <= 1")
        self.fidelity, self.lanes, self.distance, self.brake = fidelity, lanes, distance, brake
        self.space = StateSpace(names=("car_distance", "pedestrian"), low=(0, 0), high=(distance, lanes + 1))

    def info(self) -> SimulatorInfo:
        return SimulatorInfo(name="crossing", fidelity=self.fidelity, state_space=self.space, n_actions=3,
                             reward_min=-1.0, reward_max=10.0, action_names=("wait", "forward", "back"),
                             description=f"{self.lanes}-lane crossing, car {self.distance} cells away")

    def reset(self, seed: int) -> State:
        return (self.distance, 0)  # always the same start: the car far away, the pedestrian on the kerb

    def sample(self, state: State, action: int, seed: int) -> Transition:
        if not self.space.contains(state):
            raise InvalidRequest(f"not a crossing state: {state!r}")
        if action not in (WAIT, FORWARD, BACK):
            raise InvalidRequest(f"action must be 0, 1 or 2, got {action!r}")
        car, pedestrian = state
        if car == 0:  # the car is through the crossing
            return Transition(state, -1.0, terminal=True, failure=False, info={"outcome": "car passed"})
        pedestrian = min(max(pedestrian + {WAIT: 0, FORWARD: 1, BACK: -1}[action], 0), self.lanes + 1)
        on_road = 1 <= pedestrian <= self.lanes
        brakes = self.fidelity == "high" and on_road and random.Random(seed).random() < self.brake
        car = car if brakes else car - 1
        if car == 0 and pedestrian == self.lanes:
            return Transition((car, pedestrian), 10.0, terminal=True, failure=True, info={"outcome": "collision"})
        if pedestrian == self.lanes + 1:
            return Transition((car, pedestrian), -1.0, terminal=True, failure=False, info={"outcome": "crossed"})
        return Transition((car, pedestrian), 0.0, terminal=False, failure=False)


def rho(d: int, state: State) -> State:
    """Fidelity d's state in fidelity d - 1: both encode a state alike, so it is the state itself."""
    return state
