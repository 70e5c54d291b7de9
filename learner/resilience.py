"""Survive a simulator crash: retry a failed call on a live instance, same seed.

Every call is a pure function of its arguments (the seed travels with it), so repeating
it - on a restarted instance or on another instance of the same name and fidelity - gives
exactly the answer the dead one would have given. ``RetryingSimulator`` re-discovers an
instance and repeats the call until ``retry_for`` seconds have passed, then raises the
last error (which names the simulator). The learner's results do not change.
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable

from mfrl.protocol.errors import SimulatorUnavailable
from mfrl.protocol.simulator import Simulator, SimulatorInfo, State, Transition


class RetryingSimulator:
    """A ``Simulator`` around ``connect()``, which returns a fresh proxy to a live instance."""

    def __init__(self, connect: Callable[[], Simulator], retry_for: float, *, label: str = "simulator",
                 pause: float = 0.2, log: Callable[[str], None] | None = None) -> None:
        self._connect = connect
        self.retry_for = retry_for
        self.label = label
        self.pause = pause
        self.log = log or (lambda msg: print(msg, file=sys.stderr))
        self.sim = connect()
        self.retries = 0

    def __repr__(self) -> str:
        return f"RetryingSimulator({self.sim!r})"

    def _call(self, op: str, *args: Any) -> Any:
        try:
            return getattr(self.sim, op)(*args)
        except SimulatorUnavailable as first:
            if self.retry_for <= 0:
                raise
            self.log(f"mfrl-learner: {first}; retrying on a live instance for up to {self.retry_for:g} s")
            deadline, last = time.monotonic() + self.retry_for, first
            while time.monotonic() < deadline:
                time.sleep(self.pause)
                try:
                    self._reconnect()
                    result = getattr(self.sim, op)(*args)
                except SimulatorUnavailable as e:
                    last = e
                    continue
                self.retries += 1
                self.log(f"mfrl-learner: {self.label} answers again ({self.sim!r})")
                return result
            raise type(last)(f"{last} (gave up after retrying for {self.retry_for:g} s)") from None

    def _reconnect(self) -> None:
        old, self.sim = self.sim, self._connect()
        close = getattr(old, "close", None)
        if close is not None:
            close()  # a proxy holds declarations on the session: release them

    def close(self) -> None:
        close = getattr(self.sim, "close", None)
        if close is not None:
            close()

    def info(self) -> SimulatorInfo:
        return self._call("info")

    def reset(self, seed: int) -> State:
        return self._call("reset", seed)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        return self._call("sample", state, action, seed)

    def sample_batch(self, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
        return self._call("sample_batch", states, actions, seeds)
