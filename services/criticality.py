"""Criticality metrics of an encounter between the system under test and another car, over an episode.

Four of the standard measures (as catalogued by commonroad-crime and the surveys it follows),
on the two bodies as road-aligned rectangles (services/rss.py ``Body``):

* ``min_distance_m``: the smallest gap between the bodies (Euclidean, 0 at contact);
* ``min_ttc_s``: the smallest time to collision while one follows the other (their lateral
  gap 0: the same lane, or overlapping), ``gap / closing speed``; None if never closing;
* ``required_deceleration_mps2``: the largest deceleration the rear car needed to stop closing
  before contact, assuming the front car keeps its acceleration:
  ``max(0, -a_front + dv * |dv| / (2 * gap))`` with ``dv`` the closing speed (commonroad-crime's
  a_req, sign flipped to a deceleration); while following;
* ``impact_speed_mps``: at first contact, the speed of one body relative to the other
  (the norm of the velocity difference); None without contact.

Why our own and not commonroad-crime: these four are a few lines each on the quantities the
simulator has, and are tested against hand-computed scenes (tests/test_criticality.py);
commonroad-crime needs a CommonRoad scenario built from every state and brings about 1 GB
(casadi, OpenCV) into the highway extra.
"""
from __future__ import annotations

import math
from typing import Any

from mfrl.services.rss import Body, gaps, required_deceleration


class Criticality:
    """Accumulates the four measures between two cars (``a`` the system under test)."""

    def __init__(self) -> None:
        self.min_distance = math.inf
        self.min_ttc = math.inf
        self.required_deceleration = 0.0
        self.impact_speed: float | None = None
        self.time_of_min_distance: float | None = None

    def update(self, t: float, a: Body, b: Body, contact: bool = False) -> None:
        lon, lat = gaps(a, b)
        distance = 0.0 if contact else math.hypot(lon, lat)
        if distance < self.min_distance:
            self.min_distance, self.time_of_min_distance = distance, t
        if contact and self.impact_speed is None:
            self.impact_speed = math.hypot(a.vx - b.vx, a.vy - b.vy)
        if lat > 0.0 or contact:
            return  # not following one another (or already touching)
        rear, front = (a, b) if a.x <= b.x else (b, a)
        closing = rear.vx - front.vx
        if closing > 0 and lon > 0:
            self.min_ttc = min(self.min_ttc, lon / closing)
        if lon > 0:
            self.required_deceleration = max(self.required_deceleration, required_deceleration(rear, front))

    def to_dict(self) -> dict[str, Any]:
        """The measures as plain data (msgpack/JSON; None where undefined)."""
        return {
            "min_distance_m": round(self.min_distance, 3) if math.isfinite(self.min_distance) else None,
            "min_ttc_s": round(self.min_ttc, 3) if math.isfinite(self.min_ttc) else None,
            "required_deceleration_mps2": round(self.required_deceleration, 3),
            "impact_speed_mps": None if self.impact_speed is None else round(self.impact_speed, 3),
        }
