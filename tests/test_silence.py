"""Silence explained: no reply from a live instance is not "no live instance"."""
from __future__ import annotations

import pytest

from mfrl.protocol.client import RemoteSimulator, RetryingSimulator
from mfrl.protocol.errors import SimulatorSilent, SimulatorUnavailable


def test_a_live_instance_whose_handler_gives_no_answer_is_named_as_such(start_foreign_sim, zenoh_session):
    sp = start_foreign_sim("--silent", "sample", "--instance", "mute")
    session = zenoh_session(sp.endpoint)
    # a generous timeout while the instance answers (a loaded machine may be slow), a short one
    # only for the query its handler never answers
    sim = RemoteSimulator(session, "corridor", "high", timeout=30.0)
    assert sim.reset(1) is not None  # the other operations answer
    sim.timeout = 5.0
    with pytest.raises(SimulatorSilent) as e:
        sim.sample((0,), 0, 1)
    text = str(e.value)
    assert "corridor/high/mute is alive" in text and "no reply to 'sample'" in text
    assert "exception" in text and "error reply" in text and "no live instance" not in text
    assert not isinstance(e.value, SimulatorUnavailable)  # so it is not retried in vain
    retrying = RetryingSimulator(lambda: RemoteSimulator(session, "corridor", "high", timeout=5.0), retry_for=30)
    with pytest.raises(SimulatorSilent):
        retrying.sample((0,), 0, 1)
    assert retrying.retries == 0


def test_a_killed_instance_is_still_no_live_instance(start_foreign_sim, zenoh_session):
    sp = start_foreign_sim("--instance", "gone")
    session = zenoh_session(sp.endpoint)
    sim = RemoteSimulator(session, "corridor", "high", timeout=30.0)
    assert sim.reset(1) is not None
    sp.proc.kill()
    sp.proc.wait(30)
    with pytest.raises(SimulatorUnavailable, match="no live instance"):
        sim.sample((0,), 0, 1)
