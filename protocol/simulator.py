"""The simulator contract: a simulator used as a generative model.

Every simulator the learner talks to - a built-in grid world, a user's Python class, a
Gymnasium environment, or a remote service proxy - implements this one small Protocol.
The learner never knows which kind it has.

States are tuples of ints. Actions are ints in ``range(info().n_actions)``. Every call
that draws randomness takes the seed to draw it from, so the same (state, action, seed)
always gives the same transition, wherever the simulator runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

State = tuple[int, ...]


@dataclass(frozen=True)
class StateSpace:
    """How states are encoded: one named int component each, ``low <= x <= high``."""

    names: tuple[str, ...]
    low: tuple[int, ...]
    high: tuple[int, ...]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.low) == len(self.high)):
            raise ValueError("StateSpace names, low and high must have the same length")
        if any(lo > hi for lo, hi in zip(self.low, self.high)):
            raise ValueError("StateSpace low must not exceed high")

    @property
    def dim(self) -> int:
        return len(self.names)

    def contains(self, state: Any) -> bool:
        return (
            isinstance(state, tuple)
            and len(state) == self.dim
            and all(type(x) is int and lo <= x <= hi for x, lo, hi in zip(state, self.low, self.high))
        )

    @property
    def size(self) -> int:
        """Number of distinct states the encoding admits."""
        n = 1
        for lo, hi in zip(self.low, self.high):
            n *= hi - lo + 1
        return n


@dataclass(frozen=True)
class SimulatorInfo:
    """What a simulator says about itself in the ``info`` handshake."""

    name: str
    fidelity: str
    state_space: StateSpace
    n_actions: int
    reward_min: float
    reward_max: float
    action_names: tuple[str, ...] = ()
    description: str = ""
    deterministic: bool = False  # the same (state, action) gives the same transition for every seed


@dataclass(frozen=True)
class Transition:
    """One step of a simulator: what ``sample`` returns.

    ``terminal`` ends the trajectory; ``failure`` marks it as a failure of the system
    under test (a failure is always terminal). ``info`` carries anything else the
    simulator wants to report; it must be msgpack-serialisable (str keys, plain values).
    """

    next_state: State
    reward: float
    terminal: bool
    failure: bool
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Simulator(Protocol):
    """A simulator fidelity, queried as a generative model."""

    def info(self) -> SimulatorInfo:
        """Describe the simulator (name, fidelity, state encoding, actions, reward bounds)."""
        ...

    def reset(self, seed: int) -> State:
        """Return an initial state, drawn from ``seed`` if the simulator draws one."""
        ...

    def sample(self, state: State, action: int, seed: int) -> Transition:
        """Take ``action`` from ``state``; all randomness comes from ``seed``."""
        ...

