"""The simulator contract: two kinds of simulator, one small Protocol each.

* ``Simulator`` (kind ``generative``): a generative model, ``sample(state, action, seed)``
  from any state, in any order.
* ``EpisodicSimulator`` (kind ``episodic``): a black box that can only start an episode and
  step it, as Gymnasium's ``reset``/``step``: ``begin(initial_state, seed)`` then
  ``step(action, seed)`` until a terminal transition; ``end()`` (optional) frees what the
  episode holds. One object holds one episode at a time; a service multiplexes several
  (protocol/server.py).

``info().kind`` says which one an object is; a remote proxy speaks both, following the
service's kind. States are tuples of ints. Actions are ints in ``range(info().n_actions)``.
Every call that draws randomness takes the seed to draw it from, so the same (state,
action, seed) - or for an episode the same begin seed and the same (action, seed) steps -
always gives the same transitions, wherever the simulator runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

State = tuple[int, ...]

GENERATIVE, EPISODIC = "generative", "episodic"
KINDS = (GENERATIVE, EPISODIC)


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
        if not isinstance(state, tuple) or len(state) != len(self.names):
            return False
        for x, lo, hi in zip(state, self.low, self.high):  # (a loop: every sample of a simulator asks)
            if type(x) is not int or not lo <= x <= hi:
                return False
        return True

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
    kind: str = GENERATIVE  # one of KINDS: which Protocol the simulator implements
    # how observations become states, when they are not ints already (plain data, e.g.
    # {"method": "bins", "low": [...], "high": [...], "bins": [...], "out_of_range": "clip"})
    discretization: dict[str, Any] | None = None
    version: str = ""  # the simulator's own version string (optional; recorded in every result)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"simulator kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def episodic(self) -> bool:
        return self.kind == EPISODIC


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



@runtime_checkable
class EpisodicSimulator(Protocol):
    """A simulator fidelity that can only be reset and stepped (``info().kind == "episodic"``).

    ``begin`` starts a new episode (abandoning any open one) and returns its first state:
    from ``initial_state`` if given (a simulator that cannot start there raises
    ``InvalidRequest``), else from its own reset drawn from ``seed``. ``step`` takes
    ``action`` in the open episode, all its randomness drawn from ``seed``; after a terminal
    transition the episode is over. The same begin arguments and the same (action, seed)
    steps must give the same transitions. An ``end()`` method, if the object has one, is
    called when the learner is done with the episode.
    """

    def info(self) -> SimulatorInfo:
        """Describe the simulator; ``kind`` is ``"episodic"``."""
        ...

    def begin(self, initial_state: State | None, seed: int) -> State:
        """Start an episode; return its first state."""
        ...

    def step(self, action: int, seed: int) -> Transition:
        """Take ``action`` in the open episode; all randomness comes from ``seed``."""
        ...


AnySimulator = Simulator | EpisodicSimulator


def is_episodic(sim: Any) -> bool:
    """Whether ``sim`` is episodic (by its info's kind; a remote proxy follows its service)."""
    return sim.info().kind == EPISODIC


def end_episode(sim: Any) -> None:
    """The learner is done with ``sim``'s open episode: its ``end()``, if it has one (optional,
    ``EpisodicSimulator``)."""
    end = getattr(sim, "end", None)
    if callable(end):
        end()


def sample_many(sim: Simulator, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
    """Independent samples: one ``sample_batch`` call where ``sim`` has one (an ``InstancePool``
    splits it over its instances), else one by one."""
    batch = getattr(sim, "sample_batch", None)
    if batch is not None and len(states) > 1:
        return list(batch(states, actions, seeds))
    return [sim.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
