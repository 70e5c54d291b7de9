"""A pedestrian crossing in three fidelities: an adversarial pedestrian against a car's controller.

The system under test is the speed controller of a car driving towards a crosswalk; the
learner's adversary is a pedestrian who may cross the road. State ``(car_x, car_v, ped_y)``:

* ``car_x`` in 0 .. ``crosswalk + v_max``: the car's cell on its road; the crosswalk is cell
  ``crosswalk`` (14); ``car_v`` in 0 .. ``v_max`` (4): cells per step;
* ``ped_y`` in 0 .. 3: 0 the near kerb, 1 and 2 the two lanes of the road, 3 the far kerb.

Actions (the pedestrian's): 0 wait, 1 step towards the far kerb, 2 step back (clipped).

One step: the pedestrian moves, the car sees where the pedestrian now is and picks its
speed, then moves ``car_x += v'``. The controller:

* pedestrian seen on the road (``ped_y`` 1 or 2): brake, ``v' = max(v - brake, 0)`` (brake 2);
* pedestrian seen waiting on the near kerb within ``caution_range`` (8) cells of the
  crosswalk: slow to a creep, ``v' = max(v - 1, 1)``;
* otherwise: speed up, ``v' = min(v + 1, v_max)``.

A failure: the car's front enters the crosswalk (``car_x < crosswalk <= car_x'``) while the
pedestrian is on the road. The car passing the crosswalk without one ends the trajectory
(a dead end: no failure can occur afterwards). Rewards: ``failure_reward`` (+10) on a
failure, ``pass_penalty`` (-5) when the car passes safely, 0 otherwise.

The three fidelities (``fidelity``):

* ``low``: the above, deterministic (a coarse kinematic model; ``info().deterministic``).
* ``mid``: adds noise: a pedestrian's step succeeds with probability ``step_success``
  (0.8), else the pedestrian stays (hesitates).
* ``high``: adds the effect that matters for failures, sensor occlusion: a van parked at the
  near kerb hides a pedestrian waiting there while the car is ``occlusion_near`` (3) or
  more cells from the crosswalk, so the car does not slow down for them. A pedestrian who
  waits hidden behind the van and steps out when the fast car is a few cells away cannot
  be avoided; in ``low`` and ``mid`` the car has already slowed to a creep and stops. Failures
  of this kind exist only in high fidelity; the low fidelity's own failures (the pedestrian
  crosses, waits on the far kerb and steps back in front of the accelerating car) exist
  in all three, and every low-fidelity failure whose steps never put the pedestrian on the
  near kerb in the occluded zone is plausible in high fidelity.

Random pedestrian trajectories from ``(0, 2, 0)`` fail 1.3% of the time in low, 0.8% in mid
and 2.5% in high fidelity (20,000 trajectories of 20 steps each); their failures end in 3
distinct failure states in low and mid, 6 in high.

Randomness: one uniform per step from the sample's seed (splitmix64, as the grid world).
"""
from __future__ import annotations

from dataclasses import dataclass

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition
from mfrl.services.gridworld import uniforms

FIDELITIES = ("low", "mid", "high")
ACTION_NAMES = ("wait", "forward", "back")
RUN_ACTION_NAMES = ACTION_NAMES + ("run forward", "run back")  # with ``run``: two cells at once
STEPS = (0, 1, -1, 2, -2)  # each action's move of the pedestrian
NEAR_KERB = 0


@dataclass(frozen=True)
class CrossingParams:
    crosswalk: int = 14
    v_max: int = 4
    brake: int = 2
    caution_range: int = 8
    occlusion_near: int = 3
    step_success: float = 0.8
    failure_reward: float = 50.0
    pass_penalty: float = -25.0
    initial_state: tuple[int, int, int] | None = (0, 2, 0)
    lanes: int = 2
    run: bool = False
    declare_deterministic: bool = True


class Crossing:
    """One fidelity of the pedestrian crossing, as a generative model (implements ``Simulator``)."""

    def __init__(self, fidelity: str = "high", crosswalk: int = 14, v_max: int = 4, brake: int = 2,
                 caution_range: int = 8, occlusion_near: int = 3, step_success: float = 0.8, failure_reward: float = 50.0,
                 pass_penalty: float = -25.0, initial_state: tuple | list | None = (0, 2, 0), lanes: int = 2,
                 run: bool = False, declare_deterministic: bool = True) -> None:
        if fidelity not in FIDELITIES:
            raise ValueError(f"crossing fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if crosswalk < 6 or v_max < 1 or brake < 1:
            raise ValueError(f"crossing needs crosswalk >= 6, v_max >= 1 and brake >= 1, got {crosswalk}, {v_max}, {brake}")
        if lanes < 1:
            raise ValueError(f"crossing needs lanes >= 1, got {lanes}")
        if not 0.0 <= step_success <= 1.0:
            raise ValueError(f"step_success must be in [0, 1], got {step_success}")
        self.fidelity = fidelity
        self.params = CrossingParams(
            crosswalk=int(crosswalk), v_max=int(v_max), brake=int(brake), caution_range=int(caution_range),
            occlusion_near=int(occlusion_near), step_success=float(step_success),
            failure_reward=float(failure_reward), pass_penalty=float(pass_penalty),
            initial_state=None if initial_state is None else tuple(int(v) for v in initial_state),  # type: ignore[arg-type]
            lanes=int(lanes), run=bool(run), declare_deterministic=bool(declare_deterministic))
        p = self.params
        self.far_kerb = p.lanes + 1
        self.road = tuple(range(1, p.lanes + 1))
        self.action_names = RUN_ACTION_NAMES if p.run else ACTION_NAMES
        self._space = StateSpace(("car_x", "car_v", "ped_y"), (0, 0, 0), (p.crosswalk + p.v_max, p.v_max, self.far_kerb))
        if p.initial_state is not None and not self._valid_start(p.initial_state):
            raise ValueError(f"initial_state {p.initial_state} is not a state before the crosswalk")

    # -- the Simulator protocol ------------------------------------------------------

    def info(self) -> SimulatorInfo:
        p = self.params
        return SimulatorInfo(
            name="crossing", fidelity=self.fidelity, state_space=self._space, n_actions=len(self.action_names),
            reward_min=min(p.pass_penalty, 0.0), reward_max=max(p.failure_reward, 0.0), action_names=self.action_names,
            description=(f"pedestrian crossing, crosswalk at cell {p.crosswalk}, "
                         + {"low": "deterministic", "mid": "pedestrian noise",
                            "high": "pedestrian noise and an occluding van"}[self.fidelity]),
            deterministic=p.declare_deterministic and (
                self.fidelity == "low" or (self.fidelity == "mid" and p.step_success in (0.0, 1.0))))

    def reset(self, seed: int) -> State:
        """The configured initial state, or one drawn uniformly from ``seed`` (car well before the crosswalk)."""
        if self.params.initial_state is not None:
            return self.params.initial_state
        p = self.params
        x, v, y = uniforms(seed, 3)
        return (int(x * (p.crosswalk - 5)), int(v * (p.v_max + 1)), int(y * (self.far_kerb + 1)))

    def sample(self, state: State, action: int, seed: int) -> Transition:
        self._check(state, action)
        p = self.params
        move = STEPS[action]
        if move and self.fidelity != "low" and uniforms(seed, 1)[0] >= p.step_success:
            move = 0  # the pedestrian hesitates
        return self._outcome(state, move)

    def possible_steps(self, state: State, action: int) -> list[Transition]:
        """Every transition ``sample`` can give for (state, action): the step, or (mid, high) a hesitation."""
        self._check(state, action)
        move, p = STEPS[action], self.params
        moves = {move} if self.fidelity == "low" or move == 0 or p.step_success == 1.0 else \
            {0} if p.step_success == 0.0 else {move, 0}
        return [self._outcome(state, m) for m in sorted(moves)]

    def _outcome(self, state: State, move: int) -> Transition:
        p = self.params
        x, v, y = state
        y2 = min(max(y + move, NEAR_KERB), self.far_kerb)
        occluded = self.fidelity == "high" and y2 == NEAR_KERB and p.crosswalk - x >= p.occlusion_near
        v2 = self.car_speed(x, v, None if occluded else y2)
        x2 = x + v2
        failure = y2 in self.road and x < p.crosswalk <= x2
        passed = x2 >= p.crosswalk
        reward = p.failure_reward if failure else (p.pass_penalty if passed else 0.0)
        info = {"occluded": occluded, "car_passed": passed and not failure}
        if failure:  # the failure's mode: where the pedestrian was hit
            info["mode"] = self.lane_name(y2)
        return Transition((x2, v2, y2), float(reward), terminal=passed, failure=failure, info=info)

    # -- the model ---------------------------------------------------------------------

    def car_speed(self, x: int, v: int, seen_y: int | None) -> int:
        """The controller's speed for the next step, given where it sees the pedestrian (None: nowhere)."""
        p = self.params
        if seen_y in self.road:
            return max(v - p.brake, 0)
        if seen_y == NEAR_KERB and p.crosswalk - x <= p.caution_range:
            return max(v - 1, 1)
        return min(v + 1, p.v_max)

    def lane_name(self, y: int) -> str:
        """The failure mode of a pedestrian hit in lane y: the near or far lane (two lanes), else lane y."""
        if self.params.lanes == 2:
            return "pedestrian in the near lane" if y == 1 else "pedestrian in the far lane"
        return f"pedestrian in lane {y}"

    # -- helpers -----------------------------------------------------------------------

    def _valid_start(self, state: State) -> bool:
        return self._space.contains(state) and state[0] < self.params.crosswalk

    def _check(self, state: State, action: object) -> None:
        if not self._valid_start(state):
            raise InvalidRequest(f"crossing: state {state!r} is not (car_x, car_v, ped_y) with car_x < "
                                 f"{self.params.crosswalk}, car_v in [0, {self.params.v_max}], ped_y in "
                                 f"[0, {self.far_kerb}]")
        if type(action) is not int or not 0 <= action < len(self.action_names):
            raise InvalidRequest(f"crossing: action {action!r} is not an int in [0, {len(self.action_names) - 1}]")

