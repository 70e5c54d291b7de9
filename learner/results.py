"""What a search returns: failure scenarios, sample accounting, and a per-iteration log.

Failure diversity is counted three ways (``diversity``): distinct (s, a, s') sequences
(the paper's scenario, ``scenario_key``), distinct state paths (the states visited, actions
aside, ``path_key``) and distinct failure states (where the failure happened,
``failure_state``). A count never exceeds the one before it.
"""
from __future__ import annotations

import platform
import sys
from dataclasses import asdict, dataclass, field
from importlib import metadata
from typing import Any

from mfrl.protocol.simulator import State


@dataclass(frozen=True)
class Step:
    """One transition of a trajectory, with the fidelity that produced it."""

    state: State
    action: int
    next_state: State
    reward: float
    fidelity: str
    failure: bool = False
    seed: int | None = None  # the seed the step was drawn with (replays and exported scenarios use it)


@dataclass
class FailureScenario:
    """A trajectory that ended in failure, and its plausibility in the highest fidelity."""

    steps: list[Step]
    first_found_at_iteration: int
    plausible: bool
    times_found: int = 1
    implausible_steps: list[int] = field(default_factory=list)
    unchecked: bool = False  # its plausibility check was cut: the HF budget ran out, or a simulator error ended the search

    @property
    def key(self) -> tuple:
        return scenario_key(self.steps)

    def to_dict(self) -> dict[str, Any]:
        return {
            "plausible": self.plausible,
            "first_found_at_iteration": self.first_found_at_iteration,
            "times_found": self.times_found,
            "implausible_steps": list(self.implausible_steps),
            "unchecked": self.unchecked,
            "fidelities": sorted({s.fidelity for s in self.steps}),
            "steps": [
                {"state": list(s.state), "action": s.action, "next_state": list(s.next_state),
                 "reward": s.reward, "fidelity": s.fidelity, "seed": s.seed}
                for s in self.steps
            ],
        }


def scenario_key(steps: list[Step]) -> tuple:
    """Two failures are the same scenario when their (s, a, s') sequences are equal."""
    return tuple((s.state, s.action, s.next_state) for s in steps)


def path_key(steps: list[Step]) -> tuple:
    """The states a failure visited, in order (actions aside): the same path, the same key."""
    return (steps[0].state, *(s.next_state for s in steps))


def failure_state(steps: list[Step]) -> State:
    """Where the failure happened: the last state of the trajectory."""
    return steps[-1].next_state


COUNTS = ("sequences", "paths", "failure_states")  # the three diversity counts, in order


def diversity(failures: list[FailureScenario] | Any) -> dict[str, int]:
    """Distinct failures counted three ways: (s, a, s') sequences, state paths, failure states."""
    failures = list(failures)
    return {
        "sequences": len({scenario_key(f.steps) for f in failures}),
        "paths": len({path_key(f.steps) for f in failures}),
        "failure_states": len({failure_state(f.steps) for f in failures}),
    }


@dataclass
class IterationRecord:
    """The per-iteration log line (all counts cumulative up to the end of the iteration)."""

    iteration: int
    samples: dict[str, int]
    plausibility_samples: int
    failures: int  # iterations that ended in a failure
    distinct_failures: int
    plausible_failures: int  # distinct scenarios that passed the plausibility check
    fidelity: str  # fidelity in use at the end of the iteration
    converged: bool  # every pair of the trajectory was known
    failed: bool  # this iteration's trajectory ended in a failure
    plausible_paths: int = 0  # distinct state paths among the plausible failures
    plausible_failure_states: int = 0  # distinct failure states among the plausible failures


@dataclass
class SearchResult:
    algorithm: str
    iterations: int
    seed: int
    initial_state: State
    fidelities: list[str]
    samples: dict[str, int]
    plausibility_samples: int
    failures: list[FailureScenario]
    first_failure_high_fidelity_samples: int | None
    first_failure_iteration: int | None
    log: list[IterationRecord]
    first_failure_wall_s: float | None = None  # wall time from search start to the first plausible failure
    config: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    wall_time_s: float = 0.0
    stopped_early: bool = False
    error: str | None = None  # why the search stopped early, if something failed
    error_code: str | None = None  # that error's code (mfrl.protocol.errors; sets the exit code)
    stopped_on: str = "iterations"  # "iterations", "hf_budget", "signal" or "error"
    hf_budget: int | None = None  # the budget of fidelity-D samples (search + plausibility), if any

    @property
    def plausible_failures(self) -> list[FailureScenario]:
        return [f for f in self.failures if f.plausible]

    def to_dict(self, *, with_log: bool = True) -> dict[str, Any]:
        out = {
            "algorithm": self.algorithm,
            "iterations": self.iterations,
            "seed": self.seed,
            "initial_state": list(self.initial_state),
            "fidelities": list(self.fidelities),
            "samples": dict(self.samples),
            "plausibility_samples": self.plausibility_samples,
            "high_fidelity_samples_total": self.samples[self.fidelities[-1]] + self.plausibility_samples,
            "first_failure_high_fidelity_samples": self.first_failure_high_fidelity_samples,
            "first_failure_iteration": self.first_failure_iteration,
            "first_failure_wall_s": None if self.first_failure_wall_s is None else round(self.first_failure_wall_s, 4),
            "n_failures": len(self.failures),
            "n_plausible_failures": len(self.plausible_failures),
            "diversity": diversity(self.failures),
            "plausible_diversity": diversity(self.plausible_failures),
            "failures": [f.to_dict() for f in self.failures],
            "stopped_early": self.stopped_early,
            "stopped_on": self.stopped_on,
            "hf_budget": self.hf_budget,
            "error": self.error,
            "error_code": self.error_code,
            "wall_time_s": round(self.wall_time_s, 4),
            "config": self.config,
            "versions": self.versions,
        }
        if with_log:
            out["log"] = [asdict(r) for r in self.log]
        return out

    def comparable(self) -> dict[str, Any]:
        """The result without what legitimately differs between identical runs (timings)."""
        d = self.to_dict()
        d.pop("wall_time_s")
        d.pop("first_failure_wall_s")
        return d


def versions() -> dict[str, str]:
    """Versions of everything that could change a result."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in ("mfrl-falsify", "numpy", "msgpack", "msgspec", "eclipse-zenoh", "gymnasium", "highway-env"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
