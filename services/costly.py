"""An expensive simulator: any simulator with a fixed wall-time cost per sample.

The paper's premise is that high-fidelity samples are expensive. The grid world's high
fidelity costs microseconds, so wall-time comparisons between SF and MF would only
measure the learner's own bookkeeping. ``CostlySimulator`` wraps a simulator and sleeps
``delay_s`` before every sample (``CostlyEpisodicSimulator``: every step of an episodic
one), standing in for a simulator that is slow (a physics
engine, a remote service); it does not consume CPU while it waits, like a remote call.
Results are unchanged: only wall times grow.
"""
from __future__ import annotations

import time

from mfrl.protocol.simulator import AnySimulator, EpisodicSimulator, Simulator, SimulatorInfo, State, Transition, end_episode, is_episodic


class _Costly:
    """``inner`` and its ``delay_s``: the wall time a call costs (``wait``)."""

    def __init__(self, inner: AnySimulator, delay_s: float) -> None:
        if delay_s < 0:
            raise ValueError(f"delay_s must be non-negative, got {delay_s}")
        self.inner = inner
        self.delay_s = float(delay_s)

    def info(self) -> SimulatorInfo:
        return self.inner.info()

    def wait(self) -> None:
        if self.delay_s > 0:
            time.sleep(self.delay_s)


class CostlySimulator(_Costly):
    """``inner`` with ``delay_s`` seconds of wall time added to every ``sample``."""

    inner: Simulator

    def reset(self, seed: int) -> State:
        return self.inner.reset(seed)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        self.wait()
        return self.inner.sample(state, action, seed)


class CostlyEpisodicSimulator(_Costly):
    """An episodic ``inner`` with ``delay_s`` seconds of wall time added to every ``step``."""

    inner: EpisodicSimulator

    def begin(self, initial_state: State | None, seed: int) -> State:
        return self.inner.begin(initial_state, seed)

    def step(self, action: int, seed: int) -> Transition:
        self.wait()
        return self.inner.step(action, seed)

    def end(self) -> None:
        end_episode(self.inner)


def costly(sim: AnySimulator, delay_s: float) -> AnySimulator:
    """``sim`` with ``delay_s`` seconds added to every sample (generative) or step (episodic)."""
    return CostlyEpisodicSimulator(sim, delay_s) if is_episodic(sim) else CostlySimulator(sim, delay_s)  # type: ignore[arg-type]
