"""A Gymnasium environment served as one fidelity: episodic by default, set-state when asked.

* ``episodic`` (the default, for every environment): the adapter is an
  ``EpisodicSimulator``. ``begin(initial_state, seed)`` is ``env.reset(seed=seed)`` of the
  environment as ``gym.make`` returns it, *with its wrappers* (and ``wrapper``'s, if one is
  given); ``step(action, seed)`` reseeds the environment's ``np_random`` from ``seed`` and
  calls the wrapped ``env.step``. Nothing is assumed about the environment's internals;
  the same begin seed and (action, seed) steps give the same episode if the environment
  draws its randomness from ``np_random`` (``mfrl-sim check`` tests it). An episode can only
  start where the environment's reset puts it: an ``initial_state`` that the reset does
  not give is an ``InvalidRequest``. A truncation (``TimeLimit``) ends the episode
  (``info["truncated"]``).
* ``set-state`` (only when asked; ``auto`` picks it for the environments in
  ``SET_STATE_SAFE``): a generative ``Simulator`` for the toy-text environments that keep
  their state in one attribute of the unwrapped environment (``s``). ``sample`` resets the
  wrapped environment (so wrappers start afresh), sets ``env.unwrapped.s = state``, reseeds
  ``np_random`` from ``seed`` and steps the wrapped environment. It trusts that the
  observation is the whole state; ``hidden_state_problems`` (run by ``mfrl-sim check``)
  compares its transitions with the same steps reached through an episode and reports
  where they differ (Taxi with ``fickle_passenger`` does: its passenger's fickleness is
  drawn at reset and not in the observation).

Observations ``Discrete``, ``MultiDiscrete`` or ``Tuple`` of ``Discrete`` become state tuples
of ints; others (``Box``) need a declared discretisation (services/discretize.py), which
the info reports. The action space must be ``Discrete``.

Failure is a predicate of one step, configured by ``FailurePredicate``; a failure is always
terminal. Rewards can be reshaped for falsification (the learner maximises reward and the
environment's reward usually rewards the system under test, not its adversary):
``reward = failure_reward`` on a failure (if set), else ``reward_scale * env_reward``. The
presets of ``PRESETS`` (failure rule, reward range, action names) apply to the registered
environment only, not when a ``wrapper`` changes it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from mfrl.protocol.errors import ConfigError, InvalidRequest
from mfrl.protocol.simulator import EPISODIC, GENERATIVE, SimulatorInfo, State, StateSpace, Transition
from mfrl.services.discretize import Discretizer, as_discretizer

MODES = ("episodic", "set-state", "auto")
# environments whose observation is their whole state (no hidden variable), with the
# gym.make keyword arguments that would add one
SET_STATE_SAFE: dict[str, tuple[str, ...]] = {
    "FrozenLake-v1": (), "FrozenLake8x8-v1": (), "CliffWalking-v1": (), "Taxi-v4": ("fickle_passenger",),
}


NEVER_KEY = "\0mfrl: never"  # an info key no environment sets: a failure rule that never holds


@dataclass(frozen=True)
class FailurePredicate:
    """Which steps are failures of the system under test; any rule that holds makes one."""

    terminal_reward_below: float | None = None  # the episode ended with a reward below X
    reward_below: float | None = None  # any step with a reward below X
    info_key: str | None = None  # the step's info has a truthy value at KEY
    states: tuple = ()  # the next state is one of these (tuples of ints; plain ints for one-component states)

    @property
    def empty(self) -> bool:
        return (self.terminal_reward_below is None and self.reward_below is None
                and self.info_key is None and not self.states)

    def for_dim(self, dim: int) -> "FailurePredicate":
        """The predicate with ``states`` as tuples of ``dim`` ints (ConfigError if they are not)."""
        out: list[tuple[int, ...]] = []
        for s in self.states:
            if isinstance(s, (int, np.integer)):
                if dim != 1:
                    raise ConfigError(f"failure states: {s} is one int, but a state has {dim} components; give "
                                      f"each state as {dim} comma-separated ints, states apart: \"1,2 3,4\"")
                out.append((int(s),))
            else:
                state = tuple(int(x) for x in s)
                if len(state) == 1 and dim == 1 or len(state) == dim:
                    out.append(state)
                elif dim == 1:
                    out.extend((x,) for x in state)  # "3,5,7" for one-component states: three states
                else:
                    raise ConfigError(f"failure states: {list(state)} has {len(state)} components, a state has {dim}")
        return FailurePredicate(self.terminal_reward_below, self.reward_below, self.info_key, tuple(out))

    def __call__(self, next_state: State, reward: float, terminated: bool, info: dict[str, Any]) -> bool:
        return self.rule(next_state, reward, terminated, info) is not None

    def rule(self, next_state: State, reward: float, terminated: bool, info: dict[str, Any]) -> str | None:
        """The first rule that makes this step a failure, as the failure's mode (None: no failure)."""
        if self.terminal_reward_below is not None and terminated and reward < self.terminal_reward_below:
            return f"terminal reward below {self.terminal_reward_below:g}"
        if self.reward_below is not None and reward < self.reward_below:
            return f"reward below {self.reward_below:g}"
        if self.info_key is not None and bool(info.get(self.info_key)):
            return f"info {self.info_key}"
        if self.states and next_state in self.states:
            return f"state {list(next_state)}"
        return None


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


def gymnasium_version() -> str:
    """The installed gymnasium version (results record it)."""
    from importlib import metadata

    try:
        return metadata.version("gymnasium")
    except metadata.PackageNotFoundError:
        return "not installed"


class GymSimulator:
    """One Gymnasium environment as one fidelity (an ``EpisodicSimulator``, or with
    ``mode="set-state"`` a generative ``Simulator``)."""

    def __init__(
        self,
        env_id: str,
        env_kwargs: dict[str, Any] | None = None,
        *,
        name: str | None = None,
        fidelity: str = "default",
        mode: str = "episodic",
        state_attr: str = "s",
        failure: FailurePredicate | dict[str, Any] | None = None,
        failure_reward: float | None = None,
        reward_scale: float = 1.0,
        reward_range: tuple[float, float] | None = None,
        action_names: tuple[str, ...] | None = None,
        wrapper: Callable[[Any], Any] | str | None = None,
        discretize: Discretizer | str | list[Any] | None = None,
    ) -> None:
        """``wrapper`` and ``discretize`` may also be given as their command-line strings
        (``module:function``; ``LOW:HIGH:BINS,...``), as a campaign config does; ``discretize``
        also as a list with one ``[LOW, HIGH, BINS]`` per dimension (services/discretize.py)."""
        try:
            import gymnasium as gym
            from gymnasium import spaces
            from gymnasium.utils import seeding
        except ImportError as e:
            raise ConfigError("serving a Gymnasium environment needs gymnasium: pip install 'mfrl-falsify[gym]'") from e
        if mode not in MODES:
            raise ConfigError(f"gym mode must be one of {MODES}, got {mode!r}")
        if isinstance(wrapper, str):
            from mfrl.services.specs import load_callable

            wrapper = load_callable(wrapper, "wrapper")
        if discretize is not None:
            discretize = as_discretizer(discretize)
        self._args = dict(env_id=env_id, env_kwargs=env_kwargs, name=name, fidelity=fidelity, state_attr=state_attr,
                          failure=failure, failure_reward=failure_reward, reward_scale=reward_scale,
                          reward_range=reward_range, action_names=action_names, wrapper=wrapper, discretize=discretize)
        try:
            env = gym.make(env_id, **(env_kwargs or {}))
        except Exception as e:  # noqa: BLE001 - gymnasium raises several types for a bad id or kwargs
            raise ConfigError(f"cannot make the Gymnasium environment {env_id!r} with {env_kwargs or {}}: "
                              f"{type(e).__name__}: {e}") from e
        if wrapper is not None:
            try:
                env = wrapper(env)
            except Exception as e:  # noqa: BLE001
                raise ConfigError(f"the wrapper {wrapper!r} failed on {env_id}: {type(e).__name__}: {e}") from e
        self.env = env
        self._seeding = seeding
        if isinstance(failure, dict):
            try:
                failure = FailurePredicate(**{k: tuple(v) if k == "states" else v for k, v in failure.items()})
            except TypeError as e:
                raise ConfigError(f"bad failure predicate {failure}: {e}") from e
        self.unwrapped = self.env.unwrapped
        preset = PRESETS.get(env_id) if wrapper is None else None  # a wrapper may change rewards and endings
        chosen = failure if failure is not None and not failure.empty else (preset.failure if preset else None)
        if chosen is None:
            raise ConfigError(f"no failure predicate for {env_id!r}: give --failure-terminal-reward-below, "
                              "--failure-reward-below, --failure-info-key or --failure-states")
        self.failure_reward = None if failure_reward is None else float(failure_reward)
        self.reward_scale = float(reward_scale)

        act = self.env.action_space
        if not isinstance(act, spaces.Discrete):
            raise ConfigError(f"{env_id}: the action space must be Discrete, got {act}")
        self._action_start, n_actions = int(act.start), int(act.n)
        self.discretize = discretize
        if discretize is not None:
            self._space = discretize.state_space
        else:
            self._space, self._encode = self._state_encoding(self.env.observation_space, spaces, env_id)
        self.failure = chosen.for_dim(self._space.dim)

        rng = reward_range or (preset.reward_range if preset else None) or (
            getattr(self.unwrapped, "reward_range", None) if wrapper is None else None)
        if rng is None or not all(math.isfinite(float(r)) for r in rng):
            raise ConfigError(f"{env_id}: the reward range is unknown (Gymnasium >= 1.0 does not declare one); "
                              "give --reward-min and --reward-max")
        lo, hi = sorted(self.reward_scale * float(r) for r in rng)
        if self.failure_reward is not None:
            lo, hi = min(lo, self.failure_reward), max(hi, self.failure_reward)

        self.env.reset(seed=0)  # toy-text environments create their state attribute on reset
        if mode == "auto":
            safe = env_id in SET_STATE_SAFE and wrapper is None and discretize is None and not any(
                (env_kwargs or {}).get(k) for k in SET_STATE_SAFE[env_id])
            mode = "set-state" if safe else "episodic"
        if mode == "set-state":
            if not hasattr(self.unwrapped, state_attr) or not isinstance(self.env.observation_space, spaces.Discrete):
                raise ConfigError(f"{env_id}: set-state mode needs a Discrete observation space and the attribute "
                                  f"{state_attr!r} on the unwrapped environment; serve it episodic (the default)")
            if discretize is not None:
                raise ConfigError(f"{env_id}: set-state mode cannot set a cell; serve it episodic (the default)")
        self.mode, self.state_attr = mode, state_attr
        names = action_names if action_names is not None else (preset.action_names if preset else ())
        self._info = SimulatorInfo(
            name=name or env_id, fidelity=fidelity, state_space=self._space, n_actions=n_actions,
            reward_min=lo, reward_max=hi, action_names=tuple(names) if len(names) == n_actions else (),
            description=f"Gymnasium {gymnasium_version()} {env_id} {env_kwargs or {}} ({mode})",
            kind=EPISODIC if mode == "episodic" else GENERATIVE,
            discretization=None if discretize is None else discretize.describe(),
        )
        self._open = False  # an episode is open (episodic mode)

    @staticmethod
    def _state_encoding(space: Any, spaces: Any, env_id: str) -> tuple[StateSpace, Callable[[Any], State]]:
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
        raise ConfigError(f"{env_id}: the observation space {space} is not Discrete, MultiDiscrete or a Tuple of "
                          "Discrete: give a discretisation (--discretize LOW:HIGH:BINS,... or module:function)")

    def _observe(self, obs: Any, info: dict[str, Any]) -> State:
        if self.discretize is None:
            return self._encode(obs)
        state, clipped = self.discretize.cell(obs)
        if clipped:
            info["obs_clipped"] = True
        return state

    def _transition(self, result: tuple, episodic: bool) -> Transition:
        obs, env_reward, terminated, truncated, env_info = result
        info = {str(k): _plain(v) for k, v in env_info.items()}
        next_state = self._observe(obs, info)
        env_reward = float(env_reward)
        mode = self.failure.rule(next_state, env_reward, bool(terminated), info)
        failure = mode is not None
        if failure and "mode" not in info:  # the environment's own mode, if it gives one, wins
            info["mode"] = mode
        reward = self.failure_reward if failure and self.failure_reward is not None else self.reward_scale * env_reward + 0.0  # no -0.0
        terminal = bool(terminated) or failure
        if episodic and truncated and not terminal:
            info["truncated"] = True
            terminal = True  # the environment cannot go on
        return Transition(next_state, float(reward), terminal, failure, info)

    def _check_action(self, action: Any) -> None:
        if type(action) is not int or not 0 <= action < self._info.n_actions:
            raise InvalidRequest(f"{self._info.name}: action {action!r} is not an int in [0, {self._info.n_actions - 1}]")

    def _reseed(self, seed: int) -> None:
        self.unwrapped.np_random = self._seeding.np_random(seed)[0]

    # -- both kinds ----------------------------------------------------------------------

    def info(self) -> SimulatorInfo:
        return self._info

    # -- the EpisodicSimulator protocol (mode episodic) ----------------------------------

    def begin(self, initial_state: State | None, seed: int) -> State:
        self._open = False
        obs, info = self.env.reset(seed=seed)
        state = self._observe(obs, dict(info))
        if initial_state is not None and tuple(initial_state) != state:
            raise InvalidRequest(f"{self._info.name}: an episode cannot start in {list(initial_state)}: the "
                                 f"environment's reset (seed {seed}) puts it in {list(state)}, and an episodic "
                                 "environment starts only where its reset puts it")
        self._open = True
        return state

    def step(self, action: int, seed: int) -> Transition:
        self._check_action(action)
        if not self._open:
            raise InvalidRequest(f"{self._info.name}: no open episode (begin one; the last step may have been terminal)")
        self._reseed(seed)
        t = self._transition(self.env.step(self._action_start + action), episodic=True)
        self._open = not t.terminal
        return t

    def end(self) -> None:
        self._open = False

    # -- the Simulator protocol (mode set-state) -------------------------------------------

    def reset(self, seed: int) -> State:
        obs, info = self.env.reset(seed=seed)
        return self._observe(obs, dict(info))

    def sample(self, state: State, action: int, seed: int) -> Transition:
        if self.mode != "set-state":
            raise InvalidRequest(f"{self._info.name}: sample needs set-state mode; this environment is served episodic")
        if not self._space.contains(state):
            raise InvalidRequest(f"{self._info.name}: state {state!r} is not in the observation space "
                                 f"{list(zip(self._space.low, self._space.high))}")
        self._check_action(action)
        self.env.reset(seed=seed)  # wrappers (TimeLimit, ...) start afresh
        setattr(self.unwrapped, self.state_attr, state[0])
        self._reseed(seed)
        return self._transition(self.env.step(self._action_start + action), episodic=False)

    # -- hidden state ----------------------------------------------------------------------

    def sibling(self, mode: str, **changes: Any) -> "GymSimulator":
        """A fresh environment made the same way (but for ``changes``), in ``mode``."""
        return GymSimulator(**{**self._args, **changes}, mode=mode)  # type: ignore[arg-type]

    def hidden_state_problems(self, episodes: int = 20, seed: int = 0, max_steps: int = 200) -> tuple[int, list[str]]:
        """Compare set-state transitions with the same steps reached through an episode.

        Returns (checks, problems); a problem names an observation, action and seed for
        which the two differ: the observation is not the whole state, and set-state mode
        would serve wrong transitions. Nothing to compare when set-state does not apply.
        Both sides are compared without the failure rule (one that never holds), so the
        episodes run as long as the environment's own do, whatever rule this simulator has:
        hidden state that shows only late in an episode (Taxi's fickle passenger changes its
        mind after the first move with it) is reached even when the rule ends episodes early.
        """
        never = {"failure": FailurePredicate(info_key=NEVER_KEY), "failure_reward": None}
        try:
            by_state = self.sibling("set-state", **never)
        except ConfigError:
            return 0, []
        episode = self.sibling("episodic", **never)
        rng = np.random.default_rng(seed)
        checks, problems = 0, []
        for k in range(episodes):
            s = episode.begin(None, seed + k)
            for _ in range(max_steps):
                a, z = int(rng.integers(self._info.n_actions)), int(rng.integers(2**62))
                through = episode.step(a, z)
                direct = by_state.sample(s, a, z)
                checks += 1
                ended = through.terminal and not through.info.get("truncated")
                if (through.next_state, through.reward, through.failure, ended) != (
                        direct.next_state, direct.reward, direct.failure, direct.terminal):
                    problems.append(
                        f"hidden state: from {list(s)} with action {a} and seed {z}, the episode (begin seed {seed + k}) "
                        f"gives {list(through.next_state)} (reward {through.reward}) but set-state gives "
                        f"{list(direct.next_state)} (reward {direct.reward}): the observation is not the whole "
                        "state; serve this environment episodic (the default)")
                    if len(problems) >= 5:
                        return checks, problems
                if through.terminal:
                    break
                s = through.next_state
        return checks, problems
