"""highway-env as a two-fidelity falsification scenario: an adversary car against a rule-based ego.

The system under test is the *ego*: highway-env's own rule-based driver, an ``IDMVehicle``
(IDM car following, MOBIL lane changes). The learner drives the *adversary*, one nearby
car, with highway-env's discrete meta-actions (lane left, idle, lane right, faster,
slower; one decision per simulated second). A few other cars (traffic) drive by IDM/MOBIL.

**Failure**: the ego is in a collision *and the ego is at fault* (``at_fault``):

* side by side (longitudinal offset under half a car length): whoever is changing lanes
  is at fault (both, if both are);
* otherwise the rear car is at fault (it hit the other from behind), unless the front
  car cut in with no gap: within the last 3 s it started a lane change into the rear
  car's lane with a time headway (gap / rear speed) below ``cut_in_headway_s`` (default
  1 s), in which case the front car is at fault. A lane change begun alongside a car of the
  target lane (less than a car length ahead of it) is a cut-in with no gap for that car,
  whichever of the two is ahead at contact.

So an adversary that rams the ego from behind, or cuts in front of it with no room to
react, is not a failure of the ego (a collision it causes ends the episode with
``ram_penalty``); the ego hitting the adversary from behind after a cut-in it had room
for, or the ego changing lanes into it, is. A collision of the ego with traffic is judged
by the same rule.

**States** are cells of a declared discretisation of the continuous scene
(``STATE_DIMENSIONS``): the ego's lane, the adversary's lane, the adversary's
longitudinal offset from the ego (``dx``, metres), its speed minus the ego's (``dv``),
and the ego's speed. Values outside the bounds fall in the edge bins.

**Contacts** are overlaps of the two cars' bodies. (highway-env also crashes a pair that
would overlap within one simulation step at constant velocity: a window three times wider
at 5 Hz than at 15 Hz, in which a lane change that the other car aborts in time becomes a
crash - at 5 Hz most "failures" were such near misses. Not here.) Every IDM/MOBIL car decides
on lane changes once a second at any frequency (``_on_the_second``).

**Fidelities**: ``low`` simulates at 5 Hz with deterministic traffic (every driver keeps its
start speed); ``high`` at 15 Hz with stochastic traffic: the traffic's start positions
jittered (+-``start_jitter`` m, from the begin seed), each traffic driver drawn at the
episode's first step (a target speed +-``driver_variation`` m/s around its start speed and an
IDM exponent in highway-env's ``DELTA_RANGE``, from that step's seed), and every step a target
speed for that decision of the driver's +-``traffic_speed_noise`` m/s (from the step's seed;
noise around the driver's speed, not a random walk). All randomness comes from the seeds. The
traffic: a slow car (20 m/s) 35 m ahead of the ego in its lane, which the ego wants to
overtake, and the others in the other lanes, 80 m or more ahead and 120 m or more behind.

highway-env cannot be put into an arbitrary scene mid-episode, so this simulator is
*episodic* (``info().kind == "episodic"``): ``begin(initial_state, seed)`` builds the
scene of an initial cell (the cell centre; traffic at fixed or seeded slots) and
``step(action, seed)`` advances it one decision; the learner replays trajectories at a
fidelity switch (learner/episodes.py). Needs ``pip install 'mfrl-falsify[highway]'``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from mfrl.protocol.errors import ConfigError, InvalidRequest
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, State, StateSpace, Transition

FIDELITIES = ("low", "high")
ACTION_NAMES = ("lane_left", "idle", "lane_right", "faster", "slower")  # highway-env's DiscreteMetaAction order
SIMULATION_HZ = {"low": 5, "high": 15}
HIGH_NOISE = {"driver_variation": 1.0, "traffic_speed_noise": 0.5, "start_jitter": 1.0}  # defaults [m/s, m/s, m]
CAR_LENGTH = 5.0  # highway-env's Vehicle.LENGTH [m]
EGO_TIMER = 0.4  # the ego's first lane-change decision at t = 0.6 s, then every second (a multiple of 1/5 and 1/15 s)
TRAFFIC_TIMERS = (0.2, 0.6, 0.8, 0.4, 0.2, 0.6)  # the same for traffic, staggered (not 0: highway-env reads 0 as unset)
LEAD_GAP = 35.0  # the slow car ahead of the ego [m]
CUT_IN_WINDOW_S = 3.0  # a lane change into a lane counts as a cut-in there for this long (a change takes 2-3 s)


@dataclass(frozen=True)
class Dimension:
    """One discretised quantity: ``bins`` equal bins over [low, high]; outside values go to the edge bins."""

    name: str
    low: float
    high: float
    bins: int

    def cell(self, value: float) -> int:
        if not math.isfinite(value):
            raise ValueError(f"{self.name}: not a finite value: {value}")
        k = math.floor((value - self.low) / (self.high - self.low) * self.bins)
        return min(max(k, 0), self.bins - 1)

    def centre(self, k: int) -> float:
        return self.low + (k + 0.5) * (self.high - self.low) / self.bins


def state_dimensions(lanes: int) -> tuple[Dimension, ...]:
    """The declared discretisation of the scene (see the module docstring)."""
    return (
        Dimension("ego_lane", -0.5, lanes - 0.5, lanes),
        Dimension("adv_lane", -0.5, lanes - 0.5, lanes),
        Dimension("dx", -40.0, 40.0, 16),
        Dimension("dv", -10.0, 10.0, 4),
        Dimension("ego_speed", 15.0, 35.0, 4),
    )


def at_fault(ego: dict[str, float], other: dict[str, float], cut_in_headway_s: float = 1.0) -> tuple[bool, bool]:
    """(ego at fault, other at fault) for a collision, from the two cars' records at contact.

    Each record has ``x`` (longitudinal position), ``changing`` (1 while a lane change is
    in progress) and ``cut_in_headway`` (the time headway, in seconds, that the car behind
    it had when this car's latest lane change into the *other* car's lane began, if that
    was less than ``CUT_IN_WINDOW_S`` ago; ``inf`` otherwise).
    """
    dx = float(other["x"] - ego["x"])
    if abs(dx) < CAR_LENGTH / 2:  # side by side: the lane changer(s) at fault
        ego_f, other_f = bool(ego["changing"]), bool(other["changing"])
        if not (ego_f or other_f):
            return True, True
        return ego_f, other_f
    front, rear = (other, ego) if dx > 0 else (ego, other)
    cut_in = bool(front["cut_in_headway"] < cut_in_headway_s)
    front_at_fault = cut_in
    ego_is_front = dx <= 0
    ego_f = front_at_fault if ego_is_front else not front_at_fault
    return ego_f, not ego_f


def _on_the_second(v: Any) -> None:
    """Make an IDM/MOBIL car decide on lane changes every 1 s at any simulation frequency.

    highway-env decides when the car's timer *exceeds* ``LANE_CHANGE_DELAY`` (1 s), so the
    cadence is 1.2 s at 5 Hz and 1.067 s at 15 Hz and the fidelities drift apart by a
    decision every few seconds; a delay a hair under 1 s makes it 1 s in both.
    """
    v.LANE_CHANGE_DELAY = 1.0 - 1e-6


def _require_highway_env() -> None:
    try:
        import highway_env  # noqa: F401
    except ImportError as e:
        raise ConfigError("the highway simulator needs highway-env: pip install 'mfrl-falsify[highway]' "
                          f"({e})") from None


def _make_env_class():
    """highway-env's HighwayEnv with our scene, our ego, and collision bookkeeping (built lazily)."""
    from highway_env.envs.highway_env import HighwayEnv
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle

    class FaultRoad(Road):
        """A road that records, at contact, who collided with whom and how (for ``at_fault``)."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.contacts: list[tuple[Any, Any, dict, dict]] = []
            self.changing: dict[int, float] = {}  # id(vehicle) -> cut-in headway of its current lane change
            self._touching: set[tuple[int, int]] = set()
            self._targets: dict[int, Any] = {}  # id(vehicle) -> target lane of the lane change recorded
            self.cut_ins: dict[int, dict[Any, tuple[float, float]]] = {}  # id -> lane -> (start time, headway)
            self.time = 0.0

        def _lane_change_starts(self) -> None:
            for v in self.vehicles:
                target = getattr(v, "target_lane_index", v.lane_index)
                started = self._targets.get(id(v))
                if target != v.lane_index and started != target:  # a new lane change begins now
                    front, rear = self.neighbour_vehicles(v, target)
                    headway = math.inf
                    if rear is not None:
                        gap = v.position[0] - rear.position[0] - CAR_LENGTH
                        headway = max(gap, 0.0) / max(rear.speed, 0.1)
                    if front is not None and front.position[0] - v.position[0] < CAR_LENGTH:
                        headway = 0.0  # begun alongside a car of that lane: a cut-in with no gap for it
                    self.changing[id(v)] = headway
                    self._targets[id(v)] = target
                    self.cut_ins.setdefault(id(v), {})[target] = (self.time, headway)
                elif target == v.lane_index and id(v) in self.changing and self._settled(v):
                    del self.changing[id(v)]
                    self._targets.pop(id(v), None)

        def _settled(self, v: Any) -> bool:
            lane = self.network.get_lane(v.lane_index)
            return abs(lane.local_coordinates(v.position)[1]) < 0.5

        def record(self, v: Any, other: Any) -> dict[str, float]:
            """v at contact with other: position, lane change in progress, and the headway of v's
            latest lane change into other's lane if it began within CUT_IN_WINDOW_S."""
            started, headway = self.cut_ins.get(id(v), {}).get(other.lane_index, (-math.inf, math.inf))
            recent = self.time - started <= CUT_IN_WINDOW_S
            return {"x": float(v.position[0]), "changing": float(id(v) in self.changing),
                    "cut_in_headway": headway if recent else math.inf}

        def step(self, dt: float) -> None:
            self.time += dt
            self._lane_change_starts()
            for vehicle in self.vehicles:
                vehicle.step(dt)
            for i, vehicle in enumerate(self.vehicles):
                for other in self.vehicles[i + 1:]:
                    # a contact is an overlap of the two bodies now; highway-env also crashes a pair that
                    # *would* overlap within dt at constant velocity, a window 3x wider at 5 Hz than at
                    # 15 Hz that turns a lane change aborted in time into a crash: not here
                    if (vehicle.crashed and other.crashed) or not vehicle._is_colliding(other, 0.0)[0]:
                        continue
                    pair = (id(vehicle), id(other))
                    if pair not in self._touching:
                        self._touching.add(pair)
                        self.contacts.append((vehicle, other, self.record(vehicle, other), self.record(other, vehicle)))
                    vehicle.handle_collisions(other, 0.0)

    class FalsificationHighway(HighwayEnv):
        """HighwayEnv whose controlled vehicle is the adversary; the ego is an IDMVehicle."""

        def __init__(self, scene: dict[str, Any], **kwargs: Any) -> None:
            self.scene = scene
            super().__init__(**kwargs)

        def _create_road(self) -> None:
            self.road = FaultRoad(network=RoadNetwork.straight_road_network(self.config["lanes_count"], speed_limit=30),
                                  np_random=self.np_random, record_history=False)

        def _create_vehicles(self) -> None:
            sc, road = self.scene, self.road
            net = road.network
            ego_lane = ("0", "1", sc["ego_lane"])
            self.ego = IDMVehicle(road, net.get_lane(ego_lane).position(sc["ego_x"], 0), speed=sc["ego_speed"],
                                  target_speed=sc["ego_target_speed"], timer=EGO_TIMER)
            _on_the_second(self.ego)
            self.ego.color = (50, 200, 0)
            adv_lane = net.get_lane(("0", "1", sc["adv_lane"]))
            adv = self.action_type.vehicle_class(road, adv_lane.position(sc["ego_x"] + sc["dx"], 0), 0.0,
                                                 sc["ego_speed"] + sc["dv"])
            adv.color = (230, 120, 0)
            self.controlled_vehicles = [adv]
            road.vehicles.extend([self.ego, adv])
            for i, (lane, x, speed) in enumerate(sc["traffic"]):
                v = IDMVehicle(road, net.get_lane(("0", "1", lane)).position(x, 0), speed=speed,
                               target_speed=speed, timer=TRAFFIC_TIMERS[i % len(TRAFFIC_TIMERS)])
                v.DELTA, v.driver_target_speed = 4.0, speed
                _on_the_second(v)
                road.vehicles.append(v)

        def step(self, action: Any) -> tuple:
            """One decision: simulate, and skip highway-env's observation, reward and info (unused here)."""
            self.time += 1 / self.config["policy_frequency"]
            self._simulate(action)
            return None, 0.0, self._is_terminated(), False, {}

        def _is_terminated(self) -> bool:
            return bool(self.ego.crashed or self.vehicle.crashed or not self.vehicle.on_road)

        def _reward(self, action: Any) -> float:
            return 0.0  # the scenario computes its own reward

        def _info(self, obs: Any, action: Any = None) -> dict:
            return {}

    return FalsificationHighway


_ENV_CLASS = None


class HighwayScenario:
    """One fidelity of the highway falsification scenario, as an episodic simulator."""

    def __init__(self, fidelity: str = "high", lanes: int = 3, traffic: int = 4,
                 initial_state: Sequence[int] | None = None, failure_reward: float = 50.0,
                 distance_weight: float = 0.1, ram_penalty: float = -10.0, cut_in_headway_s: float = 1.0,
                 driver_variation: float | None = None, traffic_speed_noise: float | None = None,
                 start_jitter: float | None = None, simulation_hz: int | None = None) -> None:
        _require_highway_env()
        if fidelity not in FIDELITIES:
            raise ValueError(f"highway fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if not 2 <= lanes <= 6:
            raise ValueError(f"highway lanes must be in 2..6, got {lanes}")
        if not 0 <= traffic <= 12:
            raise ValueError(f"highway traffic must be in 0..12 cars, got {traffic}")
        self.fidelity = fidelity
        self.lanes = int(lanes)
        self.n_traffic = int(traffic)
        self.failure_reward = float(failure_reward)
        self.distance_weight = float(distance_weight)
        self.ram_penalty = float(ram_penalty)
        self.cut_in_headway_s = float(cut_in_headway_s)
        noise = {}
        for name, value in (("driver_variation", driver_variation), ("traffic_speed_noise", traffic_speed_noise),
                            ("start_jitter", start_jitter)):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"highway {name} must be a finite number >= 0, got {value}")
            if fidelity == "low" and value:
                raise ValueError(f"highway {name} is an option of the high fidelity only (the low one is "
                                 f"deterministic), got {value} for fidelity 'low'")
            noise[name] = 0.0 if fidelity == "low" else float(HIGH_NOISE[name] if value is None else value)
        self.driver_variation = noise["driver_variation"]
        self.traffic_speed_noise = noise["traffic_speed_noise"]
        self.start_jitter = noise["start_jitter"]
        self.simulation_hz = int(simulation_hz or SIMULATION_HZ[fidelity])
        self.dims = state_dimensions(self.lanes)
        self._space = StateSpace(tuple(d.name for d in self.dims), (0,) * len(self.dims),
                                 tuple(d.bins - 1 for d in self.dims))
        # the ego in the right lane behind the slow car; the adversary in the lane next to it, 10-15 m behind
        default = (self.lanes - 1, self.lanes - 2, self.dims[2].cell(-12.0), self.dims[3].cell(2.0),
                   self.dims[4].cell(25.0))
        self.initial_state: State = tuple(int(v) for v in (initial_state if initial_state is not None else default))
        self.check_initial(self.initial_state)
        self._env: Any = None  # the open episode's environment
        self._done = False
        self._first = True  # the open episode has not been stepped yet (its drivers are drawn then)

    # -- what it is -----------------------------------------------------------------

    def info(self) -> SimulatorInfo:
        worst = -self.distance_weight * 40.0 + min(self.ram_penalty, 0.0)
        return SimulatorInfo(
            name="highway", fidelity=self.fidelity, state_space=self._space, n_actions=len(ACTION_NAMES),
            reward_min=float(worst), reward_max=max(self.failure_reward, 0.0), action_names=ACTION_NAMES,
            kind=EPISODIC, deterministic=self.fidelity == "low",
            discretization={"method": "bins", "names": [d.name for d in self.dims], "low": [d.low for d in self.dims],
                            "high": [d.high for d in self.dims], "bins": [d.bins for d in self.dims],
                            "out_of_range": "clip"},
            description=(f"highway-env {self.lanes} lanes, {self.n_traffic} traffic cars, {self.simulation_hz} Hz, "
                         f"{'stochastic' if self.fidelity == 'high' else 'deterministic'} traffic; adversary vs "
                         f"IDM/MOBIL ego; cells: " + ", ".join(f"{d.name} {d.bins} bins in [{d.low}, {d.high}]"
                                                              for d in self.dims)))

    def check_initial(self, state: State) -> None:
        """An initial cell must be a state whose centre scene does not start with the two cars overlapping."""
        if not self._space.contains(state):
            raise InvalidRequest(f"highway: state {state!r} is not a tuple of {self._space.dim} ints within "
                                 f"{list(self._space.low)}..{list(self._space.high)}")
        if state[0] == state[1] and abs(self.dims[2].centre(state[2])) < 2 * CAR_LENGTH:
            raise InvalidRequest(f"highway: state {state!r} starts the adversary within {2 * CAR_LENGTH:g} m of "
                                 "the ego in its lane; choose another initial state")

    # -- the episode (protocol EpisodicSimulator) -------------------------------------

    def begin(self, initial_state: State | None, seed: int) -> State:
        """Start an episode in the scene of ``initial_state`` (None: the configured one); its first state."""
        state = self.initial_state if initial_state is None else tuple(initial_state)
        self.check_initial(state)
        self.end()
        self._env = self._make_env(self._scene(state, seed))
        self._done, self._first = False, True
        return self.observe(self._env.unwrapped)

    def step(self, action: int, seed: int) -> Transition:
        if self._env is None:
            raise InvalidRequest("highway: no open episode (call begin first)")
        if type(action) is not int or not 0 <= action < len(ACTION_NAMES):
            raise InvalidRequest(f"highway: action {action!r} is not an int in [0, {len(ACTION_NAMES) - 1}]")
        if self._done:
            raise InvalidRequest("highway: the episode has ended (terminal step reached); begin a new one")
        env = self._env.unwrapped
        self._perturb_traffic(env, seed, first=self._first)
        self._first = False
        env.road.contacts.clear()
        env.step(action)
        t = self._outcome(env)
        self._done = t.terminal
        return t

    def end(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None

    # -- the scenario ----------------------------------------------------------------

    def observe(self, env: Any) -> State:
        ego, adv = env.ego, env.vehicle
        values = (ego.lane_index[2], adv.lane_index[2], adv.position[0] - ego.position[0],
                  adv.speed - ego.speed, ego.speed)
        return tuple(d.cell(float(v)) for d, v in zip(self.dims, values))

    def _outcome(self, env: Any) -> Transition:
        ego, adv = env.ego, env.vehicle
        state = self.observe(env)
        gap = abs(adv.position[0] - ego.position[0])
        reward = -self.distance_weight * min(gap, 40.0)
        info: dict[str, Any] = {}
        failure = terminal = False
        for a, b, ra, rb in env.road.contacts:
            if ego in (a, b):
                other, r_ego, r_other = (b, ra, rb) if a is ego else (a, rb, ra)
                ego_fault, other_fault = at_fault(r_ego, r_other, self.cut_in_headway_s)
                info.update(collision="adversary" if other is adv else "traffic", ego_at_fault=ego_fault,
                            other_at_fault=other_fault)
                failure = failure or ego_fault
                terminal = True
        if not terminal and (adv.crashed or not adv.on_road):
            info["adversary_crashed" if adv.crashed else "adversary_off_road"] = True
            terminal = True
        if failure:
            reward = self.failure_reward
        elif terminal:
            reward += self.ram_penalty
        return Transition(next_state=state, reward=float(reward), terminal=terminal, failure=failure, info=info)

    def _scene(self, state: State, seed: int) -> dict[str, Any]:
        """The concrete scene of an initial cell: cell centres, traffic at fixed (low) or seeded (high) slots."""
        c = [d.centre(k) for d, k in zip(self.dims, state)]
        ego_speed = c[4]
        rng = np.random.default_rng(seed & 0xFFFFFFFFFFFFFFFF)
        traffic = []
        for i in range(self.n_traffic):
            if i == 0:  # a slow car ahead of the ego in its lane: the ego will want to overtake it
                lane, x, speed = int(state[0]), 200.0 + LEAD_GAP, 20.0
            else:  # the others in the other lanes, well ahead and behind, none ahead of the slow car
                others = [k for k in range(self.lanes) if k != int(state[0])]
                lane = others[(i - 1) % len(others)]
                x = 200.0 + (80.0 if i % 2 else -120.0) * (1 + (i - 1) // 2)
                speed = 24.0 + 2.0 * (i % 3)
            x += self.start_jitter * float(rng.uniform(-1.0, 1.0))  # where it is (the begin seed)
            traffic.append((lane, x, speed))
        return {"ego_lane": int(state[0]), "adv_lane": int(state[1]), "ego_x": 200.0, "dx": c[2], "dv": c[3],
                "ego_speed": ego_speed, "ego_target_speed": 30.0, "traffic": traffic}

    def _perturb_traffic(self, env: Any, seed: int, first: bool) -> None:
        """High fidelity, from the step's seed: at the episode's first step each traffic car's driver
        (the target speed it keeps, +-driver_variation, and its IDM exponent, in highway-env's
        DELTA_RANGE); at every step its target speed for this decision, the driver's plus
        +-traffic_speed_noise (noise around the driver's speed, not a random walk)."""
        if self.fidelity != "high":
            return
        rng = np.random.default_rng(seed & 0xFFFFFFFFFFFFFFFF)
        traffic = [v for v in env.road.vehicles if v is not env.ego and v is not env.vehicle]
        if first:
            for v in traffic:
                v.driver_target_speed += self.driver_variation * float(rng.uniform(-1.0, 1.0))
                v.DELTA = float(rng.uniform(*v.DELTA_RANGE))
        for v in traffic:
            v.target_speed = v.driver_target_speed + self.traffic_speed_noise * float(rng.uniform(-1.0, 1.0))

    def _make_env(self, scene: dict[str, Any], render: bool = False) -> Any:
        """A highway-env environment already reset to ``scene`` (its constructor resets it; it draws
        nothing from its own unseeded ``np_random`` in this scenario)."""
        global _ENV_CLASS
        if _ENV_CLASS is None:
            _ENV_CLASS = _make_env_class()
        config = {
            "lanes_count": self.lanes, "vehicles_count": self.n_traffic, "simulation_frequency": self.simulation_hz,
            "policy_frequency": 1, "duration": 10_000, "observation": {"type": "Kinematics", "vehicles_count": 2},
            "action": {"type": "DiscreteMetaAction", "target_speeds": list(np.linspace(15, 35, 5))},
            "offscreen_rendering": True, "screen_width": 900, "screen_height": 160, "scaling": 6.0,
            "centering_position": [0.5, 0.5],
        }
        return _ENV_CLASS(scene, config=config, render_mode="rgb_array" if render else None)

    # -- looking at a scenario ------------------------------------------------------------

    def render_scenario(self, initial_state: State, steps: Sequence[tuple[int, int]], begin_seed: int,
                        path: str) -> dict[str, Any]:
        """Replay ``steps`` ((action, seed) pairs) from ``initial_state`` and save a strip of frames as PNG."""
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        start = self.initial_state if initial_state is None else tuple(initial_state)
        env = self._make_env(self._scene(start, begin_seed), render=True)
        u = env.unwrapped
        frames, transitions = [self._frame(env)], []
        for k, (action, seed) in enumerate(steps):
            self._perturb_traffic(u, seed, first=k == 0)
            u.road.contacts.clear()
            env.step(action)
            t = self._outcome(u)
            transitions.append(t)
            frames.append(self._frame(env))
            if t.terminal:
                break
        env.close()
        _save_strip(frames, [f"t={i} s" + (f"  {ACTION_NAMES[steps[i - 1][0]]}" if i else "  start")
                             for i in range(len(frames))], path,
                    title=f"highway ({self.fidelity} fidelity): adversary (orange) vs IDM/MOBIL ego (green), traffic blue")
        return {"path": path, "frames": len(frames), "transitions": transitions}

    def _frame(self, env: Any) -> np.ndarray:
        from highway_env.envs.common.graphics import EnvViewer

        u = env.unwrapped
        if u.viewer is None:
            u.viewer = EnvViewer(u)
            u.viewer.enabled = True  # highway-env turns drawing off under SDL's dummy driver; offscreen it works
        u.viewer.observer_vehicle = u.ego  # centre the picture on the system under test
        return env.render()


def _save_strip(frames: list[np.ndarray], labels: list[str], path: str, title: str) -> None:
    """Frames stacked top to bottom with a label each, as one PNG (matplotlib, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = frames[0].shape[:2]
    fig, axes = plt.subplots(len(frames), 1, figsize=(w / 100, len(frames) * (h / 100 + 0.25)), squeeze=False)
    for ax, frame, label in zip(axes[:, 0], frames, labels):
        ax.imshow(frame)
        ax.set_axis_off()
        ax.set_title(label, fontsize=8, loc="left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
