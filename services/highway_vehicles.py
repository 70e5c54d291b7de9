"""The cars of the highway scenario: physical bounds, the two fidelities' physics, the systems under test.

**Bounds** (``Bounds``; every car, every fidelity): longitudinal acceleration at most
``accel_max`` (3 m/s^2), braking at most ``brake_max`` (6 m/s^2: no harder than the ego can, and
RSS's ``brake_max`` assumption for a front car), longitudinal jerk at most ``jerk_max``
(10 m/s^3: full braking builds up in 0.6 s), lateral speed at most ``lat_speed_max`` (2 m/s: a
brisk lane change; highway-env's own controller swerves at up to 6 m/s). They are enforced on
each car's commands before its physics integrate them (``Limited.step``, the lane-change
controller's lateral speed command), so no car on this road - the adversary the learner
drives, traffic, the system under test - can do what a real car cannot.

**Physics** per fidelity:

* ``kinematic`` (low): highway-env's kinematic bicycle, commands applied at once.
* ``dynamic`` (high): a dynamic bicycle (Rajamani 2011, ch. 2: lateral and yaw dynamics from
  linear tyres with a friction limit), first-order actuator lags on acceleration (0.3 s) and
  steering (0.1 s), integrated with RK4: one step per simulation step at cruising speeds (within
  0.5 mm of a 32-sub-step reference over a lane change at 25 m/s, 5 mm at 6 m/s), more sub-steps
  when the slow tyre dynamics of a crawling car would make one step unstable (``substeps``).
  The same commands give another motion (lagging braking, understeer, overshoot).

**Systems under test** (``SUTS``):

* ``idm``: highway-env's IDM/MOBIL driver as it is (time gap 1.5 s; MOBIL accepts a gap when
  the new follower brakes at most 2 m/s^2; a lane change is given up only for a car *ahead*
  moving into the same lane).
* ``careful``: the same models with a time gap of 2.5 s, a lane change only into RSS-safe gaps
  (front and rear) with nobody moving into the target lane from the far side, a lane change
  given up as soon as any car within the RSS distance is in or moving into the target lane,
  and a car in a neighbouring lane moving into its lane treated as its leader (anticipation).

In the high fidelity the system under test **perceives** the gap and speed of the car ahead
with noise (``perception_noise``: N(0, sigma) per simulation step, from the step's seed); the
low fidelity perceives them exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfrl.services.rss import RssParams, safe_longitudinal_distance

SUTS = ("idm", "careful")
PHYSICS = ("kinematic", "dynamic")
RK4_STABLE = 2.0  # h times the fastest rate of the dynamic bicycle stays below this (RK4 is stable to 2.78)


@dataclass(frozen=True)
class Bounds:
    """What any car on this road can do (see the module docstring)."""

    accel_max: float = 3.0
    brake_max: float = 6.0
    jerk_max: float = 10.0
    lat_speed_max: float = 2.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"highway bound {name} must be a positive number, got {value}")


@dataclass(frozen=True)
class DynamicParams:
    """The dynamic bicycle of the high fidelity: a mid-size car (SI units)."""

    mass: float = 1500.0
    yaw_inertia: float = 2250.0
    l_front: float = 1.2  # centre of mass to the front axle
    l_rear: float = 1.6
    cornering_front: float = 80_000.0  # N/rad, per axle
    cornering_rear: float = 80_000.0
    friction: float = 0.9  # tyre-road friction coefficient (limits each axle's lateral force)
    tau_accel: float = 0.3  # actuator lag of the longitudinal acceleration [s]
    tau_steer: float = 0.1  # actuator lag of the steering angle [s]


_CLASSES: dict[str, Any] | None = None


def vehicle_classes() -> dict[str, Any]:
    """The car classes, built on highway-env on first use (it is an optional dependency)."""
    global _CLASSES
    if _CLASSES is None:
        _CLASSES = _build()
    return _CLASSES


def _on_the_second(v: Any) -> None:
    """An IDM/MOBIL car decides on lane changes every 1 s at any simulation frequency (highway-env
    decides when its timer *exceeds* the delay: 1.2 s at 5 Hz, 1.067 s at 15 Hz)."""
    v.LANE_CHANGE_DELAY = 1.0 - 1e-6


def _build() -> dict[str, Any]:
    from highway_env import utils
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
    from highway_env.vehicle.kinematics import Vehicle

    class Limited:
        """Bounds on the commands, then the fidelity's physics (mixed into each car class)."""

        bounds: Bounds = Bounds()
        physics: str = "kinematic"
        dyn: DynamicParams = DynamicParams()

        def limit_init(self, bounds: Bounds, physics: str) -> None:
            self.bounds, self.physics = bounds, physics
            self.applied_accel = 0.0  # the bounded command of the last step
            self.lateral_speed = 0.0  # body-frame lateral speed (dynamic physics)
            self.yaw_rate = 0.0
            self.accel_state = 0.0  # the actuators' actual acceleration and steering (dynamic physics)
            self.steer_state = 0.0

        def steering_control(self, target_lane_index: Any) -> float:
            """highway-env's lane controller with its lateral speed command capped at lat_speed_max."""
            target_lane = self.road.network.get_lane(target_lane_index)
            lane_coords = target_lane.local_coordinates(self.position)
            lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
            lane_future_heading = target_lane.heading_at(lane_next_coords)
            cap = self.bounds.lat_speed_max
            lateral_speed_command = float(np.clip(-self.KP_LATERAL * lane_coords[1], -cap, cap))
            heading_command = np.arcsin(np.clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
            heading_ref = lane_future_heading + np.clip(heading_command, -np.pi / 4, np.pi / 4)
            heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
            slip_angle = np.arcsin(np.clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
            steering_angle = np.arctan(2 * np.tan(slip_angle))
            return float(np.clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))

        def step(self, dt: float) -> None:
            b = self.bounds
            if not self.crashed:
                a = min(max(float(self.action["acceleration"]), -b.brake_max), b.accel_max)
                a = min(max(a, self.applied_accel - b.jerk_max * dt), self.applied_accel + b.jerk_max * dt)
                self.action["acceleration"] = self.applied_accel = a
            if getattr(self, "timer", None) is not None and isinstance(self, IDMVehicle):
                self.timer += dt
            if self.physics == "dynamic":
                self._dynamic_step(dt)
            else:
                Vehicle.step(self, dt)
            self._cap_lateral_speed()

        def _cap_lateral_speed(self) -> None:
            """Hold the lateral speed (across the road) to lat_speed_max: the heading controller overshoots
            its capped command, so the bound is enforced on the motion (by turning the heading back)."""
            cap, v = self.bounds.lat_speed_max, self.speed
            if self.crashed or v <= cap:
                return
            if self.physics == "dynamic":
                r, phi = math.hypot(v, self.lateral_speed), math.atan2(self.lateral_speed, v)
                w = v * math.sin(self.heading) + self.lateral_speed * math.cos(self.heading)
                if abs(w) > cap:
                    self.heading = math.copysign(math.asin(cap / r), w) - phi
            else:
                beta = math.atan(0.5 * math.tan(self.action["steering"]))
                w = v * math.sin(self.heading + beta)
                if abs(w) > cap:
                    self.heading = math.copysign(math.asin(cap / v), w) - beta

        # -- the dynamic bicycle -----------------------------------------------------------

        @property
        def velocity(self) -> np.ndarray:
            c, s = math.cos(self.heading), math.sin(self.heading)
            vy = self.lateral_speed if self.physics == "dynamic" else 0.0
            return np.array([self.speed * c - vy * s, self.speed * s + vy * c])

        def _derivative(self, s: tuple[float, ...], a_cmd: float, d_cmd: float) -> tuple[float, ...]:
            """The dynamic bicycle's state derivative (plain floats: numpy's per-call overhead on 8 scalars
            was 80% of a high-fidelity step)."""
            p = self.dyn
            _, _, psi, v, vy, r, a_act, delta = s
            c, si = math.cos(psi), math.sin(psi)
            if v > 1.0:
                alpha_f = delta - math.atan2(vy + p.l_front * r, v)
                alpha_r = -math.atan2(vy - p.l_rear * r, v)
                limit = p.friction * p.mass * 9.81 / 2
                f_f = min(max(p.cornering_front * alpha_f, -limit), limit)
                f_r = min(max(p.cornering_rear * alpha_r, -limit), limit)
                cd = math.cos(delta)
                dvy = (f_f * cd + f_r) / p.mass - v * r
                dr = (p.l_front * f_f * cd - p.l_rear * f_r) / p.yaw_inertia
            else:  # standing or crawling: lateral speed and yaw rate die out
                dvy, dr = -5.0 * vy, -5.0 * r
            return (v * c - vy * si, v * si + vy * c, r, a_act, dvy, dr,
                    (a_cmd - a_act) / p.tau_accel, (d_cmd - delta) / p.tau_steer)

        def substeps(self, dt: float) -> int:
            """RK4 sub-steps for a simulation step of ``dt``: enough that h times the fastest rate of the
            linearised bicycle (its actuator lags; lateral and yaw damping, which grow as 1/speed) stays
            below RK4_STABLE."""
            p, v = self.dyn, max(self.speed, 1.0)
            rate = max(1 / p.tau_steer, 1 / p.tau_accel,
                       (p.cornering_front + p.cornering_rear) / (p.mass * v)
                       + (p.l_front ** 2 * p.cornering_front + p.l_rear ** 2 * p.cornering_rear) / (p.yaw_inertia * v))
            return max(1, math.ceil(dt * rate / RK4_STABLE))

        def _dynamic_step(self, dt: float) -> None:
            self.clip_actions()
            a_cmd, d_cmd = float(self.action["acceleration"]), float(self.action["steering"])
            s = (float(self.position[0]), float(self.position[1]), self.heading, self.speed, self.lateral_speed,
                 self.yaw_rate, self.accel_state, self.steer_state)
            n = self.substeps(dt)
            h, f = dt / n, self._derivative
            for _ in range(n):  # classic RK4
                k1 = f(s, a_cmd, d_cmd)
                k2 = f(tuple(x + h / 2 * k for x, k in zip(s, k1)), a_cmd, d_cmd)
                k3 = f(tuple(x + h / 2 * k for x, k in zip(s, k2)), a_cmd, d_cmd)
                k4 = f(tuple(x + h * k for x, k in zip(s, k3)), a_cmd, d_cmd)
                s = tuple(x + h / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(s, k1, k2, k3, k4))
            self.position = np.array([s[0], s[1]])
            if self.impact is not None:
                self.position += self.impact
                self.crashed = True
                self.impact = None
            self.heading, self.speed = float(s[2]), max(float(s[3]), 0.0)
            self.lateral_speed, self.yaw_rate = float(s[4]), float(s[5])
            self.accel_state, self.steer_state = float(s[6]), float(s[7])
            self.on_state_update()

    class Adversary(Limited, MDPVehicle):
        """The car the learner drives with highway-env's meta-actions, within the bounds.

        It never moves onto the on-ramp from the main road (the ramp is where a merging car comes from)."""

        def __init__(self, road: Any, position: Any, heading: float, speed: float, bounds: Bounds, physics: str,
                     ramp_lane: int | None = None, **kwargs: Any) -> None:
            super().__init__(road, position, heading, speed, **kwargs)
            self.limit_init(bounds, physics)
            self.ramp_lane = ramp_lane

        def act(self, action: Any = None) -> None:
            before = self.target_lane_index
            super().act(action)
            if (self.ramp_lane is not None and self.target_lane_index[2] == self.ramp_lane
                    and before[2] != self.ramp_lane):
                self.target_lane_index = before

    class Traffic(Limited, IDMVehicle):
        """An IDM/MOBIL car of the traffic, within the bounds."""

        def __init__(self, road: Any, position: Any, speed: float, bounds: Bounds, physics: str, timer: float) -> None:
            super().__init__(road, position, speed=speed, target_speed=speed, timer=timer)
            self.limit_init(bounds, physics)
            self.DELTA, self.driver_target_speed = 4.0, speed
            _on_the_second(self)

    class IdmSut(Limited, IDMVehicle):
        """The system under test ``idm``: highway-env's IDM/MOBIL driver (see the module docstring)."""

        name = "idm"

        def __init__(self, road: Any, position: Any, speed: float, target_speed: float, bounds: Bounds,
                     physics: str, timer: float, perception_noise: tuple[float, float] = (0.0, 0.0),
                     rss: RssParams = RssParams()) -> None:
            super().__init__(road, position, speed=speed, target_speed=target_speed, timer=timer)
            self.limit_init(bounds, physics)
            _on_the_second(self)
            self.perception_noise = perception_noise  # sigma of the perceived gap [m] and speed [m/s]
            self.rng: np.random.Generator | None = None  # the step's noise (high fidelity)
            self.rss = rss

        def perceived(self, gap: float, dv: float) -> tuple[float, float]:
            """The gap to and closing speed on a car as the SUT perceives them."""
            sg, sv = self.perception_noise
            if self.rng is None or (sg == 0 and sv == 0):
                return gap, dv
            return gap + sg * float(self.rng.standard_normal()), dv + sv * float(self.rng.standard_normal())

        def acceleration(self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None) -> float:
            """IDM (highway-env's formula), with the gap and closing speed as perceived when it is the SUT's own."""
            if ego_vehicle is not self:
                return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
            target = float(np.clip(getattr(self, "target_speed", 0), 0, self.lane.speed_limit or np.inf))
            acc = self.COMFORT_ACC_MAX * (1 - np.power(max(self.speed, 0) / abs(utils.not_zero(target)), self.DELTA))
            if front_vehicle:
                gap = self.lane_distance_to(front_vehicle)
                dv = float(np.dot(self.velocity - front_vehicle.velocity, self.direction))
                gap, dv = self.perceived(gap, dv)
                ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
                d_star = self.DISTANCE_WANTED + self.speed * self.TIME_WANTED + self.speed * dv / (2 * np.sqrt(ab))
                acc -= self.COMFORT_ACC_MAX * np.power(d_star / utils.not_zero(gap), 2)
            return float(acc)

    class CarefulSut(IdmSut):
        """The system under test ``careful`` (see the module docstring)."""

        name = "careful"
        TIME_WANTED = 2.5
        POLITENESS = 0.3

        def _approaching(self, lane_index: Any) -> list[Any]:
            """Cars in ``lane_index`` or moving into it, within the RSS distance of the SUT (either way)."""
            out = []
            for v in self.road.vehicles:
                if v is self:
                    continue
                into = getattr(v, "target_lane_index", v.lane_index) == lane_index or (
                    v.lane_index == lane_index)
                if not into:
                    continue
                dx = v.position[0] - self.position[0]
                rear_v, front_v = (self.speed, v.speed) if dx >= 0 else (v.speed, self.speed)
                if abs(dx) - self.LENGTH < safe_longitudinal_distance(rear_v, front_v, self.rss):
                    out.append(v)
            return out

        def mobil(self, lane_index: Any) -> bool:
            if not super().mobil(lane_index):
                return False
            return not self._approaching(lane_index)

        def change_lane_policy(self) -> None:
            if self.lane_index != self.target_lane_index and self._approaching(self.target_lane_index):
                self.target_lane_index = self.lane_index  # give up: someone is (coming) there
                return
            super().change_lane_policy()

        def act(self, action: Any = None) -> None:
            super().act(action)
            if self.crashed:
                return
            # anticipation: a car in a neighbouring lane moving into this lane, ahead, counts as a leader
            for v in self.road.vehicles:
                if v is self or v.lane_index == self.lane_index:
                    continue
                coming = getattr(v, "target_lane_index", None) == self.lane_index
                dx = v.position[0] - self.position[0]
                if coming and 0 < dx < 100:
                    a = self.acceleration(self, v)
                    self.action["acceleration"] = float(np.clip(min(self.action["acceleration"], a),
                                                                -self.ACC_MAX, self.ACC_MAX))

    return {"Adversary": Adversary, "Traffic": Traffic, "idm": IdmSut, "careful": CarefulSut,
            "ControlledVehicle": ControlledVehicle}
