"""Simulator services as real processes on 127.0.0.1 (multicast scouting off), reached
through RemoteSimulator or plain Zenoh, compared with the same simulators in-process."""
from __future__ import annotations

import dataclasses

import json
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zenoh

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.protocol.client import RemoteSimulator, discover
from mfrl.learner.seeding import derived_seed
from mfrl.protocol import keys, messages as m
from mfrl.protocol.errors import InvalidRequest, ProtocolError, SimulatorTimeout, SimulatorUnavailable
from mfrl.protocol.simulator import Transition
from mfrl.services.conformance import check_simulator
from mfrl.services.gridworld import GridWorld

from procs import endpoint, free_port, marked_env, mfrl_sim_command, spawn

ALL_STATES = [(a, b, c, d) for a in range(4) for b in range(4) for c in range(4) for d in range(4)]


def triples(n_actions: int = 5, states=ALL_STATES, salt: int = 0):
    """Every (state, action) with a seed of its own, as the learner would pass them."""
    out = [(s, a, derived_seed(salt, "search", i)) for i, (s, a) in
           enumerate((s, a) for s in states for a in range(n_actions))]
    return [x[0] for x in out], [x[1] for x in out], [x[2] for x in out]


def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([*mfrl_sim_command(), *args], capture_output=True, text=True, timeout=timeout,
                          env=marked_env())


def wait_until(predicate, timeout: float = 20.0, what: str = "condition") -> None:
    """Poll ``predicate`` (a bound on waiting, not a timing assertion)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} did not happen within {timeout} s")
        time.sleep(0.05)


# -- local and remote are the same simulator ----------------------------------------------

@pytest.mark.slow
def test_remote_gridworld_gives_exactly_the_local_transitions(start_service, zenoh_session) -> None:
    low = start_service("gridworld", "--fidelity", "low", "--instance", "eq-low")
    high = start_service("gridworld", "--fidelity", "high", "--instance", "eq-high")
    session = zenoh_session(low.endpoint, high.endpoint)
    for fidelity in ("low", "high"):
        local, remote = GridWorld(fidelity), RemoteSimulator(session, "gridworld", fidelity)
        assert remote.ref.instance == f"eq-{fidelity}"
        assert remote.info() == local.info()
        assert [remote.reset(z) for z in range(30)] == [local.reset(z) for z in range(30)]
        states, actions, seeds = triples()
        got = [remote.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
        assert got == [local.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
        assert all(type(t.next_state) is tuple and all(type(x) is int for x in t.next_state)
                   and type(t.reward) is float for t in got)
        assert any(t.failure for t in got)


@pytest.mark.slow
def test_sample_batch_equals_per_sample(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "high", "--instance", "batch")
    remote = RemoteSimulator(zenoh_session(service.endpoint), "gridworld", "high")
    states, actions, seeds = triples(salt=1)
    batch = remote.sample_batch(states, actions, seeds)
    assert len(batch) == len(states) == 1280
    assert batch == [remote.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
    assert batch == [GridWorld("high").sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
    assert remote.sample_batch([], [], []) == []
    with pytest.raises(InvalidRequest, match="batch item 1: gridworld: action 7"):
        remote.sample_batch(states[:2], [0, 7], seeds[:2])


def test_gridworld_options_reach_the_service(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "high", "--size", "5", "--goal", "4,4",
                            "--puddles", "2,2 3,1", "--puddle-success", "0.5", "--failure-reward", "80",
                            "--name", "grid5", "--instance", "opts")
    local = GridWorld("high", size=5, goal=(4, 4), puddles=[(2, 2), (3, 1)], puddle_success=0.5, failure_reward=80)
    remote = RemoteSimulator(zenoh_session(service.endpoint), "grid5", "high")
    info = remote.info()
    assert info.name == "grid5" and info.state_space == local.info().state_space
    assert info.reward_max == 80.0 and info.description == local.info().description
    states = [(a, b, c, d) for a in range(5) for b in range(5) for c in (0, 2, 4) for d in (1, 3)]
    s, a, z = triples(states=states, salt=2)
    assert remote.sample_batch(s, a, z) == [local.sample(*x) for x in zip(s, a, z)]


def test_learner_results_are_identical_locally_and_remotely(start_service, zenoh_session) -> None:
    low = start_service("gridworld", "--fidelity", "low", "--instance", "run-low")
    high = start_service("gridworld", "--fidelity", "high", "--instance", "run-high")
    session = zenoh_session(low.endpoint, high.endpoint)
    s0 = (0, 0, 3, 3)
    local = MFRLFalsify([GridWorld("low"), GridWorld("high")], ["low", "high"], seed=11).search(s0, 25)
    remote_sims = [RemoteSimulator(session, "gridworld", f) for f in ("low", "high")]
    remote = MFRLFalsify(remote_sims, ["low", "high"], seed=11).search(s0, 25)
    assert remote.error is None
    assert sum(remote.samples.values()) > 100
    assert remote.comparable() == local.comparable()


@pytest.mark.slow
def test_plugin_service_is_the_plugin(start_service, zenoh_session) -> None:
    service = start_service("--plugin", "mfrl.services.gridworld:GridWorld",
                            "--plugin-args", json.dumps({"fidelity": "low", "puddle_success": 0.7}),
                            "--name", "plugged", "--instance", "p1")
    remote = RemoteSimulator(zenoh_session(service.endpoint), "plugged", "low")
    s, a, z = triples(salt=3)
    assert remote.sample_batch(s, a, z) == [GridWorld("low", puddle_success=0.7).sample(*x) for x in zip(s, a, z)]


# -- failures are typed and name the simulator --------------------------------------------

def test_absent_simulator_is_unavailable_and_named(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "low", "--instance", "present")
    session = zenoh_session(service.endpoint)
    with pytest.raises(SimulatorUnavailable, match=r"simulator gridworld/high: no live instance") as err:
        RemoteSimulator(session, "gridworld", "high", wait=0.3)
    assert not isinstance(err.value, SimulatorTimeout)
    ghost = RemoteSimulator(session, "gridworld", "low", instance="ghost")
    # (a proxy's first call is preceded by the handshake: it is the one that finds nobody)
    with pytest.raises(SimulatorUnavailable, match=r"gridworld/low/ghost did not answer 'info'") as err:
        ghost.sample((0, 0, 3, 3), 0, 1)
    assert not isinstance(err.value, SimulatorTimeout)


def test_killed_simulator_is_unavailable_and_named(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "high", "--instance", "victim")
    session = zenoh_session(service.endpoint)
    remote = RemoteSimulator(session, "gridworld", "high", timeout=5.0)
    assert remote.sample((0, 0, 3, 3), 1, 7) == GridWorld("high").sample((0, 0, 3, 3), 1, 7)
    service.proc.send_signal(signal.SIGKILL)
    service.proc.wait(10)
    wait_until(lambda: not discover(session, "gridworld", "high", timeout=1.0), what="liveliness token gone")
    with pytest.raises(SimulatorUnavailable, match=r"simulator gridworld/high/victim did not answer 'sample'") as err:
        remote.sample((0, 0, 3, 3), 1, 7)
    assert type(err.value) is SimulatorUnavailable  # an empty reply, not a timeout
    assert err.value.code == "unavailable"


@pytest.mark.slow
def test_frozen_simulator_times_out_and_is_named(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "high", "--instance", "frozen")
    session = zenoh_session(service.endpoint)
    # a generous timeout while the service is alive (a loaded machine may be slow to answer),
    # a short one only for the query the frozen service cannot answer
    remote = RemoteSimulator(session, "gridworld", "high", timeout=30.0)
    expected = GridWorld("high").sample((0, 0, 3, 3), 1, 7)
    assert remote.sample((0, 0, 3, 3), 1, 7) == expected
    service.freeze()
    try:
        remote.timeout = 1.0
        with pytest.raises(SimulatorTimeout, match=r"simulator gridworld/high/frozen: no reply to 'sample' within 1 s"):
            remote.sample((0, 0, 3, 3), 1, 7)
    finally:
        remote.timeout = 30.0
        service.thaw()
    # once thawed it answers again, correctly (the late reply of the timed-out query is not mixed in)
    assert remote.sample((0, 0, 3, 3), 2, 8) == GridWorld("high").sample((0, 0, 3, 3), 2, 8)


def test_error_replies_raise_the_class_of_their_code(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "low", "--instance", "err")
    remote = RemoteSimulator(zenoh_session(service.endpoint), "gridworld", "low")
    with pytest.raises(InvalidRequest, match=r"simulator gridworld/low/err: gridworld: action 9 is not") as err:
        remote.sample((0, 0, 3, 3), 9, 1)
    assert err.value.remote_code == "invalid_request" and "action 9" in err.value.remote_message
    with pytest.raises(InvalidRequest, match="state"):
        remote.sample((0, 0, 3, 4), 0, 1)
    with pytest.raises(InvalidRequest, match="seed -1"):
        remote.sample((0, 0, 3, 3), 0, -1)
    assert remote.sample((0, 0, 3, 3), 0, 1) == GridWorld("low").sample((0, 0, 3, 3), 0, 1)


@pytest.mark.slow
def test_service_survives_malformed_requests(start_service, zenoh_session) -> None:
    service = start_service("gridworld", "--fidelity", "high", "--instance", "garbage")
    session = zenoh_session(service.endpoint)
    ref = keys.SimInstance("gridworld", "high", "garbage")
    remote = RemoteSimulator(session, "gridworld", "high", timeout=5.0)
    garbage = [None, b"", b"\xc1\xff\x00garbage", b"\x92\x01\x02", msgpack.packb([1, 2, 3]),
               msgpack.packb({"type": "sample", "v": 99}), msgpack.packb({"type": "sample", "v": 1, "state": "x"}),
               m.encode_request(m.ResetRequest(seed=3)), b"\x00" * (m.MAX_PAYLOAD_BYTES + 1),
               msgpack.packb({"type": "sample_batch", "v": 1, "states": {"dtype": "<i8", "shape": [1, 4], "data": b"1"},
                              "actions": {"dtype": "<i8", "shape": [1], "data": b"\x00" * 8},
                              "seeds": {"dtype": "<i8", "shape": [1], "data": b"\x00" * 8}})]
    for op in keys.OPERATIONS:
        for payload in garbage:
            if op == "reset" and payload == m.encode_request(m.ResetRequest(seed=3)):
                continue
            replies = list(session.get(keys.sim_key(ref, op), payload=payload, timeout=5.0))
            assert len(replies) == 1 and replies[0].err is not None, (op, payload and payload[:20])
            error = m.decode_reply(replies[0].err.payload.to_bytes())
            assert isinstance(error, m.ErrorReply) and error.code == "protocol", error
        # after all that garbage, the same service still answers correctly
        assert remote.sample((1, 3, 2, 3), 1, 5) == GridWorld("high").sample((1, 3, 2, 3), 1, 5)
    version = session.get(keys.sim_key(ref, "info"), payload=msgpack.packb({"type": "info", "v": 2}), timeout=5.0).recv()
    assert "the request has v=2, this side speaks v=1" in m.decode_reply(version.err.payload.to_bytes()).message
    assert service.proc.poll() is None


def test_bad_replies_are_protocol_errors_naming_the_simulator(zenoh_session) -> None:
    """Fake services: one of another version, one that announces another simulator."""
    port = free_port()
    future, liar = keys.SimInstance("future", "high", "v2"), keys.SimInstance("liar", "high", "x")
    liar_info = m.encode_reply(m.InfoReply.from_info(GridWorld("high").info()))
    confused_info = m.encode_reply(m.InfoReply.from_info(dataclasses.replace(GridWorld("high").info(), name="liar2")))
    confused = keys.SimInstance("liar2", "high", "y")
    with zenoh.open(_peer_config(endpoint(port))) as fake:
        queryables = [
            fake.declare_queryable(keys.sim_key(future, "info"),
                                   lambda q: q.reply(q.key_expr, msgpack.packb({"type": "info_reply", "v": 2}))),
            fake.declare_queryable(keys.sim_key(liar, "info"), lambda q: q.reply(q.key_expr, liar_info)),
            fake.declare_queryable(keys.sim_key(liar, "reset"), lambda q: q.reply(q.key_expr, liar_info)),
            fake.declare_queryable(keys.sim_key(confused, "info"), lambda q: q.reply(q.key_expr, confused_info)),
            fake.declare_queryable(keys.sim_key(confused, "reset"), lambda q: q.reply(q.key_expr, confused_info)),
        ]
        try:
            session = zenoh_session(endpoint(port))
            remote = RemoteSimulator(session, "future", "high", instance="v2")
            with pytest.raises(ProtocolError, match=r"future/high/v2 sent a bad reply to 'info': protocol version "
                                                    r"mismatch: the reply has v=2, this side speaks v=1"):
                remote.info()
            remote = RemoteSimulator(session, "liar", "high", instance="x")
            with pytest.raises(ProtocolError, match=r"liar/high/x announces itself as gridworld/high"):
                remote.info()
            with pytest.raises(ProtocolError, match=r"liar/high/x announces itself as gridworld/high"):
                remote.reset(0)  # never used: the handshake before its first call refuses it again
            remote = RemoteSimulator(session, "liar2", "high", instance="y")
            with pytest.raises(ProtocolError, match=r"liar2/high/y: expected a ResetReply to 'reset', got a InfoReply"):
                remote.reset(0)
        finally:
            for q in queryables:
                q.undeclare()


def _peer_config(listen: str) -> zenoh.Config:
    from mfrl.protocol.zenoh_config import ZenohOptions, zenoh_config

    return zenoh_config(ZenohOptions(mode="peer", listen=(listen,)))


# -- the process: signals, listing, options -----------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_shuts_the_service_down_cleanly(start_service, zenoh_session, signum) -> None:
    service = start_service("gridworld", "--fidelity", "low", "--instance", f"sig{int(signum)}")
    session = zenoh_session(service.endpoint)
    assert discover(session, "gridworld", "low")
    service.proc.send_signal(signum)
    assert service.proc.wait(timeout=15) == 0, service.text
    wait_until(lambda: not discover(session, "gridworld", "low", timeout=1.0), what="liveliness token gone")


@pytest.mark.slow
def test_list_shows_the_live_instances(start_service) -> None:
    a = start_service("gridworld", "--fidelity", "low", "--instance", "list-a")
    b = start_service("gridworld", "--fidelity", "high", "--instance", "list-b")
    common = ["--connect", a.endpoint, "--connect", b.endpoint, "--listen", endpoint(free_port())]
    out = run_cli("list", *common)
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines()]
    assert rows[0] == ["KIND", "NAME", "FIDELITY", "INSTANCE", "CALLS", "MEAN_MS"]
    assert ["simulator", "gridworld", "low", "list-a", "0", "0.00"] in rows  # nothing served yet
    assert ["simulator", "gridworld", "high", "list-b", "0", "0.00"] in rows
    out = run_cli("list", "--fidelity", "high", *common)
    assert "list-b" in out.stdout and "list-a" not in out.stdout


def test_a_second_service_on_the_same_instance_is_refused(start_service) -> None:
    first = start_service("gridworld", "--fidelity", "low", "--instance", "dup")
    second = run_cli("serve", "gridworld", "--fidelity", "low", "--instance", "dup", "--connect", first.endpoint,
                     "--listen", endpoint(free_port()))
    assert second.returncode == 2
    assert "gridworld/low/dup is already being served" in second.stderr


@pytest.mark.slow
@pytest.mark.parametrize("args, problem", [
    (["gridworld", "--fidelity", "medium"], "gridworld needs --fidelity low or high"),
    (["gridworld", "--fidelity", "low", "--size", "1"], "size must be at least 2"),
    (["gridworld", "--fidelity", "low", "--goal", "9,9"], "not on the 4x4 grid"),
    (["gridworld", "--fidelity", "low", "--gym-mode", "set-state"], "--gym-mode are for --gym only"),
    (["--plugin", "no_such_module:Sim"], "cannot import module 'no_such_module'"),
    (["--plugin", "mfrl.services.gridworld:Nope"], "has no attribute 'Nope'"),
    (["--plugin", "mfrl.services.gridworld:GridWorld", "--plugin-args", '{"colour": 1}'], "rejected its options"),
    (["--plugin", "mfrl.services.gridworld:GridWorld", "--plugin-args", "[1]"], "expected a JSON object"),
    ([], "exactly one of 'gridworld', --plugin"),
    (["gridworld", "--fidelity", "low", "--name", "a/b"], "--name 'a/b' cannot be part of a key expression"),
    (["gridworld", "--fidelity", "low", "--connect", "nonsense"], "connect"),
])
def test_bad_options_exit_non_zero_with_a_clear_error(args, problem) -> None:
    out = run_cli("serve", *args, "--listen", endpoint(free_port()))
    assert out.returncode == 2, out
    assert problem in out.stderr


@pytest.mark.slow
def test_check_runs_the_conformance_checker(start_service) -> None:
    out = run_cli("check", "gridworld", "--fidelity", "low")
    assert out.returncode == 0 and "gridworld/low" in out.stdout and "0 problems" in out.stdout
    out = run_cli("check", "--plugin", "mfrl.services.gridworld:NoSuchThing")
    assert out.returncode == 2
    service = start_service("gridworld", "--fidelity", "high", "--instance", "chk")
    out = run_cli("check", "--remote", "gridworld/high/chk", "--connect", service.endpoint,
                  "--listen", endpoint(free_port()))
    assert out.returncode == 0 and "0 problems" in out.stdout, out


@pytest.mark.slow
def test_services_reached_through_a_router(start_service, zenoh_session) -> None:
    router_port = free_port()
    router = spawn([*mfrl_sim_command(), "router", "--listen", endpoint(router_port)], router_port)
    try:
        router.wait_for_line("mfrl-sim: router running")
        start_service("gridworld", "--fidelity", "high", "--instance", "via-router", "--mode", "client",
                      "--connect", router.endpoint, listen=False)
        session = zenoh_session(router.endpoint, mode="client")
        remote = RemoteSimulator(session, "gridworld", "high")
        s, a, z = triples(salt=4)
        assert remote.sample_batch(s[:200], a[:200], z[:200]) == [GridWorld("high").sample(*x) for x in zip(s, a, z)][:200]
        out = run_cli("list", "--mode", "client", "--connect", router.endpoint)
        assert "via-router" in out.stdout
    finally:
        router.proc.send_signal(signal.SIGTERM)
        assert router.proc.wait(15) == 0
        router.cleanup()


# -- a simulator written from PROTOCOL.md alone -------------------------------------------

def test_foreign_simulator_answers_and_conforms(start_foreign_sim, zenoh_session) -> None:
    service = start_foreign_sim("--fidelity", "high", "--instance", "alien")
    remote = RemoteSimulator(zenoh_session(service.endpoint), "corridor", "high")
    info = remote.info()
    assert (info.name, info.fidelity, info.n_actions, info.state_space.high) == ("corridor", "high", 3, (8,))
    assert remote.sample((2,), 2, 123).next_state in ((0,), (1,))
    fell = [remote.sample((1,), 2, z) for z in range(20)]
    assert any(t.failure and t.terminal and t.reward == 10.0 for t in fell)
    states, actions, seeds = [(c,) for c in range(9) for _ in range(3)], [a for _ in range(9) for a in range(3)], list(range(27))
    assert remote.sample_batch(states, actions, seeds) == [remote.sample(*x) for x in zip(states, actions, seeds)]
    with pytest.raises(InvalidRequest, match="corridor: action 5"):
        remote.sample((2,), 5, 0)
    report = check_simulator(remote)
    assert report.ok, report


def test_foreign_simulator_rejects_garbage_with_protocol_errors(start_foreign_sim, zenoh_session) -> None:
    service = start_foreign_sim("--fidelity", "low", "--instance", "alien2")
    session = zenoh_session(service.endpoint)
    ref = keys.SimInstance("corridor", "low", "alien2")
    for payload in [b"\xc1", msgpack.packb({"type": "sample", "v": 2}), msgpack.packb({"type": "sample", "v": 1})]:
        reply = session.get(keys.sim_key(ref, "sample"), payload=payload, timeout=5.0).recv()
        assert m.decode_reply(reply.err.payload.to_bytes()).code == "protocol"
    assert RemoteSimulator(session, "corridor", "low").sample((3,), 0, 0).next_state == (4,)


# -- Gymnasium ----------------------------------------------------------------------------

@pytest.mark.slow
def test_frozenlake_services_answer_as_the_local_adapter(start_service, zenoh_session) -> None:
    """A set-state service samples as the local adapter; an episodic one gives the same episodes."""
    pytest.importorskip("gymnasium")
    from mfrl.services.gym_adapter import GymSimulator

    common = ["--gym", "FrozenLake-v1", "--name", "frozenlake", "--failure-reward", "1", "--reward-scale", "-1"]
    low = start_service(*common, "--fidelity", "low", "--gym-kwargs", '{"is_slippery": false}', "--instance", "fl-low",
                        "--gym-mode", "set-state")
    high = start_service(*common, "--fidelity", "high", "--gym-kwargs", '{"is_slippery": true}', "--instance", "fl-high")
    session = zenoh_session(low.endpoint, high.endpoint)
    local = GymSimulator("FrozenLake-v1", {"is_slippery": False}, name="frozenlake", fidelity="low",
                         failure_reward=1.0, reward_scale=-1.0, mode="set-state")
    remote = RemoteSimulator(session, "frozenlake", "low")
    assert remote.info() == local.info() and remote.info().kind == "generative"
    s, a, z = triples(n_actions=4, states=[(c,) for c in range(16)], salt=5)
    assert remote.sample_batch(s, a, z) == [local.sample(*x) for x in zip(s, a, z)]
    assert [remote.sample(*x) for x in zip(s, a, z)] == [local.sample(*x) for x in zip(s, a, z)]
    assert check_simulator(remote).ok
    # cell 4 is left of the hole at 5: moving right without slipping falls in
    assert remote.sample((4,), 2, 0) == Transition((5,), 1.0, True, True, {"prob": 1.0, "mode": "terminal reward below 0.5"})

    local = GymSimulator("FrozenLake-v1", {"is_slippery": True}, name="frozenlake", fidelity="high",
                         failure_reward=1.0, reward_scale=-1.0)
    remote = RemoteSimulator(session, "frozenlake", "high")
    assert remote.info() == local.info() and remote.info().kind == "episodic"
    rng = np.random.default_rng(3)
    for k in range(10):
        plan = [(int(rng.integers(4)), int(rng.integers(2**62))) for _ in range(30)]
        assert remote.begin(None, k) == local.begin(None, k) == (0,)
        for action, seed in plan:
            t = remote.step(action, seed)
            assert t == local.step(action, seed)
            if t.terminal:
                break
    assert check_simulator(remote).ok


def test_gym_adapter_modes_agree_and_predicates_work() -> None:
    pytest.importorskip("gymnasium")
    from mfrl.protocol.errors import ConfigError
    from mfrl.services.gym_adapter import FailurePredicate, GymSimulator

    set_state = GymSimulator("FrozenLake-v1", {"is_slippery": True}, mode="set-state")
    episodic = GymSimulator("FrozenLake-v1", {"is_slippery": True})
    assert set_state.mode == "set-state" and episodic.mode == "episodic" and episodic.info().kind == "episodic"
    assert GymSimulator("FrozenLake-v1", mode="auto").mode == "set-state"  # known to keep no hidden state
    checks, problems = episodic.hidden_state_problems(episodes=30)
    assert checks > 100 and problems == []  # FrozenLake's observation is its whole state
    assert check_simulator(episodic).ok and check_simulator(set_state).ok
    with pytest.raises(InvalidRequest, match="cannot start in"):
        episodic.begin((14,), 0)  # its reset puts it in 0
    with pytest.raises(InvalidRequest, match="needs set-state mode"):
        episodic.sample((0,), 0, 0)

    by_states = GymSimulator("FrozenLake-v1", {"is_slippery": False}, failure=FailurePredicate(states=(5,)),
                             mode="set-state")
    assert by_states.sample((4,), 2, 0).failure and not by_states.sample((0,), 2, 0).failure
    cliff = GymSimulator("CliffWalking-v1", mode="set-state")  # preset: a reward of -100 is falling off the cliff
    assert cliff.sample((36,), 1, 0).failure and cliff.sample((36,), 1, 0).terminal
    with pytest.raises(ConfigError, match="no failure predicate"):
        GymSimulator("Blackjack-v1", reward_range=(-1, 1.5))
    with pytest.raises(ConfigError, match="give a discretisation"):
        GymSimulator("CartPole-v1", failure={"terminal_reward_below": 0.5}, reward_range=(0, 1))
    with pytest.raises(ConfigError, match="cannot make the Gymnasium environment"):
        GymSimulator("NoSuchEnv-v0")


@pytest.mark.slow
def test_gym_options_are_checked_by_the_cli() -> None:
    pytest.importorskip("gymnasium")
    out = run_cli("check", "--gym", "FrozenLake-v1", "--fidelity", "high", "--gym-kwargs", '{"is_slippery": true}')
    assert out.returncode == 0 and "FrozenLake-v1/high" in out.stdout, out
    out = run_cli("check", "--gym", "Blackjack-v1")
    assert out.returncode == 2 and "no failure predicate" in out.stderr
    out = run_cli("check", "--gym", "FrozenLake-v1", "--reward-min", "0")
    assert out.returncode == 2 and "both --reward-min and --reward-max" in out.stderr


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
