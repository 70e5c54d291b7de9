"""RSS (services/rss.py): the safe distances by hand and against ad-rss, every branch of the verdict on scripted motions."""
from __future__ import annotations

import math
import random
import warnings

import pytest

from mfrl.services.rss import (FRONT, LATERAL, LONGITUDINAL, NOBODY, OTHER, REAR, SIDEWAYS, SUT, Body, PairMonitor,
                               RssParams, Violation, gaps, responsibility, safe_lateral_distance,
                               safe_longitudinal_distance)

P = RssParams()
DT = 0.1


def test_the_longitudinal_safe_distance_by_hand():
    # rear 25 m/s, front 25 m/s, rho 0.5, accel 3, brake_min 4, brake_max 6:
    # 25*0.5 + 0.5*3*0.25 + 26.5^2/8 - 25^2/12 = 12.5 + 0.375 + 87.78125 - 52.08333
    assert safe_longitudinal_distance(25.0, 25.0, P) == pytest.approx(48.57292, abs=1e-4)
    assert safe_longitudinal_distance(10.0, 30.0, P) == 0.0  # the front car pulls away: any gap is safe
    assert safe_longitudinal_distance(-3.0, 0.0, P) == pytest.approx(0.375 + 1.5 ** 2 / 8)  # speeds below 0 count as 0


def test_the_lateral_safe_distance_by_hand():
    # both still: mu + each pushing towards the other for rho at 0.2 m/s^2, then braking at 0.8
    # (0 + 0.1)/2*0.5 + 0.1^2/1.6, twice, + 0.1
    assert safe_lateral_distance(0.0, 0.0, P) == pytest.approx(0.1 + 2 * (0.025 + 0.00625))
    # the left car moving right at 1 m/s, the right one moving away at 1 m/s (no credit for moving away)
    left = (1.0 + 1.1) / 2 * 0.5 + 1.1 ** 2 / 1.6
    right = (1.0 + 0.9) / 2 * 0.5
    assert safe_lateral_distance(1.0, 1.0, P) == pytest.approx(left - right + 0.1)
    assert safe_lateral_distance(-2.0, 2.0, P) == 0.0  # moving apart fast


def test_the_safe_distances_are_ad_rss_s():
    """The reference implementation (the C++ library CARLA uses), where it is installed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ad = pytest.importorskip("ad_rss", reason="ad-rss is not installed (pip install ad-rss: Linux x86_64 wheels)")
    c, w, s, phys = ad.rss.core, ad.rss.world, ad.rss.structured, ad.physics

    def state(v_lon: float, v_lat: float) -> object:
        o = c.RelativeObjectState()
        o.object_type = w.ObjectType.OtherVehicle
        d = o.dynamics
        d.alpha_lon.accel_max, d.alpha_lon.brake_max = phys.Acceleration(P.accel_max), phys.Acceleration(-P.brake_max)
        d.alpha_lon.brake_min, d.alpha_lon.brake_min_correct = phys.Acceleration(-P.brake_min), phys.Acceleration(-3)
        d.alpha_lat.accel_max, d.alpha_lat.brake_min = phys.Acceleration(P.lat_accel_max), phys.Acceleration(-P.lat_brake_min)
        d.lateral_fluctuation_margin, d.response_time = phys.Distance(P.mu), phys.Duration(P.response_time)
        d.max_speed_on_acceleration = phys.Speed(100)
        u = d.unstructured_settings
        u.pedestrian_turning_radius, u.drive_away_max_angle = phys.Distance(2.0), phys.Angle(2.4)
        u.vehicle_yaw_rate_change, u.vehicle_min_radius = phys.AngularAcceleration(0.3), phys.Distance(3.5)
        u.vehicle_trajectory_calculation_step = phys.Duration(0.2)
        un = o.unstructured_object_state
        un.yaw, un.yaw_rate, un.steering_angle = phys.Angle(0), phys.AngularVelocity(0), phys.Angle(0)
        un.dimension.length, un.dimension.width = phys.Distance(5), phys.Distance(2)
        un.center_point.x, un.center_point.y = phys.Distance(0), phys.Distance(0)
        un.speed_range.minimum, un.speed_range.maximum = phys.Speed(0), phys.Speed(50)
        so = o.structured_object_state
        so.distance_to_enter_intersection = so.distance_to_leave_intersection = phys.Distance(1000)
        so.velocity.speed_lon_min = so.velocity.speed_lon_max = phys.Speed(v_lon)
        so.velocity.speed_lat_min = so.velocity.speed_lat_max = phys.Speed(v_lat)
        return o

    rng = random.Random(0)
    for _ in range(300):
        vr, vf, v1, v2 = rng.uniform(0, 40), rng.uniform(0, 40), rng.uniform(-3, 3), rng.uniform(-3, 3)
        lon, lat = phys.Distance(0), phys.Distance(0)
        assert s.calculateSafeLongitudinalDistanceSameDirection(state(vf, 0), state(vr, 0), lon)
        assert s.calculateSafeLateralDistance(state(20, v1), state(20, v2), lat)
        assert float(str(lon)) == pytest.approx(safe_longitudinal_distance(vr, vf, P), abs=1e-3)
        assert float(str(lat)) == pytest.approx(safe_lateral_distance(v1, v2, P), abs=1e-3)


def test_gaps_between_bodies():
    assert gaps(Body(0, 0, 0, 0, 0), Body(12, 0, 0, 0, 0)) == (7.0, 0.0)
    assert gaps(Body(0, 0, 0, 0, 0), Body(3, 4, 0, 0, 0)) == (0.0, 2.0)
    assert gaps(Body(0, 0, 0, 0, 0), Body(2, 1, 0, 0, 0)) == (0.0, 0.0)


# -- scripted motions: a car is (x, y, vx, vy) integrated with an acceleration profile ------------

class Car:
    def __init__(self, x: float, y: float, vx: float, vy: float = 0.0) -> None:
        self.x, self.y, self.vx, self.vy, self.ax = x, y, vx, vy, 0.0

    def move(self, ax: float = 0.0, ay: float = 0.0) -> None:
        self.ax = ax
        self.vx = max(self.vx + ax * DT, 0.0)
        self.vy += ay * DT
        self.x += self.vx * DT
        self.y += self.vy * DT

    def body(self) -> Body:
        return Body(self.x, self.y, self.vx, self.vy, self.ax)


def drive(a: Car, b: Car, steps: int, control) -> tuple[PairMonitor, list]:
    """Run both cars for ``steps`` of DT, ``control(k, a, b)`` moving them; the monitor after each step."""
    mon = PairMonitor(P)
    mon.update(0.0, a.body(), b.body())
    seen = []
    for k in range(1, steps + 1):
        control(k, a, b)
        mon.update(k * DT, a.body(), b.body())
        seen.append((mon.blame_time, mon.responses, mon.violations()))
    return mon, seen


def test_a_rear_car_that_does_not_brake_breaks_the_longitudinal_response():
    # same lane, 20 m/s both, 40 m gap (safe: 35.6 m); the front brakes at 6 (allowed), the rear keeps going
    rear, front = Car(0, 0, 20), Car(45, 0, 20)
    mon, _ = drive(rear, front, 20, lambda k, a, b: (a.move(0.0), b.move(-6.0)))
    v_rear, v_front = mon.violations()
    assert mon.responses == (LONGITUDINAL,)  # the lateral distance was unsafe all along (one lane)
    assert v_front is None and v_rear is not None and v_rear.response == LONGITUDINAL
    assert "did not brake" in v_rear.rule and v_rear.time_s > mon.blame_time + P.response_time


def test_a_rear_car_that_brakes_in_time_complies():
    rear, front = Car(0, 0, 20), Car(45, 0, 20)
    state = {"t_b": None}

    def control(k: int, a: Car, b: Car) -> None:
        b.move(-6.0)
        a.move(-6.0 if k * DT > 0.45 else 0.0)  # brakes from 0.5 s on, inside its response time of any t_b >= 0

    mon, seen = drive(rear, front, 30, control)
    assert any(s[0] is not None for s in seen)  # it was dangerous at some point
    assert all(s[2] == (None, None) for s in seen)
    del state


def test_a_front_car_braking_beyond_brake_max_breaks_its_rule():
    rear, front = Car(0, 0, 20), Car(45, 0, 20)
    mon, _ = drive(rear, front, 20, lambda k, a, b: (a.move(0.0), b.move(-9.0)))
    v_rear, v_front = mon.violations()
    assert v_front is not None and "braked harder" in v_front.rule


def test_moving_sideways_into_a_car_alongside_breaks_the_lateral_response():
    # adjacent lanes (centres 4 m apart: 2 m between the bodies), level (lon unsafe); b steers towards a
    a, b = Car(0, 0, 25), Car(3, 4, 25)

    def control(k: int, a: Car, b: Car) -> None:
        a.move()
        b.move(ay=-10.0 if k <= 2 else 0.0)  # to 2 m/s towards a within 0.2 s

    mon, seen = drive(a, b, 8, control)
    blame = next(s for s in seen if s[0] is not None)
    assert blame[1] == (LATERAL,)  # the longitudinal distance was unsafe before: a lateral situation
    v_a, v_b = mon.violations()
    assert v_a is None and v_b is not None and "in its response time" in v_b.rule


def test_keeping_on_sideways_after_the_response_time_breaks_it_too():
    # b already drifts towards a at 1 m/s when the lateral distance turns unsafe; it keeps drifting
    a, b = Car(0, 0, 25), Car(3, 5.5, 25, vy=-1.0)
    mon, seen = drive(a, b, 40, lambda k, a, b: (a.move(), b.move()))
    v_a, v_b = mon.violations()
    assert v_a is None and v_b is not None and "after its response time" in v_b.rule
    # the same drift, braked laterally at 1 m/s^2 from the blame time on: it complies
    a, b = Car(0, 0, 25), Car(3, 5.5, 25, vy=-1.0)
    mon2 = PairMonitor(P)
    mon2.update(0.0, a.body(), b.body())
    for k in range(1, 40):
        a.move()
        braking = mon2.blame_time is not None and b.vy < 0
        b.move(ay=1.0 if braking else 0.0)
        mon2.update(k * DT, a.body(), b.body())
    assert mon2.blame_time is not None and mon2.violations() == (None, None)


def test_both_distances_turning_unsafe_at_once_need_both_responses():
    # b comes from behind in the next lane, fast and drifting in: one step makes both distances unsafe
    mon = PairMonitor(P)
    a0, b0 = Body(100, 0, 20, 0, 0), Body(0, 6, 20, 0, 0)
    mon.update(0.0, a0, b0)
    mon.update(0.1, Body(102, 0, 20, 0, 0), Body(90, 3.2, 30, -1.0, 0))
    assert mon.blame_time == pytest.approx(0.1) and set(mon.responses) == {LONGITUDINAL, LATERAL}


def test_a_safe_distance_again_ends_the_dangerous_period_and_its_violations():
    rear, front = Car(0, 0, 20), Car(45, 0, 20)
    mon, _ = drive(rear, front, 20, lambda k, a, b: (a.move(0.0), b.move(-6.0)))
    assert mon.violations()[0] is not None
    mon.update(3.0, Body(0, 0, 5, 0, 0), Body(200, 0, 5, 0, 0))  # far apart: safe
    assert mon.blame_time is None and mon.violations() == (None, None)


def test_a_contact_freezes_the_verdict():
    rear, front = Car(0, 0, 20), Car(45, 0, 20)
    mon, _ = drive(rear, front, 20, lambda k, a, b: (a.move(0.0), b.move(-6.0)))
    verdict = mon.violations()
    mon.freeze()
    mon.update(5.0, Body(0, 0, 5, 0, 0), Body(200, 0, 5, 0, 0))
    assert mon.violations() == verdict and verdict[0] is not None


def test_bad_parameters_name_the_problem():
    with pytest.raises(ValueError, match="response_time must be a positive number"):
        RssParams(response_time=0.0)
    with pytest.raises(ValueError, match="brake_min .* must not exceed brake_max"):
        RssParams(brake_min=7.0)
    with pytest.raises(ValueError, match="mu must be"):
        RssParams(mu=math.nan)


# -- the verdict: every branch of ``responsibility`` ------------------------------------------------

def breach(kind: str, t: float = 1.0, avoidable: bool | None = None) -> Violation:
    response = LATERAL if kind == SIDEWAYS else LONGITUDINAL
    gap = None if avoidable is None else (3.0 if avoidable else -1.0)
    return Violation(kind, f"{kind} rule", response, t, 0.5, 10.0, 0.5, 40.0, 2.0, 1.0, 0.0,
                     None if kind != REAR else 5.0, gap, avoidable)


@pytest.mark.parametrize("sut, other, verdict, decisive", [
    ({}, {SIDEWAYS: breach(SIDEWAYS)}, OTHER, SIDEWAYS),  # 1: a cut-in or a swerve into the SUT
    ({REAR: breach(REAR, 2.0, False)}, {SIDEWAYS: breach(SIDEWAYS, 1.0)}, OTHER, SIDEWAYS),  # whatever the SUT then did
    ({SIDEWAYS: breach(SIDEWAYS)}, {SIDEWAYS: breach(SIDEWAYS, 1.5)}, OTHER, SIDEWAYS),  # both swerved
    ({REAR: breach(REAR, 1.0, False)}, {FRONT: breach(FRONT)}, OTHER, FRONT),  # a brake beyond brake_max
    ({SIDEWAYS: breach(SIDEWAYS)}, {REAR: breach(REAR, 3.0, True)}, OTHER, REAR),  # 2: it could have braked in time
    ({SIDEWAYS: breach(SIDEWAYS)}, {REAR: breach(REAR, 3.0, False)}, SUT, SIDEWAYS),  # 3: too close: the SUT's cut-in
    ({SIDEWAYS: breach(SIDEWAYS)}, {}, SUT, SIDEWAYS),
    ({REAR: breach(REAR, 1.0, False)}, {}, SUT, REAR),  # the SUT did not brake for a front car braking within bounds
    ({}, {REAR: breach(REAR, 1.0, False)}, OTHER, REAR),  # 4: the other car closed in from behind
    ({}, {REAR: breach(REAR, 1.0, True)}, OTHER, REAR),  # ... or did not brake
    ({}, {}, NOBODY, None),  # 5
])
def test_every_branch_of_the_verdict(sut, other, verdict, decisive):
    got, reason, v = responsibility(sut, other)
    assert got == verdict
    assert (v.kind if v else None) == decisive
    if decisive:
        assert reason.startswith(f"{decisive} rule")
    if verdict == SUT and REAR in other:  # both broke RSS: the reason names both
        assert "would not have avoided" in reason and "rear rule" in reason
    if verdict == OTHER and sut and decisive == REAR:
        assert "would still have avoided the contact (by 3.0 m)" in reason
    if verdict == NOBODY:
        assert reason == "no car broke RSS's proper response"


def test_the_literal_verdict_leaves_out_the_counterfactual():
    sut, other = {SIDEWAYS: breach(SIDEWAYS)}, {REAR: breach(REAR, 3.0, True)}
    assert responsibility(sut, other)[0] == OTHER
    got, reason, v = responsibility(sut, other, "literal")
    assert (got, v.kind) == (SUT, SIDEWAYS) and "literal verdict does not weigh" in reason


def test_the_first_exonerating_breach_decides_when_there_are_two():
    got, _, v = responsibility({}, {SIDEWAYS: breach(SIDEWAYS, 2.0), FRONT: breach(FRONT, 1.0)})
    assert (got, v.kind) == (OTHER, FRONT)


def lane_change_then_rammed(gap: float, dv: float, brake_b: float = 0.0) -> PairMonitor:
    """Scripted: a (the SUT) moves from the next lane into b's, ``gap`` m (centres) ahead of it, b ``dv``
    faster; b keeps its speed (or brakes with ``brake_b`` once a's manoeuvre is over) until they collide
    or 6 s pass."""
    a, b = Car(gap, 4, 25), Car(0, 0, 25 + dv)
    mon = PairMonitor(P)
    mon.update(0.0, a.body(), b.body())
    for k in range(1, 60):
        a.move(ay=-10.0 if k <= 2 else (10.0 if 18 < k <= 20 else 0.0))  # 2 m/s across, stopped in the lane
        b.move(ax=-brake_b if k > 20 else 0.0)
        mon.update(k * DT, a.body(), b.body())
        if gaps(a.body(), b.body()) == (0.0, 0.0):
            break
    return mon


def test_a_lane_change_into_a_gap_too_short_to_brake_in_is_the_lane_changers_failure():
    """a cuts in 23 m (centres) ahead of b, which is 6 m/s faster (RSS wants 96 m): when b's response time
    after a's manoeuvre runs out (2.6 s) 2.4 m are left, and braking with brake_min from then needs
    6^2/8 = 4.5 m - it would not have avoided the contact. Both broke RSS; the verdict: a."""
    mon = lane_change_then_rammed(23.0, 6.0)
    sut, other = mon.breaches(0), mon.breaches(1)
    assert SIDEWAYS in sut and REAR in other and SIDEWAYS not in other
    assert other[REAR].avoidable is False and other[REAR].counterfactual_gap_m <= 0.0
    assert responsibility(sut, other)[0] == SUT


def test_a_rear_car_that_could_have_braked_in_time_is_responsible_after_an_unsafe_lane_change():
    """a cuts in 30 m (centres) ahead of b at one speed (RSS wants 48.6 m: a's breach); b does not brake
    and closes in 3 m/s faster: braking with brake_min would have kept it clear, so the verdict is b's."""
    mon = lane_change_then_rammed(30.0, 3.0)
    sut, other = mon.breaches(0), mon.breaches(1)
    assert SIDEWAYS in sut and REAR in other
    assert other[REAR].avoidable is True and other[REAR].counterfactual_gap_m > 5.0
    assert responsibility(sut, other)[0] == OTHER


def test_the_counterfactual_follows_the_front_car_as_it_moved():
    """The same cut-in at 30 m, b 3 m/s faster, but b brakes with 4.5 m/s^2 (more than brake_min) after
    the manoeuvre: no breach of b's, so no counterfactual; and without braking its counterfactual gap
    is the gap braking with brake_min keeps, by hand: gap 25 m at t=2.1 s minus 3^2/8 m while closing."""
    assert REAR not in lane_change_then_rammed(30.0, 3.0, brake_b=4.5).breaches(1)
    mon = lane_change_then_rammed(30.0, 3.0)
    rear = mon.breaches(1)[REAR]
    # b's breach when its response time after the end of a's manoeuvre (2.0 s) ran out: gap then
    lon_then = 30.0 - 5.0 - 3.0 * rear.time_s
    assert rear.counterfactual_gap_m == pytest.approx(lon_then - 3.0 ** 2 / (2 * P.brake_min), abs=0.35)


def test_a_car_that_cuts_in_is_responsible_even_when_the_rear_car_then_did_not_brake():
    """Scripted: b cuts in 15 m ahead of a (the SUT) and brakes; a does not brake. a broke RSS as the
    rear car after the manoeuvre, b by cutting in: the verdict is b's."""
    a, b = Car(0, 0, 25), Car(20, 4, 25)
    mon = PairMonitor(P)
    mon.update(0.0, a.body(), b.body())
    for k in range(1, 60):
        b.move(ax=-6.0 if k > 22 else 0.0, ay=-10.0 if k <= 2 else (10.0 if 18 < k <= 20 else 0.0))
        a.move(ax=-1.0)
        mon.update(k * DT, a.body(), b.body())
        if gaps(a.body(), b.body()) == (0.0, 0.0):
            break
    assert gaps(a.body(), b.body()) == (0.0, 0.0)  # they collided
    sut, other = mon.breaches(0), mon.breaches(1)
    assert REAR in sut and SIDEWAYS in other
    assert responsibility(sut, other)[0] == OTHER


def test_breaches_of_a_dangerous_period_that_ended_safely_are_kept_apart():
    """b swerves towards a from alongside and back (a breach, then safe again); later a moves into b: the open
    period holds a's breach only, the earlier one b's."""
    a, b = Car(0, 0, 25), Car(2, 4, 25)
    mon = PairMonitor(P)
    mon.update(0.0, a.body(), b.body())
    plan = {1: -10.0, 2: -10.0, 5: 10.0, 6: 20.0, 7: 10.0, 9: -10.0, 10: -10.0}  # b: 2 m/s left, back, stop
    for k in range(1, 25):
        b.move(ay=plan.get(k, 0.0) if k < 15 else 0.0)
        if k >= 15:
            a.move(ay=10.0 if k <= 16 else 0.0)  # a: 2 m/s right, into b's lane
        else:
            a.move()
        mon.update(k * DT, a.body(), b.body())
        if gaps(a.body(), b.body()) == (0.0, 0.0):
            break
    assert [v.kind for v in mon.earlier_breaches(1)] == [SIDEWAYS] and mon.earlier_breaches(0) == []
    assert SIDEWAYS in mon.breaches(0) and mon.breaches(1) == {}
