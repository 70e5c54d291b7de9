"""Responsibility-Sensitive Safety (RSS; Shalev-Shwartz, Shammah, Shashua 2017) for two cars on a straight road.

Who is responsible for a collision: the car that did not comply with RSS's *proper response*
during the dangerous situation that ended in it. The pieces, as in the paper (section 3):

* **safe distances** (``safe_longitudinal_distance``: Definition 1, same direction;
  ``safe_lateral_distance``: Definition 6 with the lateral fluctuation margin mu): the gaps at
  which the rear (or each lateral) car can still avoid a collision if, after its response time
  rho, it brakes with at least ``brake_min`` while the other brakes with at most ``brake_max``.
  The formulas are ad-rss's (``calculateSafeLongitudinalDistanceSameDirection``,
  ``calculateSafeLateralDistance``), which ``tests/test_rss.py`` checks against when ad-rss is
  installed;
* **dangerous situation**: the longitudinal *and* the lateral distances both below their safe
  values. Its **blame time** t_b is the first instant of the dangerous period;
* **proper response** (Definition 9/10), decided by which distance was still safe just before
  t_b:

  - the longitudinal distance was safe (a car closed in from behind in the same lane, or the
    front car braked): the *rear* car must, after its response time, brake with at least
    ``brake_min`` (until it stands still); the front car must not brake harder than
    ``brake_max``;
  - the lateral distance was safe (a car moved sideways towards one it was level with or close
    to: a cut-in, a lane change into an occupied gap, a swerve from alongside): *each* car must
    not accelerate towards the other by more than ``lat_accel_max`` during its response time,
    and after it must brake its lateral speed towards the other with at least ``lat_brake_min``
    until it moves towards the other no more;
  - both were safe (they became unsafe at the same instant): both responses;
  - our completion (the paper's rule read literally never asks a car that was cut in on to
    brake, however long after the cut-in it closes in): once the sideways manoeuvre is over
    (neither car moves towards the other) and the situation is still dangerous, it is a
    following situation, and the rear car owes the longitudinal response from then on. A car
    that cut into an unsafe gap is responsible for a collision during its manoeuvre; the car
    behind, for one it drives into after it.

* **responsibility** (Definition 11): a car that did not comply at some instant of the
  dangerous period is responsible for a collision that ends it - RSS can make both responsible.
  ``responsibility`` turns the two cars' breaches into the one verdict the falsifier reports
  (the reasons in its docstring and docs/highway.md).

Why not ad-rss in the loop: its ``RssCheck`` judges one ego against a world model (road areas,
lane segments, occupied regions) rebuilt for every call and returns the ego's proper response,
not who broke it at a collision - the bookkeeping here is needed either way; its formulas cost
about 40 us a call through the binding against about 1 us here; and its wheels are Linux x86_64
only, where highway-env runs anywhere. It is the test oracle instead (the ``test`` extra).

``PairMonitor`` follows one pair through an episode, one simulation step at a time, and keeps
each car's breaches at contact (``Violation`` records: the kind, the rule, the time, the
distances); ``responsibility`` gives the verdict.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

LONGITUDINAL, LATERAL = "longitudinal", "lateral"
# the kinds of breach: moving sideways towards the other car (a cut-in, a lane change into an unsafe gap, a swerve),
# not braking (or accelerating) as the rear car, braking harder than brake_max as the front car
SIDEWAYS, REAR, FRONT = "sideways", "rear", "front"


@dataclass(frozen=True)
class RssParams:
    """RSS's parameters (one set for every car); the defaults and why, in docs/highway.md.

    ``response_time`` rho [s]; longitudinal accelerations [m/s^2]: ``accel_max`` (the most a car
    may accelerate during rho), ``brake_min`` (the least the responding rear car must brake),
    ``brake_max`` (the most a front car may brake: the adversary's bound, so an adversary
    within its bounds never breaks the front car's rule); lateral [m/s^2]: ``lat_accel_max``,
    ``lat_brake_min``; ``mu`` the lateral fluctuation margin [m]; tolerances for measuring
    compliance from a discrete simulation (``tol_accel`` m/s^2, ``tol_lat_speed`` m/s).
    """

    response_time: float = 0.5
    accel_max: float = 3.0
    brake_min: float = 4.0
    brake_max: float = 6.0
    lat_accel_max: float = 0.2
    lat_brake_min: float = 0.8
    mu: float = 0.1
    tol_accel: float = 0.25
    tol_lat_speed: float = 0.05

    def __post_init__(self) -> None:
        for name in ("response_time", "accel_max", "brake_min", "brake_max", "lat_accel_max", "lat_brake_min"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"RSS {name} must be a positive number, got {value}")
        if self.brake_min > self.brake_max:
            raise ValueError(f"RSS brake_min ({self.brake_min}) must not exceed brake_max ({self.brake_max})")
        if not (math.isfinite(self.mu) and self.mu >= 0):
            raise ValueError(f"RSS mu must be a number >= 0, got {self.mu}")


def safe_longitudinal_distance(v_rear: float, v_front: float, p: RssParams) -> float:
    """RSS Definition 1: the least safe gap [m] behind a car at ``v_front`` for a car at ``v_rear`` (same direction)."""
    v_rear, v_front = max(v_rear, 0.0), max(v_front, 0.0)
    rho = p.response_time
    v_after = v_rear + rho * p.accel_max
    d = v_rear * rho + 0.5 * p.accel_max * rho ** 2 + v_after ** 2 / (2 * p.brake_min) - v_front ** 2 / (2 * p.brake_max)
    return max(d, 0.0)


def safe_lateral_distance(v_left: float, v_right: float, p: RssParams) -> float:
    """RSS Definition 6: the least safe lateral gap [m] between a car on the left moving rightwards at
    ``v_left`` and a car on the right moving rightwards at ``v_right`` (so towards each other is
    ``v_left > 0`` and ``v_right < 0``)."""
    rho, a, b = p.response_time, p.lat_accel_max, p.lat_brake_min
    v1 = v_left + rho * a  # the left car pushing right for rho
    v2 = v_right - rho * a  # the right car pushing left for rho
    # after rho each brakes its lateral speed towards the other; a car then moving away is given
    # no credit for moving further away (it may stop at once): ad-rss's reading of Definition 6
    left_travel = (v_left + v1) / 2 * rho + (v1 ** 2 / (2 * b) if v1 > 0 else 0.0)
    right_travel = (v_right + v2) / 2 * rho - (v2 ** 2 / (2 * b) if v2 < 0 else 0.0)
    return max(left_travel - right_travel + p.mu, 0.0)


@dataclass(frozen=True)
class Body:
    """One car at one instant, in road coordinates: ``x`` along the road, ``y`` across it
    (larger y = further right), velocities and longitudinal acceleration, body size."""

    x: float
    y: float
    vx: float
    vy: float
    ax: float
    length: float = 5.0
    width: float = 2.0


def required_deceleration(rear: Body, front: Body) -> float:
    """The deceleration [m/s^2] the rear car needs to stop closing in before contact, the front car
    keeping its acceleration: ``-a_front + dv * |dv| / (2 * gap)`` (commonroad-crime's a_req, as a
    deceleration; may be negative: no braking needed); infinite at contact."""
    lon = gaps(rear, front)[0]
    if lon <= 0.0:
        return math.inf
    closing = rear.vx - front.vx
    return -front.ax + closing * abs(closing) / (2 * lon)


def gaps(a: Body, b: Body) -> tuple[float, float]:
    """(longitudinal, lateral) gaps between the two bodies [m], 0 where they overlap."""
    lon = max(abs(a.x - b.x) - (a.length + b.length) / 2, 0.0)
    lat = max(abs(a.y - b.y) - (a.width + b.width) / 2, 0.0)
    return lon, lat


@dataclass(frozen=True)
class Violation:
    """A car broke its proper response: which rule, when, and the situation at the blame time."""

    kind: str  # SIDEWAYS, REAR or FRONT
    rule: str  # e.g. "lateral: moved towards the other car after its response time"
    response: str  # LONGITUDINAL or LATERAL
    time_s: float  # when it broke it
    blame_time_s: float  # when the situation became dangerous
    lon_gap_m: float  # at the blame time
    lat_gap_m: float
    safe_lon_m: float
    safe_lat_m: float
    value: float  # what it did (an acceleration [m/s^2] or a lateral speed [m/s])
    limit: float  # what the rule allowed
    # REAR only: the deceleration the rear car needed, when it broke the rule, to avoid contact (the
    # front car keeping its acceleration); and the counterfactual: had it braked with brake_min from
    # then on, the front car moving as it did, the smallest gap it would have kept until now
    # (``avoidable``: always more than 0, so its proper response would have avoided the contact)
    required_decel_mps2: float | None = None
    counterfactual_gap_m: float | None = None
    avoidable: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class _Danger:
    """The open dangerous period of a pair."""

    start: float
    responses: tuple[str, ...]  # LONGITUDINAL and/or LATERAL
    rear: int  # index (0/1) of the rear car at the blame time
    left: int  # index of the left car
    toward0: tuple[float, float]  # each car's lateral speed towards the other at t0
    toward_b: tuple[float, float]  # ... at the blame time
    t0: float  # the last instant before the blame time (the blame time itself at an episode's start)
    gaps: tuple[float, float]
    safe: tuple[float, float]
    violations: list[Violation | None] = field(default_factory=lambda: [None, None])  # each car's first breach
    by_kind: list[dict[str, Violation]] = field(default_factory=lambda: [{}, {}])  # ... and first of each kind
    lon_start: float = 0.0  # when the longitudinal response began (the blame time, or the end of the manoeuvre)
    # per car with a REAR breach: (its time, position, speed then; the smallest gap it would have kept by
    # braking with brake_min from then, the other car moving as it did)
    counterfactual: dict[int, list[float]] = field(default_factory=dict)


class PairMonitor:
    """RSS between two cars over an episode: call ``update`` after every simulation step."""

    def __init__(self, params: RssParams) -> None:
        self.p = params
        self.prev_unsafe: tuple[bool, bool] | None = None  # (lon, lat) unsafe at the previous update
        self.danger: _Danger | None = None
        self.past: list[_Danger] = []  # the dangerous periods that ended safely, earliest first
        self.last: dict[str, float] = {}  # the latest distances (for reports)
        self._prev: tuple[float, tuple[Body, Body]] | None = None  # the previous update's time and bodies
        self.frozen = False  # the cars have touched: the verdict stands (later updates change nothing)
        self.at_contact: tuple[Body, Body] | None = None  # the bodies when they touched

    def freeze(self) -> None:
        """Keep the situation as it is now: call it at contact, before the impact pushes the cars apart."""
        if not self.frozen and self._prev is not None:
            self.at_contact = self._prev[1]
        self.frozen = True

    @staticmethod
    def _toward(bodies: tuple[Body, Body], left: int) -> tuple[float, float]:
        """Each car's lateral speed towards the other (the left car's rightwards, the right car's leftwards)."""
        return tuple(b.vy if i == left else -b.vy for i, b in enumerate(bodies))  # type: ignore[return-value]

    def update(self, t: float, a: Body, b: Body) -> None:
        if self.frozen:
            return
        p, bodies = self.p, (a, b)
        lon, lat = gaps(a, b)
        rear = 0 if a.x <= b.x else 1
        left = 0 if a.y <= b.y else 1
        front = 1 - rear
        safe_lon = safe_longitudinal_distance(bodies[rear].vx, bodies[front].vx, p)
        v_left, v_right = bodies[left].vy, bodies[1 - left].vy
        safe_lat = safe_lateral_distance(v_left, v_right, p)
        unsafe = (lon <= safe_lon, lat <= safe_lat)  # touching (a gap of 0) is never safe
        self.last = {"lon_gap_m": lon, "lat_gap_m": lat, "safe_lon_m": safe_lon, "safe_lat_m": safe_lat}
        if unsafe[0] and unsafe[1]:
            if self.danger is None:
                before = self.prev_unsafe if self.prev_unsafe is not None else (False, False)
                responses = tuple(r for r, was_unsafe in ((LONGITUDINAL, before[0]), (LATERAL, before[1]))
                                  if not was_unsafe) or (LONGITUDINAL, LATERAL)
                # the lateral limits start from the last instant before the blame time: in a discrete
                # simulation the blame time is detected up to one step late, after a sideways move began
                t0, ref = self._prev if self._prev is not None else (t, bodies)
                self.danger = _Danger(t, responses, rear, left, self._toward(ref, left),
                                      self._toward(bodies, left), t0, (lon, lat), (safe_lon, safe_lat), lon_start=t)
            elif LONGITUDINAL not in self.danger.responses and max(self._toward(bodies, self.danger.left)) <= p.tol_lat_speed:
                # the sideways manoeuvre is over and the situation is still dangerous: now a following one,
                # and the rear car owes the longitudinal response from here on (our completion of RSS)
                self.danger.responses = (*self.danger.responses, LONGITUDINAL)
                self.danger.lon_start, self.danger.rear = t, rear
            self._check(t, bodies)
            self._follow_counterfactual(t, bodies)
        else:
            if self.danger is not None:
                self.past.append(self.danger)
            self.danger = None
        self.prev_unsafe = unsafe
        self._prev = (t, bodies)

    def _check(self, t: float, bodies: tuple[Body, Body]) -> None:
        d, p = self.danger, self.p
        assert d is not None
        since = t - d.start
        if LONGITUDINAL in d.responses:
            rear, front = bodies[d.rear], bodies[1 - d.rear]
            since_lon = t - d.lon_start
            if since_lon > p.response_time and rear.vx > 0.1 and rear.ax > -p.brake_min + p.tol_accel:
                self._note(d.rear, t, REAR, "longitudinal: the rear car did not brake with at least "
                           f"{p.brake_min:g} m/s^2 after its response time", rear.ax, -p.brake_min, bodies)
            elif since_lon <= p.response_time and rear.ax > p.accel_max + p.tol_accel:
                self._note(d.rear, t, REAR, "longitudinal: the rear car accelerated harder than "
                           f"{p.accel_max:g} m/s^2 in its response time", rear.ax, p.accel_max, bodies)
            if front.ax < -p.brake_max - p.tol_accel:
                self._note(1 - d.rear, t, FRONT, f"longitudinal: the front car braked harder than "
                           f"{p.brake_max:g} m/s^2", front.ax, -p.brake_max, bodies)
        if LATERAL in d.responses:
            toward = self._toward(bodies, d.left)
            for i in (0, 1):
                if since <= p.response_time:
                    limit = d.toward0[i] + p.lat_accel_max * (t - d.t0)
                    rule = (f"lateral: moved towards the other car faster than {p.lat_accel_max:g} m/s^2 allows "
                            "in its response time")
                else:
                    at_rho = d.toward0[i] + p.lat_accel_max * (d.start + p.response_time - d.t0)
                    limit = max(0.0, at_rho - p.lat_brake_min * (since - p.response_time))
                    rule = (f"lateral: kept moving towards the other car after its response time (braking its "
                            f"lateral speed with less than {p.lat_brake_min:g} m/s^2)")
                if toward[i] > limit + p.tol_lat_speed and toward[i] > p.tol_lat_speed:
                    self._note(i, t, SIDEWAYS, rule, toward[i], limit, bodies)

    def _note(self, car: int, t: float, kind: str, rule: str, value: float, limit: float,
              bodies: tuple[Body, Body]) -> None:
        d = self.danger
        assert d is not None
        if kind in d.by_kind[car]:  # the first breach of each kind in this dangerous period is the one reported
            return
        need = None
        if kind == REAR:
            need = required_deceleration(bodies[car], bodies[1 - car])
            need = need if math.isfinite(need) else None
            d.counterfactual[car] = [t, bodies[car].x, bodies[car].vx, gaps(*bodies)[0]]
        v = Violation(kind, rule, LATERAL if kind == SIDEWAYS else LONGITUDINAL, t, d.start, d.gaps[0], d.gaps[1],
                      d.safe[0], d.safe[1], float(value), float(limit), need)
        d.by_kind[car][kind] = v
        if d.violations[car] is None:
            d.violations[car] = v

    def _follow_counterfactual(self, t: float, bodies: tuple[Body, Body]) -> None:
        """Where each car with a REAR breach would be now had it braked with brake_min since (straight
        along the road, to a stop), and the smallest gap to the other car it would have kept."""
        assert self.danger is not None
        for car, cf in self.danger.counterfactual.items():
            t0, x0, v0, _ = cf
            tau, b = min(max(t - t0, 0.0), max(v0, 0.0) / self.p.brake_min), self.p.brake_min
            x = x0 + v0 * tau - 0.5 * b * tau ** 2
            me, other = bodies[car], bodies[1 - car]
            gap = (other.x - x) - (me.length + other.length) / 2  # it was the rear car: the other is ahead
            cf[3] = min(cf[3], gap)

    def violations(self) -> tuple[Violation | None, Violation | None]:
        """Each car's first breach of the proper response in the open dangerous period (None: it complied)."""
        if self.danger is None:
            return None, None
        return self.danger.violations[0], self.danger.violations[1]

    def earlier_breaches(self, car: int) -> list[Violation]:
        """Car ``car``'s breaches in the dangerous periods before the open one (they ended safely, so RSS
        holds them against no later collision; reported beside the verdict, for the reader to weigh)."""
        return [v for d in self.past for v in sorted(d.by_kind[car].values(), key=lambda v: v.time_s)]

    def breaches(self, car: int) -> dict[str, Violation]:
        """Car ``car``'s (0 or 1, as passed to ``update``) first breach of each kind in the open dangerous period."""
        if self.danger is None:
            return {}
        out = dict(self.danger.by_kind[car])
        cf = self.danger.counterfactual.get(car)
        if REAR in out and cf is not None:
            out[REAR] = replace(out[REAR], counterfactual_gap_m=cf[3], avoidable=cf[3] > 0.0)
        return out

    @property
    def blame_time(self) -> float | None:
        return None if self.danger is None else self.danger.start

    @property
    def responses(self) -> tuple[str, ...]:
        return () if self.danger is None else self.danger.responses


SUT, OTHER, NOBODY = "sut", "other", "nobody"


VERDICTS = ("counterfactual", "literal")  # ``responsibility``'s readings: with its row 2 (the default), or without


def responsibility(sut: dict[str, Violation], other: dict[str, Violation],
                   verdict: str = "counterfactual") -> tuple[str, str, Violation | None]:
    """The verdict on a collision of the system under test with another car, from each one's breaches
    (``PairMonitor.breaches``) in the dangerous period that ended in it: (SUT | OTHER | NOBODY, the
    reason, the decisive breach).

    RSS makes every car that broke its proper response responsible (Definition 11), so both can be.
    The verdict reports one, from RSS and the issue's rule ("an adversary cutting into a gap below its
    own safe distance, or swerving from alongside, is the adversary's responsibility and never a
    failure of the system under test"), in this order:

    1. the other car moved sideways towards the SUT in breach of the lateral response (it cut into an
       unsafe gap, swerved from alongside), or braked harder than ``brake_max`` as the front car (a
       brake the SUT was entitled to rule out): OTHER, whatever the SUT did - these are breaches no
       proper response of the SUT's can be asked to absorb;
    2. the other car, as the rear car, did not brake (or accelerated beyond ``accel_max`` in its
       response time) when braking with ``brake_min`` from then would still have avoided the contact
       (``Violation.avoidable``: had it braked so, the SUT moving as it did, it would have kept a gap
       until the contact): OTHER, even after an unsafe lane change of the SUT's -
       the rear car's own breach, not the SUT's, made the collision (a car that changes lanes 37 m ahead
       of another and is rammed 9 s later by a car accelerating all the way is not at fault);
    3. the SUT broke its proper response (a lane change into a gap below the other's safe distance, a
       swerve, not braking as the rear car): SUT - when the other car also broke it as the rear car, its
       proper response came too late to avoid the contact (2 did not apply), so the SUT's breach made it;
    4. only the other car broke it (as the rear car, closing in or not braking): OTHER;
    5. nobody did: NOBODY (an accident within RSS's assumptions, e.g. both braking as allowed).

    ``verdict = "literal"`` leaves out 2 (an ablation: the SUT's breach then decides against any rear
    car's), to measure what the counterfactual changes.
    """
    exonerating = [other[k] for k in (SIDEWAYS, FRONT) if k in other]
    if exonerating:
        first = min(exonerating, key=lambda v: v.time_s)
        return OTHER, first.rule, first
    rear = other.get(REAR)
    if rear is not None and rear.avoidable and verdict == "counterfactual":
        return OTHER, (f"{rear.rule}, when braking with it would still have avoided the contact (by "
                       f"{rear.counterfactual_gap_m:.1f} m)"), rear
    if sut:
        first = min(sut.values(), key=lambda v: v.time_s)
        if rear is not None:
            why = ("and braking with brake_min from then would have avoided the contact, which the literal verdict "
                   "does not weigh" if rear.avoidable else
                   "but braking with brake_min from then would not have avoided the contact")
            return SUT, (f"{first.rule} (the SUT's breach; the other car also broke RSS as the rear car, {why}: "
                         f"{rear.rule})"), first
        return SUT, first.rule, first
    if rear is not None:
        return OTHER, rear.rule, rear
    return NOBODY, "no car broke RSS's proper response", None
