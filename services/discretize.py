"""Continuous observations as cells: the declared abstraction between a simulator and the learner.

The learner's states are tuples of ints; a simulator whose observations are real vectors
maps each observation to a *cell* with a ``Discretizer``, which the service declares in
its info (``discretization``), so that what the learner's model is over is never implicit:

* ``Bins(low, high, bins)``: per dimension, ``bins[i]`` equal-width cells over
  ``[low[i], high[i]]``; cell ``k`` holds ``low + k*w <= x < low + (k+1)*w`` and the last
  cell also holds ``x == high``. An observation outside the bounds is **clipped** to the
  first or last cell, and the step's info says so (``obs_clipped: true``).
* a user function ``module:function``: any callable with a ``state_space`` attribute (a
  ``StateSpace``), mapping an observation to a tuple of ints within it.

``parse_discretization("LOW:HIGH:N,LOW:HIGH:N,...")`` or ``("module:function")`` builds
one from the command line (``--discretize``); ``as_discretizer`` also takes a config's forms:
that string, or a list with one ``[LOW, HIGH, N]`` (or ``"LOW:HIGH:N"``) per dimension.
"""
from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mfrl.protocol.discretization import learner_bins
from mfrl.protocol.errors import ConfigError, InvalidRequest, SimulatorError
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, State, StateSpace, Transition, end_episode


@runtime_checkable
class Discretizer(Protocol):
    """Maps an observation to a cell: ``(cell, clipped)``; ``describe()`` is what info reports."""

    state_space: StateSpace

    def cell(self, obs: Any) -> tuple[State, bool]:
        ...

    def describe(self) -> dict[str, Any]:
        ...


class Bins:
    """Equal-width bins per dimension over declared bounds; out-of-range values are clipped."""

    def __init__(self, low: list[float], high: list[float], bins: list[int]) -> None:
        if not (len(low) == len(high) == len(bins)) or not low:
            raise ConfigError(f"discretization: low, high and bins need the same, non-zero length, got "
                              f"{len(low)}, {len(high)}, {len(bins)}")
        for i, (lo, hi, n) in enumerate(zip(low, high, bins)):
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
                raise ConfigError(f"discretization: dimension {i} needs finite bounds with low < high, got [{lo}, {hi}]")
            if type(n) is not int or n < 1:
                raise ConfigError(f"discretization: dimension {i} needs a whole number of bins >= 1, got {n!r}")
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.bins = np.asarray(bins, dtype=np.int64)
        self.state_space = StateSpace(tuple(f"cell{i}" for i in range(len(bins))), (0,) * len(bins),
                                      tuple(int(n) - 1 for n in bins))

    def cell(self, obs: Any) -> tuple[State, bool]:
        x = np.asarray(obs, dtype=np.float64).reshape(-1)
        if x.shape[0] != self.bins.shape[0]:
            raise SimulatorError(f"discretization: an observation of {x.shape[0]} values, expected {self.bins.shape[0]}")
        if not np.all(np.isfinite(x)):
            raise SimulatorError(f"discretization: the observation {x.tolist()} is not finite")
        clipped = bool(np.any(x < self.low) or np.any(x > self.high))
        k = np.floor((x - self.low) / (self.high - self.low) * self.bins).astype(np.int64)
        k = np.clip(k, 0, self.bins - 1)
        return tuple(int(v) for v in k), clipped

    def describe(self) -> dict[str, Any]:
        return {"method": "bins", "low": self.low.tolist(), "high": self.high.tolist(),
                "bins": self.bins.tolist(), "out_of_range": "clip"}

    @classmethod
    def from_description(cls, d: dict[str, Any]) -> "Bins":
        """The bins an ``info.discretization`` of method ``bins`` declares (ConfigError if malformed)."""
        if d.get("method") != "bins":
            raise ConfigError(f"discretization: method {d.get('method')!r} is not 'bins'")
        try:
            return cls([float(x) for x in d["low"]], [float(x) for x in d["high"]], list(d["bins"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"discretization {d}: needs lists low, high and bins ({type(e).__name__}: {e})") from None


class FunctionDiscretizer:
    """A user function ``obs -> tuple of ints`` with a ``state_space`` attribute."""

    def __init__(self, fn: Any, spec: str = "") -> None:
        space = getattr(fn, "state_space", None)
        if not isinstance(space, StateSpace):
            raise ConfigError(f"discretization {spec or fn!r}: the function needs a state_space attribute "
                              "(a mfrl.protocol.simulator.StateSpace) declaring its cells")
        self.fn, self.spec, self.state_space = fn, spec, space

    def cell(self, obs: Any) -> tuple[State, bool]:
        out = self.fn(obs)
        try:
            state = tuple(int(v) for v in out)
        except (TypeError, ValueError):
            raise SimulatorError(f"discretization {self.spec}: returned {out!r}, not a tuple of ints") from None
        if not self.state_space.contains(state):
            raise SimulatorError(f"discretization {self.spec}: returned {state}, outside its declared state space "
                                 f"{list(zip(self.state_space.low, self.state_space.high))}")
        return state, False

    def describe(self) -> dict[str, Any]:
        return {"method": "function", "function": self.spec}


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_BIN = re.compile(rf"^\s*({_NUMBER})\s*:\s*({_NUMBER})\s*:\s*(\d+)\s*$")


def parse_discretization(text: str) -> Discretizer:
    """``"LOW:HIGH:N,LOW:HIGH:N,..."`` (one triple per dimension) or ``"module:function"``."""
    parts = [p for p in text.split(",")]
    matches = [_BIN.match(p) for p in parts]
    if all(matches):
        return Bins([float(m.group(1)) for m in matches], [float(m.group(2)) for m in matches],  # type: ignore[union-attr]
                    [int(m.group(3)) for m in matches])  # type: ignore[union-attr]
    if any(c.isdigit() for c in text.split(":")[0][:1]) or text.strip().startswith("-"):
        bad = [p for p, m in zip(parts, matches) if not m]
        raise ConfigError(f"--discretize {text!r}: {bad[0]!r} is not LOW:HIGH:BINS (e.g. -1.2:0.6:12)")
    from mfrl.services.specs import import_spec

    fn = import_spec(text, "--discretize")
    if isinstance(fn, Discretizer):
        return fn  # a ready discretizer object
    return FunctionDiscretizer(fn, text)


DISCRETIZE_FORMS = ('"LOW:HIGH:BINS,..." (one triple per dimension), "module:function", '
                    "or a list with one [LOW, HIGH, BINS] per dimension")


def as_discretizer(value: Any, what: str = "discretize") -> Discretizer:
    """A discretizer from any of its forms: a ``Discretizer``, a string ``parse_discretization``
    reads, or (a TOML or JSON config) a list with one ``[LOW, HIGH, BINS]`` or ``"LOW:HIGH:BINS"``
    per dimension. Anything else is a ConfigError that names the forms."""
    if isinstance(value, Discretizer):
        return value
    if isinstance(value, str):
        return parse_discretization(value)
    if isinstance(value, (list, tuple)) and value:
        if all(isinstance(d, str) for d in value):
            return parse_discretization(",".join(value))
        low, high, bins = [], [], []
        for i, d in enumerate(value):
            if not (isinstance(d, (list, tuple)) and len(d) == 3
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d)):
                raise ConfigError(f"{what}: dimension {i} is {d!r}, not [LOW, HIGH, BINS]; give {DISCRETIZE_FORMS}")
            if not float(d[2]).is_integer():
                raise ConfigError(f"{what}: dimension {i} needs a whole number of bins, got {d[2]!r}")
            low.append(float(d[0]))
            high.append(float(d[1]))
            bins.append(int(d[2]))
        return Bins(low, high, bins)
    raise ConfigError(f"{what}: {value!r} is not a discretisation; give {DISCRETIZE_FORMS}")


class Binned:
    """An episodic simulator whose ``begin``/``step`` give observation vectors, seen as one whose
    states are cells: the one way observations become cells, wherever it runs.

    * a plug-in or a Python service wraps its simulator: ``Binned(MySim(), Bins(...))`` (its
      info then declares the cells as ``state_space`` and ``discretization``, ``binned_by``
      ``"service"``); ``mfrl-sim serve --plugin M:C --discretize ...`` does this;
    * the learner wraps a remote service whose info says ``binned_by: "learner"``
      (``Binned.for_learner``): the service sends observations, the learner bins them.

    Episodes begin from the seed's scene (a cell cannot be set as a start); an observation out
    of the bounds is clipped and the step's info says ``obs_clipped: true``.
    """

    def __init__(self, sim: Any, discretizer: Discretizer, *, binned_by: str = "service") -> None:
        inner = sim.info()
        if inner.kind != EPISODIC:
            raise ConfigError(f"{inner.name}/{inner.fidelity}: binning observations needs an episodic simulator "
                              f"(begin/step), this one is {inner.kind}")
        self.sim, self.discretizer = sim, discretizer
        self._info = dataclasses.replace(inner, state_space=discretizer.state_space,
                                         discretization={**discretizer.describe(), "binned_by": binned_by})

    @classmethod
    def for_learner(cls, sim: Any) -> Any:
        """``sim`` as the learner sees it: binned here if its info leaves binning to the learner,
        else unchanged. The service's own ``state_space`` (the cells' ranges) is kept."""
        info = sim.info()
        if not learner_bins(info):
            return sim
        binned = cls(sim, Bins.from_description(info.discretization), binned_by="learner")
        binned._info = dataclasses.replace(binned._info, state_space=info.state_space)
        return binned

    def info(self) -> SimulatorInfo:
        return self._info

    def begin(self, initial_state: State | None, seed: int) -> State:
        if initial_state is not None:
            raise InvalidRequest(f"{self._info.name}/{self._info.fidelity}: its observations are binned, so a "
                                 "cell cannot be an initial state; begin with none (the scene the seed draws)")
        cell, _ = self.discretizer.cell(self.sim.begin(None, seed))
        return cell

    def step(self, action: int, seed: int) -> Transition:
        t = self.sim.step(action, seed)
        cell, clipped = self.discretizer.cell(t.next_state)
        return Transition(cell, t.reward, t.terminal, t.failure, {**t.info, "obs_clipped": True} if clipped else t.info)

    def end(self) -> None:
        end_episode(self.sim)

    def close(self) -> None:
        close = getattr(self.sim, "close", None)
        if close is not None:
            close()

    def __getattr__(self, name: str) -> Any:  # instances_used, stats, ... of the wrapped simulator
        if name == "sim":
            raise AttributeError(name)
        return getattr(self.sim, name)


class LeftToLearner:
    """An episodic simulator whose observations a service sends raw, declaring the bins the learner
    applies (``binned_by: "learner"``; its ``state_space`` the cells' ranges): for a Python service
    that wants the learner to bin (``mfrl-sim serve --plugin M:C --discretize ... --binned-by learner``),
    as a service in another language would. The learner's side is ``Binned.for_learner``."""

    def __init__(self, sim: Any, bins: Bins) -> None:
        inner = sim.info()
        if inner.kind != EPISODIC:
            raise ConfigError(f"{inner.name}/{inner.fidelity}: leaving binning to the learner needs an episodic "
                              f"simulator (begin/step), this one is {inner.kind}")
        if not isinstance(bins, Bins):
            raise ConfigError("the learner applies bins only (LOW:HIGH:BINS per dimension), not a function")
        self.sim = sim
        self._info = dataclasses.replace(inner, state_space=bins.state_space,
                                         discretization={**bins.describe(), "binned_by": "learner"})

    def info(self) -> SimulatorInfo:
        return self._info

    def begin(self, initial_state: State | None, seed: int) -> Any:
        return self.sim.begin(initial_state, seed)

    def step(self, action: int, seed: int) -> Transition:
        return self.sim.step(action, seed)

    def end(self) -> None:
        end_episode(self.sim)
