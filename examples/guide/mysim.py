"""A shuttle (the system under test) drives towards a stop; the learner steers a cyclist."""
import random

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition

STAY, IN, OUT = 0, 1, 2  # the cyclist's actions: keep its lane, move into the shuttle's lane, move out


class Shuttle:
    def __init__(self, fidelity: str = "high", distance: int = 6) -> None:
        self.fidelity, self.distance = fidelity, distance
        # state: (cells between the shuttle and the cyclist, cyclist in the shuttle's lane 0/1, shuttle speed 0-2)
        self.space = StateSpace(names=("gap", "in_lane", "speed"), low=(0, 0, 0), high=(distance, 1, 2))

    def info(self) -> SimulatorInfo:
        return SimulatorInfo(name="shuttle", fidelity=self.fidelity, state_space=self.space, n_actions=3,
                             reward_min=-1.0, reward_max=10.0, action_names=("stay", "in", "out"),
                             deterministic=self.fidelity == "low")

    def reset(self, seed: int) -> State:
        return (self.distance, 0, 2)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        if not self.space.contains(state) or action not in (STAY, IN, OUT):
            raise InvalidRequest(f"bad state or action: {state!r}, {action!r}")
        gap, in_lane, speed = state
        rng = random.Random(seed)  # every draw comes from the seed
        in_lane = {STAY: in_lane, IN: 1, OUT: 0}[action]
        if in_lane:  # the shuttle sees the cyclist and brakes; in high fidelity its sensor misses it sometimes
            seen = self.fidelity == "low" or rng.random() < 0.8
            speed = max(speed - 1, 0) if seen else speed
        else:
            speed = min(speed + 1, 2)
        gap = max(gap - speed, 0)
        if gap == 0 and in_lane:
            return Transition((gap, in_lane, speed), 10.0, terminal=True, failure=True, info={"mode": "rear-end"})
        if gap == 0:
            return Transition((gap, in_lane, speed), -1.0, terminal=True, failure=False)  # passed safely
        return Transition((gap, in_lane, speed), 0.0, terminal=False, failure=False)
