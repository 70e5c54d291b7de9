"""A study's trials on a Dask distributed cluster (``--executor dask --address``, issue 21 item 4):
the options' errors, and a real scheduler with two worker processes on loopback whose results
equal the local run's. The multi-host run (simulators and workers on hosts of their own, a
worker host killed mid-study) is tests/test_netns.py's."""
from __future__ import annotations

import subprocess
import sys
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
    return [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", host, "--port", str(port),
            "--no-dashboard"]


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
