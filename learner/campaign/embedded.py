"""The embedded default: the grid world's two fidelities as local services on loopback.

``mfrl-learner demo`` starts one ``mfrl-sim serve gridworld`` process per fidelity (new
processes, started before this process opens any Zenoh session), each listening on a free
127.0.0.1 port with multicast scouting off, authenticated by the secret file it is given
(the demo makes a per-run one: mfrl.protocol.secret.run_secret), runs the learner against
them, and stops them whatever happens - no process is left behind.
"""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO

FIDELITIES = ("low", "high")


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LocalService:
    fidelity: str
    endpoint: str
    proc: subprocess.Popen


class LocalGridWorld:
    """Context manager: the grid world's fidelities as service processes on loopback."""

    def __init__(self, log_path: str | Path, instance_prefix: str = "embedded", secret_file: str | None = None,
                 auth: bool = True) -> None:
        self.log_path = Path(log_path)
        self.instance_prefix = instance_prefix
        # the services' authentication: this secret file, the per-user one (None), or none (auth=False)
        self.auth_args = ["--secret-file", secret_file] if secret_file else [] if auth else ["--no-auth"]
        self.services: list[LocalService] = []
        self._log: IO[str] | None = None

    @property
    def endpoints(self) -> list[str]:
        return [s.endpoint for s in self.services]

    def __enter__(self) -> "LocalGridWorld":
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = self.log_path.open("w")
        try:
            for fidelity in FIDELITIES:
                endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
                cmd = [sys.executable, "-m", "mfrl.services.cli", "serve", "gridworld", "--fidelity", fidelity,
                       "--instance", f"{self.instance_prefix}-{fidelity}", "--listen", endpoint, *self.auth_args]
                proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
                self.services.append(LocalService(fidelity, endpoint, proc))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def check_alive(self) -> None:
        for s in self.services:
            if s.proc.poll() is not None:
                raise RuntimeError(f"the {s.fidelity}-fidelity service exited with {s.proc.returncode}; "
                                   f"see {self.log_path}")

    def __exit__(self, *exc: object) -> None:
        for s in self.services:
            if s.proc.poll() is None:
                s.proc.send_signal(signal.SIGTERM)
        for s in self.services:
            try:
                s.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                s.proc.kill()
                s.proc.wait()
        if self._log is not None:
            self._log.close()
