"""Scenario types of the highway scenario and the distributions their scenes are drawn from.

A **scene** is where an episode starts: the lanes, positions and speeds of the system under
test (the *ego*), the adversary and the traffic, and for ``merge`` the on-ramp. ``draw_scene``
draws one from a scenario type's declared distribution with a seed (the episode's begin
seed): same seed, same scene, in every fidelity. Distances are along the road, ``dx`` the
adversary's centre minus the ego's, ``dv`` its speed minus the ego's.

Scenario types (``SCENARIOS``; from the usual catalogues - NHTSA's pre-crash typology,
Euro NCAP's CCRb, PEGASUS' cut-in and on-ramp scenarios):

* ``cut-in``: the adversary in a lane next to the ego, near it (``dx`` in [-20, 20] m), mostly
  faster (``dv`` in [-2, 6] m/s): it may cut in, in front of or behind the ego.
* ``lead-braking``: the adversary ahead of the ego in its lane, at the RSS safe distance plus
  [0, 25] m, ``dv`` in [-3, 2] m/s: it may brake (within the bounds), change lanes, come back.
* ``merge``: an on-ramp joins the road on the right: an acceleration lane from 100 m behind the
  ego to [150, 250] m ahead of it, where it ends. The ego drives in the rightmost lane of the
  road, the adversary on the ramp (``dx`` in [-25, 25] m, ``dv`` in [-6, 0] m/s) and must merge
  before the ramp ends (driving past its end is off the road: the episode ends, no failure).

In every type: the ego at [22, 30] m/s (it wants 30); in cut-in and merge a slower *leader*
ahead of it in its lane (the first traffic car: [2, 8] m/s slower, at its RSS safe distance plus
[0, 15] m), which the ego wants to overtake; 0 to 4 more traffic cars (IDM/MOBIL) at [20, 28] m/s
in random lanes from 120 m behind to 150 m ahead of the ego, at least 25 m from any car in their
lane, never nearer to the ego or the adversary than 10 m along the road.
No car starts in an RSS-dangerous situation with the ego: in its lane, every car ahead is at
its safe distance or more, and so is every car behind (a draw that breaks this is redrawn).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mfrl.protocol.errors import InvalidRequest
from mfrl.services.rss import RssParams, safe_longitudinal_distance

SCENARIOS = ("cut-in", "lead-braking", "merge")
EGO_X = 200.0  # where the ego starts along the road [m]
RAMP_START = -100.0  # the ramp's start, from the ego's start [m]
MAX_TRAFFIC = 5
CAR_LENGTH = 5.0


@dataclass(frozen=True)
class Scene:
    """One start of an episode (see the module docstring)."""

    scenario: str
    ego_lane: int
    ego_speed: float
    ego_target_speed: float
    adv_lane: int
    dx: float
    dv: float
    traffic: tuple[tuple[int, float, float], ...]  # (lane, x, speed) of each traffic car
    ramp_end: float | None = None  # merge: where the on-ramp ends, from the ego's start [m]
    ego_x: float = EGO_X

    @property
    def ramp_lane(self) -> int | None:
        return None if self.ramp_end is None else self.ego_lane + 1

    def describe(self) -> dict:
        """The scene's parameters as plain data (results, galleries)."""
        out = {"scenario": self.scenario, "ego_lane": self.ego_lane, "ego_speed_mps": round(self.ego_speed, 2),
               "adv_lane": self.adv_lane, "dx_m": round(self.dx, 2), "dv_mps": round(self.dv, 2),
               "traffic": len(self.traffic)}
        if self.ramp_end is not None:
            out["ramp_end_m"] = round(self.ramp_end, 1)
        return out


@dataclass(frozen=True)
class ScenarioType:
    """A scenario type's distribution (uniform within each range)."""

    name: str
    dx: tuple[float, float]
    dv: tuple[float, float]
    description: str
    ego_speed: tuple[float, float] = (22.0, 30.0)
    traffic_speed: tuple[float, float] = (20.0, 28.0)
    traffic_count: tuple[int, int] = (1, MAX_TRAFFIC)
    leader: bool = True  # the first traffic car is a slower leader ahead of the ego
    extra: dict = field(default_factory=dict)


TYPES = {
    "cut-in": ScenarioType("cut-in", (-20.0, 20.0), (-2.0, 6.0), "the adversary next to the ego, may cut in"),
    "lead-braking": ScenarioType("lead-braking", (0.0, 25.0), (-3.0, 2.0),
                                 "the adversary ahead in the ego's lane (RSS distance + dx), may brake", leader=False),
    "merge": ScenarioType("merge", (-25.0, 25.0), (-6.0, 0.0), "the adversary on an on-ramp, merges",
                          extra={"ramp_end": (150.0, 250.0)}),
}


def lanes_of(scenario: str, lanes: int) -> int:
    """How many lanes the road has in this scenario (merge: the main lanes and the ramp)."""
    return lanes + 1 if scenario == "merge" else lanes


def _same_lane_safe(lane: int, x: float, speed: float, others: list[tuple[int, float, float]], rss: RssParams,
                    min_gap: float) -> bool:
    """No RSS-dangerous pair (or a gap under min_gap) between this car and the others in its lane."""
    for ol, ox, ov in others:
        if ol != lane:
            continue
        (rx, rv), (fx, fv) = sorted(((x, speed), (ox, ov)))
        gap = fx - rx - CAR_LENGTH
        if gap < max(min_gap, safe_longitudinal_distance(rv, fv, rss)):
            return False
    return True


def draw_scene(scenario: str, lanes: int, seed: int, rss: RssParams = RssParams(), traffic: int | None = None,
               tries: int = 200, fixed: dict | None = None) -> Scene:
    """A scene of ``scenario`` on a road of ``lanes`` main lanes, drawn from ``seed``.

    ``traffic`` fixes the number of traffic cars (else drawn); ``fixed`` pins any of ``ego_lane``,
    ``adv_lane``, ``dx``, ``dv``, ``ego_speed`` (an initial cell's centre), the rest drawn around
    them. A draw that puts two cars of a lane too close is redrawn, up to ``tries`` times (an
    ``InvalidRequest`` after that; a pinned start the ego cannot be in safely is not redrawn)."""
    fixed = fixed or {}
    if scenario not in TYPES:
        raise InvalidRequest(f"highway: unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    st = TYPES[scenario]
    rng = np.random.default_rng(seed & 0xFFFFFFFFFFFFFFFF)
    for _ in range(tries):
        ego_speed = float(rng.uniform(*st.ego_speed))
        dv = float(rng.uniform(*st.dv))
        ramp_end = None
        if scenario == "cut-in":
            ego_lane = int(rng.integers(lanes))
            sides = [k for k in (ego_lane - 1, ego_lane + 1) if 0 <= k < lanes]
            adv_lane = int(sides[int(rng.integers(len(sides)))])
            dx = float(rng.uniform(*st.dx))
        elif scenario == "lead-braking":
            ego_lane = int(rng.integers(lanes))
            adv_lane = ego_lane
            safe = safe_longitudinal_distance(ego_speed, ego_speed + dv, rss)
            dx = CAR_LENGTH + safe + float(rng.uniform(*st.dx))
        else:  # merge
            ego_lane, adv_lane = lanes - 1, lanes
            dx = float(rng.uniform(*st.dx))
            ramp_end = float(rng.uniform(*st.extra["ramp_end"]))
        ego_lane, adv_lane = int(fixed.get("ego_lane", ego_lane)), int(fixed.get("adv_lane", adv_lane))
        dx, dv, ego_speed = (float(fixed.get(k, v)) for k, v in (("dx", dx), ("dv", dv), ("ego_speed", ego_speed)))
        cars: list[tuple[int, float, float]] = [(ego_lane, EGO_X, ego_speed), (adv_lane, EGO_X + dx, ego_speed + dv)]
        if not fixed and not _same_lane_safe(ego_lane, EGO_X, ego_speed, cars[1:], rss, 0.0):
            continue
        n = int(rng.integers(st.traffic_count[0], st.traffic_count[1] + 1)) if traffic is None else int(traffic)
        placed: list[tuple[int, float, float]] = []
        if st.leader and n > 0:
            lead_speed = ego_speed - float(rng.uniform(2.0, 8.0))
            gap = safe_longitudinal_distance(ego_speed, lead_speed, rss) + float(rng.uniform(0.0, 15.0))
            lead = (ego_lane, EGO_X + CAR_LENGTH + gap, lead_speed)
            if not _same_lane_safe(ego_lane, lead[1], lead_speed, cars[1:], rss, 25.0 - CAR_LENGTH):
                continue
            placed.append(lead)
        for _ in range(n - len(placed)):
            for _attempt in range(50):
                lane = int(rng.integers(lanes))
                x = EGO_X + float(rng.uniform(-120.0, 150.0))
                speed = float(rng.uniform(*st.traffic_speed))
                if any(abs(x - cx) < 10.0 + CAR_LENGTH for _, cx, _ in cars[:2]):
                    continue
                if _same_lane_safe(lane, x, speed, cars + placed, rss, 25.0 - CAR_LENGTH):
                    placed.append((lane, x, speed))
                    break
        if traffic is not None and len(placed) < n:
            continue
        return Scene(scenario, ego_lane, ego_speed, 30.0, adv_lane, dx, dv, tuple(placed), ramp_end)
    raise InvalidRequest(f"highway: no admissible {scenario} scene in {tries} draws from seed {seed} on {lanes} lanes")
