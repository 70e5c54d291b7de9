"""Processes for the tests: start them marked with this run's id, on loopback ports.

Every process started here gets the environment variable ``MFRL_TEST_RUN`` set to this
run's id, so ``marked_pids`` finds it (and its children) wherever it ended up.
"""
from __future__ import annotations

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from mfrl.learner.campaign.embedded import free_loopback_port

RUN_ID = uuid.uuid4().hex
RUN_MARK = f"MFRL_TEST_RUN={RUN_ID}".encode()
REPO = Path(__file__).resolve().parent.parent
FOREIGN_SIM = REPO / "tests" / "foreign_sim" / "foreign_sim.py"
READY_TIMEOUT = 60.0  # generous: a loaded 2-core machine starts Python slowly


def mfrl_sim_command() -> list[str]:
    """The installed ``mfrl-sim`` script next to this interpreter, else ``python -m``."""
    script = shutil.which("mfrl-sim", path=str(Path(sys.executable).parent))
    return [script] if script else [sys.executable, "-m", "mfrl.services.cli"]


def marked_env() -> dict[str, str]:
    """The environment for a child process: ours plus this run's mark."""
    return {**os.environ, "MFRL_TEST_RUN": RUN_ID, "PYTHONUNBUFFERED": "1"}


def free_port() -> int:
    return free_loopback_port()


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@dataclass
class ServiceProcess:
    """One started process, its loopback endpoint, and everything it printed."""

    proc: subprocess.Popen
    endpoint: str
    command: list[str]
    lines: "queue.Queue[str]" = field(default_factory=queue.Queue)
    output: list[str] = field(default_factory=list)
    stopped: bool = False

    def wait_for_line(self, prefix: str, timeout: float = READY_TIMEOUT, anywhere: bool = False) -> str:
        """The first line (of either stream) that starts with ``prefix`` (``anywhere``: that contains it)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, min(0.5, deadline - time.monotonic())))
            except queue.Empty:
                if self.proc.poll() is not None:
                    time.sleep(0.2)  # let the readers collect the last lines
                    raise RuntimeError(f"{self.command} exited with {self.proc.returncode} before "
                                       f"printing {prefix!r}:\n{self.text}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{self.command} printed no {prefix!r} within {timeout} s:\n{self.text}")
                continue
            if line.startswith(prefix) or anywhere and prefix in line:
                return line

    @property
    def text(self) -> str:
        return "".join(self.output)

    def freeze(self) -> None:
        self.proc.send_signal(signal.SIGSTOP)
        self.stopped = True

    def thaw(self) -> None:
        self.proc.send_signal(signal.SIGCONT)
        self.stopped = False

    def cleanup(self) -> None:
        """SIGCONT (if frozen), then SIGKILL if still running, and reap."""
        if self.proc.poll() is None:
            if self.stopped:
                self.thaw()
            self.proc.kill()
        self.proc.wait(30)


def _pump(stream, sink: ServiceProcess, tag: str) -> None:
    for line in iter(stream.readline, ""):
        sink.output.append(f"[{tag}] {line}")
        if tag == "out":
            sink.lines.put(line)
    stream.close()


def spawn(command: list[str], port: int | None = None) -> ServiceProcess:
    """Start ``command`` with this run's mark; collect its stdout/stderr in threads."""
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=marked_env(),
                            cwd=REPO)
    sp = ServiceProcess(proc, endpoint(port) if port else "", command)
    for stream, tag in ((proc.stdout, "out"), (proc.stderr, "err")):
        threading.Thread(target=_pump, args=(stream, sp, tag), daemon=True).start()
    return sp


def marked_pids() -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if RUN_MARK in (entry / "environ").read_bytes().split(b"\0"):
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids
