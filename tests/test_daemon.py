"""The campaign daemon against real services: submit, status, result, cancel, SIGKILL and resume, plug-in refusal."""
from __future__ import annotations

import json
import re
import shlex
import signal
import subprocess
import sys
import time

import pytest
from procs import REPO, endpoint, free_port, spawn

from mfrl.learner.campaign.daemon_cli import EXIT_CANCELLED, EXIT_NO_DAEMON, EXIT_PENDING
from test_learner_remote import finish, gridworld_services, in_process, same_search

REMOTE = REPO / "examples" / "gridworld-mf-remote.toml"


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mfrl.learner", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def start_daemon(tmp_path, services, *extra: str, name: str = "d-test", port: int | None = None):
    port = port or free_port()
    cmd = [sys.executable, "-m", "mfrl.learner", "daemon", "--db", str(tmp_path / "queue.sqlite"), "--name", name,
           "--listen", endpoint(port), *extra]
    for s in services:
        cmd += ["--connect", s.endpoint]
    sp = spawn(cmd, port)
    sp.wait_for_line("  status: mfrl-learner status")
    return sp


def config(tmp_path, iterations: int, name: str = "c.toml", extra: str = "") -> str:
    text = REMOTE.read_text().replace("iterations = 1000", f"iterations = {iterations}") + extra
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def submit(path: str, ep: str) -> str:
    p = cli("submit", path, "--connect", ep)
    assert p.returncode == 0, p.stderr
    assert re.fullmatch(r"[0-9a-f]{12}\n", p.stdout), p.stdout  # the id alone on stdout
    return p.stdout.strip()


def wait_result(cid: str, ep: str, out, timeout: float = 240) -> int:
    deadline = time.monotonic() + timeout
    while True:
        p = cli("result", cid, "--json", str(out), "--connect", ep)
        if p.returncode != EXIT_PENDING or time.monotonic() > deadline:
            return p.returncode
        time.sleep(0.5)


@pytest.mark.slow
def test_submit_queue_status_result_and_the_printed_commands_work(start_service, tmp_path):
    low, high = gridworld_services(start_service)
    daemon = start_daemon(tmp_path, [low, high])
    ep = daemon.endpoint
    try:
        printed = [line for line in daemon.output if "status: mfrl-learner status" in line]
        assert printed, daemon.text
        status_cmd = shlex.split(printed[0].split("status: ", 1)[1])
        first, second = submit(config(tmp_path, 1500), ep), submit(config(tmp_path, 120, "d.toml"), ep)
        p = cli("result", second, "--json", str(tmp_path / "early.json"), "--connect", ep)
        assert p.returncode == EXIT_PENDING and "queued" in p.stderr  # one at a time: the second waits
        assert not (tmp_path / "early.json").exists()
        p = cli(*status_cmd[1:])  # exactly as the daemon printed it
        assert p.returncode == 0 and f"{first}: " in p.stdout and f"{second}: queued" in p.stdout, p.stdout + p.stderr
        assert wait_result(first, ep, tmp_path / "first.json") == 0
        assert wait_result(second, ep, tmp_path / "second.json") == 0
        same_search(json.loads((tmp_path / "first.json").read_text()), in_process(1500))
        same_search(json.loads((tmp_path / "second.json").read_text()), in_process(120))
        p = cli("result", "0123456789ab", "--json", str(tmp_path / "x.json"), "--connect", ep)
        assert p.returncode == EXIT_NO_DAEMON and "no campaign '0123456789ab'" in p.stderr
        bad_input_is_answered_and_the_daemon_keeps_working(ep, first)
    finally:
        daemon.proc.send_signal(signal.SIGTERM)
        assert finish(daemon, 30) == 0, daemon.text


@pytest.mark.slow
def test_sigkilled_daemon_resumes_its_queue_and_its_running_campaign(start_service, tmp_path):
    low, high = gridworld_services(start_service)
    port = free_port()
    daemon = start_daemon(tmp_path, [low, high], port=port)
    ep = daemon.endpoint
    running, queued = submit(config(tmp_path, 3000), ep), submit(config(tmp_path, 150, "q.toml"), ep)
    deadline = time.monotonic() + 60
    while f"{running}: running" not in cli("status", "--connect", ep).stdout:
        assert time.monotonic() < deadline
        time.sleep(0.3)
    time.sleep(2.0)  # well into the run
    daemon.proc.send_signal(signal.SIGKILL)
    daemon.proc.wait()
    time.sleep(1.0)
    children = subprocess.run(["pgrep", "-f", f"campaign.worker .*{running}"], capture_output=True, text=True).stdout
    assert not children.strip(), "the running campaign's process outlived its daemon"
    again = start_daemon(tmp_path, [low, high], port=port)
    try:
        deadline = time.monotonic() + 30
        while f"campaigns {running} were running when the daemon stopped: queued again" not in again.text:
            assert time.monotonic() < deadline, again.text
            time.sleep(0.2)
        assert wait_result(running, ep, tmp_path / "running.json", timeout=400) == 0
        assert wait_result(queued, ep, tmp_path / "queued.json") == 0
        result = json.loads((tmp_path / "running.json").read_text())
        same_search(result, in_process(3000))  # equal to an uninterrupted run
        (log2,) = tmp_path.rglob(f"{running}/log-2.txt")  # the second start went on from its checkpoint
        assert "resuming from" in log2.read_text() and "after iteration 0" not in log2.read_text(), log2.read_text()
        same_search(json.loads((tmp_path / "queued.json").read_text()), in_process(150))
        status = cli("status", "--connect", ep).stdout
        assert f"{running}: done" in status and "started 2 times" in status, status
    finally:
        again.proc.send_signal(signal.SIGTERM)
        assert finish(again, 30) == 0, again.text


@pytest.mark.slow
def test_cancel_a_running_and_a_queued_campaign(start_service, tmp_path):
    low, high = gridworld_services(start_service)
    daemon = start_daemon(tmp_path, [low, high])
    ep = daemon.endpoint
    try:
        long_, waiting = submit(config(tmp_path, 100000), ep), submit(config(tmp_path, 50, "w.toml"), ep)
        deadline = time.monotonic() + 60
        while f"{long_}: running" not in cli("status", "--connect", ep).stdout:
            assert time.monotonic() < deadline
            time.sleep(0.3)
        assert cli("cancel", waiting, "--connect", ep).returncode == 0
        assert cli("cancel", long_, "--connect", ep).returncode == 0
        assert wait_result(long_, ep, tmp_path / "l.json", timeout=60) == EXIT_CANCELLED
        assert wait_result(waiting, ep, tmp_path / "w.json", timeout=10) == EXIT_CANCELLED
        assert not (tmp_path / "l.json").exists()
    finally:
        daemon.proc.send_signal(signal.SIGTERM)
        assert finish(daemon, 30) == 0, daemon.text


@pytest.mark.slow
def test_a_config_naming_python_code_is_refused_unless_its_module_is_allowed(start_service, tmp_path):
    low, high = gridworld_services(start_service)
    plugin = config(tmp_path, 10, "p.toml")
    text = (tmp_path / "p.toml").read_text().replace('remote = { name = "gridworld", fidelity = "low" }',
                                                     'simulator = "mfrl.services.gridworld:GridWorld"\n'
                                                     'options = { fidelity = "low" }')
    (tmp_path / "p.toml").write_text(text)
    daemon = start_daemon(tmp_path, [low, high])
    try:
        p = cli("submit", plugin, "--connect", daemon.endpoint)
        assert p.returncode == 2 and "--allow-module mfrl.services.gridworld" in p.stderr, p.stderr
        assert p.stdout == ""
    finally:
        daemon.proc.send_signal(signal.SIGTERM)
        finish(daemon, 30)
    allowed = start_daemon(tmp_path, [low, high], "--allow-module", "mfrl.services.gridworld", name="d-allow")
    try:
        cid = submit(plugin, allowed.endpoint)
        assert wait_result(cid, allowed.endpoint, tmp_path / "p.json") == 0
    finally:
        allowed.proc.send_signal(signal.SIGTERM)
        assert finish(allowed, 30) == 0, allowed.text


@pytest.mark.slow
def test_the_status_command_a_learner_prints_works_as_printed(start_service, tmp_path):
    low, high = gridworld_services(start_service)
    sp = spawn([sys.executable, "-m", "mfrl.learner", "run", str(REMOTE), "--iterations", "100000", "--instance",
                "t-printed", "--connect", low.endpoint, "--connect", high.endpoint, "--json", str(tmp_path / "x.json")])
    try:
        deadline = time.monotonic() + 60
        while "status: mfrl-learner status" not in sp.text:
            assert sp.proc.poll() is None and time.monotonic() < deadline, sp.text
            time.sleep(0.1)
        line = next(x for x in sp.output if "status: mfrl-learner status" in x)
        command = shlex.split(line.split("status: ", 1)[1])
        assert "--connect" in command
        p = cli(*command[1:])
        assert p.returncode == 0 and "t-printed: running" in p.stdout, p.stdout + p.stderr
    finally:
        sp.proc.send_signal(signal.SIGTERM)
        finish(sp, 30)


def bad_input_is_answered_and_the_daemon_keeps_working(ep: str, known: str) -> None:
    from mfrl.protocol import keys
    from mfrl.protocol.messages import (CampaignList, CampaignQuery, CampaignSubmit, ErrorReply, decode_daemon,
                                        encode_daemon)
    from mfrl.protocol.zenoh_config import ZenohOptions, open_session

    with open_session(ZenohOptions(connect=(ep,))) as session:
        def ask(op: str, payload: bytes):
            replies = list(session.get(keys.daemon_key("d-test", op), payload=payload, timeout=10))
            assert len(replies) == 1
            r = replies[0]
            return decode_daemon((r.ok or r.err).payload.to_bytes())

        garbage = ask("submit", b"\xc1 not msgpack")
        assert isinstance(garbage, ErrorReply) and garbage.code == "protocol"
        wrong = ask("submit", encode_daemon(CampaignQuery(id=known)))
        assert isinstance(wrong, ErrorReply) and "takes a campaign_submit" in wrong.message
        typo = ask("submit", encode_daemon(CampaignSubmit(config={"fidelities": [], "iteratons": 3})))
        assert isinstance(typo, ErrorReply) and typo.code == "config" and "iteratons" in typo.message
        still = ask("status", encode_daemon(CampaignQuery(id=known)))
        assert isinstance(still, CampaignList) and still.campaigns[0].state == "done"


def test_a_campaign_without_an_iteration_limit_is_shown_as_such_not_as_slash_zero() -> None:
    from mfrl.learner.campaign.daemon_cli import format_campaign, iteration_text
    from mfrl.protocol.messages import CampaignInfo

    assert iteration_text(12, 300) == "iteration 12/300"
    assert iteration_text(12, 0) == "iteration 12 (no limit)"
    running = CampaignInfo(id="c-1", state="running", algorithm="mf", iterations=0, seed=3,
                           submitted="2026-12-15T06:00:00Z", attempts=1, iteration=40)
    assert format_campaign(running, "d") == ("c-1: running, MF no iteration limit, seed 3, submitted "
                                             "2026-12-15T06:00:00Z to d, iteration 40 (no limit)")
    limited = CampaignInfo(id="c-2", state="queued", algorithm="sf", iterations=50, seed=0,
                           submitted="2026-12-15T06:00:00Z", attempts=2)
    assert format_campaign(limited, "d") == ("c-2: queued, SF 50 iterations, seed 0, submitted "
                                             "2026-12-15T06:00:00Z to d, started 2 times")


@pytest.mark.slow
def test_submit_waits_for_a_daemon_that_is_still_starting(start_service, tmp_path):
    """`daemon ... &` then `submit` at once (the README's order): submit waits up to --timeout
    for a daemon to appear, says that it waits, and hands the campaign to it."""
    low, high = gridworld_services(start_service)
    port = free_port()
    early = subprocess.Popen([sys.executable, "-m", "mfrl.learner", "submit", config(tmp_path, 20), "--connect",
                              endpoint(port), "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, cwd=REPO)
    time.sleep(2.0)  # submit is already looking; no daemon yet
    assert early.poll() is None, early.communicate()
    d = start_daemon(tmp_path, [low, high], port=port)
    try:
        out, err = early.communicate(timeout=90)
        assert early.returncode == 0, err
        assert "waiting up to 60 s for a campaign daemon" in err
        assert wait_result(out.strip(), endpoint(port), tmp_path / "r.json") == 0
    finally:
        d.proc.send_signal(signal.SIGTERM)
        assert finish(d, 30) == 0, d.text


def test_submit_without_a_daemon_gives_up_after_its_timeout():
    started = time.monotonic()
    p = cli("submit", str(REMOTE), "--connect", endpoint(free_port()), "--timeout", "1")
    assert p.returncode == EXIT_NO_DAEMON and "no campaign daemon answered" in p.stderr
    assert time.monotonic() - started < 30  # a bound on giving up, not a timing test


@pytest.mark.slow
def test_result_of_a_failed_campaign_exits_as_its_run_did(tmp_path):
    """No service answers: the campaign fails with SimulatorUnavailable, and `result` exits 3 as `run` does."""
    daemon = start_daemon(tmp_path, [], name="d-failed")
    try:
        text = REMOTE.read_text().replace('fidelity = "low" }', 'fidelity = "low", wait = 1 }')
        assert "wait = 1" in text
        path = tmp_path / "absent.toml"
        path.write_text(text)
        out = tmp_path / "failed.json"
        cid = submit(str(path), daemon.endpoint)
        assert wait_result(cid, daemon.endpoint, out) == 3
        result = json.loads(out.read_text())
        assert result["error_code"] == "unavailable" and "gridworld/low" in result["error"]
        p = cli("run", str(path), "--json", str(tmp_path / "run.json"), "--quiet")
        assert p.returncode == 3, p.stderr
    finally:
        daemon.proc.send_signal(signal.SIGTERM)
        assert finish(daemon, 60) == 0, daemon.text


def test_campaign_result_exit_follows_the_results_error_code():
    from mfrl.protocol.commands import campaign_result_exit

    assert campaign_result_exit("failed", "unavailable") == 3
    assert campaign_result_exit("failed", "config") == 2
    assert campaign_result_exit("failed", None) == 1
    assert [campaign_result_exit(s) for s in ("done", "queued", "running", "cancelled")] == [0, 4, 4, 5]
