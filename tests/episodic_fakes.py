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


class Tape:
    """An episodic fidelity given as a table, the episodic twin of ``fakes.Scripted``.

    ``table[(t, a)]`` lists outcomes ``(next t, reward)`` or ``(next t, reward, "end" | "fail")``;
    the k-th step of a pair (over every episode) returns outcome k modulo the list's length, so
    every run can be traced by hand. States are (t,); an episode begins in the state it is
    given, or in (0,). A step after a terminal one, or of an unlisted pair, is refused.
    ``calls`` records every begin, step and end, in order; ``log``, a list that several fakes
    may share, gets each as (fidelity, *call).
    """

    def __init__(self, fidelity: str, table: dict, n_actions: int = 1, reward_max: float = 10.0,
                 log: list | None = None) -> None:
        self.fidelity, self.table = fidelity, table
        self.log = log
        self._info = SimulatorInfo("tape", fidelity, StateSpace(("t",), (0,), (999,)), n_actions, 0.0, reward_max,
                                   kind=EPISODIC)
        self.t: int | None = None
        self.calls: list[tuple] = []
        self._count: dict[tuple[int, int], int] = {}

    def info(self) -> SimulatorInfo:
        return self._info

    def begin(self, initial_state: State | None, seed: int) -> State:
        self._record("begin", None if initial_state is None else tuple(initial_state), seed)
        self.t = 0 if initial_state is None else initial_state[0]
        return (self.t,)

    def step(self, action: int, seed: int) -> Transition:
        self._record("step", action, seed)
        key = (self.t, action)
        if self.t is None or key not in self.table:
            raise InvalidRequest(f"tape {self.fidelity}: no outcome for {key}")
        k = self._count[key] = self._count.get(key, 0) + 1
        outcomes = self.table[key]
        nxt, reward, *flag = outcomes[(k - 1) % len(outcomes)]
        failure = flag == ["fail"]
        terminal = failure or flag == ["end"]
        self.t = None if terminal else nxt
        return Transition((nxt,), float(reward), terminal, failure, {})

    def end(self) -> None:
        self._record("end")
        self.t = None

    def _record(self, *call) -> None:
        self.calls.append(call)
        if self.log is not None:
            self.log.append((self.fidelity, *call))

    @property
    def path(self) -> list:
        """The calls as a short trace: "b" for a begin, the action and seed of a step, "e" for an end."""
        return ["b" if c[0] == "begin" else "e" if c[0] == "end" else c[1:] for c in self.calls]


class ResetOnly:
    """An episodic fidelity that, like a discretised Gymnasium environment, can only begin where
    its reset puts it: ``begin(None, seed)`` starts at (seed % 3,); any initial state is refused.
    Steps are a function of the seed: action 1 moves one cell right (two when the seed is
    divisible by 5), action 0 stays; reaching 6 or beyond is a failure (reward 10)."""

    def __init__(self, fidelity: str = "high") -> None:
        self._info = SimulatorInfo("resetonly", fidelity, StateSpace(("x",), (0,), (20,)), 2, 0.0, 10.0, kind=EPISODIC,
                                   discretization={"method": "bins", "low": [0.0], "high": [20.0], "bins": [21]})
        self.x: int | None = None

    def info(self) -> SimulatorInfo:
        return self._info

    def begin(self, initial_state: State | None, seed: int) -> State:
        if initial_state is not None:
            raise InvalidRequest(f"resetonly: an episode cannot begin in {list(initial_state)}, only at its reset")
        self.x = seed % 3
        return (self.x,)

    def step(self, action: int, seed: int) -> Transition:
        if self.x is None:
            raise InvalidRequest("resetonly: no open episode")
        x = min(20, self.x + action * (2 if seed % 5 == 0 else 1))
        failure = x >= 6
        self.x = None if failure else x
        return Transition((x,), 10.0 if failure else 0.0, failure, failure, {"mode": "far right"} if failure else {})

    def end(self) -> None:
        self.x = None
