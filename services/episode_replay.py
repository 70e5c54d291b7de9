"""Serve an episodic simulator (begin / step / end only) as a generative ``Simulator``.

The learner of today asks ``sample(state, action, seed)``; an episodic simulator can only
start an episode in an initial state and step it. ``EpisodeReplay`` remembers, for each
state it has handed out, the latest path that reached it (the episode's initial state and
the (action, seed) steps since) and answers ``sample`` from there: it steps the live
episode if that is where the live episode stands by that path - the common case, the
learner going on along its trajectory, costs one step and the trajectory is one coherent
episode - and otherwise replays the path in a fresh episode first. A state it has never
produced (an initial state, or a state another fidelity produced) starts a new episode in
that state's scene (``begin``), with a begin seed derived from the state alone, and keeps
that empty path for good.

So a trajectory's failure re-runs as one episode from its initial state
(``mfrl-learner replay``), and ``sample`` is repeatable as long as no newer path has
reached the state in between (what the conformance check exercises). It is *not* a pure
function of (state, action, seed): the answer depends on the latest path to the state -
the hidden state of a cell of a continuous scene - and a restarted service has forgotten
its paths (it begins unknown states afresh). Memory is bounded (``max_paths``, least
recently used first). A learner that replays trajectories itself (episodic fidelities in
the protocol) does without this adapter.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any, Protocol

from mfrl.protocol.simulator import SimulatorInfo, State, Transition
from mfrl.services.gridworld import splitmix64

Path = tuple[State, tuple[tuple[int, int], ...]]  # (initial state, ((action, seed), ...))


class Episodic(Protocol):
    """What EpisodeReplay needs of a simulator."""

    def info(self) -> SimulatorInfo: ...
    def reset(self, seed: int) -> State: ...
    def begin(self, initial_state: State, seed: int) -> tuple[int, State]: ...
    def step(self, episode: int, action: int, seed: int) -> Transition: ...
    def end(self, episode: int) -> None: ...


def begin_seed(state: State) -> int:
    """The begin seed of an episode started in ``state``: a function of the state alone."""
    x = 0x6265676E  # "begn"
    for v in state:
        x = splitmix64(x ^ (int(v) & ((1 << 64) - 1)))
    return x >> 1


class EpisodeReplay:
    """A generative facade over an episodic simulator (see the module docstring)."""

    def __init__(self, sim: Episodic, max_paths: int = 200_000) -> None:
        self.sim = sim
        self.max_paths = int(max_paths)
        self._paths: OrderedDict[State, Path] = OrderedDict()
        self._live: tuple[int, State, Path] | None = None  # (episode, state, the path that reached it)
        self.replayed_steps = 0  # steps spent replaying paths (the adapter's overhead)

    def info(self) -> SimulatorInfo:
        return self.sim.info()

    def reset(self, seed: int) -> State:
        return self.sim.reset(seed)

    def path_to(self, state: State) -> Path:
        """The path this service answers ``state`` with (an unknown state: a new episode there)."""
        path = self._paths.get(state)
        if path is None:
            path = self._remember(state, (state, ()))
        self._paths.move_to_end(state)
        return path

    def _remember(self, state: State, path: Path) -> Path:
        self._paths[state] = path
        if len(self._paths) > self.max_paths:
            self._paths.popitem(last=False)
        return path

    def sample(self, state: State, action: int, seed: int) -> Transition:
        state = tuple(state)
        path = self.path_to(state)
        if self._live is not None and self._live[1] == state and self._live[2] == path:
            episode = self._live[0]
        else:
            episode = self._replay(path)
        self._live = None
        t = self.sim.step(episode, action, seed)
        new_path: Path = (path[0], path[1] + ((action, seed),))
        if not t.terminal and self._paths.get(t.next_state, (None, (0,)))[1]:  # a begun state keeps its empty path
            self._remember(t.next_state, new_path)
        if t.terminal:
            self.sim.end(episode)
        else:
            self._live = (episode, t.next_state, new_path)
        return t

    def _replay(self, path: Path) -> int:
        if self._live is not None:
            self.sim.end(self._live[0])
            self._live = None
        episode, _ = self.sim.begin(path[0], begin_seed(path[0]))
        for action, seed in path[1]:
            self.sim.step(episode, action, seed)
            self.replayed_steps += 1
        return episode

    def __getattr__(self, name: str) -> Any:
        # render_scenario and the like come from the episodic simulator itself
        if name == "sim":
            raise AttributeError(name)
        return getattr(self.sim, name)
