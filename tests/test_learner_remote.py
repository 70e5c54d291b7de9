"""The learner over Zenoh against real `mfrl-sim serve` processes on 127.0.0.1.

Same result as in-process for the same seed; the daemon's liveliness, progress, status and
clean stop; typed errors naming an absent or dead simulator; surviving a restart; plugging
in simulators nobody here wrote (a service written from PROTOCOL.md alone, FrozenLake).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from procs import REPO, endpoint, free_port, spawn

from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.config import load_config, with_overrides
from mfrl.protocol import keys
from mfrl.protocol.messages import decode_learner_status

REMOTE = REPO / "examples" / "gridworld-mf-remote.toml"


def learner(*args: str, connect: list[str]):
    cmd = [sys.executable, "-m", "mfrl.learner", *args, "--quiet"]
    for ep in connect:
        cmd += ["--connect", ep]
    return spawn(cmd)


def finish(sp, timeout: float = 240) -> int:
    try:
        return sp.proc.wait(timeout)
    finally:
        time.sleep(0.2)  # let the output readers drain


def in_process(iterations: int, seed: int = 0):
    cfg = with_overrides(load_config(REPO / "examples" / "gridworld-mf.toml"), iterations=iterations, seed=seed)
    return run_campaign(cfg, build_simulators(cfg))


def same_search(remote: dict, local) -> None:
    loc = local.to_dict()
    for key in ("samples", "plausibility_samples", "scenarios", "failures", "first_failure_high_fidelity_samples",
                "first_failure_iteration", "initial_state", "log", "iterations", "seed"):
        assert remote[key] == loc[key], key


def gridworld_services(start_service):
    low = start_service("gridworld", "--fidelity", "low", "--instance", "t-low")
    high = start_service("gridworld", "--fidelity", "high", "--instance", "t-high")
    return low, high


@pytest.mark.slow
def test_remote_run_gives_the_in_process_result(start_service, tmp_path):
    low, high = gridworld_services(start_service)
    out = tmp_path / "remote.json"
    sp = learner("run", str(REMOTE), "--iterations", "250", "--json", str(out), connect=[low.endpoint, high.endpoint])
    assert finish(sp) == 0, sp.text
    remote = json.loads(out.read_text())
    same_search(remote, in_process(250))
    assert remote["config"]["fidelities"][0]["remote"]["name"] == "gridworld"
    assert remote["n_failures"] > 0
    # provenance: every fidelity's info as served, and the instances that answered
    assert [(s["name"], s["simulator"], s["fidelity"], s["kind"], s["instances"]) for s in remote["simulators"]] == [
        ("low", "gridworld", "low", "generative", ["t-low"]), ("high", "gridworld", "high", "generative", ["t-high"])]
    assert remote["simulators"][0]["description"].startswith("4x4 adversary/SUT grid world")


@pytest.mark.slow
def test_daemon_announces_publishes_answers_status_and_stops_cleanly(start_service, zenoh_session, tmp_path):
    low, high = gridworld_services(start_service)
    learner_ep = endpoint(free_port())
    out = tmp_path / "stopped.json"
    sp = learner("run", str(REMOTE), "--iterations", "100000", "--instance", "t-learner", "--listen", learner_ep,
                 "--json", str(out), connect=[low.endpoint, high.endpoint])
    session = zenoh_session(learner_ep)
    seen = []
    sub = session.declare_subscriber(keys.learner_progress_key("t-learner"),
                                     lambda s: seen.append(decode_learner_status(s.payload.to_bytes())))
    try:
        deadline = time.monotonic() + 60
        while not [s for s in seen if s.iteration > 20]:
            assert sp.proc.poll() is None, sp.text
            assert time.monotonic() < deadline, "no progress published"
            time.sleep(0.1)
        alive = [str(r.ok.key_expr) for r in session.liveliness().get(keys.learner_alive_pattern(), timeout=2)
                 if r.ok is not None]
        assert keys.learner_alive_key("t-learner") in alive
        replies = [r for r in session.get(keys.learner_status_key("t-learner"), timeout=5) if r.ok is not None]
        status = decode_learner_status(replies[0].ok.payload.to_bytes())
        assert status.state == "running" and status.iteration > 20 and status.iterations == 100000
        assert set(status.samples) == {"low", "high"}
        # the status command shows it too
        p = subprocess.run([sys.executable, "-m", "mfrl.learner", "status", "--connect", learner_ep],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 0 and "t-learner: running" in p.stdout, p.stderr

        sp.proc.send_signal(signal.SIGTERM)
        assert finish(sp, 30) == 0, sp.text
    finally:
        sub.undeclare()
    result = json.loads(out.read_text())
    assert result["stopped_early"] and 20 < result["iterations"] < 100000
    assert result["error"] is None
    # the last status and the token's withdrawal travel asynchronously: wait for them (up to 30 s)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (seen[-1].state != "stopped" or alive_learners(session)):
        time.sleep(0.1)
    assert seen[-1].state == "stopped" and seen[-1].iteration == result["iterations"]
    assert not alive_learners(session)


def alive_learners(session) -> list:
    return [r for r in session.liveliness().get(keys.learner_alive_pattern(), timeout=2) if r.ok is not None]


@pytest.mark.slow
def test_absent_simulator_is_a_typed_error_naming_it(tmp_path):
    sp = learner("run", str(REMOTE), "--wait-for-simulators", "1", connect=[endpoint(free_port())])
    assert finish(sp, 60) == 3
    assert "SimulatorUnavailable" in sp.text and "gridworld/low" in sp.text and "no live instance" in sp.text


def wait_for_iteration(session, instance: str, n: int, sp) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert sp.proc.poll() is None, sp.text
        for r in session.get(keys.learner_status_key(instance), timeout=2):
            if r.ok is not None and decode_learner_status(r.ok.payload.to_bytes()).iteration >= n:
                return
        time.sleep(0.05)
    raise AssertionError(f"learner {instance} did not reach iteration {n}")


@pytest.mark.slow
def test_learner_survives_a_simulator_crash_and_restart(start_service, zenoh_session, tmp_path):
    low, high = gridworld_services(start_service)
    learner_ep, out = endpoint(free_port()), tmp_path / "survived.json"
    sp = learner("run", str(REMOTE), "--iterations", "3000", "--instance", "t-survivor", "--listen", learner_ep,
                 "--json", str(out), connect=[low.endpoint, high.endpoint])
    session = zenoh_session(learner_ep)
    wait_for_iteration(session, "t-survivor", 30, sp)
    low.proc.kill()  # the low-fidelity simulator crashes mid-search ...
    low.proc.wait()
    time.sleep(1.0)
    port = int(low.endpoint.rsplit(":", 1)[1])
    restarted = spawn_on(start_service, port)  # ... and comes back on the same endpoint
    assert finish(sp) == 0, sp.text
    assert "retrying" in sp.text and "answers again" in sp.text
    result = json.loads(out.read_text())
    same_search(result, in_process(3000))  # not one sample lost or changed (3000: the run outlasts the crash)
    assert restarted.proc.poll() is None


def spawn_on(start_service, port: int):
    from procs import mfrl_sim_command

    return start_service(listen=False, command=[*mfrl_sim_command(), "serve", "gridworld", "--fidelity", "low",
                                                "--instance", "t-low-restarted", "--listen", endpoint(port)])


def long_run_with_low_fidelity(start_service, zenoh_session, tmp_path, instance: str, low_options: str):
    """Services, and a learner (long campaign; extra options on the low fidelity's remote
    reference) that has got past iteration 30: returns the low service, the learner, its JSON."""
    low, high = gridworld_services(start_service)
    cfg = tmp_path / f"{instance}.toml"
    cfg.write_text(REMOTE.read_text().replace('remote = { name = "gridworld", fidelity = "low" }',
                                              f'remote = {{ name = "gridworld", fidelity = "low", {low_options} }}'))
    learner_ep, out = endpoint(free_port()), tmp_path / f"{instance}.json"
    sp = learner("run", str(cfg), "--iterations", "100000", "--instance", instance, "--listen", learner_ep,
                 "--json", str(out), connect=[low.endpoint, high.endpoint])
    wait_for_iteration(zenoh_session(learner_ep), instance, 30, sp)
    return low, sp, out


@pytest.mark.slow
def test_dead_simulator_ends_the_search_keeping_its_failures(start_service, zenoh_session, tmp_path):
    low, sp, out = long_run_with_low_fidelity(start_service, zenoh_session, tmp_path, "t-orphan", "retry_for = 1.0")
    low.proc.kill()
    assert finish(sp, 60) == 3, sp.text
    result = json.loads(out.read_text())
    assert result["stopped_early"] and "gridworld/low" in result["error"]
    assert result["iterations"] >= 30 and result["n_failures"] > 0
    assert "gridworld/low" in sp.text


CORRIDOR_MF = '''algorithm = "mf"
iterations = 200
seed = 4
[learner]
r_inc = 1.0
[[fidelities]]
name = "low"
remote = { name = "corridor", fidelity = "low" }
[[fidelities]]
name = "high"
remote = { name = "corridor", fidelity = "high" }
'''  # MF over the two fidelities of tests/foreign_sim (either kind)


def falsify_corridor(tmp_path, low, high) -> dict:
    """``mfrl-learner run`` of CORRIDOR_MF against the two services; its JSON result."""
    cfg = tmp_path / "corridor.toml"
    cfg.write_text(CORRIDOR_MF)
    out = tmp_path / "corridor.json"
    sp = learner("run", str(cfg), "--json", str(out), connect=[low.endpoint, high.endpoint])
    assert finish(sp) == 0, sp.text
    return json.loads(out.read_text())


@pytest.mark.slow
def test_simulator_written_from_the_protocol_document_is_falsified(start_foreign_sim, tmp_path):
    low = start_foreign_sim("--fidelity", "low", "--instance", "f-low")
    high = start_foreign_sim("--fidelity", "high", "--instance", "f-high")
    result = falsify_corridor(tmp_path, low, high)
    assert result["n_failures"] > 0
    assert result["samples"]["low"] > 0 and result["first_failure_high_fidelity_samples"] is not None


@pytest.mark.slow
def test_demo_runs_the_embedded_default_and_leaves_no_process(tmp_path):
    out = tmp_path / "demo.json"
    sp = spawn([sys.executable, "-m", "mfrl.learner", "demo", "--iterations", "150", "--json", str(out), "--quiet"])
    assert finish(sp, 120) == 0, sp.text
    assert "services stopped" in sp.text and "failure scenarios found:" in sp.text
    result = json.loads(out.read_text())
    same_search(result, in_process(150))
    from procs import marked_pids

    def leftovers() -> list[int]:
        out = []
        for pid in marked_pids():
            try:
                if "mfrl.services" in open(f"/proc/{pid}/cmdline").read():
                    out.append(pid)
            except FileNotFoundError:  # exited meanwhile
                pass
        return out

    deadline = time.monotonic() + 15  # services stopped by the demo may take a moment to be reaped
    while leftovers() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not leftovers()


@pytest.mark.parametrize("missing", ["name", "fidelity"])
def test_remote_ref_needs_name_and_fidelity(missing, tmp_path):
    from mfrl.learner.campaign.config import parse_config
    from mfrl.protocol.errors import ConfigError

    ref = {"name": "gridworld", "fidelity": "low"}
    del ref[missing]
    with pytest.raises(ConfigError, match=missing):
        parse_config({"algorithm": "sf", "fidelities": [{"name": "x", "remote": ref}]})


@pytest.mark.slow
def test_through_a_router_in_client_mode(start_service, tmp_path):
    """The Docker topology without Docker: a router, services and learner as its clients."""
    from procs import mfrl_sim_command

    router = start_service(listen=False, ready="mfrl-sim: router running",
                           command=[*mfrl_sim_command(), "router", "--listen", endpoint(free_port())])
    ep = router.command[-1]
    for fidelity in ("low", "high"):
        start_service(listen=False, command=[*mfrl_sim_command(), "serve", "gridworld", "--fidelity", fidelity,
                                             "--mode", "client", "--connect", ep])
    out = tmp_path / "routed.json"
    sp = learner("run", str(REMOTE), "--iterations", "120", "--mode", "client", "--json", str(out), connect=[ep])
    assert finish(sp) == 0, sp.text
    same_search(json.loads(out.read_text()), in_process(120))


@pytest.mark.slow
def test_frozenlake_served_as_two_fidelities_is_falsified(start_service, tmp_path):
    pytest.importorskip("gymnasium")
    common = ["--gym", "FrozenLake-v1", "--name", "frozenlake", "--failure-reward", "1", "--reward-scale", "-1"]
    low = start_service(*common, "--gym-kwargs", '{"is_slippery": false}', "--fidelity", "low")
    high = start_service(*common, "--gym-kwargs", '{"is_slippery": true}', "--fidelity", "high")
    out = tmp_path / "frozenlake.json"
    sp = learner("run", str(REPO / "examples/frozenlake/frozenlake-mf-remote.toml"), "--json", str(out),
                 connect=[low.endpoint, high.endpoint])
    assert finish(sp) == 0, sp.text
    remote = json.loads(out.read_text())
    assert remote["n_failures"] > 0
    # every confirmed failure ends in a hole of the 4x4 map: cells 5, 7, 11, 12
    for f in remote["failures"]:
        assert f["witness"]["steps"][-1]["next_state"][0] in (5, 7, 11, 12)
    cfg = load_config(REPO / "examples/frozenlake/frozenlake-mf.toml")
    local = run_campaign(cfg, build_simulators(cfg))
    same_search(remote, local)


@pytest.mark.slow
def test_frozen_simulator_is_a_typed_timeout_naming_it(start_service, zenoh_session, tmp_path):
    low, sp, out = long_run_with_low_fidelity(start_service, zenoh_session, tmp_path, "t-frozen",
                                              "timeout = 1.0, retry_for = 1.0")
    low.freeze()  # SIGSTOP: alive (its token stays for the lease) but silent
    assert finish(sp, 60) == 3, sp.text
    result = json.loads(out.read_text())
    assert "SimulatorTimeout" in result["error"] and "gridworld/low/t-low" in result["error"]
    assert result["iterations"] >= 30 and result["n_failures"] > 0
