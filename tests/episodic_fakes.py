"""Hand-built episodic simulators for the tests of learner/episodes.py (unit tests only).

``Line``: a cart on cells 0..LENGTH, starting at 0. Action 0 stays, action 1 moves one
cell right; fidelity "high" moves two cells instead when the step's seed is divisible by 3,
so replaying the same actions and seeds in "high" lands elsewhere than in "low". Reaching
cell FAIL or beyond is a failure (reward 1); every other step has reward 0.
"""
from __future__ import annotations

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, State, StateSpace, Transition

LENGTH, FAIL = 12, 6


class Line:
    """An ``EpisodicSimulator``; ``calls`` records every begin and step, in order."""

    def __init__(self, fidelity: str = "low", name: str = "line") -> None:
        self.fidelity = fidelity
        self._info = SimulatorInfo(name, fidelity, StateSpace(("x",), (0,), (LENGTH,)), 2, 0.0, 1.0, kind=EPISODIC)
        self.x: int | None = None
        self.calls: list[tuple] = []

    def info(self) -> SimulatorInfo:
        return self._info

    def begin(self, initial_state: State | None, seed: int) -> State:
        self.calls.append(("begin", initial_state, seed))
        if initial_state is not None and not self._info.state_space.contains(tuple(initial_state)):
            raise InvalidRequest(f"line: {initial_state} is not a state")
        self.x = 0 if initial_state is None else initial_state[0]
        return (self.x,)

    def step(self, action: int, seed: int) -> Transition:
        self.calls.append(("step", action, seed))
        if self.x is None:
            raise InvalidRequest("line: no open episode")
        if action not in (0, 1):
            raise InvalidRequest(f"line: action {action} is not 0 or 1")
        move = action * (2 if self.fidelity == "high" and seed % 3 == 0 else 1)
        x = min(LENGTH, self.x + move)
        failure = x >= FAIL
        self.x = None if failure else x
        return Transition((x,), 1.0 if failure else 0.0, failure, failure, {})

    @property
    def steps(self) -> list[tuple[int, int]]:
        return [(c[1], c[2]) for c in self.calls if c[0] == "step"]
