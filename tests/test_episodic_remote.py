"""Episodic fidelities over Zenoh, with real `mfrl-sim serve` processes on 127.0.0.1.

MF over two episodic FrozenLake services gives, bit for bit, the in-process result; also
across a kill and restart of the service in use, and across a fail-over to a second live
instance; the service's episode table stays bounded however long the run.
"""
from __future__ import annotations

import json
import threading
import time

import pytest
from procs import REPO, endpoint, free_port, mfrl_sim_command
from test_learner_remote import falsify_corridor, finish, learner

from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.results import NOT_COMPARED
from mfrl.learner.campaign.config import load_config, with_overrides
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.protocol import keys
from mfrl.protocol.client import RemoteSimulator
from mfrl.protocol.messages import decode_learner_status
from mfrl.protocol.server import EpisodeTable, SimulatorService
from mfrl.protocol.zenoh_config import ZenohOptions, open_session

gym = pytest.importorskip("gymnasium")
from mfrl.services.gym_adapter import GymSimulator  # noqa: E402

LOCAL = REPO / "examples" / "frozenlake" / "frozenlake-mf.toml"
REMOTE = REPO / "examples" / "frozenlake" / "frozenlake-mf-remote.toml"
COMMON = ["--gym", "FrozenLake-v1", "--name", "frozenlake", "--failure-reward", "1", "--reward-scale", "-1"]
SLIPPERY = {"low": '{"is_slippery": false}', "high": '{"is_slippery": true}'}


def serve_args(fidelity: str, instance: str) -> list[str]:
    return [*COMMON, "--gym-kwargs", SLIPPERY[fidelity], "--fidelity", fidelity, "--instance", instance]


def in_process(iterations: int) -> dict:
    cfg = with_overrides(load_config(LOCAL), iterations=iterations)
    return comparable(json.loads(json.dumps(run_campaign(cfg, build_simulators(cfg)).to_dict())))


def comparable(result: dict) -> dict:
    """Everything but timings, where the simulators ran, the config (local vs remote references) and versions."""
    return {k: v for k, v in result.items() if k not in (*NOT_COMPARED, "config", "versions")}


def wait_for_status(session, instance: str, iteration: int, sp, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert sp.proc.poll() is None, sp.text
        for r in session.get(keys.learner_status_key(instance), timeout=2.0):
            if r.ok is not None:
                status = decode_learner_status(r.ok.payload.to_bytes())
                if status.iteration >= iteration:
                    return status
        time.sleep(0.05)
    raise AssertionError(f"learner {instance} did not reach iteration {iteration}")


@pytest.mark.slow
def test_episodic_fidelities_give_the_in_process_result(start_service, tmp_path) -> None:
    low = start_service(*serve_args("low", "e-low"))
    high = start_service(*serve_args("high", "e-high"))
    out = tmp_path / "remote.json"
    sp = learner("run", str(REMOTE), "--json", str(out), connect=[low.endpoint, high.endpoint])
    assert finish(sp) == 0, sp.text
    remote = json.loads(out.read_text())
    assert remote["samples"]["high"] > 0 and remote["plausibility_samples"] > 0
    assert comparable(remote) == in_process(200)
    assert remote["versions"]["gymnasium"] == gym.__version__


@pytest.mark.slow
def test_kill_and_restart_of_the_episodic_service_in_use_gives_the_same_result(start_service, zenoh_session,
                                                                                tmp_path) -> None:
    services = {f: start_service(*serve_args(f, f"r-{f}")) for f in ("low", "high")}
    learner_ep, out = endpoint(free_port()), tmp_path / "restarted.json"
    sp = learner("run", str(REMOTE), "--iterations", "400", "--instance", "t-episodic", "--listen", learner_ep,
                 "--json", str(out), connect=[s.endpoint for s in services.values()])
    wait_for_status(zenoh_session(learner_ep), "t-episodic", 30, sp)
    # the high fidelity's service dies: it is called to the end (search, checks, re-runs),
    # whereas a search that has learned the low fidelity may never call it again
    victim = services["high"]
    victim.proc.kill()
    victim.proc.wait()
    time.sleep(1.0)
    restarted = start_service(listen=False, command=[
        *mfrl_sim_command(), "serve", *serve_args("high", "r-high-again"), "--listen", victim.endpoint])
    assert finish(sp) == 0, sp.text
    assert "retrying" in sp.text and "answers again" in sp.text
    assert comparable(json.loads(out.read_text())) == in_process(400)  # not one step lost or changed
    assert restarted.proc.poll() is None


@pytest.mark.slow
def test_fail_over_to_a_second_live_instance_gives_the_same_result(start_service, zenoh_session, tmp_path) -> None:
    services = {(f, k): start_service(*serve_args(f, f"f-{f}-{k}")) for f in ("low", "high") for k in ("a", "b")}
    learner_ep, out = endpoint(free_port()), tmp_path / "failover.json"
    sp = learner("run", str(REMOTE), "--iterations", "400", "--instance", "t-failover", "--listen", learner_ep,
                 "--json", str(out), connect=[s.endpoint for s in services.values()])
    wait_for_status(zenoh_session(learner_ep), "t-failover", 30, sp)
    # the high fidelity's instance in use (an episodic fidelity keeps to one: the quietest when it
    # connected, ties in order from its session's hash) dies: the highest fidelity is called until
    # the end (search, checks, re-runs), whereas a search that has learned the low fidelity may
    # never call it again (with learned determinism it leaves low early)
    from mfrl.protocol.pool import instance_stats

    watcher = zenoh_session(*[s.endpoint for s in services.values()])
    refs = [keys.SimInstance("frozenlake", "high", f"f-high-{k}") for k in ("a", "b")]
    deadline = time.monotonic() + 60
    while True:
        stats = instance_stats(watcher, refs, timeout=5)
        used = [r.instance[-1] for r in refs if getattr(stats[r], "calls", 0) > 0]
        if used or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert len(used) == 1, stats  # one instance at a time
    other = "b" if used[0] == "a" else "a"
    services[("high", used[0])].proc.kill()
    assert finish(sp) == 0, sp.text
    assert f"frozenlake/high/f-high-{other}" in sp.text  # it went on there
    assert comparable(json.loads(out.read_text())) == in_process(400)


@pytest.mark.slow
def test_the_episode_table_stays_bounded_however_long_the_run() -> None:
    """A service in this process (real Zenoh between two sessions) counts its open episodes."""
    table = EpisodeTable()
    most = [0]
    opened = table.open

    def counting_open(*args):
        eid = opened(*args)
        most[0] = max(most[0], len(table))
        return eid

    table.open = counting_open  # type: ignore[method-assign]
    sim = GymSimulator("FrozenLake-v1", {"is_slippery": True}, name="frozenlake", fidelity="high",
                       failure_reward=1.0, reward_scale=-1.0)
    service = SimulatorService(sim, instance="mem", episodes=table)
    ep, stop = endpoint(free_port()), threading.Event()
    with open_session(ZenohOptions(listen=(ep,))) as server, open_session(ZenohOptions(connect=(ep,))) as client:
        thread = threading.Thread(target=service.serve, args=(server, stop), daemon=True)
        thread.start()
        try:
            high = RemoteSimulator(client, "frozenlake", "high", wait=10.0)
            low = GymSimulator("FrozenLake-v1", {"is_slippery": False}, name="frozenlake", fidelity="low",
                               failure_reward=1.0, reward_scale=-1.0)
            cfg = load_config(LOCAL)
            opened_before = []
            for n in (200, 600):
                run = MFRLFalsify([low, high], ["low", "high"], cfg.learner, seed=0)
                result = run.search((0,), n)
                assert result.samples["high"] > 0 and result.plausibility_samples > 0
                assert len(table) == 0 and table.expired == 0  # every episode was ended
                assert run.episodes.history == []
                opened_before.append(most[0])
            assert opened_before == [1, 1]  # one open episode at a time, 200 iterations or 600
        finally:
            stop.set()
            thread.join(10)


@pytest.mark.slow
def test_episodic_service_written_from_the_protocol_document_conforms_and_is_falsified(
        start_foreign_sim, zenoh_session, tmp_path) -> None:
    low = start_foreign_sim("--fidelity", "low", "--instance", "fe-low", "--episodic")
    high = start_foreign_sim("--fidelity", "high", "--instance", "fe-high", "--episodic")
    from mfrl.protocol.errors import UnsupportedOperation
    from mfrl.services.conformance import check_simulator

    remote = RemoteSimulator(zenoh_session(high.endpoint), "corridor", "high")
    assert remote.info().kind == "episodic"
    report = check_simulator(remote)
    assert report.ok and report.checks > 40, report
    with pytest.raises(UnsupportedOperation, match="episodic"):
        remote.sample((3,), 0, 0)
    result = falsify_corridor(tmp_path, low, high)
    assert result["n_failures"] > 0 and result["samples"]["low"] > 0
    assert result["samples"]["high"] + result["plausibility_samples"] > 0


@pytest.mark.slow
def test_a_mixed_campaign_over_the_wire_gives_the_in_process_result(start_service, zenoh_session) -> None:
    """Generative low grid world, episodic high one (mfrl-sim serve --episodic): as in-process."""
    from mfrl.learner.settings import LearnerSettings
    from mfrl.services.episodic import EpisodicView
    from mfrl.services.gridworld import GridWorld

    low = start_service("gridworld", "--fidelity", "low", "--instance", "m-low")
    high = start_service("gridworld", "--fidelity", "high", "--instance", "m-high", "--episodic")
    session = zenoh_session(low.endpoint, high.endpoint)
    remote = [RemoteSimulator(session, "gridworld", f) for f in ("low", "high")]
    assert [r.info().kind for r in remote] == ["generative", "episodic"]
    settings = LearnerSettings(r_inc=5.0)
    over_the_wire = MFRLFalsify(remote, ["low", "high"], settings, seed=0).search((0, 0, 3, 0), 1000)
    local = MFRLFalsify([GridWorld("low"), EpisodicView(GridWorld("high"))], ["low", "high"], settings,
                        seed=0).search((0, 0, 3, 0), 1000)
    assert over_the_wire.samples["high"] > 0 and over_the_wire.plausibility_samples > 0
    assert over_the_wire.comparable() == local.comparable()
