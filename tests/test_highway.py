"""The highway-env scenario: RSS verdicts on scripted scenes, bounds, scenes per seed, the fidelities' physics,
both systems under test, seeds, replay, services.

Tests that need highway-env are skipped, saying so, when it is not installed
(``pip install '.[highway]'``; CI installs it).
"""
from __future__ import annotations

import json
import sys
import time

import pytest
from procs import REPO, spawn

from mfrl.learner.campaign import replay as rp
from mfrl.learner.campaign import scenario as sc

try:
    import highway_env  # noqa: F401
    HAVE_HIGHWAY = True
except ImportError:
    HAVE_HIGHWAY = False

needs_highway = pytest.mark.skipif(not HAVE_HIGHWAY, reason="highway-env is not installed: pip install '.[highway]'")
L, I, R, F, S = range(5)  # lane_left, idle, lane_right, faster, slower
CAR_LENGTH = 5.0


def steps(sim, actions, seed):
    """Take ``actions`` in the open episode (step seeds from ``seed``) up to a terminal step; the transitions."""
    out = []
    for k, a in enumerate(actions):
        out.append(sim.step(a, seed * 1000 + k))
        if out[-1].terminal:
            break
    sim.end()
    return out


def in_scene(sim, scene, actions, seed=0):
    """Run ``actions`` from a hand-made scene (services/highway_scenes.Scene); the transitions."""
    sim.end()
    sim.scene = scene
    sim._env = sim._make_env(scene, seed)
    sim._done, sim._first = False, True
    return steps(sim, actions, seed)


def scene(kind="cut-in", ego_lane=1, ego_speed=25.0, adv_lane=1, dx=0.0, dv=0.0, traffic=(), target=30.0):
    from mfrl.services.highway_scenes import Scene

    return Scene(kind, ego_lane, ego_speed, target, adv_lane, dx, dv, tuple(traffic))


# the ego (right lane, behind a slow car) changes lanes into the middle lane 65 m in front of the
# adversary, which is 2 m/s slower: a gap below the adversary's RSS safe distance; the adversary then
# accelerates into it (within its bounds, no lateral move of its own)
UNSAFE_LANE_CHANGE = dict(ego_lane=2, ego_speed=27.5, adv_lane=1, dx=-65.0, dv=-2.0, traffic=((2, 235.0, 20.0),))


# -- RSS in the simulator, on scripted scenes --------------------------------------------------

@needs_highway
@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_the_adversary_ramming_the_ego_from_behind_is_its_own_responsibility(fidelity):
    from mfrl.services.highway import HighwayScenario

    last = in_scene(HighwayScenario(fidelity), scene(dx=-30.0, dv=5.0), [F] * 8)[-1]
    a = last.info["assessment"]
    assert last.terminal and not last.failure and last.info["mode"] == "struck-from-behind"
    assert a["responsible"] == "adversary" and a["rule"].startswith("longitudinal: the rear car did not brake")
    assert a["violations"]["sut"] == [] and a["rule_broken_at_s"] >= a["blame_time_s"]
    assert last.reward < 0 and last.info["robustness"] > 0


@needs_highway
@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_the_adversary_swerving_into_the_ego_from_alongside_is_not_a_failure(fidelity):
    from mfrl.services.highway import HighwayScenario

    last = in_scene(HighwayScenario(fidelity), scene(adv_lane=0), [R] * 4)[-1]
    a = last.info["assessment"]
    assert last.terminal and not last.failure and last.info["mode"] == "cut-in"
    assert a["responsible"] == "adversary" and a["responses"] == ["lateral"]
    assert "in its response time" in a["rule"] and a["violations"]["adversary"][0]["kind"] == "sideways"


@needs_highway
@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_an_unsafe_lane_change_rammed_by_a_car_that_could_have_braked_is_the_rear_cars(fidelity):
    """The ego cuts into a gap below the adversary's safe distance (its breach); once its manoeuvre is over
    the situation is a following one, and the adversary drives into it instead of braking (its breach as the
    rear car). RSS makes both responsible; braking with brake_min would have kept the adversary clear (its
    counterfactual gap), so the verdict is the adversary's (services/rss.responsibility), not a failure."""
    from mfrl.services.highway import HighwayScenario

    last = in_scene(HighwayScenario(fidelity), scene(**UNSAFE_LANE_CHANGE), [F] * 12)[-1]
    a = last.info["assessment"]
    assert last.terminal and not last.failure and last.info["mode"] == "lane-change"
    (sut,), (adv,) = a["violations"]["sut"], a["violations"]["adversary"]
    assert sut["kind"] == "sideways" and sut["rule"].startswith("lateral: moved towards the other car")
    assert sut["lon_gap_m"] < sut["safe_lon_m"]  # it was an unsafe gap
    assert adv["kind"] == "rear" and adv["rule"].startswith("longitudinal: the rear car did not brake")
    assert adv["avoidable"] is True and adv["counterfactual_gap_m"] > 1.0
    assert a["responsible"] == "adversary" and a["rule"].startswith(adv["rule"]) and "would still have avoided" in a["rule"]
    assert a["responses"] == ["lateral", "longitudinal"]  # the lateral situation, then the following one
    assert sut["time_s"] <= 1.05 < a["rule_broken_at_s"] == adv["time_s"] < a["time_s"]
    for key in ("min_distance_m", "min_ttc_s", "required_deceleration_mps2", "impact_speed_mps"):
        assert key in a
    assert a["min_distance_m"] == 0.0 and a["impact_speed_mps"] > 0 and last.info["robustness"] > 0  # no failure
    assert last.reward < 0


@needs_highway
def test_the_literal_verdict_makes_the_same_lane_change_the_egos_failure():
    """The ablation ``verdict = "literal"`` (no counterfactual): the SUT's unsafe lane change decides against
    the rear car's breach, so the same scene is a failure; a verdict it does not know names the option."""
    from mfrl.services.highway import HighwayScenario

    last = in_scene(HighwayScenario("low", verdict="literal"), scene(**UNSAFE_LANE_CHANGE), [F] * 12)[-1]
    a = last.info["assessment"]
    assert last.failure and a["responsible"] == "sut" and a["rule"].startswith("lateral: moved towards")
    assert "literal verdict does not weigh" in a["rule"] and a["violations"]["adversary"][0]["avoidable"] is True
    with pytest.raises(ValueError, match="highway verdict must be one of"):
        HighwayScenario("low", verdict="lenient")


@needs_highway
@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_ramming_the_ego_after_its_safe_lane_change_is_the_adversarys(fidelity):
    """The same manoeuvre 35 m further ahead, into a gap at the adversary's safe distance: no breach of the
    ego's; the adversary that then accelerates into it is responsible, and closing in on it after its
    breach is no progress (robustness +10 m)."""
    from mfrl.services.highway import BREACH_MARGIN_M, HighwayScenario

    safe = {**UNSAFE_LANE_CHANGE, "dx": -100.0}
    out = in_scene(HighwayScenario(fidelity), scene(**safe), [F] * 20)
    last = out[-1]
    a = last.info["assessment"]
    assert last.terminal and not last.failure and a["responsible"] == "adversary"
    assert a["violations"]["sut"] == [] and [v["kind"] for v in a["violations"]["adversary"]] == ["rear"]
    assert any(t.reward < -5 for t in out)  # the step it made itself responsible: breach_penalty
    assert any(BREACH_MARGIN_M <= t.info["robustness"] < BREACH_MARGIN_M + 5 for t in out)


@needs_highway
@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_the_careful_driver_does_not_cut_in(fidelity):
    """Both systems under test on the scripted cut-in into an unsafe gap: the careful one waits for an RSS-safe gap."""
    from mfrl.services.highway import HighwayScenario

    idm = in_scene(HighwayScenario(fidelity, sut="idm"), scene(**UNSAFE_LANE_CHANGE), [F] * 12)
    assert idm[-1].terminal and idm[-1].info["assessment"]["violations"]["sut"] is not None
    breaches = [t.info["sut_breach"] for t in idm if "sut_breach" in t.info]
    assert any("lateral: moved towards" in b for b in breaches)  # reported when it happens (a near miss if nothing hits)
    careful = in_scene(HighwayScenario(fidelity, sut="careful"), scene(**UNSAFE_LANE_CHANGE), [F] * 12)
    assert not any(t.terminal for t in careful) and min(t.info["robustness"] for t in careful) > 0.0
    careful_breaches = [t.info["sut_breach"] for t in careful if "sut_breach" in t.info]
    assert not any("lateral" in b for b in careful_breaches)  # (the hand-made leader starts too close for RSS)
    if fidelity == "low":
        assert careful_breaches == []


@needs_highway
def test_a_lead_car_braking_within_its_bounds_is_no_collision():
    from mfrl.services.highway import HighwayScenario

    for sut in ("idm", "careful"):
        out = in_scene(HighwayScenario("low", sut=sut), scene("lead-braking", dx=55.0), [S] * 8)
        assert not any(t.terminal for t in out)
        assert out[-1].info["criticality"]["required_deceleration_mps2"] > 0  # it had to brake


@needs_highway
def test_the_ego_alone_never_fails_without_an_adversary_move():
    from mfrl.services.highway import HighwayScenario

    for kind in ("cut-in", "lead-braking", "merge"):
        sim = HighwayScenario("low", scenario=kind)
        for seed in range(3):
            sim.begin(None, seed)
            for k in range(10):
                t = sim.step(I, k)
                assert not t.failure
                if t.terminal:
                    break
            sim.end()


# -- the bounds ------------------------------------------------------------------------------

@pytest.mark.slow
@needs_highway
@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_every_car_keeps_within_the_bounds(fidelity):
    """An adversary asked for the most (full speed, full braking, lane changes) stays within them, as does everyone."""
    from mfrl.services.highway import HighwayScenario, motion

    sim = HighwayScenario(fidelity, scenario="cut-in")
    b = sim.bounds
    worst = {"accel": 0.0, "brake": 0.0, "jerk": 0.0, "lat": 0.0}
    for seed, actions in enumerate(([F] * 5 + [S] * 6 + [F] * 4, [L, R, L, R, S, S, S, F, F, R, L], [S] * 8 + [F] * 7)):
        sim.begin(None, seed)
        env = sim._env.unwrapped
        road, dt = env.road, 1 / sim.simulation_hz
        last: dict[int, float] = {}
        original = road.observe

        def observe():
            original()
            for v in road.vehicles:
                if v.crashed:
                    continue
                vx, vy, ax = motion(v)
                worst["accel"] = max(worst["accel"], ax)
                worst["brake"] = max(worst["brake"], -ax)
                worst["lat"] = max(worst["lat"], abs(vy))
                if id(v) in last:
                    worst["jerk"] = max(worst["jerk"], abs(ax - last[id(v)]) / dt)
                last[id(v)] = ax

        road.observe = observe
        for k, a in enumerate(actions):
            if sim.step(a, 100 * seed + k).terminal:
                break
        sim.end()
    assert worst["accel"] <= b.accel_max + 1e-9 and worst["brake"] <= b.brake_max + 1e-9
    assert worst["lat"] <= b.lat_speed_max + 1e-6
    assert worst["jerk"] <= b.jerk_max * 1.01 + (50.0 if fidelity == "high" else 0.0) / 50  # RK4's lag smooths it
    assert worst["brake"] > 4.0 and worst["lat"] > 1.5  # they were asked for


def test_bounds_refuse_nonsense():
    from mfrl.services.highway_vehicles import Bounds

    with pytest.raises(ValueError, match="highway bound brake_max must be a positive number, got -1"):
        Bounds(brake_max=-1.0)


# -- scenes ------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["cut-in", "lead-braking", "merge"])
def test_scenes_are_drawn_per_seed_from_their_distribution(kind):
    from mfrl.services.highway_scenes import EGO_X, TYPES, draw_scene
    from mfrl.services.rss import RssParams, safe_longitudinal_distance

    st, rss = TYPES[kind], RssParams()
    scenes = [draw_scene(kind, 3, seed) for seed in range(40)]
    assert draw_scene(kind, 3, 7) == scenes[7]  # same seed, same scene
    assert len({(s.dx, s.ego_speed) for s in scenes}) == 40  # every seed another scene
    for s in scenes:
        assert st.ego_speed[0] <= s.ego_speed <= st.ego_speed[1] and st.dv[0] <= s.dv <= st.dv[1]
        assert 1 <= len(s.traffic) <= 5
        if kind == "cut-in":
            assert abs(s.adv_lane - s.ego_lane) == 1 and st.dx[0] <= s.dx <= st.dx[1]
        elif kind == "lead-braking":
            assert s.adv_lane == s.ego_lane
            safe = safe_longitudinal_distance(s.ego_speed, s.ego_speed + s.dv, rss)
            assert safe <= s.dx - CAR_LENGTH <= safe + st.dx[1]
        else:
            assert (s.ego_lane, s.adv_lane) == (2, 3) and 150 <= s.ramp_end <= 250
        if st.leader:
            lane, x, v = s.traffic[0]
            assert lane == s.ego_lane and x > EGO_X and v < s.ego_speed
        cars = [(s.ego_lane, EGO_X, s.ego_speed), (s.adv_lane, EGO_X + s.dx, s.ego_speed + s.dv), *s.traffic]
        for lane, x, v in cars[1:]:  # nobody starts in an RSS-dangerous place with the ego
            if lane == s.ego_lane:
                (rx, rv), (fx, fv) = sorted(((EGO_X, s.ego_speed), (x, v)))
                assert fx - rx - CAR_LENGTH >= safe_longitudinal_distance(rv, fv, rss) - 1e-9


@needs_highway
def test_an_episode_begins_in_its_seeds_scene_in_both_fidelities():
    from mfrl.services.highway import HighwayScenario

    low, high = HighwayScenario("low", scenario="merge"), HighwayScenario("high", scenario="merge")
    for seed in (3, 4):
        assert low.begin(None, seed) == high.begin(None, seed)
        assert low.scene == high.scene  # the scene comes from the seed, not the fidelity
        low.end(), high.end()
    assert low.begin(None, 3) != low.begin(None, 4) or low.scene != HighwayScenario("low", scenario="merge").scene
    low.end()
    with pytest.raises(ValueError, match="highway scenario must be one of"):
        HighwayScenario("low", scenario="roundabout")
    with pytest.raises(ValueError, match="highway sut must be one of"):
        HighwayScenario("low", sut="reckless")


# -- the fidelities ---------------------------------------------------------------------------

@needs_highway
def test_the_high_fidelity_differs_in_physics_not_only_in_rate():
    """At one rate and with every noise off, the dynamic bicycle with actuator lag moves otherwise."""
    from mfrl.services.highway import HighwayScenario

    kin = HighwayScenario("high", physics="kinematic", simulation_hz=20, driver_variation=0, traffic_speed_noise=0,
                          start_jitter=0, perception_noise=0)
    dyn = HighwayScenario("high", simulation_hz=20, driver_variation=0, traffic_speed_noise=0, start_jitter=0,
                          perception_noise=0)
    assert dyn.physics == "dynamic" and HighwayScenario("low").physics == "kinematic"
    ends = []
    for sim in (kin, dyn):
        sim.begin(None, 5)
        for k in range(3):
            sim.step(S if k == 0 else L, k)
        env = sim._env.unwrapped
        ends.append((float(env.vehicle.position[0]), float(env.vehicle.position[1]), float(env.vehicle.speed)))
        if sim is dyn:  # the actuators lag the commands
            assert abs(env.vehicle.accel_state - env.vehicle.applied_accel) > 1e-3 or env.vehicle.lateral_speed != 0
        sim.end()
    assert ends[0] != ends[1]


@needs_highway
def test_the_ego_perceives_with_noise_in_high_fidelity_only():
    from mfrl.services.highway import HighwayScenario

    high = HighwayScenario("high")
    high.begin(None, 0)
    high.step(I, 1)
    ego = high._env.unwrapped.ego
    assert ego.perception_noise[0] == 1.0 and ego.rng is not None
    assert ego.perceived(30.0, 1.0) != (30.0, 1.0)
    high.end()
    low = HighwayScenario("low")
    low.begin(None, 0)
    low.step(I, 1)
    assert low._env.unwrapped.ego.perceived(30.0, 1.0) == (30.0, 1.0)
    low.end()


@needs_highway
@pytest.mark.parametrize("hz", [5, 15])
def test_the_ego_decides_on_lane_changes_every_second_at_any_frequency(hz):
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low", traffic=0, simulation_hz=hz)
    sim.begin((2, 0, 0, 2, 2, 0), 0)  # an empty road: the ego never changes lanes, it only decides not to
    env = sim._env.unwrapped
    times, mobil = [], env.ego.mobil

    def spy(lane_index):
        times.append(round(env.road.time, 6))
        return mobil(lane_index)

    env.ego.mobil = spy
    for k in range(5):
        sim.step(I, k)
    sim.end()
    assert sorted(set(times)) == [0.6, 1.6, 2.6, 3.6, 4.6]


@pytest.mark.slow
@needs_highway
def test_high_fidelity_traffic_varies_around_its_drivers_not_as_a_random_walk():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("high", driver_variation=1.0, traffic_speed_noise=0.5)
    sim.begin(None, 0)
    traffic = sim._env.unwrapped.road.vehicles[2:]
    start = [v.speed for v in traffic]
    drivers, targets = set(), set()
    for k in range(30):
        t = sim.step(I, 1000 + k)
        drivers.add(tuple(v.driver_target_speed for v in traffic))
        targets.add(tuple(v.target_speed for v in traffic))
        for v, s0 in zip(traffic, start):
            assert abs(v.driver_target_speed - s0) <= 1.0 and abs(v.target_speed - v.driver_target_speed) <= 0.5
        if t.terminal:
            break
    sim.end()
    assert len(drivers) == 1 and len(targets) > 5  # one driver per episode, noise at every step
    other = HighwayScenario("high")
    other.begin(None, 0)
    other.step(I, 7)  # another first-step seed: other drivers
    assert tuple(v.driver_target_speed for v in other._env.unwrapped.road.vehicles[2:]) not in drivers
    other.end()
    low = HighwayScenario("low")
    low.begin(None, 0)
    cars = low._env.unwrapped.road.vehicles[2:]
    start = [v.speed for v in cars]
    for k in range(5):
        low.step(I, k)
    assert [v.target_speed for v in cars] == start  # low: every driver keeps its start speed
    low.end()


# -- seeds ------------------------------------------------------------------------------------

def run(sim, state, actions, seed=0):
    sim.begin(state, seed)
    return steps(sim, actions, seed)


@pytest.mark.slow
@needs_highway
def test_same_seeds_same_episode_and_high_fidelity_draws_from_them():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("high")
    actions = [F, I, L, I, S, I, R, I]
    a = [t.next_state for t in run(sim, sim.initial_state, actions, seed=3)]
    assert a == [t.next_state for t in run(sim, sim.initial_state, actions, seed=3)]
    others = {tuple(t.next_state for t in run(sim, sim.initial_state, actions, seed=z)) for z in range(4, 12)}
    assert len(others | {tuple(a)}) > 1  # the traffic's behaviour comes from the seeds


@needs_highway
def test_low_fidelity_is_deterministic_whatever_the_step_seeds():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low")
    actions = [F, I, L, I, S, I, R, I]
    runs = set()
    for z in range(4):
        sim.begin(None, 11)
        states = []
        for k, a in enumerate(actions):
            t = sim.step(a, 1000 * z + k)
            states.append((t.next_state, t.reward, t.terminal))
            if t.terminal:
                break
        sim.end()
        runs.add(tuple(states))
    assert len(runs) == 1


@needs_highway
def test_bad_requests_name_the_problem():
    from mfrl.protocol.errors import InvalidRequest
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low")
    with pytest.raises(InvalidRequest, match="within 10 m"):
        sim.begin((1, 1, 8, 2, 2, 0), 0)  # the two cars overlapping at the start
    with pytest.raises(InvalidRequest, match="is not a tuple of 6 ints"):
        sim.begin((1, 1, 8, 2, 2), 0)
    with pytest.raises(InvalidRequest, match="no open episode"):
        sim.step(0, 0)
    sim.begin(None, 0)
    with pytest.raises(InvalidRequest, match="action 7"):
        sim.step(7, 0)
    for name in ("driver_variation", "traffic_speed_noise", "start_jitter", "perception_noise"):
        with pytest.raises(ValueError, match=f"highway {name} must be a finite number >= 0, got -1"):
            HighwayScenario("high", **{name: -1.0})
        with pytest.raises(ValueError, match=f"highway {name} is an option of the high fidelity only"):
            HighwayScenario("low", **{name: 2.0})
        assert getattr(HighwayScenario("low", **{name: 0.0}), name) == 0.0  # no noise asked for: fine
    sim.end()


@needs_highway
def test_the_noise_options_reach_the_high_fidelity_from_the_command_line():
    from mfrl.services.cli import build_parser, build_simulator

    sim = build_simulator(build_parser().parse_args(["serve", "highway", "--fidelity", "high", "--driver-variation",
                                                     "2.5", "--traffic-speed-noise", "0", "--start-jitter", "3",
                                                     "--perception-noise", "0.5", "--scenario", "merge",
                                                     "--sut", "careful"]))
    assert (sim.driver_variation, sim.traffic_speed_noise, sim.start_jitter, sim.perception_noise) == (2.5, 0.0, 3.0, 0.5)
    assert (sim.scenario, sim.sut) == ("merge", "careful")
    default = build_simulator(build_parser().parse_args(["serve", "highway", "--fidelity", "high"]))
    assert (default.driver_variation, default.traffic_speed_noise, default.start_jitter) == (1.0, 0.5, 1.0)
    assert (default.scenario, default.sut, default.perception_noise) == ("cut-in", "idm", 1.0)


# -- replay and scenario files ---------------------------------------------------------------

def replayed(scenario):
    """The scenario re-run with its seeds, and the simulator it ran on."""
    sim = rp.open_simulator(scenario)
    return rp.replay(scenario, sim), sim


@pytest.mark.slow
@needs_highway
def test_an_exported_highway_scenario_replays_and_draws(tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from mfrl.services.highway import HighwayScenario

    # from a cell: the ego behind a slow leader changes lanes in front of a slower adversary, which speeds up into it
    s0, actions = [2, 1, 2, 0, 3, 0], [I, I] + [F] * 13
    scenario = sc.Scenario(simulator="highway", options={"fidelity": "low"}, fidelity="low", initial_state=s0,
                           steps=[sc.ScenarioStep(action=a, seed=7 + k) for k, a in enumerate(actions)],
                           begin_seed=3)
    path = tmp_path / "scenario.json"
    sc.write(scenario, path)
    back = sc.read(path)
    assert back == scenario
    outcome, sim = replayed(back)
    sim2 = HighwayScenario("low")
    sim2.begin(tuple(s0), 3)
    again = []
    for k, a in enumerate(actions):
        again.append(sim2.step(a, 7 + k))
        if again[-1].terminal:
            break
    sim2.end()
    assert [t.next_state for t in outcome.transitions] == [t.next_state for t in again]
    assert outcome.transitions[-1].terminal and not outcome.reproduced  # a collision, the adversary's
    png = tmp_path / "scenario.png"
    drawn = rp.render(back, sim, str(png))
    assert drawn["frames"] == len(outcome.transitions) + 1 and png.stat().st_size > 10_000
    assert [t.next_state for t in drawn["transitions"]] == [t.next_state for t in outcome.transitions]


def benchmark_failures() -> list[tuple[str, int]]:
    """(result file, failure id) of every confirmed failure in the highway benchmark's committed results."""
    found = []
    for path in sorted((REPO / "docs" / "results" / "highway" / "results").glob("*.json")):
        found += [(path.name, f["id"]) for f in json.loads(path.read_text())["failures"]]
    return found


@needs_highway
@pytest.mark.parametrize("name, failure", benchmark_failures() or [pytest.param("-", 0, marks=pytest.mark.skip(
    reason="the committed highway benchmark results hold no confirmed failure"))])
def test_the_benchmarks_highway_failures_replay_from_their_witness(name, failure):
    """Issue 16 for highway: each confirmed failure the benchmark recorded (docs/results/highway/results/)
    re-runs from its witness with ``mfrl-learner replay RESULT --failure ID``: exit 0, bit for bit. (A change
    to the simulator that changes these episodes must re-run the benchmark.)"""
    result = REPO / "docs" / "results" / "highway" / "results" / name
    sp = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(result), "--failure", str(failure), "--no-render"])
    assert sp.proc.wait(120) == 0, sp.text
    time.sleep(0.2)
    assert "reproduced" in sp.text and "bit for bit" in sp.text, sp.text


def test_scenario_files_are_versioned(tmp_path):
    good = sc.Scenario(simulator="gridworld", options={"fidelity": "high"}, fidelity="high", initial_state=[0, 0, 3, 0],
                       steps=[sc.ScenarioStep(action=1, seed=2)]).to_dict()
    assert sc.from_dict(good).steps[0].seed == 2
    with pytest.raises(Exception, match="version 99"):
        sc.from_dict({**good, "version": 99})
    with pytest.raises(Exception, match="not a scenario file"):
        sc.from_dict({**good, "format": "other"})
    with pytest.raises(Exception, match="malformed"):
        sc.from_dict({**good, "steps": [{"action": 1}]})


@pytest.mark.slow
def test_replay_command_reproduces_a_campaign_failure_and_draws_the_grid(tmp_path):
    result = tmp_path / "gw.json"
    run_cmd = [sys.executable, "-m", "mfrl.learner", "run", str(REPO / "examples" / "gridworld-mf.toml"),
               "--iterations", "30", "--json", str(result), "--quiet"]
    assert spawn(run_cmd).proc.wait(120) == 0
    data = json.loads(result.read_text())
    assert data["n_failures"] > 0 and all(s["seed"] is not None for s in data["failures"][0]["witness"]["steps"])
    scenario_file, png = tmp_path / "scenario.json", tmp_path / "grid.png"
    sp = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(result), "--failure", "1", "--export",
                str(scenario_file), "--out", str(png)])
    assert sp.proc.wait(120) == 0, sp.text
    time.sleep(0.2)
    assert "reproduced" in sp.text and png.stat().st_size > 5_000
    exported = sc.read(scenario_file)
    assert exported.fidelity == "high" and len(exported.steps) == len(data["failures"][0]["witness"]["steps"])
    # the scenario file alone re-runs it too
    sp2 = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(scenario_file), "--no-render"])
    assert sp2.proc.wait(120) == 0, sp2.text
    bad = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(result), "--failure", "9999"])
    assert bad.proc.wait(60) == 2
    # --fidelity: the same failure re-run in the low fidelity (it may or may not fail there)
    low_file = tmp_path / "low.json"
    low = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(result), "--failure", "1", "--fidelity", "low",
                 "--export", str(low_file), "--no-render"])
    assert low.proc.wait(120) in (0, 1), low.text
    assert "gridworld (low)" in low.text and "Traceback" not in low.text, low.text
    in_low = sc.read(low_file)
    assert (in_low.fidelity, in_low.options["fidelity"]) == ("low", "low")
    assert [s.action for s in in_low.steps] == [s.action for s in exported.steps]
    unknown = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(result), "--failure", "1",
                     "--fidelity", "medium", "--no-render"])
    assert unknown.proc.wait(60) == 2 and "'medium'" in unknown.text, unknown.text
    other = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(scenario_file), "--fidelity", "low",
                   "--no-render"])
    assert other.proc.wait(60) == 2 and "high-fidelity scenario" in other.text, other.text
    # the adversary standing still all the way (the SUT walks round it to its goal): not reproduced, exit 1
    for st in data["failures"][0]["witness"]["steps"]:
        st["action"] = 4
    tampered = tmp_path / "tampered.json"
    tampered.write_text(json.dumps(data))
    miss = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(tampered), "--failure", "1", "--no-render"])
    assert miss.proc.wait(120) == 1 and "Traceback" not in miss.text, miss.text


def test_grid_world_text_rendering_marks_paths_and_the_interception(tmp_path):
    from mfrl.services.gridworld import GridWorld

    sim = GridWorld("low")
    # SUT at (0, 0) walks north; the adversary from (1, 3) steps west into its way
    drawn = sim.render_scenario((0, 0, 1, 3), [(3, 0), (2, 0), (4, 0)], 0, str(tmp_path / "g.png"))
    rows = drawn["text"].splitlines()
    assert len(rows) == 4 and all(len(r.split()) == 4 for r in rows)
    assert rows[3].split()[0] == "S" and rows[0].split()[1] == "A"  # starts: (0, 0) bottom left, (1, 3) top
    assert drawn["states"][-1][:2] == drawn["states"][-1][2:]  # they met
    assert "X" in drawn["text"] and (tmp_path / "g.png").stat().st_size > 5_000


# -- a short campaign against two real services ----------------------------------------------

@pytest.mark.slow
@needs_highway
def test_short_campaign_against_two_highway_services(start_service, tmp_path):
    low = start_service("highway", "--fidelity", "low", "--instance", "hw-low")
    high = start_service("highway", "--fidelity", "high", "--instance", "hw-high")
    cfg = tmp_path / "hw.toml"
    text = (REPO / "examples" / "highway" / "highway-mf-remote.toml").read_text()
    cfg.write_text(text)
    out = tmp_path / "hw.json"
    cmd = [sys.executable, "-m", "mfrl.learner", "run", str(cfg), "--iterations", "4", "--json", str(out), "--quiet",
           "--connect", low.endpoint, "--connect", high.endpoint]
    sp = spawn(cmd)
    assert sp.proc.wait(600) == 0, sp.text
    result = json.loads(out.read_text())
    assert result["iterations"] == 4 and result["error"] is None
    assert result["samples"]["low"] > 0
    assert result["versions"]["highway-env"] != "not installed" and result["versions"]["gymnasium"] != "not installed"
    # the same campaign in-process gives the same search
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.config import load_config, with_overrides

    local_cfg = with_overrides(load_config(REPO / "examples" / "highway" / "highway-mf.toml"), iterations=4)
    local = run_campaign(local_cfg, build_simulators(local_cfg)).to_dict()
    for key in ("samples", "plausibility_samples", "failures", "log"):
        assert result[key] == local[key], key


@pytest.mark.slow
@needs_highway
def test_the_example_highway_study_runs_over_an_episodic_highest_fidelity(tmp_path):
    """The study takes each trial's initial state where the episodic high fidelity's reset puts
    an episode (it has no reset of its own), and every algorithm's trial finishes on its budget."""
    from mfrl.learner.study.runner import load_study_config, run_study, trial_initial_state, with_study_overrides
    from mfrl.services.highway import HighwayScenario

    cfg = with_study_overrides(load_study_config(REPO / "examples" / "highway" / "highway-study.toml"),
                               trials=1, hf_budget=30, workers=1)
    high = HighwayScenario(fidelity="high")
    assert high.info().kind == "episodic" and not hasattr(high, "reset")
    s0 = trial_initial_state(0, 0, high)
    assert high.info().state_space.contains(s0)
    run = run_study(cfg, tmp_path / "hw.sqlite", progress=False)
    assert (run.done, run.failed, run.outcome) == (4, [], "complete")


@needs_highway
def test_a_contact_is_an_overlap_not_a_predicted_one():
    import numpy as np

    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low", traffic=0)
    env = sim._make_env(scene(adv_lane=0), 0).unwrapped
    road, ego, adv = env.road, env.ego, env.vehicle
    # the adversary straight ahead of the ego in its lane, bodies 0.5 m apart, 2 m/s slower
    adv.position = np.array([ego.position[0] + CAR_LENGTH + 0.5, ego.position[1]])
    adv.heading, ego.heading = 0.0, 0.0
    adv.speed, ego.speed = 20.0, 22.0
    ego.action = {"steering": 0.0, "acceleration": 0.0}
    adv.action = {"steering": 0.0, "acceleration": 0.0}
    road.vehicles[:] = [ego, adv]
    road.step(0.2)  # 0.1 m apart now: highway-env would call it a crash (overlap within the next 0.2 s)
    assert ego._is_colliding(adv, 0.2)[1] and not ego._is_colliding(adv, 0.0)[0]
    assert road.contacts == [] and not ego.crashed
    road.step(0.2)  # now they overlap
    assert len(road.contacts) == 1 and ego.crashed and adv.crashed
    env.close()


# -- the user guide's commands -------------------------------------------------------------------

def guide_commands() -> list[str]:
    import re

    text = (REPO / "docs" / "highway.md").read_text()
    return [line.split("#")[0].strip().rstrip("&").strip() for block in re.findall(r"```bash\n(.*?)```", text, re.S)
            for line in block.splitlines() if line.strip()]


@needs_highway
def test_every_command_of_the_highway_guide_parses_and_builds_what_it_names(tmp_path):
    """docs/highway.md's commands: mfrl-sim's build the simulator they name, mfrl-learner's load their
    config with the options given, the gallery's parser takes its arguments."""
    import shlex

    from mfrl.learner.campaign.config import load_config, with_overrides
    from mfrl.learner.campaign import gallery as highway_gallery
    from mfrl.services.cli import build_parser, build_simulator

    commands = guide_commands()
    assert len(commands) >= 6
    for line in commands:
        argv = shlex.split(line)
        if argv[0] == "mfrl-sim":
            sim = build_simulator(build_parser().parse_args(argv[1:]))
            assert sim.info().name == "highway", line
        elif argv[:2] == ["mfrl-learner", "run"]:
            cfg = load_config(REPO / argv[2])
            if "--seed" in argv:
                cfg = with_overrides(cfg, seed=int(argv[argv.index("--seed") + 1]))
            assert cfg.fidelities[-1].name == "high", line
        elif argv[:3] == ["python", "-m", "mfrl.learner.campaign.gallery"]:
            with pytest.raises(FileNotFoundError):  # the parser takes it; there is no result here to draw
                highway_gallery.main([str(tmp_path / "none.json"), *argv[4:]])
        else:
            raise AssertionError(f"a command the guide's test does not know: {line}")


def test_the_guides_benchmark_commands_parse():
    """docs/highway.md's benchmark commands (its plain ``` block after "## Benchmark") are ones
    benchmarks/bench_highway.py's command line takes, with the values they give."""
    import importlib.util
    import re
    import shlex

    spec = importlib.util.spec_from_file_location("bench_highway", REPO / "benchmarks" / "bench_highway.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    text = (REPO / "docs" / "highway.md").read_text()
    block = re.search(r"## Benchmark.*?```\n(.*?)```", text, re.S).group(1)
    lines = [line for line in block.splitlines() if line.strip()]
    assert len(lines) >= 3 and all(line.startswith("python benchmarks/bench_highway.py") for line in lines)
    parsed = [bench.parser().parse_args(shlex.split(line)[2:]) for line in lines]
    assert parsed[0].scenarios == ["cut-in"] and parsed[0].random_budget == 2000
    assert parsed[1].near_misses == 200 and parsed[1].fidelities == ["low"]
    assert parsed[2].report == "docs/results/highway"


@pytest.mark.slow
@needs_highway
def test_a_gallery_page_groups_the_confirmed_failures_by_mode_with_their_likelihood(tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from mfrl.learner.campaign.gallery import gallery
    from mfrl.learner.seeding import derived_seed

    # a result with one confirmed "failure" (a hand-made witness: the adversary idling from the reset scene of
    # seed 0 - it never recurs in high fidelity) of mode cut-in, no re-runs of its own
    steps = [{"state": [0] * 6, "action": I, "next_state": [0] * 6, "reward": 0.0, "fidelity": "high", "seed": k}
             for k in (1, 2, 3)]
    witness = {"fidelity": "high", "kind": "episodic", "begin": {"initial_state": None, "seed": derived_seed(0, "reset")},
               "initial_state": [0] * 6, "steps": steps}
    result = {"algorithm": "mf", "seed": 0, "initial_state": [0] * 6,
              "config": {"initial_state": None, "fidelities": [
                  {"name": "low", "simulator": "highway", "options": {"fidelity": "low", "scenario": "cut-in"}},
                  {"name": "high", "simulator": "highway", "options": {"fidelity": "high", "scenario": "cut-in"}}]},
              "failures": [{"id": 1, "mode": "cut-in", "reproduction": {"tries": 0, "failures": 0},
                            "info": {"assessment": {"responsible": "sut", "rule": "longitudinal"}}, "witness": witness}]}
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    text = gallery(str(path), str(tmp_path / "gallery"), tries=2)
    assert "1 confirmed failures of mf" in text and "and 2 more" in text
    assert "## cut-in (1 failures)" in text and "recurs in 0 of 2 fresh re-runs" in text
    assert "| responsible | sut |" in text and (tmp_path / "gallery" / "cut-in.png").stat().st_size > 5_000
    assert (tmp_path / "gallery" / "index.md").read_text() == text


@needs_highway
def test_the_high_fidelity_integrates_within_half_a_millimetre_of_a_fine_reference():
    """The dynamic bicycle's RK4 sub-steps (services/highway_vehicles.py ``substeps``: one per 20 Hz step at
    cruising speed) against 32 times as many, over the scripted lane change: every car within 0.5 mm."""
    from mfrl.services import highway_vehicles as hv
    from mfrl.services.highway import HighwayScenario

    def positions(stable: float) -> list[list[tuple[float, float]]]:
        old, hv.RK4_STABLE = hv.RK4_STABLE, stable
        try:
            sim = HighwayScenario("high")
            in_scene(sim, scene(**UNSAFE_LANE_CHANGE), [])
            sim._env, sim._done, sim._first = sim._make_env(sim.scene, 0), False, True
            out = []
            for k in range(8):
                t = sim.step(I if k < 1 else F, k)
                out.append([(float(v.position[0]), float(v.position[1])) for v in sim._env.road.vehicles])
                if t.terminal:
                    break
            sim.end()
            return out
        finally:
            hv.RK4_STABLE = old

    coarse, fine = positions(hv.RK4_STABLE), positions(hv.RK4_STABLE / 32)
    assert len(coarse) == len(fine) >= 5
    assert abs(coarse[2][0][1] - fine[2][0][1]) < 1e-3 and 4.0 < coarse[2][0][1] < 8.0  # the ego mid-lane-change
    assert max(abs(p - q) for a, b in zip(coarse, fine) for ca, cb in zip(a, b) for p, q in zip(ca, cb)) < 5e-4
