"""A generative simulator seen as an episodic one: for tests, and to serve a grid world as a black box.

``EpisodicView(sim)`` begins an episode at the given initial state (or ``sim.reset(seed)``)
and steps it with ``sim.sample(current state, action, seed)``: exactly the episodes the
generative simulator would give, through the episodic operations only.
"""
from __future__ import annotations

import dataclasses

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import EPISODIC, Simulator, SimulatorInfo, State, Transition


class EpisodicView:
    """An ``EpisodicSimulator`` over a generative ``Simulator`` (one episode at a time)."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        inner = sim.info()
        self._info = dataclasses.replace(inner, kind=EPISODIC, description=f"{inner.description} (episodic view)".strip())
        self.state: State | None = None  # None: no open episode

    def info(self) -> SimulatorInfo:
        return self._info

    def begin(self, initial_state: State | None, seed: int) -> State:
        if initial_state is not None and not self._info.state_space.contains(tuple(initial_state)):
            raise InvalidRequest(f"{self._info.name}: initial state {initial_state!r} is not a state")
        self.state = tuple(initial_state) if initial_state is not None else self.sim.reset(seed)
        return self.state

    def step(self, action: int, seed: int) -> Transition:
        if self.state is None:
            raise InvalidRequest(f"{self._info.name}: no open episode (begin one first, or the last step was terminal)")
        t = self.sim.sample(self.state, action, seed)
        self.state = None if t.terminal else t.next_state
        return t

    def end(self) -> None:
        self.state = None
