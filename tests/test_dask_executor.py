"""A study's trials on a Dask distributed cluster (``--executor dask --address``, issue 21 item 4):
the options' errors, and a real scheduler with two worker processes on loopback whose results
equal the local run's. The multi-host run (simulators and workers on hosts of their own, a
worker host killed mid-study) is tests/test_netns.py's."""
from __future__ import annotations

import subprocess
import sys
import time
from contextlib import contextmanager

import pytest
from procs import free_port, spawn
from test_study import reference, write_config

from mfrl.learner.study.db import StudyDB
from mfrl.learner.study.executors import check_executor
from mfrl.learner.study.runner import load_study_config, run_study
from mfrl.protocol.errors import ConfigError

distributed = pytest.importorskip("distributed")


def scheduler_cmd(host: str, port: int, tmp) -> list[str]:
    # (its scratch space in the test's folder, not /tmp/dask-scratch-space)
    return ["env", f"DASK_TEMPORARY_DIRECTORY={tmp}", sys.executable, "-m", "distributed.cli.dask_scheduler",
            "--host", host, "--port", str(port), "--no-dashboard"]


def worker_cmd(address: str, host: str, tmp) -> list[str]:
    return [sys.executable, "-m", "distributed.cli.dask_worker", address, "--host", host, "--nworkers", "1",
            "--nthreads", "1", "--no-nanny", "--no-dashboard", "--local-directory", str(tmp)]


def wait_for_workers(address: str, n: int, timeout: float = 60.0) -> None:
    with distributed.Client(address, timeout=timeout, set_as_default=False) as client:
        client.wait_for_workers(n, timeout=timeout)


@contextmanager
def loopback_cluster(tmp_path, workers: int = 2):
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [spawn(scheduler_cmd("127.0.0.1", port, tmp_path))]
    try:
        procs += [spawn(worker_cmd(address, "127.0.0.1", tmp_path)) for _ in range(workers)]
        wait_for_workers(address, workers)
        yield address, procs
    finally:
        for sp in reversed(procs):
            sp.cleanup()


def test_the_executor_options_that_cannot_work_are_named():
    for args, match in ((("dask", None, None), "--executor dask needs --address"),
                        (("local", "tcp://127.0.0.1:1", None), "--address tcp://127.0.0.1:1 is the Dask scheduler's"),
                        (("dask", "tcp://127.0.0.1:1", 4), "--workers sets the local worker processes"),
                        (("ray", None, None), "--executor must be one of local, dask")):
        with pytest.raises(ConfigError, match=match):
            check_executor(*args)
    check_executor("local", None, 3)
    check_executor("dask", "tcp://127.0.0.1:1", None)


def test_no_scheduler_at_the_address_is_a_clear_error_before_any_trial(tmp_path, monkeypatch):
    from mfrl.learner.study import executors

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    cfg = load_study_config(write_config(tmp_path, trials=1, iterations=5, algorithms=("sf",)))
    db = tmp_path / "s.sqlite"
    address = f"tcp://127.0.0.1:{free_port()}"
    with pytest.raises(ConfigError, match=rf"--address {address}: no Dask scheduler answered within 1 s"):
        run_study(cfg, db, progress=False, executor="dask", address=address)
    assert not db.exists()  # nothing written


@pytest.mark.slow
def test_a_study_on_a_loopback_dask_cluster_stores_the_local_runs_results(tmp_path):
    cfg = load_study_config(write_config(tmp_path, trials=2, iterations=30, algorithms=("sf", "mf", "random")))
    expected = reference(cfg)
    with loopback_cluster(tmp_path) as (address, procs):
        run = run_study(cfg, tmp_path / "dask.sqlite", progress=False, executor="dask", address=address)
    assert run.outcome == "complete" and run.done == len(expected) and run.workers == 2
    with StudyDB(tmp_path / "dask.sqlite") as db:
        sid = db.studies()[0].study_id
        got = {key: db.read_trial(sid, key).comparable() for key in expected}
    for key, want in expected.items():
        assert {k: v for k, v in got[key].items() if k not in ("config", "versions")} == want, key


@pytest.mark.slow
def test_the_experiment_command_runs_on_the_cluster(tmp_path):
    """``mfrl-learner experiment CONFIG --db DB --executor dask --address ADDR`` (the documented command)."""
    config = write_config(tmp_path, trials=1, iterations=20, algorithms=("sf",))
    with loopback_cluster(tmp_path, workers=1) as (address, _):
        p = subprocess.run([sys.executable, "-m", "mfrl.learner", "experiment", str(config), "--db",
                            str(tmp_path / "cli.sqlite"), "--executor", "dask", "--address", address, "--quiet"],
                           capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "2/2 trials done (2 in this run, 1 workers" in p.stdout, p.stdout


@pytest.mark.slow
def test_the_daemons_campaigns_run_as_tasks_of_the_cluster(start_service, tmp_path):
    """``mfrl-learner daemon --executor dask --address ADDR``: a submitted campaign runs on a Dask
    worker (not as a child of the daemon) and its result is the in-process run's; a running one is
    cancelled through its task (the daemon's SIGTERM reaches the campaign on the worker)."""
    import json
    import signal

    from test_daemon import EXIT_CANCELLED, cli, config, start_daemon, submit, wait_result
    from test_learner_remote import finish, gridworld_services, in_process, same_search

    low, high = gridworld_services(start_service)
    with loopback_cluster(tmp_path, workers=1) as (address, procs):
        daemon = start_daemon(tmp_path, [low, high], "--executor", "dask", "--address", address)
        ep = daemon.endpoint
        try:
            cid = submit(config(tmp_path, 300), ep)
            assert wait_result(cid, ep, tmp_path / "r.json") == 0
            same_search(json.loads((tmp_path / "r.json").read_text()), in_process(300))
            with distributed.Client(address, set_as_default=False) as client:  # the scheduler ran its task
                ran = client.run_on_scheduler(lambda dask_scheduler: [str(t[0]) for t in dask_scheduler.transition_log])
            assert f"campaign-{cid}-1" in ran
            assert not (tmp_path / "queue.sqlite.d" / cid / "checkpoint.msgpack").exists()  # (a local child's)
            long_ = submit(config(tmp_path, 100000, "long.toml"), ep)
            deadline = time.monotonic() + 60
            while True:  # until it runs and its progress (published on the worker) reaches the daemon
                status = cli("status", "--connect", ep).stdout
                line = next((x for x in status.splitlines() if x.startswith(f"{long_}: running")), "")
                if line.split(" to d-test", 1)[-1].strip(", "):
                    break
                assert time.monotonic() < deadline, status
                time.sleep(0.3)
            assert cli("cancel", long_, "--connect", ep).returncode == 0
            assert wait_result(long_, ep, tmp_path / "l.json", timeout=60) == EXIT_CANCELLED
        finally:
            daemon.proc.send_signal(signal.SIGTERM)
            assert finish(daemon, 30) == 0, daemon.text


@pytest.mark.slow
def test_a_daemons_campaign_whose_worker_dies_runs_again_on_another(start_service, tmp_path):
    """The Dask worker running a daemon's campaign is SIGKILLed mid-campaign: its campaign process
    exits with it (it watches its parent), the scheduler runs the task again on the other worker,
    and the result is the in-process run's."""
    import json
    import os
    import signal

    from test_daemon import start_daemon, submit, wait_result
    from test_learner_remote import finish, gridworld_services, in_process, same_search

    low, high = gridworld_services(start_service)
    with loopback_cluster(tmp_path, workers=2) as (address, procs):
        daemon = start_daemon(tmp_path, [low, high], "--executor", "dask", "--address", address)
        ep = daemon.endpoint
        try:
            cid = submit(__import__("test_daemon").config(tmp_path, 3000), ep)
            with distributed.Client(address, set_as_default=False) as client:
                deadline, running_on = time.monotonic() + 60, None
                while running_on is None:
                    assert time.monotonic() < deadline, "the campaign's task never ran"
                    running_on = next((w for w, ks in client.processing().items()
                                       if any(str(k) == f"campaign-{cid}-1" for k in ks)), None)
                    time.sleep(0.1)
                time.sleep(1.0)  # well into the campaign
                pid = client.run(os.getpid, workers=[running_on])[running_on]
                os.kill(pid, signal.SIGKILL)
            assert wait_result(cid, ep, tmp_path / "r.json", timeout=300) == 0
            same_search(json.loads((tmp_path / "r.json").read_text()), in_process(3000))
            key = f"campaign-{cid}-1"
            with distributed.Client(address, set_as_default=False) as client:  # it did run twice
                runs = client.run_on_scheduler(lambda dask_scheduler: sum(
                    1 for t in dask_scheduler.transition_log if str(t[0]) == key and t[2] == "processing"))
            assert runs == 2
        finally:
            daemon.proc.send_signal(signal.SIGTERM)
            assert finish(daemon, 30) == 0, daemon.text
