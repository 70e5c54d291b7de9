"""Bounded everything a service sends: error codes, messages, and how often a retry loop
asks and logs; and the request echo that detects stale and duplicate replies."""
from __future__ import annotations

import json
import subprocess
import sys
import threading

import msgpack
import pytest
from procs import REPO, marked_env

from mfrl.protocol import messages as m
from mfrl.protocol.client import RemoteSimulator, RetryingSimulator
from mfrl.protocol.errors import (MAX_MESSAGE, InvalidRequest, ProtocolError, SimulatorError, UnknownEpisode,
                                  bounded, error_from_code)
from mfrl.protocol.server import SimulatorService
from mfrl.protocol.zenoh_config import ZenohOptions, open_session
from mfrl.services.gridworld import GridWorld

S0 = (0, 0, 3, 0)


def test_unknown_and_client_only_codes_are_simulator_errors_keeping_the_original():
    e = error_from_code("weird_code", "it broke")
    assert type(e) is SimulatorError and e.code == "simulator" and e.remote_code == "weird_code"
    assert "it broke" in str(e) and "'weird_code', which is not one of the protocol's" in str(e)
    for client_only in ("unavailable", "timeout", "no_reply", "invalid_reply"):
        assert error_from_code(client_only, "x").code == "simulator", client_only
    known = error_from_code("invalid_request", "bad state")
    assert type(known) is InvalidRequest and str(known) == "bad state" and known.remote_code == "invalid_request"
    assert type(error_from_code("unknown_episode", "gone")) is UnknownEpisode


def test_a_message_is_cut_to_about_one_kib_saying_how_much_was_left_out():
    assert bounded("short") == "short"
    long = "y" * (MAX_MESSAGE + 1)
    assert bounded(long) == "y" * MAX_MESSAGE + "... (1 more characters cut)"
    assert bounded("y" * MAX_MESSAGE) == "y" * MAX_MESSAGE
    e = error_from_code("simulator", "z" * 1_000_055)
    assert len(str(e)) < MAX_MESSAGE + 100 and "999031 more characters cut" in str(e)
    huge = error_from_code("x" * 10_000, "m")
    assert len(str(huge)) < 300


class Forgetful:
    """An episodic service that forgets every episode at once: each step is ``unknown_episode``."""

    def __init__(self) -> None:
        self.steps = 0

    def begin(self, initial_state, seed):
        return (0,)

    def step(self, action, seed):
        self.steps += 1
        raise UnknownEpisode("episode 'x' is not open on this instance")

    def end(self):
        pass


class Clock:
    """time.monotonic and time.sleep of the client module, moved by hand."""

    def __init__(self) -> None:
        self.now, self.sleeps = 0.0, []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


def test_a_forgetful_service_is_retried_with_a_growing_jittered_pause_and_logged_with_a_count(monkeypatch):
    import mfrl.protocol.client as client

    clock = Clock()
    monkeypatch.setattr(client, "time", clock)
    forgetful = Forgetful()
    logs: list[str] = []
    sim = RetryingSimulator(lambda: forgetful, retry_for=30.0, pause=0.2, max_pause=5.0, log=logs.append,
                            jitter=lambda: 1.0)
    sim.begin(None, 1)
    with pytest.raises(UnknownEpisode, match="gave up after retrying for 30 s"):
        sim.step(0, 1)
    assert clock.sleeps[:6] == [0.2, 0.4, 0.8, 1.6, 3.2, 5.0] and max(clock.sleeps) == 5.0
    assert forgetful.steps == len(clock.sleeps) + 1 <= 14  # not thousands in 30 s
    assert len(logs) <= 1 + 30 / RetryingSimulator.LOG_EVERY_S  # the first line, then one per period
    assert "retrying on a live instance for up to 30 s" in logs[0]
    assert all("more attempts failed in" in line for line in logs[1:]) and len(logs) >= 3
    clock2 = Clock()
    monkeypatch.setattr(client, "time", clock2)
    half = RetryingSimulator(lambda: Forgetful(), retry_for=1.0, pause=0.2, log=lambda _: None, jitter=lambda: 0.0)
    half.begin(None, 1)
    with pytest.raises(UnknownEpisode):
        half.step(0, 1)
    assert clock2.sleeps[:3] == [0.1, 0.2, 0.4]  # jitter: between half and all of the pause


# -- the request echo, against services on an in-process session ---------------------------------

class Service(SimulatorService):
    """The Python service, with a fault: ``stale`` echoes another id; ``twice`` is a second
    service on the same instance key answering differently."""

    def __init__(self, sim, instance: str, fault: str | None = None) -> None:
        super().__init__(sim, name="gridworld", fidelity="high", instance=instance)
        self.fault = fault

    def handle(self, op, payload):
        ok, data = super().handle(op, payload)
        if self.fault == "stale" and op == "sample":
            reply = msgpack.unpackb(data)
            reply["id"] += 1000
            data = msgpack.packb(reply)
        return ok, data


def serve(session, service) -> threading.Event:
    stop, ready = threading.Event(), threading.Event()
    threading.Thread(target=service.serve, args=(session, stop, lambda _: ready.set()), daemon=True).start()
    assert ready.wait(10)
    return stop


def test_ids_travel_to_services_that_echo_and_a_stale_reply_is_refused():
    with open_session(ZenohOptions()) as session:
        stops = [serve(session, Service(GridWorld("high"), "good")), serve(session, Service(GridWorld("high"), "stale", "stale"))]
        try:
            good = RemoteSimulator(session, "gridworld", "high", "good")
            assert good.sample(S0, 1, 7) == GridWorld("high").sample(S0, 1, 7) and good._echo is True
            assert good.stale_replies == 0 and good.duplicate_replies == 0
            stale = RemoteSimulator(session, "gridworld", "high", "stale")
            with pytest.raises(ProtocolError, match=r"answers another request \(id 1001; this request's id is 1\)"):
                stale.sample(S0, 1, 7)
            assert stale.stale_replies == 1
        finally:
            for stop in stops:
                stop.set()


def test_two_different_replies_to_one_query_are_refused_and_the_same_one_twice_counted():
    with open_session(ZenohOptions()) as session:
        real = Service(GridWorld("high"), "twin")
        forger = Service(GridWorld("low"), "twin")  # another simulator answering on the same keys
        stop = serve(session, real)
        forger_queryable = session.declare_queryable(
            "mfrl/v1/sim/gridworld/high/twin/sample",
            lambda q: q.reply(q.key_expr, forger.handle("sample", q.payload.to_bytes())[1]))
        try:
            sim = RemoteSimulator(session, "gridworld", "high", "twin")
            with pytest.raises(ProtocolError, match="two different replies to one 'sample' query"):
                for z in range(50):  # (the low fidelity differs from the high one on some seed)
                    sim.sample((1, 1, 3, 0), 1, z)
            assert sim.duplicate_replies >= 1
        finally:
            forger_queryable.undeclare()
        twin = Service(GridWorld("high"), "twin")
        echo = session.declare_queryable("mfrl/v1/sim/gridworld/high/twin/sample",
                                         lambda q: q.reply(q.key_expr, twin.handle("sample", q.payload.to_bytes())[1]))
        try:
            sim = RemoteSimulator(session, "gridworld", "high", "twin")
            assert sim.sample(S0, 2, 3) == GridWorld("high").sample(S0, 2, 3)
            assert sim.duplicate_replies == 1  # the same answer twice: kept, counted
        finally:
            echo.undeclare()
            stop.set()


def test_an_old_service_without_echo_gets_no_id_and_its_replies_are_taken():
    info = m.InfoReply.from_info(GridWorld("high").info())
    assert info.echo_id is False and "echo_id" in msgpack.unpackb(m.encode_reply(info))
    with open_session(ZenohOptions()) as session:
        seen: list[dict] = []

        def old_service(op):
            def on_query(q):
                request = msgpack.unpackb(q.payload.to_bytes())
                seen.append(request)
                if op == "info":
                    raw = msgpack.unpackb(m.encode_reply(info))
                    del raw["echo_id"]  # as a service that predates it
                    q.reply(q.key_expr, msgpack.packb(raw))
                else:
                    t = GridWorld("high").sample(tuple(request["state"]), request["action"], request["seed"])
                    q.reply(q.key_expr, m.encode_reply(m.SampleReply.from_transition(t)))
            return on_query

        queryables = [session.declare_queryable(f"mfrl/v1/sim/gridworld/high/old/{op}", old_service(op))
                      for op in ("info", "sample")]
        try:
            sim = RemoteSimulator(session, "gridworld", "high", "old")
            sim.info()
            assert sim.sample(S0, 1, 7) == GridWorld("high").sample(S0, 1, 7)
            assert all("id" not in r for r in seen) and sim._echo is False
        finally:
            for q in queryables:
                q.undeclare()


# -- across the wire: what the outside service sends is bounded in the learner's log and result ----

def run_corridor(tmp_path, service, *extra: str) -> tuple[subprocess.CompletedProcess, dict]:
    cfg = tmp_path / "corridor.toml"
    out = tmp_path / "out.json"
    cfg.write_text('algorithm = "sf"\niterations = 50\n[[fidelities]]\nname = "high"\n'
                   'remote = { name = "corridor", fidelity = "high", wait = 10, retry_for = 4 }\n')
    p = subprocess.run([sys.executable, "-m", "mfrl.learner", "run", str(cfg), "--quiet", "--connect", service.endpoint,
                        "--json", str(out), *extra], capture_output=True, text=True, timeout=300, env=marked_env(),
                       cwd=REPO)
    return p, json.loads(out.read_text())


def test_a_weird_code_and_a_megabyte_message_are_bounded_across_the_wire(start_foreign_sim, tmp_path):
    p, result = run_corridor(tmp_path, start_foreign_sim("--fault", "weird-error"))
    assert p.returncode == 3 and result["error_code"] == "simulator", p.stderr
    assert "'weird_code', which is not one of the protocol's" in result["error"]
    assert len(result["error"]) < 2 * MAX_MESSAGE and "more characters cut" in result["error"]
    assert len(p.stderr) < 8 * MAX_MESSAGE, len(p.stderr)


@pytest.mark.slow
def test_a_forgetful_episodic_service_is_retried_with_pauses_and_logged_with_counts_across_the_wire(
        start_foreign_sim, tmp_path):
    p, result = run_corridor(tmp_path, start_foreign_sim("--episodic", "--fault", "forget-episodes"))
    assert p.returncode == 3 and result["error_code"] == "unknown_episode", p.stderr
    assert "gave up after retrying for 4 s" in result["error"]
    lines = [line for line in p.stderr.splitlines() if line.startswith("mfrl-learner:")]
    assert len(lines) <= 6, p.stderr  # the first line, at most one per 5 s, the verdict: not thousands
