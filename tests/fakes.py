"""Scripted simulators for unit tests of the learner (fakes are for unit tests only)."""
from __future__ import annotations

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition


class Chain:
    """States (t,); every action moves t -> t + 1; terminal at ``end``; rewards per action.

    ``rewards[t][a]`` is the reward of action a at t (default 0). Records every call.
    """

    def __init__(self, fidelity: str, end: int, n_actions: int = 1, rewards: dict | None = None,
                 failure_at: int | None = None, size: int = 50) -> None:
        self.fidelity, self.end, self.n_actions = fidelity, end, n_actions
        self.rewards = rewards or {}
        self.failure_at = failure_at
        self.size = size
        self.calls: list[tuple[str, State, int]] = []

    def info(self) -> SimulatorInfo:
        lo = min([0.0] + [r for row in self.rewards.values() for r in row])
        hi = max([1.0] + [r for row in self.rewards.values() for r in row])
        return SimulatorInfo("chain", self.fidelity, StateSpace(("t",), (0,), (self.size,)), self.n_actions, lo, hi)

    def reset(self, seed: int) -> State:
        return (0,)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        if not 0 <= action < self.n_actions:
            raise InvalidRequest(f"bad action {action}")
        self.calls.append((self.fidelity, state, action))
        t = state[0] + 1
        reward = float(self.rewards.get(state[0], [0.0] * self.n_actions)[action])
        failure = self.failure_at is not None and t == self.failure_at
        return Transition((t,), reward, terminal=failure or t >= self.end, failure=failure)


class Scripted:
    """A fidelity given as a table: ``table[(t, a)]`` is a list of outcomes ``(next t, reward)``
    or ``(next t, reward, "end" | "fail")``; the k-th call of a pair (search and
    plausibility calls alike) returns outcome k modulo the list's length, so every run
    can be traced by hand. States are (t,). Unlisted pairs are refused. Records every call.
    """

    def __init__(self, fidelity: str, table: dict, n_actions: int = 2, reward_max: float = 10.0,
                 reward_min: float = 0.0) -> None:
        self.fidelity, self.table, self.n_actions = fidelity, table, n_actions
        self.reward_min, self.reward_max = reward_min, reward_max
        self.calls: list[tuple[State, int]] = []
        self._count: dict[tuple[int, int], int] = {}

    def info(self) -> SimulatorInfo:
        return SimulatorInfo("scripted", self.fidelity, StateSpace(("t",), (0,), (999,)), self.n_actions,
                             self.reward_min, self.reward_max)

    def reset(self, seed: int) -> State:
        return (0,)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        key = (state[0], action)
        if key not in self.table:
            raise InvalidRequest(f"scripted {self.fidelity}: no outcome for {key}")
        self.calls.append((state, action))
        k = self._count[key] = self._count.get(key, 0) + 1
        outcomes = self.table[key]
        nxt, reward, *flag = outcomes[(k - 1) % len(outcomes)]
        failure = flag == ["fail"]
        return Transition((nxt,), float(reward), terminal=failure or flag == ["end"], failure=failure)
