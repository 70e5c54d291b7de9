"""The highway-env scenario: the fault rule, scripted collisions, seeds, the facade, replay, services.

Tests that need highway-env are skipped, saying so, when it is not installed
(``pip install '.[highway]'``; CI installs it).
"""
from __future__ import annotations

import json
import math
import sys
import time

import msgspec
import pytest
from procs import REPO, spawn

from mfrl.learner.campaign import replay as rp
from mfrl.learner.campaign import scenario as sc
from mfrl.services.highway import CAR_LENGTH, at_fault

try:
    import highway_env  # noqa: F401
    HAVE_HIGHWAY = True
except ImportError:
    HAVE_HIGHWAY = False

needs_highway = pytest.mark.skipif(not HAVE_HIGHWAY, reason="highway-env is not installed: pip install '.[highway]'")
L, I, R, F, S = range(5)  # lane_left, idle, lane_right, faster, slower


def car(x: float, changing: bool = False, headway: float = math.inf) -> dict[str, float]:
    return {"x": x, "changing": float(changing), "cut_in_headway": headway}


# -- the rule on records -------------------------------------------------------------------

def test_rear_car_is_at_fault():
    assert at_fault(car(0.0), car(10.0)) == (True, False)  # the ego hits the car ahead from behind
    assert at_fault(car(10.0), car(0.0)) == (False, True)  # the other car hits the ego from behind


def test_cut_in_with_no_gap_puts_the_cutting_car_at_fault():
    assert at_fault(car(0.0), car(8.0, changing=True, headway=0.4)) == (False, True)  # adversary cut in
    assert at_fault(car(8.0, changing=True, headway=0.4), car(0.0)) == (True, False)  # the ego cut in


def test_cut_in_with_room_leaves_the_rear_car_at_fault():
    assert at_fault(car(0.0), car(8.0, changing=True, headway=1.6)) == (True, False)
    assert at_fault(car(0.0), car(8.0, changing=True, headway=1.6), cut_in_headway_s=2.0) == (False, True)


def test_side_by_side_the_lane_changer_is_at_fault():
    near = CAR_LENGTH / 4
    assert at_fault(car(0.0, changing=True), car(near)) == (True, False)
    assert at_fault(car(0.0), car(near, changing=True)) == (False, True)
    assert at_fault(car(0.0, changing=True), car(near, changing=True)) == (True, True)


# -- scripted collisions in the simulator ----------------------------------------------------

def run(sim, state, actions, seed=0):
    sim.begin(state, seed)
    out = []
    for k, a in enumerate(actions):
        out.append(sim.step(a, seed * 1000 + k))
        if out[-1].terminal:
            break
    sim.end()
    return out


@needs_highway
def test_adversary_ramming_the_ego_from_behind_is_not_a_failure():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low", traffic=0)
    last = run(sim, (1, 1, 5, 3, 2), [F] * 6)[-1]  # same lane, 12.5-17.5 m behind, faster, accelerating
    assert last.terminal and not last.failure
    assert last.info == {"collision": "adversary", "ego_at_fault": False, "other_at_fault": True}
    assert last.reward < 0


@needs_highway
def test_adversary_cutting_in_with_no_gap_is_not_a_failure():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low", traffic=0)
    last = run(sim, (1, 0, 8, 2, 2), [R] * 3)[-1]  # one lane left, level with the ego, cuts right
    assert last.terminal and not last.failure
    assert last.info["collision"] == "adversary" and last.info["other_at_fault"] is True


@needs_highway
def test_a_lane_change_begun_alongside_is_a_cut_in_with_no_gap():
    from mfrl.services.highway import HighwayScenario

    # the adversary, just behind the ego in the next lane, speeds up and swerves into it from beside:
    # its lane change began alongside the ego, so it cut in with no gap whoever is ahead at contact
    last = run(HighwayScenario("low"), (2, 1, 5, 2, 2), [S, F, R])[-1]
    assert last.terminal and not last.failure
    assert last.info == {"collision": "adversary", "ego_at_fault": False, "other_at_fault": True}


@needs_highway
@pytest.mark.parametrize("hz", [5, 10, 15])
def test_the_adversary_merging_as_the_ego_changes_lanes_is_a_failure_at_any_frequency(hz):
    from mfrl.services.highway import HighwayScenario

    # the ego (right lane, behind the slow car) moves into the middle lane at its decision at
    # 0.6 s, unaware of the adversary in the left lane, which moves into the middle lane 0.4 s later
    # beside it: both change lanes side by side, so both are at fault
    last = run(HighwayScenario("low", simulation_hz=hz), (2, 0, 7, 1, 2), [I, R])[-1]
    assert last.failure and last.terminal
    assert last.info == {"collision": "adversary", "ego_at_fault": True, "other_at_fault": True}


@needs_highway
def test_a_low_fidelity_failure_recurs_in_high_fidelity():
    from mfrl.services.highway import HighwayScenario

    high = HighwayScenario("high")
    outcomes = [run(high, (2, 0, 7, 1, 2), [I, R], seed=z)[-1] for z in range(6)]
    assert sum(t.failure for t in outcomes) >= 5
    # the adversary staying in its lane: no collision in any
    assert not any(t.terminal for z in range(3) for t in run(high, (2, 0, 7, 1, 2), [I, I, I], seed=z))


@needs_highway
def test_the_cut_in_headway_decides_who_is_at_fault():
    from mfrl.services.highway import HighwayScenario

    # the adversary cuts in about 0.4 s ahead of the ego and the ego hits it from behind
    actions = [L, I, I, L, I, S, S, R, R]
    strict = run(HighwayScenario("low", cut_in_headway_s=0.3), (2, 1, 9, 1, 2), actions)[-1]
    assert strict.failure and strict.info["collision"] == "adversary" and strict.info["ego_at_fault"] is True
    lenient = run(HighwayScenario("low", cut_in_headway_s=1.0), (2, 1, 9, 1, 2), actions)[-1]
    assert not lenient.failure and lenient.info["collision"] == "adversary" and lenient.info["other_at_fault"] is True


@needs_highway
@pytest.mark.parametrize("hz", [5, 15])
def test_the_ego_decides_on_lane_changes_every_second_at_any_frequency(hz):
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low", traffic=0, simulation_hz=hz)
    sim.begin((2, 0, 0, 2, 2), 0)  # an empty road: the ego never changes lanes, it only decides not to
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


@needs_highway
def test_the_ego_alone_never_fails_without_an_adversary_move():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low", traffic=0)
    assert not any(t.failure for t in run(sim, (1, 0, 2, 2, 2), [I] * 10))


# -- seeds ------------------------------------------------------------------------------------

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
def test_low_fidelity_is_deterministic_whatever_the_seeds():
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low")
    actions = [F, I, L, I, S, I, R, I]
    runs = {tuple(t.next_state for t in run(sim, sim.initial_state, actions, seed=z)) for z in range(4)}
    assert len(runs) == 1


@needs_highway
def test_bad_requests_name_the_problem():
    from mfrl.protocol.errors import InvalidRequest
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario("low")
    with pytest.raises(InvalidRequest, match="within 10 m"):
        sim.begin((1, 1, 8, 2, 2), 0)  # the two cars overlapping at the start
    with pytest.raises(InvalidRequest, match="no open episode"):
        sim.step(0, 0)
    sim.begin(None, 0)
    with pytest.raises(InvalidRequest, match="action 7"):
        sim.step(7, 0)
    for name in ("driver_variation", "traffic_speed_noise", "start_jitter"):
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
                                                     "2.5", "--traffic-speed-noise", "0", "--start-jitter", "3"]))
    assert (sim.driver_variation, sim.traffic_speed_noise, sim.start_jitter) == (2.5, 0.0, 3.0)
    default = build_simulator(build_parser().parse_args(["serve", "highway", "--fidelity", "high"]))
    assert (default.driver_variation, default.traffic_speed_noise, default.start_jitter) == (1.0, 0.5, 1.0)


# -- replay and scenario files ---------------------------------------------------------------

def replayed(scenario):
    """The scenario re-run with its seeds, and the simulator it ran on."""
    sim = rp.open_simulator(scenario)
    return rp.replay(scenario, sim), sim


@needs_highway
def test_exported_highway_scenario_replays_the_failure(tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from mfrl.services.highway import HighwayScenario

    assert HighwayScenario("low").initial_state == (2, 1, 5, 2, 2)  # the default start
    s0 = [2, 0, 7, 1, 2]  # the adversary merging beside the ego (as in the scripted test above)
    scenario = sc.Scenario(simulator="highway", options={"fidelity": "low"}, fidelity="low", initial_state=s0,
                           steps=[sc.ScenarioStep(action=a, seed=7 + k) for k, a in enumerate([I, R])])
    path = tmp_path / "failure.json"
    sc.write(scenario, path)
    back = sc.read(path)
    assert back == scenario
    outcome, sim = replayed(back)
    assert outcome.reproduced and outcome.failed_at == 1
    png = tmp_path / "failure.png"
    drawn = rp.render(back, sim, str(png))
    assert drawn["frames"] == 3 and png.stat().st_size > 10_000
    assert [t.next_state for t in drawn["transitions"]] == [t.next_state for t in outcome.transitions]
    # one action changed: the re-run no longer fails where it did
    changed = msgspec.structs.replace(scenario, steps=[scenario.steps[0], sc.ScenarioStep(action=I, seed=8)])
    assert not replayed(changed)[0].reproduced


@needs_highway
def test_the_shipped_highway_failure_reproduces_in_high_fidelity(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    shipped = sc.read(REPO / "examples" / "highway" / "failure-merge.json")
    assert shipped.fidelity == "high"
    outcome, _ = replayed(shipped)
    assert outcome.reproduced and outcome.failed_at == len(shipped.steps) - 1
    assert outcome.transitions[-1].info["ego_at_fault"] is True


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
    env = sim._make_env(sim._scene((1, 0, 0, 2, 2), 0)).unwrapped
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
