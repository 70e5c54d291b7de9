"""Shared fixtures: real service processes on 127.0.0.1, Zenoh sessions, and a leak check.

At the end of the session ``no_process_left_behind`` looks for any process that still
carries this run's mark (see procs.py), kills it, and fails the run.
"""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import Callable, Iterator

import pytest

from mfrl.protocol.zenoh_config import ZenohOptions, open_session
from procs import FOREIGN_SIM, REPO, ServiceProcess, endpoint, free_port, marked_pids, mfrl_sim_command, spawn  # noqa: F401


@pytest.fixture
def repo() -> Path:
    """The repository root (examples/ live there)."""
    return REPO


@pytest.fixture
def start_service() -> Iterator[Callable[..., ServiceProcess]]:
    """Start ``mfrl-sim serve ARGS`` listening on a free loopback port; wait until it serves.

    Every process started through this fixture is killed (SIGCONT first if frozen) and
    reaped at teardown, whatever the test did.
    """
    started: list[ServiceProcess] = []

    def start(*args: str, listen: bool = True, wait: bool = True, ready: str = "mfrl-sim: serving",
              command: list[str] | None = None) -> ServiceProcess:
        port = free_port() if listen else None
        cmd = (command or [*mfrl_sim_command(), "serve"]) + list(args)
        if port:
            cmd += ["--listen", endpoint(port)]
        sp = spawn(cmd, port)
        started.append(sp)
        if wait:
            sp.wait_for_line(ready)
        return sp

    yield start
    for sp in started:
        sp.cleanup()


@pytest.fixture
def start_foreign_sim(start_service) -> Callable[..., ServiceProcess]:
    """Start tests/foreign_sim/foreign_sim.py (plain zenoh + msgpack) on a free port, holding the run's secret."""
    def start(*args: str) -> ServiceProcess:
        from mfrl.protocol.secret import default_secret_path

        return start_service("--secret-file", str(default_secret_path()), *args,
                             command=[sys.executable, str(FOREIGN_SIM)], ready="foreign-sim: serving")
    return start


@pytest.fixture
def zenoh_session() -> Iterator[Callable[..., object]]:
    """Open a session connected to the given loopback endpoints (it listens nowhere); closed at teardown."""
    sessions = []

    def open_(*endpoints: str, mode: str = "peer"):
        session = open_session(ZenohOptions(mode=mode, connect=tuple(endpoints)))
        sessions.append(session)
        return session

    yield open_
    for s in sessions:
        s.close()


@pytest.fixture(scope="session", autouse=True)
def test_secret(tmp_path_factory) -> Iterator[str]:
    """Every session of the run - in-process and in child processes - authenticates with one
    secret of this run (``$MFRL_SECRET_FILE``), never the user's own ~/.config one."""
    from mfrl.protocol.secret import ENV_VAR, run_secret

    path = str(run_secret(tmp_path_factory.mktemp("secret")).path)
    previous = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = path
    yield path
    if previous is None:
        os.environ.pop(ENV_VAR, None)
    else:
        os.environ[ENV_VAR] = previous


@pytest.fixture(scope="session", autouse=True)
def no_process_left_behind() -> Iterator[None]:
    """After the whole run: no process started by a test may still exist."""
    yield
    leftovers = marked_pids()
    for pid in leftovers:
        try:
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    assert not leftovers, f"processes left behind by the tests (now killed): {leftovers}"
