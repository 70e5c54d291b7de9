"""``mfrl-learner replay``: a confirmed failure re-runs from its witness bit for bit, fresh seeds
measure how often it recurs, an episode begins where the campaign's began, a scenario file can
begin from the simulator's reset, and remote simulators replay through Zenoh."""
from __future__ import annotations

import contextlib
import io
import json
import sys

import msgspec
import pytest
from procs import REPO, spawn

from mfrl.learner.campaign import replay as rp
from mfrl.learner.campaign import scenario as sc
from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.cli import main, write_json
from mfrl.learner.campaign.config import load_config, parse_config, with_overrides
from mfrl.protocol.errors import ConfigError


def replay_cli(*args: str) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["replay", *args])
    return code, out.getvalue()


@pytest.fixture(scope="module")
def grid_result(tmp_path_factory):
    """An MF campaign on the grid world with the product defaults (3 re-runs of every failure)."""
    cfg = with_overrides(load_config(REPO / "examples" / "gridworld-mf.toml"), iterations=150)
    cfg = parse_config({**cfg.to_dict(), "learner": {"profile": "product"}})
    result = run_campaign(cfg, build_simulators(cfg))
    path = tmp_path_factory.mktemp("grid") / "result.json"
    write_json(result, str(path))
    return result, path


def test_every_confirmed_failure_replays_bit_for_bit_from_its_witness(grid_result):
    result, path = grid_result
    assert len(result.failures) >= 3
    for f in result.failures:
        code, text = replay_cli(str(path), "--failure", str(f.id), "--no-render")
        assert code == 0 and "every transition as recorded (bit for bit)" in text, text
    # the default is the most likely failure, listed first in the result
    first = json.loads(path.read_text())["failures"][0]["id"]
    code, text = replay_cli(str(path), "--no-render")
    assert code == 0 and f"failure {first} in gridworld (high)" in text


def test_a_tampered_witness_is_not_reproduced(grid_result, tmp_path):
    _, path = grid_result
    data = json.loads(path.read_text())
    data["failures"][0]["witness"]["steps"][0]["seed"] += 1  # another seed: high fidelity may go elsewhere
    data["failures"][0]["witness"]["steps"][-1]["reward"] = 12345.0  # and the recorded reward is not its
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(data))
    code, text = replay_cli(str(bad), "--no-render")
    assert code == 1 and "not reproduced" in text


def test_fresh_seeds_count_how_often_a_failure_recurs(grid_result):
    result, path = grid_result
    f = result.failures[0]
    code, text = replay_cli(str(path), "--failure", str(f.id), "--fresh", "6", "--seed", "3")
    k = int(text.split("failed again in ")[1].split(" of 6")[0])
    assert "95% Wilson interval" in text and 0 <= k <= 6 and code == (0 if k else 1)
    assert replay_cli(str(path), "--failure", str(f.id), "--fresh", "6", "--seed", "3") == (code, text)  # seeded
    assert replay_cli(str(path), "--fresh", "0")[0] == 2


def test_a_scenario_as_found_replays_with_its_seeds(grid_result):
    result, path = grid_result
    low = next(i for i, s in enumerate(result.scenarios, 1) if {st.fidelity for st in s.steps} == {"low"})
    code, text = replay_cli(str(path), "--scenario", str(low), "--fidelity", "low", "--no-render")
    assert code == 0 and "bit for bit" in text  # in its own fidelity, with its seeds: its own transitions
    code, text = replay_cli(str(path), "--scenario", str(low), "--no-render")  # in high: it may or may not fail
    assert code in (0, 1) and f"scenario {low} in gridworld (high)" in text
    assert replay_cli(str(path), "--scenario", "9999")[0] == 2
    assert replay_cli(str(path), "--failure", "9999")[0] == 2


def test_export_writes_a_scenario_file_of_the_documented_schema(grid_result, tmp_path):
    result, path = grid_result
    out = tmp_path / "f.json"
    code, _ = replay_cli(str(path), "--failure", str(result.failures[0].id), "--export", str(out), "--no-render")
    assert code == 0
    data = json.loads(out.read_text())
    assert (data["format"], data["version"], data["simulator"], data["remote"]) == ("mfrl-scenario", 2, "gridworld", None)
    assert replay_cli(str(out), "--no-render")[0] == 0
    # the schema file in docs/ is the one the reader is generated from
    assert json.loads((REPO / "docs" / "scenario.schema.json").read_text()) == sc.SCHEMA
    with pytest.raises(ConfigError, match="malformed scenario"):
        sc.from_dict({**data, "steps": [{"action": -1, "seed": 3}]})
    with pytest.raises(ConfigError, match="exactly one of 'simulator' or 'remote'"):
        sc.from_dict({**data, "remote": {"name": "gridworld", "fidelity": "high"}})


def test_an_episode_begins_where_the_campaigns_episodes_began(tmp_path):
    """A simulator that can only begin at its reset (as a discretised Gymnasium environment): the
    campaign starts from its reset (no initial_state), every episode begins with begin(None, R);
    the witness says so and its replay begins the same way - beginning at the failure's first
    cell, as replay did before, is refused by the simulator."""
    sys.path.insert(0, str(REPO / "tests"))
    cfg = parse_config({"algorithm": "sf", "iterations": 30, "seed": 2,
                        "learner": {"profile": "product", "t_max": 10},
                        "fidelities": [{"name": "high", "simulator": "episodic_fakes:ResetOnly"}]})
    result = run_campaign(cfg, build_simulators(cfg))
    assert result.failures and result.simulators[0]["discretization"]["method"] == "bins"
    path = tmp_path / "r.json"
    write_json(result, str(path))
    w = json.loads(path.read_text())["failures"][0]["witness"]
    assert w["kind"] == "episodic" and w["begin"]["initial_state"] is None
    code, text = replay_cli(str(path), "--no-render")
    assert code == 0 and "from the simulator's reset" in text and "bit for bit" in text, text
    scenario = rp.scenario_from_result(json.loads(path.read_text()))
    assert scenario.begins_from_reset
    from mfrl.protocol.errors import InvalidRequest

    first_cell = msgspec.structs.replace(scenario, initial_state=list(w["initial_state"]))
    with pytest.raises(InvalidRequest, match="only at its reset"):
        rp.replay(first_cell, rp.open_simulator(first_cell))


def test_a_scenario_file_can_begin_from_the_simulators_reset(tmp_path):
    sys.path.insert(0, str(REPO / "tests"))
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"format": "mfrl-scenario", "version": 2, "simulator": "episodic_fakes:ResetOnly",
                             "fidelity": "high", "initial_state": None, "begin_seed": 4,
                             "steps": [{"action": 1, "seed": 5}, {"action": 1, "seed": 1}, {"action": 1, "seed": 1},
                                       {"action": 1, "seed": 10}]}))
    # begin(None, 4): x = 1; seed 5: +2 -> 3; +1 -> 4; +1 -> 5; seed 10: +2 -> 7, a failure at the last step
    code, text = replay_cli(str(f), "--no-render")
    assert code == 0 and "reproduced" in text and "[1] --1--> [3]" in text, text


@pytest.mark.slow
def test_a_remote_simulators_failure_replays_over_zenoh(start_service, tmp_path):
    """A campaign against grid-world services (real processes on 127.0.0.1); its failures replay
    through Zenoh with the result's own [zenoh] table, or --connect, whatever language served it."""
    low = start_service("gridworld", "--fidelity", "low", "--instance", "r-low")
    high = start_service("gridworld", "--fidelity", "high", "--instance", "r-high")
    cfg_text = (REPO / "examples" / "gridworld-mf-remote.toml").read_text()
    cfg_text = cfg_text.replace('connect = ["tcp/127.0.0.1:7451", "tcp/127.0.0.1:7452"]',
                                f'connect = ["{low.endpoint}", "{high.endpoint}"]')
    cfg_file = tmp_path / "remote.toml"
    cfg_file.write_text(cfg_text.replace("iterations = 1000", "iterations = 60"))
    out = tmp_path / "remote.json"
    run = spawn([sys.executable, "-m", "mfrl.learner", "run", str(cfg_file), "--json", str(out), "--quiet"])
    assert run.proc.wait(180) == 0, run.text
    data = json.loads(out.read_text())
    assert data["failures"] and [s["instances"] for s in data["simulators"]] == [["r-low"], ["r-high"]]
    for f in data["failures"][:3]:
        rp_ = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(out), "--failure", str(f["id"]), "--no-render"])
        assert rp_.proc.wait(120) == 0 and "bit for bit" in rp_.text and "remote gridworld/high" in rp_.text, rp_.text
    exported = tmp_path / "scenario.json"
    ex = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(out), "--export", str(exported), "--no-render"])
    assert ex.proc.wait(120) == 0, ex.text
    scenario = sc.read(exported)
    assert scenario.remote is not None and scenario.remote.name == "gridworld" and scenario.simulator is None
    by_file = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(exported), "--no-render",
                     "--connect", high.endpoint])
    assert by_file.proc.wait(120) == 0, by_file.text
    none = spawn([sys.executable, "-m", "mfrl.learner", "replay", str(exported), "--no-render"])
    assert none.proc.wait(120) == 2 and "needs a Zenoh session" in none.text, none.text


def test_a_discretised_gymnasium_failure_replays_from_the_reset_the_campaign_began_with(tmp_path):
    """MountainCar in 2 x 2 cells (position, velocity), a failure in cell (1, 1): an episode of the
    adapter begun at its reset and pushed the way the car moves, recorded as a result's witness the way the
    learner records one (begin: null and the run's reset seed, every step's seed). Replay
    begins at the reset (not at the first cell) and gives the same transitions bit for bit; fresh seeds re-run it too (MountainCar is
    deterministic: every re-run fails again)."""
    pytest.importorskip("gymnasium")
    from mfrl.learner.results import Witness
    from mfrl.learner.reproduction import witness_of
    from mfrl.learner.seeding import derived_seed
    from mfrl.services.loader import load_simulator

    options = {"env_id": "MountainCar-v0", "fidelity": "high", "reward_range": [-1.0, 0.0],
               "discretize": "-1.2:0.6:2,-0.07:0.07:2", "failure": {"states": [[1, 1]]}}
    sim = load_simulator("gym", options)
    reset = derived_seed(5, "reset")
    state = sim.begin(None, reset)
    before, ts, seeds, actions = [], [], [], []
    for k in range(200):  # pump energy: push the way the car moves (velocity cell 1: moving right)
        before.append(state)
        seeds.append(100 + k)
        actions.append(2 if state[1] == 1 else 0)
        ts.append(sim.step(actions[-1], 100 + k))
        state = ts[-1].next_state
        if ts[-1].terminal:
            break
    assert ts[-1].failure and ts[-1].next_state == (1, 1)
    w: Witness = witness_of(ts, before, actions, seeds, "high", "episodic", None, reset)
    result = {"algorithm": "sf", "seed": 5, "fidelities": ["high"], "initial_state": list(before[0]),
              "config": {"fidelities": [{"name": "high", "simulator": "gym", "options": options}]},
              "simulators": [{"name": "high", "kind": "episodic"}],
              "failures": [{"id": 1, "mode": "state [1, 1]", "witness": w.to_dict()}], "scenarios": []}
    path = tmp_path / "mc.json"
    path.write_text(json.dumps(result))
    code, text = replay_cli(str(path), "--no-render")
    assert code == 0 and "from the simulator's reset" in text and "bit for bit" in text, text
    code, text = replay_cli(str(path), "--fresh", "2")
    assert code == 0 and "failed again in 2 of 2" in text
    scenario = rp.scenario_from_result(result)
    assert scenario.initial_state is None and scenario.begin_seed == reset


def test_with_a_reset_seed_per_trajectory_each_trajectory_begins_a_scene_of_its_own_and_replays(tmp_path):
    """reset_seed = "trajectory": trajectory i begins its episodes with derived_seed(seed, "reset", i);
    the reset-only fake starts at (that seed % 3,): the starts vary, and every confirmed failure's
    witness carries its trajectory's begin seed and replays bit for bit."""
    sys.path.insert(0, str(REPO / "tests"))
    from mfrl.learner.seeding import derived_seed

    cfg = parse_config({"algorithm": "sf", "iterations": 40, "seed": 3,
                        "learner": {"profile": "product", "t_max": 10, "reset_seed": "trajectory"},
                        "fidelities": [{"name": "high", "simulator": "episodic_fakes:ResetOnly"}]})
    result = run_campaign(cfg, build_simulators(cfg))
    seeds = {derived_seed(3, "reset", i) for i in range(1, 41)}
    assert result.failures and {f.witness.begin_seed for f in result.failures} <= seeds
    assert len({f.witness.steps[0].state for f in result.failures}) > 1  # more than one scene
    assert all(sc.begin_seed in seeds for sc in result.scenarios)
    path = tmp_path / "r.json"
    write_json(result, str(path))
    for f in result.failures:
        code, text = replay_cli(str(path), "--failure", str(f.id), "--no-render")
        assert code == 0 and "bit for bit" in text, text
    code, text = replay_cli(str(path), "--scenario", "1", "--no-render")
    assert code == 0 and "bit for bit" in text, text  # a scenario replays from its own scene too
