"""A test plug-in whose observations are real numbers: a car that may brake before a wall.

Episodic: ``begin(None, seed)`` draws the start gap and speed from the seed; each step the
adversary picks how hard a gust pushes the car (0 none, 1 some, 2 strong), the car's
controller brakes when the gap is small, and a failure is the car reaching the wall. Its
observations ``(gap in m, speed in m/s)`` are floats: a service must bin them, or leave
that to the learner (services/discretize.py: ``Binned``, ``LeftToLearner``).
"""
from __future__ import annotations

import random

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, StateSpace, Transition

BINS = "0:40:8,0:15:5"  # gap 0..40 m in 8 cells, speed 0..15 m/s in 5


class Wall:
    def __init__(self, fidelity: str = "high") -> None:
        if fidelity not in ("low", "high"):
            raise ValueError(f"fidelity must be low or high, got {fidelity!r}")
        self.fidelity = fidelity
        self.gap = self.speed = 0.0
        self.steps = 0

    def info(self) -> SimulatorInfo:
        # the observations are not cells: a wrapper declares the cells (this space is a placeholder)
        return SimulatorInfo(name="wall", fidelity=self.fidelity, state_space=StateSpace(("gap", "speed"), (0, 0), (0, 0)),
                             n_actions=3, reward_min=-1.0, reward_max=10.0, kind=EPISODIC,
                             action_names=("calm", "gust", "storm"))

    def begin(self, initial_state, seed: int):
        if initial_state is not None:
            raise InvalidRequest("the wall begins from its seed's scene only")
        rng = random.Random(seed)
        self.gap, self.speed, self.steps = rng.uniform(15.0, 35.0), rng.uniform(6.0, 12.0), 0
        return (self.gap, self.speed)

    def step(self, action: int, seed: int) -> Transition:
        if action not in (0, 1, 2):
            raise InvalidRequest(f"action must be 0, 1 or 2, got {action!r}")
        rng = random.Random(seed)
        push = (0.0, 1.5, 3.0)[action] * (rng.uniform(0.5, 1.5) if self.fidelity == "high" else 1.0)
        brake = 4.0 if self.gap < 2.0 * self.speed else 0.0
        self.speed = max(0.0, self.speed + push - brake)
        self.gap -= self.speed * 0.5
        self.steps += 1
        if self.gap <= 0.0:
            return Transition((self.gap, self.speed), 10.0, terminal=True, failure=True, info={"outcome": "wall"})
        if self.speed == 0.0 or self.steps >= 20:
            return Transition((self.gap, self.speed), -1.0, terminal=True, failure=False)
        return Transition((self.gap, self.speed), -0.1, terminal=False, failure=False)
