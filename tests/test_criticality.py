"""Criticality metrics (services/criticality.py) against hand-computed scenes."""
from __future__ import annotations

import math

import pytest

from mfrl.services.criticality import Criticality
from mfrl.services.rss import Body


def test_following_a_slower_car():
    c = Criticality()
    # rear at 20 m/s, 30 m (centres) behind a car at 10 m/s: gap 25 m, closing 10 m/s
    c.update(0.0, Body(0, 0, 20, 0, 0), Body(30, 0, 10, 0, 0))
    m = c.to_dict()
    assert m["min_distance_m"] == 25.0
    assert m["min_ttc_s"] == 2.5  # 25 / 10
    assert m["required_deceleration_mps2"] == 2.0  # 10^2 / (2 * 25)
    assert m["impact_speed_mps"] is None


def test_a_braking_front_car_adds_its_deceleration():
    c = Criticality()
    c.update(0.0, Body(0, 0, 20, 0, 0), Body(30, 0, 10, 0, -3.0))
    assert c.to_dict()["required_deceleration_mps2"] == 5.0  # 3 + 10^2 / (2 * 25)
    c2 = Criticality()  # the front car pulling away at 5 m/s and not braking: nothing needed, no TTC
    c2.update(0.0, Body(0, 0, 20, 0, 0), Body(30, 0, 25, 0, 0))
    assert c2.to_dict()["required_deceleration_mps2"] == 0.0 and c2.to_dict()["min_ttc_s"] is None


def test_cars_in_different_lanes_have_a_distance_but_no_ttc():
    c = Criticality()
    c.update(0.0, Body(0, 0, 30, 0, 0), Body(8, 7, 10, 0, 0))  # lon gap 3, lat gap 5: distance hypot(3, 5)
    m = c.to_dict()
    assert m["min_distance_m"] == round(math.hypot(3, 5), 3) and m["min_ttc_s"] is None
    assert m["required_deceleration_mps2"] == 0.0


def test_the_minimum_over_time_and_the_impact_speed():
    c = Criticality()
    c.update(0.0, Body(0, 0, 20, 0, 0), Body(30, 0, 10, 0, 0))
    c.update(1.0, Body(20, 0, 20, 0, 0), Body(40, 0, 10, 0, 0))  # gap 15, TTC 1.5, needs 100 / 30
    c.update(2.0, Body(36, 0, 20, 0.5, 0), Body(40, 0.5, 15, 1.5, 0), contact=True)
    m = c.to_dict()
    assert m["min_distance_m"] == 0.0 and m["min_ttc_s"] == 1.5
    assert m["required_deceleration_mps2"] == pytest.approx(100 / 30, abs=1e-3)
    assert m["impact_speed_mps"] == round(math.hypot(5, 1), 3)  # |(20, 0.5) - (15, 1.5)|
    c.update(3.0, Body(36, 0, 0, 0, 0), Body(40, 0, 0, 0, 0), contact=True)
    assert c.to_dict()["impact_speed_mps"] == round(math.hypot(5, 1), 3)  # the first contact's
