"""Where a study's trials run: worker processes on this host (``local``, the default) or the
workers of a Dask distributed cluster (``dask``, ``--executor dask --address tcp://HOST:8786``).

Why Dask distributed rather than Ray: it is pure Python (a few MB with its dependencies,
against Ray's hundreds of MB and its own raylet and object-store daemons), a worker is one
ordinary Python process (``dask worker ADDRESS``) that imports this package like any other
program, and a worker that dies is handled by the scheduler itself: the tasks it held go to
the other workers (up to ``distributed.scheduler.allowed-failures`` deaths per task, after
which the trial is recorded as failed with ``KilledWorker``). Trials are deterministic given
their spec, so a trial re-run elsewhere gives the same result. Nothing here schedules: the
executor is Dask's own ``concurrent.futures`` view of its client (``Client.get_executor``).

How workers find the simulators: a trial carries the study's config, whose ``[zenoh]`` table
says where to connect (a router, or the services' endpoints) - the same as for a local
worker. Each Dask worker process keeps one Zenoh session for its trials, as a local worker
does (``runner._on_dask_worker``), closed when the process exits.
"""
from __future__ import annotations

from concurrent.futures import Executor
from typing import Any, Callable

from mfrl.protocol.errors import ConfigError

EXECUTORS = ("local", "dask")
CONNECT_TIMEOUT_S = 30.0  # how long to wait for the Dask scheduler to answer


def check_executor(executor: str, address: str | None, workers: int | None) -> None:
    """A clear error for a combination of options that cannot work (before any trial runs)."""
    if executor not in EXECUTORS:
        raise ConfigError(f"--executor must be one of {', '.join(EXECUTORS)}, got {executor!r}", key="executor")
    if executor == "dask" and not address:
        raise ConfigError("--executor dask needs --address, the Dask scheduler's (e.g. tcp://10.0.0.1:8786)",
                          key="address")
    if executor == "local" and address:
        raise ConfigError(f"--address {address} is the Dask scheduler's: give it with --executor dask",
                          key="address")
    if executor == "dask" and workers:
        raise ConfigError("--workers sets the local worker processes; a Dask cluster runs on the workers it has "
                          "(start more with `dask worker ADDRESS`)", key="workers")


def dask_client(address: str) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address`` (a ConfigError naming what is missing)."""
    try:
        from distributed import Client
    except ImportError as e:
        raise ConfigError("--executor dask needs Dask distributed: pip install 'mfrl-falsify[dask]'",
                          key="executor") from e
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise ConfigError(f"--address {address}: no Dask scheduler answered within {CONNECT_TIMEOUT_S:g} s ({e}); "
                          "start one with `dask scheduler` and its workers with `dask worker ADDRESS`",
                          key="address") from e


def dask_executor(address: str) -> tuple[Executor, int, Callable[[], None]]:
    """Dask's executor on the scheduler at ``address``, the cluster's worker threads, and how to close it."""
    client = dask_client(address)
    threads = sum(client.nthreads().values())
    return client.get_executor(pure=False), threads, client.close
