"""The campaign daemon's campaigns as tasks of a Dask distributed cluster (``mfrl-learner daemon
--executor dask --address ADDR``; why Dask: learner/study/executors.py).

A campaign runs exactly as with local children: on some Dask worker, a task starts
``python -m mfrl.learner.campaign.worker`` (``mfrl-learner run`` of the stored config) as a child
of the worker process, with the daemon's Zenoh options (so it reaches the simulators and the
daemon hears its progress: the daemon must listen where the worker hosts can reach it), and
returns its exit code, its result JSON and its log. The daemon writes them where a local child
would have, so the queue, ``result`` and ``status`` work the same.

* Cancelling: the daemon sets the campaign's ``distributed.Event``; the task, which waits on it
  while the child runs, sends the child SIGTERM (stop after the current iteration, the result
  so far written) - the same as a local child.
* A worker that dies: the scheduler runs the task again on another worker, from the start (the
  campaign is deterministic given its seed: the same result). Checkpoints are the local
  children's: a task keeps none (its host may be gone), so a daemon restarted while campaigns
  ran on the cluster starts them again from the start.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

CANCEL_POLL_S = 0.5  # how often a task looks at its cancel event while the campaign runs


def run_campaign_task(config: dict, instance: str, child_args: list[str], cancel: str) -> tuple[int, str | None, str]:
    """On a Dask worker: run the campaign ``config`` as a child process; (exit code, result JSON, log)."""
    from distributed import Event

    event = Event(cancel)
    with tempfile.TemporaryDirectory(prefix="mfrl-campaign-") as tmp:
        config_path, out, log_path = Path(tmp) / "config.json", Path(tmp) / "result.json", Path(tmp) / "log.txt"
        config_path.write_text(json.dumps(config))
        cmd = [sys.executable, "-m", "mfrl.learner.campaign.worker", str(config_path), str(out),
               "--parent", str(os.getpid()), "--instance", instance, *child_args]
        with log_path.open("w") as f:
            proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            while proc.poll() is None:
                if event.wait(timeout=CANCEL_POLL_S):
                    proc.terminate()
                    break
            rc = proc.wait()
        finally:
            if proc.poll() is None:  # (the task itself was stopped)
                proc.kill()
                proc.wait()
        return rc, out.read_text() if out.exists() else None, log_path.read_text()


class DaskCampaign:
    """A campaign running as a Dask task, seen by the daemon as its local child process is
    (``poll``, ``terminate``, ``wait``, ``kill``, ``pid``); when it ends, its result and log are
    written to ``out`` and ``log_path`` on the daemon's host."""

    def __init__(self, client: Any, config: dict, instance: str, child_args: list[str], out: Path,
                 log_path: Path, attempt: int) -> None:
        from distributed import Event

        self.out, self.log_path = out, log_path
        self.cancel_name = f"mfrl-cancel-{instance}-{attempt}"
        self._event = Event(self.cancel_name, client=client)
        self.future = client.submit(run_campaign_task, config, instance, child_args, self.cancel_name, pure=False,
                                    key=f"campaign-{instance}-{attempt}")
        self.pid = f"dask task {self.future.key}"
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        if not self.future.done():
            return None
        try:
            rc, result, log_text = self.future.result()
        except Exception as e:  # noqa: BLE001 - a task that failed (e.g. KilledWorker): the campaign failed
            rc, result, log_text = 1, None, f"the Dask task failed: {type(e).__name__}: {e}\n"
        if result is not None:
            self.out.write_text(result)
        self.log_path.write_text(log_text)
        self.returncode = rc
        return rc

    def terminate(self) -> None:
        self._event.set()

    def kill(self) -> None:
        self._event.set()
        self.future.cancel()
        self.returncode = -9 if self.returncode is None else self.returncode

    def wait(self, timeout: float | None = None) -> int:
        try:
            self.future.result(timeout=timeout)
        except TimeoutError:
            raise subprocess.TimeoutExpired("dask task", timeout or 0) from None
        except Exception:  # noqa: BLE001 - poll records the failure
            pass
        rc = self.poll()
        assert rc is not None
        return rc
