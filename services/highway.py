"""highway-env as a two-fidelity falsification scenario: an adversary car against a driver under test.

The user guide is docs/highway.md; this docstring is the short version.

* **Who drives**: the system under test (SUT, the *ego*) is a rule-based driver
  (services/highway_vehicles.py: ``idm``, highway-env's IDM/MOBIL, or ``careful``). The learner
  drives the *adversary* with highway-env's meta-actions (lane left, idle, lane right, faster,
  slower; one decision per simulated second; target speeds 0-35 m/s in steps of 5). Traffic
  drives by IDM/MOBIL. Every car is held to the same physical bounds (accelerations, jerk,
  lateral speed) in every fidelity.
* **Scenes** (services/highway_scenes.py): a scenario type (``scenario``: cut-in,
  lead-braking, merge) declares a distribution; ``begin(None, seed)`` draws a scene from the
  seed (the same scene in both fidelities); ``begin(cell, seed)`` puts the ego and adversary at
  the cell's centre and draws the traffic.
* **Failure** = a collision of the SUT *for which the SUT is responsible* under RSS
  (services/rss.py ``responsibility``): it broke its proper response in the dangerous situation
  that ended in the collision, the other car did not cut in, swerve or brake beyond brake_max,
  and its proper response (if it broke it as the rear car) could not have avoided the contact. A
  collision of the SUT for which another car is responsible or nobody is, is terminal but no
  failure. Every collision of the SUT carries
  ``info["mode"]`` and ``info["assessment"]`` (who is responsible, the rule, when, the
  distances, the criticality metrics of services/criticality.py); every step carries
  ``info["robustness"]`` (the smallest gap in metres between the SUT and another car during
  the step, 10 m more while a collision with that car would be its own; minus the impact speed at a failure) and
  ``info["criticality"]`` (SUT against the adversary so far); a step in which the SUT begins to
  break RSS against some car carries ``info["sut_breach"]`` (the rules, "; " between them): a
  near miss if no collision follows.
* **Fidelities**: ``low`` - kinematic bicycle at 5 Hz, deterministic traffic, exact
  perception; ``high`` - dynamic bicycle with tyres and actuator lag at 20 Hz, noisy perception
  of the SUT and stochastic traffic (drivers drawn per episode, noise per step), all from the
  seeds.
* **States** (``state_dimensions``): the ego's lane, the adversary's lane (merge: the ramp is
  the last lane), the adversary's offset ``dx`` along the road (16 bins over [-40, 40] m), its
  speed minus the ego's ``dv`` (4 bins over [-10, 10] m/s), the ego's speed (4 bins over
  [15, 35] m/s) and the scene's traffic density (3 bins: 1, 2-3, 4-5 cars; constant in an
  episode, so the learner tells scenes of different density apart).

highway-env cannot be put into an arbitrary scene mid-episode, so this simulator is episodic
(``begin``/``step``/``end``). Needs ``pip install 'mfrl-falsify[highway]'``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from mfrl.protocol.errors import ConfigError, InvalidRequest
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, State, StateSpace, Transition
from mfrl.services.criticality import Criticality
from mfrl.services.highway_scenes import CAR_LENGTH, RAMP_START, SCENARIOS, Scene, draw_scene, lanes_of
from mfrl.services.highway_vehicles import PHYSICS, SUTS, Bounds, vehicle_classes
from mfrl.services.rss import LATERAL, NOBODY, OTHER, SUT, VERDICTS, Body, PairMonitor, RssParams, responsibility

FIDELITIES = ("low", "high")
ACTION_NAMES = ("lane_left", "idle", "lane_right", "faster", "slower")  # highway-env's DiscreteMetaAction order
TARGET_SPEEDS = tuple(float(v) for v in range(0, 40, 5))  # the adversary's meta-action speeds [m/s]
SIMULATION_HZ = {"low": 5, "high": 20}
PHYSICS_OF = {"low": "kinematic", "high": "dynamic"}
HIGH_NOISE = {"driver_variation": 1.0, "traffic_speed_noise": 0.5, "start_jitter": 1.0, "perception_noise": 1.0}
LANE_WIDTH = 4.0  # highway-env's StraightLane.DEFAULT_WIDTH [m]
CAR_WIDTH = 2.0
EGO_TIMER = 0.4  # the ego's first lane-change decision at t = 0.6 s, then every second
TRAFFIC_TIMERS = (0.2, 0.6, 0.8, 0.4, 0.2, 0.6)  # staggered (not 0: highway-env reads 0 as unset)
BREACH_MARGIN_M = 10.0  # robustness added for a car that has broken RSS (closing in on it is no progress)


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


DENSITY_CARS = (1, 3, 5)  # traffic cars of a density cell's centre scene


def state_dimensions(lanes: int) -> tuple[Dimension, ...]:
    """The declared discretisation of the scene (see the module docstring); ``lanes`` counts a ramp."""
    return (
        Dimension("ego_lane", -0.5, lanes - 0.5, lanes),
        Dimension("adv_lane", -0.5, lanes - 0.5, lanes),
        Dimension("dx", -40.0, 40.0, 16),
        Dimension("dv", -10.0, 10.0, 4),
        Dimension("ego_speed", 15.0, 35.0, 4),
        Dimension("traffic", 0.0, 6.0, 3),
    )


def _require_highway_env() -> None:
    try:
        import highway_env  # noqa: F401
    except ImportError as e:
        raise ConfigError("the highway simulator needs highway-env: pip install 'mfrl-falsify[highway]' "
                          f"({e})") from None


def motion(v: Any) -> tuple[float, float, float]:
    """(vx, vy, ax) of a car as it moves: the velocity of its physics, its actual acceleration."""
    if getattr(v, "physics", "kinematic") == "dynamic":
        vx, vy = v.velocity
        return float(vx), float(vy), float(v.accel_state)
    beta = math.atan(0.5 * math.tan(v.action.get("steering", 0.0))) if v.action else 0.0
    return (v.speed * math.cos(v.heading + beta), v.speed * math.sin(v.heading + beta),
            float(getattr(v, "applied_accel", 0.0)))


def body(v: Any) -> Body:
    """A car as RSS sees it: its footprint's extent along and across the road (the bounding box of the
    turned body, so that touching bodies always have gaps of 0), its motion."""
    vx, vy, ax = motion(v)
    c, s = abs(math.cos(v.heading)), abs(math.sin(v.heading))
    return Body(float(v.position[0]), float(v.position[1]), vx, vy, ax, v.LENGTH * c + v.WIDTH * s,
                v.LENGTH * s + v.WIDTH * c)


def _make_env_class():
    """highway-env's HighwayEnv with our road, cars and monitors (built lazily: highway-env is optional)."""
    from highway_env.envs.highway_env import HighwayEnv
    from highway_env.road.lane import LineType, StraightLane
    from highway_env.road.road import Road, RoadNetwork

    class Lane(StraightLane):
        """highway-env's straight lane with its coordinate maps in plain floats (numpy's per-call overhead on
        2-vectors was a fifth of a low-fidelity step: every car asks them many times per simulation step)."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._s = (float(self.start[0]), float(self.start[1]))
            self._d = (float(self.direction[0]), float(self.direction[1]))
            self.heading = float(self.heading)

        def position(self, longitudinal: float, lateral: float) -> np.ndarray:
            (sx, sy), (dx, dy) = self._s, self._d
            return np.array([sx + longitudinal * dx - lateral * dy, sy + longitudinal * dy + lateral * dx])

        def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
            (sx, sy), (dx, dy) = self._s, self._d
            px, py = float(position[0]) - sx, float(position[1]) - sy
            return px * dx + py * dy, -px * dy + py * dx

    class MonitoredRoad(Road):
        """A road that finds contacts (overlapping bodies) and follows RSS and criticality between the ego and each car."""

        def __init__(self, *args: Any, rss: RssParams, verdict: str, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.rss, self.verdict = rss, verdict
            self.time = 0.0
            self.contacts: list[tuple[Any, Any]] = []  # new contacts of this decision step
            self._touching: set[tuple[int, int]] = set()
            self.ego: Any = None
            self.adversary: Any = None
            self.monitors: dict[int, PairMonitor] = {}
            self.metrics: dict[int, Criticality] = {}
            self.robustness = math.inf  # the smallest robustness of this decision step
            self._blamed: set[int] = set()  # cars that would be responsible for a collision with the ego now
            self.blamed: set[int] = set()  # ... and became so in this decision step
            self.sut_breaches: list[str] = []  # the ego's RSS breaches (rules) that began in this decision step

        def step(self, dt: float) -> None:
            self.time += dt
            for vehicle in self.vehicles:
                vehicle.step(dt)
            for i, vehicle in enumerate(self.vehicles):
                for other in self.vehicles[i + 1:]:
                    # a contact is an overlap now (highway-env also crashes a pair that *would* overlap within dt)
                    if (vehicle.crashed and other.crashed) or not vehicle._is_colliding(other, 0.0)[0]:
                        continue
                    pair = (id(vehicle), id(other))
                    if pair not in self._touching:
                        self._touching.add(pair)
                        self.contacts.append((vehicle, other))
                    vehicle.handle_collisions(other, 0.0)
            self.observe()

        def observe(self) -> None:
            """RSS and criticality of the ego against every other car, at this instant."""
            ego = self.ego
            e = body(ego)
            touching = {b if a is ego else a for a, b in self.contacts if ego in (a, b)}  # (this decision step's)
            for v in self.vehicles:
                if v is ego:
                    continue
                mon = self.monitors.setdefault(id(v), PairMonitor(self.rss))
                was_sut, was_blamed = mon.violations()[0], id(v) in self._blamed
                o = body(v)
                mon.update(self.time, e, o)
                if v in touching:
                    mon.freeze()  # the verdict of the contact, before the impact pushes them apart
                now_sut = mon.violations()[0]
                # the car would be responsible for a collision now (so closing in on it is no progress)
                blamed = mon.danger is not None and responsibility(mon.breaches(0), mon.breaches(1), self.verdict)[0] == OTHER
                if blamed:
                    self._blamed.add(id(v))
                    if not was_blamed:
                        self.blamed.add(id(v))
                else:
                    self._blamed.discard(id(v))
                if now_sut is not None and was_sut is None:
                    self.sut_breaches.append(now_sut.rule)
                self.metrics.setdefault(id(v), Criticality()).update(self.time, e, o, contact=v in touching)
                lon = max(abs(e.x - o.x) - (e.length + o.length) / 2, 0.0)
                lat = max(abs(e.y - o.y) - (e.width + o.width) / 2, 0.0)
                r = 0.0 if v in touching else math.hypot(lon, lat)
                if blamed:
                    r += BREACH_MARGIN_M
                self.robustness = min(self.robustness, r)

    class FalsificationHighway(HighwayEnv):
        """HighwayEnv whose controlled vehicle is the adversary; the ego is the system under test."""

        def __init__(self, scene: Scene, setup: dict[str, Any], **kwargs: Any) -> None:
            self.scene, self.setup = scene, setup
            super().__init__(**kwargs)

        def _create_road(self) -> None:
            sc, n = self.scene, self.config["lanes_count"]
            net = RoadNetwork()
            c, s, none = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
            for k in range(n):
                lines = (c if k == 0 else s, c if k == n - 1 and sc.ramp_end is None else (s if k < n - 1 else none))
                net.add_lane("0", "1", Lane([0, k * LANE_WIDTH], [10_000, k * LANE_WIDTH], line_types=lines,
                                                    speed_limit=30))
            if sc.ramp_end is not None:
                y = n * LANE_WIDTH
                net.add_lane("0", "1", Lane([sc.ego_x + RAMP_START, y], [sc.ego_x + sc.ramp_end, y],
                                                    line_types=(s, c), speed_limit=30))
            self.road = MonitoredRoad(network=net, np_random=self.np_random, record_history=False,
                                      rss=self.setup["rss"], verdict=self.setup["verdict"])

        def _create_vehicles(self) -> None:
            sc, road, st = self.scene, self.road, self.setup
            net, classes = road.network, vehicle_classes()
            bounds, physics = st["bounds"], st["physics"]
            self.ego = classes[st["sut"]](road, net.get_lane(("0", "1", sc.ego_lane)).position(sc.ego_x, 0),
                                          speed=sc.ego_speed, target_speed=sc.ego_target_speed, bounds=bounds,
                                          physics=physics, timer=EGO_TIMER, perception_noise=st["perception"],
                                          rss=st["rss"])
            self.ego.color = (50, 200, 0)
            adv_lane = net.get_lane(("0", "1", sc.adv_lane))
            adv = classes["Adversary"](road, adv_lane.position(sc.ego_x + sc.dx, 0), 0.0, sc.ego_speed + sc.dv,
                                       bounds=bounds, physics=physics, ramp_lane=sc.ramp_lane,
                                       target_speeds=np.array(TARGET_SPEEDS))
            adv.color = (230, 120, 0)
            self.controlled_vehicles = [adv]
            road.vehicles.extend([self.ego, adv])
            road.ego, road.adversary = self.ego, adv
            for i, (lane, x, speed) in enumerate(st["traffic"]):
                v = classes["Traffic"](road, net.get_lane(("0", "1", lane)).position(x, 0), speed=speed, bounds=bounds,
                                       physics=physics, timer=TRAFFIC_TIMERS[i % len(TRAFFIC_TIMERS)])
                road.vehicles.append(v)
            road.observe()  # the start, so that every pair has a "before"
            road.robustness = math.inf

        def step(self, action: Any) -> tuple:
            """One decision: simulate, and skip highway-env's observation, reward and info (unused here)."""
            self.time += 1 / self.config["policy_frequency"]
            self._simulate(action)
            return None, 0.0, False, False, {}

        def _reward(self, action: Any) -> float:
            return 0.0

        def _info(self, obs: Any, action: Any = None) -> dict:
            return {}

    return FalsificationHighway


_ENV_CLASS = None


def _mode(responses: tuple[str, ...], ego_toward: float, other_toward: float, ego_behind: bool) -> str:
    """The failure mode of a collision, from the blame time of its dangerous situation."""
    if LATERAL in responses and (ego_toward > 0.1 or other_toward > 0.1):
        if ego_toward > 0.1 and other_toward > 0.1:
            return "side-swipe"  # both moved sideways towards each other
        return "lane-change" if ego_toward > other_toward else "cut-in"
    return "rear-end" if ego_behind else "struck-from-behind"


class HighwayScenario:
    """One fidelity of the highway falsification scenario, as an episodic simulator."""

    def __init__(self, fidelity: str = "high", scenario: str = "cut-in", sut: str = "idm", lanes: int = 3,
                 traffic: int | None = None, initial_state: Sequence[int] | None = None,
                 failure_reward: float = 50.0, distance_weight: float = 0.1, ram_penalty: float = -10.0,
                 breach_penalty: float = -5.0, driver_variation: float | None = None,
                 traffic_speed_noise: float | None = None, start_jitter: float | None = None,
                 perception_noise: float | None = None, simulation_hz: int | None = None,
                 physics: str | None = None, verdict: str = "counterfactual") -> None:
        _require_highway_env()
        if fidelity not in FIDELITIES:
            raise ValueError(f"highway fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if scenario not in SCENARIOS:
            raise ValueError(f"highway scenario must be one of {SCENARIOS}, got {scenario!r}")
        if sut not in SUTS:
            raise ValueError(f"highway sut must be one of {SUTS}, got {sut!r}")
        if not 2 <= lanes <= 5:
            raise ValueError(f"highway lanes must be in 2..5, got {lanes}")
        if traffic is not None and not 0 <= traffic <= 5:
            raise ValueError(f"highway traffic must be in 0..5 cars (or unset: drawn per scene), got {traffic}")
        if physics is not None and physics not in PHYSICS:
            raise ValueError(f"highway physics must be one of {PHYSICS}, got {physics!r}")
        if verdict not in VERDICTS:
            raise ValueError(f"highway verdict must be one of {VERDICTS}, got {verdict!r}")
        self.verdict = verdict
        self.fidelity, self.scenario, self.sut = fidelity, scenario, sut
        self.lanes = int(lanes)
        self.n_traffic = None if traffic is None else int(traffic)
        self.failure_reward = float(failure_reward)
        self.distance_weight = float(distance_weight)
        self.ram_penalty = float(ram_penalty)
        self.breach_penalty = float(breach_penalty)
        noise = {}
        for name, value in (("driver_variation", driver_variation), ("traffic_speed_noise", traffic_speed_noise),
                            ("start_jitter", start_jitter), ("perception_noise", perception_noise)):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"highway {name} must be a finite number >= 0, got {value}")
            if fidelity == "low" and value:
                raise ValueError(f"highway {name} is an option of the high fidelity only (the low one is "
                                 f"deterministic), got {value} for fidelity 'low'")
            noise[name] = 0.0 if fidelity == "low" else float(HIGH_NOISE[name] if value is None else value)
        self.driver_variation = noise["driver_variation"]
        self.traffic_speed_noise = noise["traffic_speed_noise"]
        self.start_jitter = noise["start_jitter"]
        self.perception_noise = noise["perception_noise"]
        self.simulation_hz = int(simulation_hz or SIMULATION_HZ[fidelity])
        self.physics = physics or PHYSICS_OF[fidelity]
        self.rss = RssParams()
        self.bounds = Bounds()
        self.dims = state_dimensions(lanes_of(scenario, self.lanes))
        self._space = StateSpace(tuple(d.name for d in self.dims), (0,) * len(self.dims),
                                 tuple(d.bins - 1 for d in self.dims))
        self.initial_state: State | None = None
        if initial_state is not None:
            self.initial_state = tuple(int(v) for v in initial_state)
            self.check_initial(self.initial_state)
        self._env: Any = None  # the open episode's environment
        self._done = False
        self._first = True  # the open episode has not been stepped yet (its drivers are drawn then)
        self.scene: Scene | None = None  # the open (or last) episode's scene

    # -- what it is -----------------------------------------------------------------

    def info(self) -> SimulatorInfo:
        worst = -self.distance_weight * 40.0 + min(self.ram_penalty, 0.0) + min(self.breach_penalty, 0.0)
        return SimulatorInfo(
            name="highway", fidelity=self.fidelity, state_space=self._space, n_actions=len(ACTION_NAMES),
            reward_min=float(worst), reward_max=max(self.failure_reward, 0.0), action_names=ACTION_NAMES,
            kind=EPISODIC, deterministic=self.fidelity == "low",
            discretization={"method": "bins", "names": [d.name for d in self.dims], "low": [d.low for d in self.dims],
                            "high": [d.high for d in self.dims], "bins": [d.bins for d in self.dims],
                            "out_of_range": "clip"},
            description=(f"highway-env {self.scenario}, {self.lanes} lanes, SUT {self.sut}, {self.physics} physics at "
                         f"{self.simulation_hz} Hz, {'stochastic' if self.fidelity == 'high' else 'deterministic'} "
                         "traffic; failure: a collision the SUT is responsible for under RSS; cells: "
                         + ", ".join(f"{d.name} {d.bins} bins in [{d.low}, {d.high}]" for d in self.dims)))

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
        """Start an episode: in the scene drawn from ``seed`` (``initial_state`` None and none configured),
        or in the centre scene of the initial cell; its first state."""
        state = self.initial_state if initial_state is None else tuple(initial_state)
        if state is not None:
            self.check_initial(state)
        self.end()
        self.scene = self.make_scene(state, seed)
        self._env = self._make_env(self.scene, seed)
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
        self._advance(env, action, seed, first=self._first)
        self._first = False
        t = self._outcome(env)
        self._done = t.terminal
        return t

    def end(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None

    # -- the scenario ----------------------------------------------------------------

    def make_scene(self, state: State | None, seed: int) -> Scene:
        """The scene of an episode: drawn from the seed, or (``state``) the cell's centre with drawn traffic."""
        if state is None:
            return draw_scene(self.scenario, self.lanes, seed, self.rss, traffic=self.n_traffic)
        c = [d.centre(k) for d, k in zip(self.dims, state)]
        n = DENSITY_CARS[int(state[5])] if self.n_traffic is None else self.n_traffic
        fixed = {"ego_lane": int(state[0]), "adv_lane": int(state[1]), "dx": c[2], "dv": c[3], "ego_speed": c[4]}
        return draw_scene(self.scenario, self.lanes, seed, self.rss, traffic=n, fixed=fixed)

    def observe(self, env: Any) -> State:
        ego, adv = env.ego, env.vehicle
        values = (ego.lane_index[2], adv.lane_index[2], adv.position[0] - ego.position[0],
                  adv.speed - ego.speed, ego.speed, len(env.scene.traffic))
        return tuple(d.cell(float(v)) for d, v in zip(self.dims, values))

    def _advance(self, env: Any, action: int, seed: int, first: bool) -> None:
        """One decision of the adversary: the step's noise, then highway-env's simulation."""
        rng = np.random.default_rng(seed & 0xFFFFFFFFFFFFFFFF)
        self._perturb_traffic(env, rng, first)
        env.ego.rng = rng if self.perception_noise > 0 else None
        road = env.road
        road.contacts.clear()
        road.blamed.clear()
        road.sut_breaches.clear()
        road.robustness = math.inf
        env.step(action)

    def _outcome(self, env: Any) -> Transition:
        ego, adv, road = env.ego, env.vehicle, env.road
        state = self.observe(env)
        gap = abs(adv.position[0] - ego.position[0])
        reward = -self.distance_weight * min(gap, 40.0)
        info: dict[str, Any] = {"criticality": road.metrics[id(adv)].to_dict()}
        failure = terminal = False
        robustness = road.robustness
        for a, b in road.contacts:
            if ego not in (a, b) or terminal:
                continue
            other = b if a is ego else a
            mode, assessment = self.assess(road, other)
            info.update(collision="adversary" if other is adv else "traffic", mode=mode, assessment=assessment)
            failure = assessment["responsible"] == "sut"
            terminal = True
            if failure:
                robustness = -float(assessment["impact_speed_mps"] or 0.0)
        if not terminal and (adv.crashed or not adv.on_road):
            info["adversary_crashed" if adv.crashed else "adversary_off_road"] = True
            terminal = True
        if failure:
            reward = self.failure_reward
        else:
            if terminal:
                reward += self.ram_penalty
            if id(adv) in road.blamed:
                reward += self.breach_penalty
        if road.sut_breaches:  # a near miss when nothing hits: the SUT broke RSS in this step
            info["sut_breach"] = "; ".join(dict.fromkeys(road.sut_breaches))
        info["robustness"] = round(float(robustness), 4) if math.isfinite(robustness) else 1e6
        return Transition(next_state=state, reward=float(reward), terminal=terminal, failure=failure, info=info)

    def assess(self, road: Any, other: Any) -> tuple[str, dict[str, Any]]:
        """The verdict on a collision of the ego with ``other``: its mode and assessment."""
        mon, metrics = road.monitors[id(other)], road.metrics[id(other)]
        party = "adversary" if other is road.adversary else "other"
        b_sut, b_other = mon.breaches(0), mon.breaches(1)
        verdict, rule, decisive = responsibility(b_sut, b_other, self.verdict)
        responsible = {SUT: "sut", OTHER: party, NOBODY: "other"}[verdict]
        d = mon.danger
        ego_toward = other_toward = 0.0
        if d is not None:
            ego_toward, other_toward = d.toward_b
        e, o = mon.at_contact if mon.at_contact is not None else (body(road.ego), body(other))
        mode = _mode(mon.responses, ego_toward, other_toward, ego_behind=e.x < o.x)
        assessment: dict[str, Any] = {
            "responsible": responsible, "rule": rule, "counterpart": party if party == "adversary" else "traffic",
            "time_s": round(road.time, 3), "blame_time_s": None if mon.blame_time is None else round(mon.blame_time, 3),
            "rule_broken_at_s": None if decisive is None else round(decisive.time_s, 3),
            "responses": list(mon.responses),
            "violations": {name: [v.to_dict() for v in sorted(b.values(), key=lambda v: v.time_s)]
                           for name, b in (("sut", b_sut), (party, b_other))},
            "earlier_violations": {name: [v.to_dict() for v in mon.earlier_breaches(car)]
                                   for name, car in (("sut", 0), (party, 1))},
            **metrics.to_dict(),
            "scene": self.scene.describe() if self.scene is not None else None,
            "sut": self.sut, "fidelity": self.fidelity,
        }
        return mode, assessment

    def _perturb_traffic(self, env: Any, rng: np.random.Generator, first: bool) -> None:
        """High fidelity, from the step's seed: at the episode's first step each traffic car's driver
        (its target speed +-driver_variation, its IDM exponent in highway-env's DELTA_RANGE); at every
        step its target speed for this decision, the driver's +-traffic_speed_noise."""
        if self.fidelity != "high":
            return
        traffic = [v for v in env.road.vehicles if v is not env.ego and v is not env.vehicle]
        if first:
            for v in traffic:
                v.driver_target_speed += self.driver_variation * float(rng.uniform(-1.0, 1.0))
                v.DELTA = float(rng.uniform(*v.DELTA_RANGE))
        for v in traffic:
            v.target_speed = v.driver_target_speed + self.traffic_speed_noise * float(rng.uniform(-1.0, 1.0))

    def _setup(self, scene: Scene, seed: int) -> dict[str, Any]:
        """What builds an episode besides the scene: the cars' settings and the traffic's start positions
        (high fidelity: jittered by +-start_jitter m from the begin seed)."""
        rng = np.random.default_rng((seed ^ 0x5EED) & 0xFFFFFFFFFFFFFFFF)
        traffic = [(lane, x + self.start_jitter * float(rng.uniform(-1.0, 1.0)), speed)
                   for lane, x, speed in scene.traffic]
        return {"rss": self.rss, "verdict": self.verdict, "bounds": self.bounds, "physics": self.physics, "sut": self.sut,
                "perception": (self.perception_noise, self.perception_noise / 2), "traffic": traffic}

    def _make_env(self, scene: Scene, seed: int, render: bool = False) -> Any:
        """A highway-env environment already reset to ``scene`` (it draws nothing from its own ``np_random``)."""
        global _ENV_CLASS
        if _ENV_CLASS is None:
            _ENV_CLASS = _make_env_class()
        config = {
            "lanes_count": self.lanes, "vehicles_count": len(scene.traffic), "simulation_frequency": self.simulation_hz,
            "policy_frequency": 1, "duration": 10_000, "observation": {"type": "Kinematics", "vehicles_count": 2},
            "action": {"type": "DiscreteMetaAction", "target_speeds": list(TARGET_SPEEDS)},
            "offscreen_rendering": True, "screen_width": 1200, "screen_height": 200, "scaling": 5.0,
            "centering_position": [0.5, 0.5],
        }
        return _ENV_CLASS(scene, self._setup(scene, seed), config=config, render_mode="rgb_array" if render else None)

    # -- looking at a scenario ------------------------------------------------------------

    def render_scenario(self, initial_state: State | None, steps: Sequence[tuple[int, int]], begin_seed: int,
                        path: str) -> dict[str, Any]:
        """Replay ``steps`` ((action, seed) pairs) from ``initial_state`` (None: the scene of ``begin_seed``)
        and save a strip of frames as PNG (services/highway_pictures.py)."""
        from mfrl.services.highway_pictures import render_strip

        start = self.initial_state if initial_state is None else tuple(initial_state)
        return render_strip(self, start, steps, begin_seed, path, body=body, action_names=ACTION_NAMES)
