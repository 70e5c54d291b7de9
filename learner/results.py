"""What a search returns: confirmed failures, the scenarios behind them, sample accounting, a log.

Two lists, two meanings:

* ``scenarios``: every failure scenario the search found (a trajectory that ended in a
  failure, in whichever fidelities its steps were sampled), with the verdict of its check in
  the highest fidelity D (learner/plausibility.py: ``confirmed`` or not).
* ``failures``: the failures of D itself. A failure is *confirmed* only when D reported it:
  its ``witness`` is the trajectory D produced, with everything D was given (the begin
  arguments of an episodic D, every step's seed), so re-running the witness gives the very
  same transitions (``mfrl-learner replay``). A failure is its D state path: two scenarios
  whose witnesses visit the same states are one failure, whatever their actions
  (``path_key``). ``reproduction`` counts fresh re-runs of its actions in D and how many
  failed again (``wilson`` gives the 95% interval); ``mode`` is the name the simulator gave
  the failure (an optional ``mode`` in the failing step's info).

Diversity of the confirmed failures is counted as distinct D state paths (one per failure),
distinct failure states (where it happened) and distinct named modes; the scenarios keep
the search's own counts (distinct (s, a, s') sequences, state paths, failure states).
"""
from __future__ import annotations

import math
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
    seed: int | None = None  # the seed the step was drawn with (replays and witnesses use it)
    info: dict[str, Any] | None = None  # the simulator's info of a failing step (mode, assessment); None otherwise

    def to_dict(self) -> dict[str, Any]:
        out = {"state": list(self.state), "action": self.action, "next_state": list(self.next_state),
               "reward": self.reward, "fidelity": self.fidelity, "seed": self.seed}
        if self.failure:
            out["failure"] = True
        if self.info is not None:
            out["info"] = dict(self.info)
        return out


def scenario_key(steps: list[Step]) -> tuple:
    """Two scenarios are the same when their (s, a, s') sequences are equal."""
    return tuple((s.state, s.action, s.next_state) for s in steps)


def path_key(steps: list[Step]) -> tuple:
    """The states a trajectory visited, in order (actions aside): the same path, the same key."""
    return (steps[0].state, *(s.next_state for s in steps))


def failure_state(steps: list[Step]) -> State:
    """Where the failure happened: the last state of the trajectory."""
    return steps[-1].next_state


# -- confirmed failures ------------------------------------------------------------------

Z95 = 1.959963984540054  # the standard normal's 97.5% quantile


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of k successes in n Bernoulli tries (0, 1 when n = 0).

    centre = (k + z^2/2) / (n + z^2), half-width = z sqrt(k (n - k) / n + z^2/4) / (n + z^2).
    """
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    z2 = z * z
    centre = (k + z2 / 2) / (n + z2)
    half = z * math.sqrt(k * (n - k) / n + z2 / 4) / (n + z2)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class Reproduction:
    """Fresh re-runs of a failure's actions in D (new step seeds) and how many failed again."""

    tries: int = 0
    failures: int = 0

    def to_dict(self) -> dict[str, Any]:
        lo, hi = wilson(self.failures, self.tries)
        return {"tries": self.tries, "failures": self.failures,
                "rate": None if self.tries == 0 else round(self.failures / self.tries, 6),
                "wilson95": [round(lo, 6), round(hi, 6)]}


@dataclass
class Witness:
    """What the highest fidelity was given when it produced a failure.

    Generative D: each step is ``sample(state, action, seed)``, the next step starting where
    it ended. Episodic D: ``begin(begin_state, begin_seed)`` (``begin_state`` None: the
    simulator's own reset), then ``step(action, seed)`` for each step.
    """

    fidelity: str
    kind: str  # "generative" or "episodic"
    steps: list[Step]
    begin_state: State | None = None
    begin_seed: int | None = None

    @property
    def actions(self) -> list[int]:
        return [s.action for s in self.steps]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Witness":
        """A witness as ``to_dict`` wrote it (a result's ``witness``)."""
        begin = d.get("begin") or {}
        steps = [Step(tuple(s["state"]), s["action"], tuple(s["next_state"]), s["reward"], s["fidelity"],
                      bool(s.get("failure", False)), s["seed"], s.get("info")) for s in d["steps"]]
        return cls(d["fidelity"], d["kind"], steps,
                   None if begin.get("initial_state") is None else tuple(begin["initial_state"]), begin.get("seed"))

    def to_dict(self) -> dict[str, Any]:
        return {"fidelity": self.fidelity, "kind": self.kind,
                "begin": None if self.kind != "episodic" else {
                    "initial_state": None if self.begin_state is None else list(self.begin_state),
                    "seed": self.begin_seed},
                "initial_state": list(self.steps[0].state),
                "steps": [s.to_dict() for s in self.steps]}


@dataclass
class ConfirmedFailure:
    """A failure of the highest fidelity, counted once (by its witness's state path)."""

    id: int  # 1, 2, ... in the order failures were confirmed
    witness: Witness
    confirmed_at_iteration: int  # the iteration at which D confirmed it
    high_fidelity_samples: int  # every D sample so far when it was confirmed
    check: str  # how: "sampled" (found in D), "steps" (each step drawn in D), "closed-loop" or "open-loop" (episodes of D)
    times_found: int = 1  # scenarios found (and found again) that D confirmed as this failure
    reproduction: Reproduction = field(default_factory=Reproduction)

    @property
    def key(self) -> tuple:
        return path_key(self.witness.steps)

    @property
    def info(self) -> dict[str, Any]:
        """D's info of the failing step (what the simulator said about the failure)."""
        return dict(self.witness.steps[-1].info or {})

    @property
    def mode(self) -> str | None:
        mode = self.info.get("mode")
        return mode if isinstance(mode, str) and mode else None

    def likelihood_order(self) -> tuple:
        """Sort key: most likely first (Wilson lower bound, then rate), earlier found first on ties."""
        lo, _ = wilson(self.reproduction.failures, self.reproduction.tries)
        rate = self.reproduction.failures / self.reproduction.tries if self.reproduction.tries else 0.0
        return (-lo, -rate, self.id)

    def to_dict(self) -> dict[str, Any]:
        info = self.info
        return {
            "id": self.id,
            "mode": self.mode,
            "reproduction": self.reproduction.to_dict(),
            "confirmed_at_iteration": self.confirmed_at_iteration,
            "high_fidelity_samples": self.high_fidelity_samples,
            "check": self.check,
            "times_found": self.times_found,
            "failure_state": list(failure_state(self.witness.steps)),
            "info": info,
            "witness": self.witness.to_dict(),
        }


@dataclass
class FailureScenario:
    """A trajectory the search found ending in failure, and its check in the highest fidelity."""

    steps: list[Step]
    first_found_at_iteration: int
    confirmed: bool
    times_found: int = 1
    unconfirmed_steps: list[int] = field(default_factory=list)  # steps D has not (yet) reproduced
    unchecked: bool = False  # its check was cut: the HF budget ran out, or a simulator error ended the search
    failure_id: int | None = None  # the confirmed failure it became
    confirmed_at: int | None = None  # the iteration at which D confirmed it
    begin_seed: int | None = None  # episodic fidelities: the reset seed its episodes began with

    @property
    def key(self) -> tuple:
        return scenario_key(self.steps)

    def to_dict(self) -> dict[str, Any]:
        return {
            "confirmed": self.confirmed,
            "failure": self.failure_id,
            "first_found_at_iteration": self.first_found_at_iteration,
            "confirmed_at_iteration": self.confirmed_at,
            "times_found": self.times_found,
            "unconfirmed_steps": list(self.unconfirmed_steps),
            "unchecked": self.unchecked,
            "begin_seed": self.begin_seed,
            "fidelities": sorted({s.fidelity for s in self.steps}),
            "steps": [s.to_dict() for s in self.steps],
        }


SCENARIO_COUNTS = ("sequences", "paths", "failure_states")  # the search's three counts, in order
COUNTS = ("paths", "failure_states", "modes")  # the confirmed failures' counts


def diversity(scenarios: list[FailureScenario] | Any) -> dict[str, int]:
    """Distinct scenarios counted three ways: (s, a, s') sequences, state paths, failure states."""
    scenarios = list(scenarios)
    return {
        "sequences": len({scenario_key(f.steps) for f in scenarios}),
        "paths": len({path_key(f.steps) for f in scenarios}),
        "failure_states": len({failure_state(f.steps) for f in scenarios}),
    }


def failure_diversity(failures: list[ConfirmedFailure] | Any) -> dict[str, int]:
    """Distinct confirmed failures: D state paths (one each), failure states, named modes."""
    failures = list(failures)
    return {
        "paths": len({f.key for f in failures}),
        "failure_states": len({failure_state(f.witness.steps) for f in failures}),
        "modes": len({f.mode for f in failures if f.mode is not None}),
    }


def modes(failures: list[ConfirmedFailure]) -> list[dict[str, Any]]:
    """The named failure modes: how many failures each, their re-runs pooled; most likely first."""
    by: dict[str, list[ConfirmedFailure]] = {}
    for f in failures:
        if f.mode is not None:
            by.setdefault(f.mode, []).append(f)
    out = []
    for mode, fs in by.items():
        rep = Reproduction(sum(f.reproduction.tries for f in fs), sum(f.reproduction.failures for f in fs))
        out.append({"mode": mode, "failures": len(fs), "ids": [f.id for f in fs], "reproduction": rep.to_dict()})
    return sorted(out, key=lambda m: (-m["reproduction"]["wilson95"][0], -m["failures"], m["mode"]))


@dataclass
class IterationRecord:
    """The per-iteration log line (all counts cumulative up to the end of the iteration)."""

    iteration: int
    samples: dict[str, int]
    plausibility_samples: int  # D samples of the checks (confirmation and reproduction re-runs)
    failures: int  # iterations that ended in a failure
    distinct_failures: int  # distinct failure scenarios found
    confirmed: int  # distinct confirmed failures (D state paths)
    fidelity: str  # fidelity in use at the end of the iteration
    converged: bool  # every pair of the trajectory was known
    failed: bool  # this iteration's trajectory ended in a failure
    confirmed_failure_states: int = 0  # distinct failure states among the confirmed failures
    confirmed_modes: int = 0  # distinct named modes among them
    rechecked: int = 0  # scenarios confirmed at this iteration by re-judging one found earlier


@dataclass
class SearchResult:
    algorithm: str
    iterations: int
    seed: int
    initial_state: State
    fidelities: list[str]
    samples: dict[str, int]
    plausibility_samples: int  # D samples of the checks: confirmation and reproduction re-runs
    scenarios: list[FailureScenario]
    failures: list[ConfirmedFailure]
    first_failure_high_fidelity_samples: int | None
    first_failure_iteration: int | None
    log: list[IterationRecord]
    first_failure_wall_s: float | None = None  # wall time from search start to the first confirmed failure
    check: dict[str, Any] = field(default_factory=dict)  # which check confirmed failures, with its settings
    reproduction_samples: int = 0  # of plausibility_samples: the reproduction re-runs
    simulators: list[dict[str, Any]] = field(default_factory=list)  # every fidelity's info as served, instances
    config: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    wall_time_s: float = 0.0
    stopped_early: bool = False
    error: str | None = None  # why the search stopped early, if something failed
    error_code: str | None = None  # that error's code (mfrl.protocol.errors; sets the exit code)
    stopped_on: str = "iterations"  # "iterations", "hf_budget", "lf_budget", "time_budget", "signal" or "error"
    hf_budget: int | None = None  # the budget of fidelity-D samples (search + checks), if any
    lf_budget: int | None = None  # the budget of samples of all lower fidelities together, if any
    time_budget_s: float | None = None  # the wall-clock budget of the search, if any

    @property
    def confirmed_scenarios(self) -> list[FailureScenario]:
        return [f for f in self.scenarios if f.confirmed]

    def ranked_failures(self) -> list[ConfirmedFailure]:
        """The confirmed failures, most likely first."""
        return sorted(self.failures, key=ConfirmedFailure.likelihood_order)

    def to_dict(self, *, with_log: bool = True) -> dict[str, Any]:
        out = {
            "algorithm": self.algorithm,
            "iterations": self.iterations,
            "seed": self.seed,
            "initial_state": list(self.initial_state),
            "fidelities": list(self.fidelities),
            "samples": dict(self.samples),
            "plausibility_samples": self.plausibility_samples,
            "reproduction_samples": self.reproduction_samples,
            "high_fidelity_samples_total": self.samples[self.fidelities[-1]] + self.plausibility_samples,
            "first_failure_high_fidelity_samples": self.first_failure_high_fidelity_samples,
            "first_failure_iteration": self.first_failure_iteration,
            "first_failure_wall_s": None if self.first_failure_wall_s is None else round(self.first_failure_wall_s, 4),
            "check": dict(self.check),
            "n_failures": len(self.failures),
            "diversity": failure_diversity(self.failures),
            "modes": modes(self.failures),
            "failures": [f.to_dict() for f in self.ranked_failures()],
            "n_scenarios": len(self.scenarios),
            "n_confirmed_scenarios": len(self.confirmed_scenarios),
            "scenario_diversity": diversity(self.scenarios),
            "scenarios": [f.to_dict() for f in self.scenarios],
            "stopped_early": self.stopped_early,
            "stopped_on": self.stopped_on,
            "hf_budget": self.hf_budget,
            "lf_budget": self.lf_budget,
            "time_budget_s": self.time_budget_s,
            "error": self.error,
            "error_code": self.error_code,
            "wall_time_s": round(self.wall_time_s, 4),
            "simulators": list(self.simulators),
            "config": self.config,
            "versions": self.versions,
        }
        if with_log:
            out["log"] = [asdict(r) for r in self.log]
        return out

    def comparable(self) -> dict[str, Any]:
        """The result without what legitimately differs between identical searches: timings, and
        where the simulators ran (the same search in-process and over Zenoh compares equal)."""
        d = self.to_dict()
        for key in NOT_COMPARED:
            d.pop(key)
        return d


NOT_COMPARED = ("wall_time_s", "first_failure_wall_s", "simulators")  # what ``comparable`` leaves out


def simulator_record(name: str, sim: Any) -> dict[str, Any]:
    """One fidelity as it served the run: its info, and the instances that answered (remote ones)."""
    info = sim.info()
    used = getattr(sim, "instances_used", None)
    return {"name": name, "simulator": info.name, "fidelity": info.fidelity, "kind": info.kind,
            "description": info.description, "version": getattr(info, "version", ""),
            "deterministic": info.deterministic, "discretization": info.discretization,
            "n_actions": info.n_actions, "reward_range": [info.reward_min, info.reward_max],
            "state_space": {"names": list(info.state_space.names), "low": list(info.state_space.low),
                            "high": list(info.state_space.high)},
            "instances": sorted(used()) if callable(used) else []}


def versions() -> dict[str, str]:
    """Versions of everything that could change a result."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in ("mfrl-falsify", "numpy", "msgpack", "msgspec", "eclipse-zenoh", "gymnasium", "highway-env"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
