"""A Gymnasium environment with discrete spaces, served as a generative ``Simulator``.

The learner asks ``sample(state, action, seed)`` for any state, in any order; a Gymnasium
environment only steps forward from wherever it is. Two ways to put it in a state:

* ``set-state`` (default when it works): toy-text environments (FrozenLake, CliffWalking,
  Taxi) keep their whole state in one attribute of the unwrapped environment, ``s``.
  ``sample`` sets ``env.unwrapped.s = state``, gives the environment a fresh ``np_random``
  seeded from ``seed`` (as ``env.reset(seed=seed)`` would), and calls the unwrapped
  ``step(action)``. Each call costs one step; any state in the observation space works.
* ``replay`` (the generic fallback): the adapter remembers, for each state it has handed
  out, how it got there: the reset seed and the (action, seed) steps since. ``sample``
  resets with that seed, replays the steps (reseeding ``np_random`` before every step), and
  then steps ``action`` with ``seed``. It needs no access to the environment's internals,
  but costs one step per replayed step, only serves states this process has produced
  (others are an ``InvalidRequest``: with several fidelities, serve each with set-state or
  give the learner states from this same service), and assumes that the observation is
  the whole state (different paths to one observation behave the same) and that the
  environment draws all its randomness from ``np_random``.

Both step the unwrapped environment: wrappers such as ``TimeLimit`` would count calls that
are not one episode (the learner enforces its own horizon). Observations ``Discrete``,
``MultiDiscrete`` or ``Tuple`` of ``Discrete`` become state tuples of ints; the action space
must be ``Discrete``.

Failure is a predicate of one step, configured by ``FailurePredicate``; a failure is always
terminal. Rewards can be reshaped for falsification (the learner maximises reward and the
environment's reward usually rewards the system under test, not its adversary):
``reward = failure_reward`` on a failure (if set), else ``reward_scale * env_reward``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfrl.protocol.errors import ConfigError, InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition

MODES = ("auto", "set-state", "replay")


@dataclass(frozen=True)
class FailurePredicate:
    """Which steps are failures of the system under test; any rule that holds makes one."""

    terminal_reward_below: float | None = None  # the episode ended with a reward below X
    reward_below: float | None = None  # any step with a reward below X
    info_key: str | None = None  # the step's info has a truthy value at KEY
    states: tuple[int, ...] = ()  # the next observation (Discrete) is one of these

    @property
    def empty(self) -> bool:
        return (self.terminal_reward_below is None and self.reward_below is None
                and self.info_key is None and not self.states)

    def __call__(self, next_state: State, reward: float, terminated: bool, info: dict[str, Any]) -> bool:
        return ((self.terminal_reward_below is not None and terminated and reward < self.terminal_reward_below)
                or (self.reward_below is not None and reward < self.reward_below)
                or (self.info_key is not None and bool(info.get(self.info_key)))
                or (bool(self.states) and len(next_state) == 1 and next_state[0] in self.states))


@dataclass(frozen=True)
class Preset:
    """What is known about a registered environment, used where the user says nothing."""

    failure: FailurePredicate
    reward_range: tuple[float, float] | None = None
    action_names: tuple[str, ...] = ()


PRESETS: dict[str, Preset] = {
    # FrozenLake: an episode ends in the goal (reward 1) or in a hole (reward 0).
    "FrozenLake-v1": Preset(FailurePredicate(terminal_reward_below=0.5), (0.0, 1.0), ("left", "down", "right", "up")),
    "FrozenLake8x8-v1": Preset(FailurePredicate(terminal_reward_below=0.5), (0.0, 1.0), ("left", "down", "right", "up")),
    # CliffWalking: a step into the cliff costs -100 (and sends the agent back to the start).
    "CliffWalking-v1": Preset(FailurePredicate(reward_below=-50.0), (-100.0, -1.0), ("up", "right", "down", "left")),
}


def _plain(value: Any) -> Any:
    """An info value as plain msgpack data (NumPy scalars and arrays become Python values)."""
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return repr(value)


class GymSimulator:
    """One Gymnasium environment as one fidelity (implements ``Simulator``)."""

    def __init__(
        self,
        env_id: str,
        env_kwargs: dict[str, Any] | None = None,
        *,
        name: str | None = None,
        fidelity: str = "default",
        mode: str = "auto",
        state_attr: str = "s",
        failure: FailurePredicate | dict[str, Any] | None = None,
        failure_reward: float | None = None,
        reward_scale: float = 1.0,
        reward_range: tuple[float, float] | None = None,
        action_names: tuple[str, ...] | None = None,
    ) -> None:
        try:
            import gymnasium as gym
            from gymnasium import spaces
            from gymnasium.utils import seeding
        except ImportError as e:
            raise ConfigError("serving a Gymnasium environment needs gymnasium: pip install 'mfrl-falsify[gym]'") from e
        if mode not in MODES:
            raise ConfigError(f"gym mode must be one of {MODES}, got {mode!r}")
        try:
            self.env = gym.make(env_id, **(env_kwargs or {}))
        except Exception as e:  # noqa: BLE001 - gymnasium raises several types for a bad id or kwargs
            raise ConfigError(f"cannot make the Gymnasium environment {env_id!r} with {env_kwargs or {}}: "
                              f"{type(e).__name__}: {e}") from e
        self._seeding = seeding
        if isinstance(failure, dict):
            try:
                failure = FailurePredicate(**{k: tuple(v) if k == "states" else v for k, v in failure.items()})
            except TypeError as e:
                raise ConfigError(f"bad failure predicate {failure}: {e}") from e
        self.unwrapped = self.env.unwrapped
        preset = PRESETS.get(env_id)
        self.failure = failure if failure is not None and not failure.empty else (preset.failure if preset else None)
        if self.failure is None:
            raise ConfigError(f"no failure predicate for {env_id!r}: give --failure-terminal-reward-below, "
                              "--failure-reward-below, --failure-info-key or --failure-states")
        self.failure_reward = None if failure_reward is None else float(failure_reward)
        self.reward_scale = float(reward_scale)

        act = self.env.action_space
        if not isinstance(act, spaces.Discrete):
            raise ConfigError(f"{env_id}: the action space must be Discrete, got {act}")
        self._action_start, n_actions = int(act.start), int(act.n)
        self._space, self._to_state = self._state_encoding(self.env.observation_space, spaces, env_id)

        rng = reward_range or (preset.reward_range if preset else None) or getattr(self.unwrapped, "reward_range", None)
        if rng is None or not all(math.isfinite(float(r)) for r in rng):
            raise ConfigError(f"{env_id}: the reward range is unknown; give --reward-min and --reward-max")
        lo, hi = sorted(self.reward_scale * float(r) for r in rng)
        if self.failure_reward is not None:
            lo, hi = min(lo, self.failure_reward), max(hi, self.failure_reward)
        names = action_names if action_names is not None else (preset.action_names if preset else ())
        self._info = SimulatorInfo(
            name=name or env_id, fidelity=fidelity, state_space=self._space, n_actions=n_actions,
            reward_min=lo, reward_max=hi, action_names=tuple(names) if len(names) == n_actions else (),
            description=f"Gymnasium {env_id} {env_kwargs or {}}",
        )

        self.env.reset(seed=0)  # toy-text environments create their state attribute on reset
        if mode == "auto":
            mode = "set-state" if (isinstance(self.env.observation_space, spaces.Discrete)
                                   and hasattr(self.unwrapped, state_attr)) else "replay"
        elif mode == "set-state" and not hasattr(self.unwrapped, state_attr):
            raise ConfigError(f"{env_id}: set-state mode needs the attribute {state_attr!r} on the unwrapped "
                              "environment; use --gym-mode replay")
        elif mode == "set-state" and not isinstance(self.env.observation_space, spaces.Discrete):
            raise ConfigError(f"{env_id}: set-state mode needs a Discrete observation space; use --gym-mode replay")
        self.mode, self.state_attr = mode, state_attr
        self._paths: dict[State, tuple[int, tuple[tuple[int, int], ...]]] = {}

    @staticmethod
    def _state_encoding(space: Any, spaces: Any, env_id: str) -> tuple[StateSpace, Any]:
        if isinstance(space, spaces.Discrete):
            lo = int(space.start)
            return StateSpace(("obs",), (lo,), (lo + int(space.n) - 1,)), lambda obs: (int(obs),)
        if isinstance(space, spaces.MultiDiscrete) and len(space.nvec.shape) == 1:
            start = np.asarray(getattr(space, "start", np.zeros_like(space.nvec)))
            low = tuple(int(s) for s in start)
            high = tuple(int(s + n - 1) for s, n in zip(start, space.nvec))
            return (StateSpace(tuple(f"obs{i}" for i in range(len(low))), low, high),
                    lambda obs: tuple(int(x) for x in obs))
        if isinstance(space, spaces.Tuple) and all(isinstance(s, spaces.Discrete) for s in space.spaces):
            low = tuple(int(s.start) for s in space.spaces)
            high = tuple(int(s.start + s.n - 1) for s in space.spaces)
            return (StateSpace(tuple(f"obs{i}" for i in range(len(low))), low, high),
                    lambda obs: tuple(int(x) for x in obs))
        raise ConfigError(f"{env_id}: the observation space must be Discrete, MultiDiscrete or a Tuple of "
                          f"Discrete, got {space}")

    # -- the Simulator protocol ------------------------------------------------------

    def info(self) -> SimulatorInfo:
        return self._info

    def reset(self, seed: int) -> State:
        obs, _ = self.unwrapped.reset(seed=seed)
        state = self._to_state(obs)
        if self.mode == "replay":
            self._paths.setdefault(state, (seed, ()))
        return state

    def sample(self, state: State, action: int, seed: int) -> Transition:
        if not self._space.contains(state):
            raise InvalidRequest(f"{self._info.name}: state {state!r} is not in the observation space "
                                 f"{list(zip(self._space.low, self._space.high))}")
        if type(action) is not int or not 0 <= action < self._info.n_actions:
            raise InvalidRequest(f"{self._info.name}: action {action!r} is not an int in [0, {self._info.n_actions - 1}]")
        u = self.unwrapped
        if self.mode == "set-state":
            setattr(u, self.state_attr, state[0])
            path: tuple[tuple[int, int], ...] = ()
        else:
            if state not in self._paths:
                raise InvalidRequest(f"{self._info.name}: state {state} was never produced by this service "
                                     "(replay mode only samples states it has handed out)")
            reset_seed, path = self._paths[state]
            u.reset(seed=reset_seed)
            for a, z in path:
                u.np_random = self._seeding.np_random(z)[0]
                u.step(self._action_start + a)
        u.np_random = self._seeding.np_random(seed)[0]
        obs, env_reward, terminated, _truncated, env_info = u.step(self._action_start + action)
        next_state = self._to_state(obs)
        env_reward = float(env_reward)
        info = {str(k): _plain(v) for k, v in env_info.items()}
        failure = bool(self.failure(next_state, env_reward, bool(terminated), info))
        reward = self.failure_reward if failure and self.failure_reward is not None else self.reward_scale * env_reward + 0.0  # no -0.0
        if self.mode == "replay":
            self._paths.setdefault(next_state, (self._paths[state][0], (*path, (action, seed))))
        return Transition(next_state, float(reward), bool(terminated) or failure, failure, info)
