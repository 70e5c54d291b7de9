"""What a valid transition is, checked against the simulator's own ``info`` - in one place.

``transition_problems`` is the definition (state length, types and bounds, reward type and
bounds, terminal/failure types, a failure is terminal, info a map with str keys), and
``begin_problems`` that of an episode's first state (a valid state; the initial state asked
for, if one was). The conformance checker (services/conformance.py) reports their problems;
``ValidatedSimulator`` wraps any simulator for the learner - generative (``reset``,
``sample``, ``sample_batch``) or episodic (``begin``, ``step``) - and raises ``InvalidReply``
naming the simulator, the field and the value before a bad transition can enter the
knowledge, so a later simulator is never blamed for an earlier one's garbage.

It also makes errors independent of where a simulator runs: an exception that is not one
of the project's, raised by an in-process simulator, becomes the ``SimulatorError`` a
service would have answered (code ``simulator``, exit code 3 either way).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from mfrl.protocol.errors import InvalidReply, MfrlError, SimulatorError, bounded
from mfrl.protocol.simulator import Simulator, SimulatorInfo, State, Transition

REWARD_SLACK = 1e-9  # rounding allowed at the announced reward bounds
MAX_VALUE_REPR = 200  # characters of a bad value shown in a problem (a 10^6-int state must not flood a log)


@dataclass(frozen=True)
class Problem:
    """One way a result breaks the contract: which field, its value, what is wrong."""

    field: str
    value: Any
    why: str

    def __str__(self) -> str:
        return f"{self.field} = {bounded(repr(self.value), MAX_VALUE_REPR)}: {self.why}"


def state_problems(info: SimulatorInfo, state: Any, field: str) -> list[Problem]:
    """Problems of a state: a tuple of ``dim`` ints within ``[low, high]``."""
    space = info.state_space
    if space.contains(state):  # (every sample's next state: the common case first)
        return []
    if not isinstance(state, tuple) or not all(type(x) is int for x in state):
        return [Problem(field, state, "not a tuple of ints")]
    if len(state) != space.dim:
        return [Problem(field, state, f"has {len(state)} components, the state space {space.dim}")]
    out = [Problem(field, state, f"component {name} = {x} is outside [{lo}, {hi}]")
           for name, x, lo, hi in zip(space.names, state, space.low, space.high) if not lo <= x <= hi]
    return out[:1]


def transition_problems(info: SimulatorInfo, t: Any) -> list[Problem]:
    """Everything wrong with ``t`` as a result of ``sample`` of the simulator ``info`` describes."""
    if not isinstance(t, Transition):
        return [Problem("transition", type(t).__name__, "sample must return a Transition")]
    out = state_problems(info, t.next_state, "next_state")
    if not isinstance(t.reward, float) or not math.isfinite(t.reward):
        out.append(Problem("reward", t.reward, "not a finite float"))
    elif not info.reward_min - REWARD_SLACK <= t.reward <= info.reward_max + REWARD_SLACK:
        out.append(Problem("reward", t.reward, f"outside the announced bounds [{info.reward_min}, {info.reward_max}]"))
    if type(t.terminal) is not bool:
        out.append(Problem("terminal", t.terminal, "not a bool"))
    if type(t.failure) is not bool:
        out.append(Problem("failure", t.failure, "not a bool"))
    elif t.failure and t.terminal is False:
        out.append(Problem("terminal", t.terminal, "a failure must be terminal (failure = True)"))
    if not isinstance(t.info, dict) or not all(isinstance(k, str) for k in t.info):
        out.append(Problem("info", t.info, "not a dict with str keys"))
    return out


def begin_problems(info: SimulatorInfo, initial_state: Any, state: Any) -> list[Problem]:
    """Everything wrong with ``state`` as the first state of ``begin(initial_state, ...)``."""
    out = state_problems(info, state, "state")
    if not out and initial_state is not None and state != tuple(initial_state):
        out.append(Problem("state", state, f"is not the initial state {tuple(initial_state)} the episode was begun in"))
    return out


class ValidatedSimulator:
    """A ``Simulator`` whose every result is checked against its ``info`` (the learner's guard)."""

    def __init__(self, sim: Simulator, label: str | None = None) -> None:
        self.sim = sim
        self._info: SimulatorInfo | None = None
        self.label = label

    def __repr__(self) -> str:
        return f"ValidatedSimulator({self.sim!r})"

    def __getattr__(self, name: str) -> Any:  # close(), retries, ... of the wrapped simulator
        return getattr(self.sim, name)

    def info(self) -> SimulatorInfo:
        if self._info is None:
            info = self._run(self.sim.info, lambda: "info()")
            if not isinstance(info, SimulatorInfo):
                raise InvalidReply(f"simulator {self.label or self.sim!r}: info() returned {type(info).__name__}, "
                                   "not a SimulatorInfo")
            self._info = info
            self.label = self.label or f"{info.name}/{info.fidelity}"
        return self._info

    def _fail(self, call: str, problems: list[Problem]) -> InvalidReply:
        return InvalidReply(f"simulator {self.label}: {call} returned {'; '.join(map(str, problems))}",
                            field=problems[0].field, value=problems[0].value)

    def _run(self, call: Callable[[], Any], what: Callable[[], str]) -> Any:
        """``call()``; an exception that is not the project's becomes the simulator's error."""
        try:
            return call()
        except MfrlError:
            raise
        except Exception as e:  # noqa: BLE001 - what a service would answer with code "simulator"
            raise SimulatorError(f"simulator {self.label or self.sim!r}: {what()} raised {type(e).__name__}: "
                                 f"{bounded(str(e))}") from e

    def reset(self, seed: int) -> State:
        info = self.info()
        state = self._run(lambda: self.sim.reset(seed), lambda: f"reset({seed})")
        problems = state_problems(info, state, "state")
        if problems:
            raise self._fail(f"reset({seed})", problems)
        return state

    def sample(self, state: State, action: int, seed: int) -> Transition:
        info = self.info()
        t = self._run(lambda: self.sim.sample(state, action, seed), lambda: f"sample({list(state)}, {action}, {seed})")
        problems = transition_problems(info, t)
        if problems:
            raise self._fail(f"sample({list(state)}, {action}, {seed})", problems)
        return t

    def begin(self, initial_state: State | None, seed: int) -> State:
        info = self.info()
        where = f"begin({None if initial_state is None else list(initial_state)}, {seed})"
        state = self._run(lambda: self.sim.begin(initial_state, seed), lambda: where)  # type: ignore[attr-defined]
        problems = begin_problems(info, initial_state, state)
        if problems:
            raise self._fail(where, problems)
        return state

    def step(self, action: int, seed: int) -> Transition:
        info = self.info()
        t = self._run(lambda: self.sim.step(action, seed), lambda: f"step({action}, {seed})")  # type: ignore[attr-defined]
        problems = transition_problems(info, t)
        if problems:
            raise self._fail(f"step({action}, {seed})", problems)
        return t

    def sample_batch(self, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
        info = self.info()
        batch = getattr(self.sim, "sample_batch", None)
        ts = self._run(lambda: batch(states, actions, seeds) if batch is not None else [
            self.sim.sample(s, a, z) for s, a, z in zip(states, actions, seeds)], lambda: f"sample_batch of {len(states)}")
        if len(ts) != len(states):
            raise InvalidReply(f"simulator {self.label}: sample_batch of {len(states)} returned {len(ts)} results",
                               field="transitions", value=len(ts))
        for i, (s, a, z, t) in enumerate(zip(states, actions, seeds, ts)):
            problems = transition_problems(info, t)
            if problems:
                raise self._fail(f"sample_batch item {i}, sample({list(s)}, {a}, {z}),", problems)
        return ts
