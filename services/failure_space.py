"""How many distinct failures a simulator has: its failure state paths and modes, counted exactly.

The learner counts a confirmed failure once per state path of the highest fidelity - the
states its witness visits from the start, in order (learner/results.py, ``path_key``) - and
groups failures by the mode the failing step names. A simulator that can list every
transition a (state, action) can have - an optional ``possible_steps(state, action) ->
list[Transition]`` method (the grid world, the crossing, the pursuit and the lock have one;
the protocol does not carry it) - lets us count how many such failures exist at all, which
tells a benchmark what share of them a search found.

A failure path of at most ``horizon`` steps from ``s0`` is a sequence of states s0, s1, ..., sn
(n <= horizon) where every step s_i -> s_{i+1} is a possible non-terminal transition under
some action, and the last one a possible failing transition under some action; paths are
told apart by their states alone, as the learner does. The count follows

    N(s, k) = |{s' : some action fails from s into s'}| + sum over {s' : some action goes on
              from s to s' without ending} of N(s', k - 1),           N(s, 0) = 0,

memoised on (s, k), so it costs O(reachable states x horizon x actions) calls of
``possible_steps`` and never enumerates the paths (they can be astronomically many). The
modes are those of every failing transition on some path (a mode-less failure counts as
``None``, left out of the modes).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mfrl.protocol.simulator import State


@dataclass(frozen=True)
class FailureSpace:
    """The distinct failures of at most ``horizon`` steps from ``start``."""

    start: State
    horizon: int
    paths: int  # distinct failure state paths
    modes: frozenset[str] = field(default_factory=frozenset)  # the named modes among them
    failure_states: int = 0  # distinct states a failure ends in
    states: int = 0  # distinct states on some path that is not over yet (reachable, live)


def countable(sim: Any) -> bool:
    """Whether ``sim`` can list its possible transitions (an in-process simulator with ``possible_steps``)."""
    return callable(getattr(sim, "possible_steps", None)) and not sim.info().episodic


def failure_space(sim: Any, start: State, horizon: int) -> FailureSpace:
    """Count the distinct failure state paths (and modes, failure states) of at most ``horizon`` steps."""
    if horizon < 0:
        raise ValueError(f"horizon must be non-negative, got {horizon}")
    if not countable(sim):
        raise TypeError(f"{type(sim).__name__} cannot list its possible transitions (no possible_steps)")
    n_actions = sim.info().n_actions
    successors: dict[State, tuple[frozenset[State], frozenset[State]]] = {}
    modes: set[str] = set()
    ends: set[State] = set()

    def split(s: State) -> tuple[frozenset[State], frozenset[State]]:
        """(states a failing step reaches, states a step that goes on reaches) from s."""
        if s not in successors:
            fail, cont = set(), set()
            for a in range(n_actions):
                for t in sim.possible_steps(s, a):
                    if t.failure:
                        fail.add(t.next_state)
                        mode = t.info.get("mode") if isinstance(t.info, dict) else None
                        if isinstance(mode, str):
                            modes.add(mode)
                    elif not t.terminal:
                        cont.add(t.next_state)
            successors[s] = (frozenset(fail), frozenset(cont))
            ends.update(fail)
        return successors[s]

    # N(s, k) by levels k = 1 .. horizon over the states reachable within horizon - k steps
    # (iterative: no recursion limit, each (s, k) once)
    layers: list[set[State]] = [{tuple(start)}]
    for _ in range(horizon - 1):
        nxt: set[State] = set()
        for s in layers[-1]:
            nxt |= split(s)[1]
        layers.append(nxt)
    count: dict[State, int] = {}
    for k in range(1, horizon + 1):  # count holds N(., k - 1); the states at depth horizon - k need N(., k)
        new: dict[State, int] = {}
        for s in layers[horizon - k]:
            fail, cont = split(s)
            new[s] = len(fail) + sum(count.get(s2, 0) for s2 in cont)
        count = new
    live = set().union(*layers) if horizon else set()
    paths = count.get(tuple(start), 0) if horizon else 0
    return FailureSpace(tuple(start), horizon, paths, frozenset(modes), len(ends), len(live))
