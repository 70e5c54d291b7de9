"""The learner waits for services that are still starting, and says so (issue 19).

A service declares its liveliness token once its simulator is built - its readiness signal -
and building one can take tens of seconds; the learner started first must wait (default
120 s) and show that it waits, not exit with SimulatorUnavailable after a few seconds.
"""
from __future__ import annotations

import json
import sys
import time

import pytest
from procs import REPO, endpoint, free_port, spawn

from mfrl.learner.campaign.config import DEFAULT_WAIT_S

REMOTE = REPO / "examples" / "gridworld-mf-remote.toml"


def wait_for_text(sp, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in sp.text:
        assert sp.proc.poll() is None, f"the learner exited ({sp.proc.returncode}) before printing {text!r}:\n{sp.text}"
        assert time.monotonic() < deadline, f"no {text!r} within {timeout} s:\n{sp.text}"
        time.sleep(0.1)


@pytest.mark.slow
def test_a_learner_started_first_waits_for_the_services_and_says_so(start_service, tmp_path):
    port = free_port()
    out = tmp_path / "r.json"
    # no --wait-for-simulators: the config's remotes do not set `wait` either, so the default applies
    sp = spawn([sys.executable, "-m", "mfrl.learner", "run", str(REMOTE), "--iterations", "20", "--json", str(out),
                "--listen", endpoint(port)])
    try:
        # the second report comes 10 s into the wait: past the old default of 10 s
        wait_for_text(sp, "waiting for simulator gridworld/low (10 s", 90)
        for fidelity in ("low", "high"):
            start_service("gridworld", "--fidelity", fidelity, "--connect", endpoint(port), listen=False)
        assert sp.proc.wait(120) == 0, sp.text
    finally:
        if sp.proc.poll() is None:
            sp.proc.kill()
        sp.proc.wait(30)
    time.sleep(0.2)  # let the readers drain
    assert f"of at most {DEFAULT_WAIT_S:g} s" in sp.text
    assert json.loads(out.read_text())["iterations"] == 20
