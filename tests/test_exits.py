"""Every way out of `mfrl-learner run` writes the result and exits with the documented code.

The codes come from one mapping (mfrl.protocol.commands); configuration errors - of the file,
a plug-in, a plug-in's or Gymnasium's options - exit 2 naming the config key, never 3.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol import commands as exits
from mfrl.protocol.errors import (ConfigError, InvalidRequest, MfrlError, ProtocolError, SimulatorError,
                                  SimulatorTimeout, SimulatorUnavailable)
from mfrl.services.gridworld import GridWorld


class RejectsEverything(GridWorld):
    """A high fidelity that rejects every state it is asked about (as if low produced nonsense)."""

    def __init__(self) -> None:
        super().__init__("high")
        self.calls = 0

    def sample(self, state, action, seed):
        self.calls += 1
        raise InvalidRequest(f"gridworld/high: state {state} rejected")


def test_one_mapping_gives_every_error_its_documented_code():
    assert exits.exit_code(None) == 0
    assert exits.exit_code(ConfigError("x")) == 2
    for e in (SimulatorError("x"), InvalidRequest("x"), ProtocolError("x"), SimulatorUnavailable("x"),
              SimulatorTimeout("x"), MfrlError("x", code="some_remote_code")):
        assert exits.exit_code(e) == 3, e
    assert exits.exit_code(RuntimeError("bug")) == 1
    assert exits.exit_code_of_code("config") == 2 and exits.exit_code_of_code("timeout") == 3
    assert set(exits.EXIT_CODES) == {0, 1, 2, 3, 4, 5, 130, 141}  # 4, 5: `mfrl-learner result` only


def test_simulator_error_inside_a_plausibility_check_keeps_the_failure_found():
    high = RejectsEverything()
    # m_known high: the learner stays in low until it finds a failure, which must then be checked in high
    learner = MFRLFalsify([GridWorld("low"), high], ["low", "high"], LearnerSettings(m_known=10_000), seed=0)
    result = learner.search((0, 0, 3, 0), 200)
    assert result.stopped_early and result.error_code == "invalid_request"
    assert "InvalidRequest" in result.error and "rejected" in result.error
    assert high.calls == 1 and result.samples["high"] == 0  # the error came from the check
    assert len(result.scenarios) == 1 and result.failures == []
    found = result.scenarios[0]
    assert found.unchecked is True and found.confirmed is False
    assert found.unconfirmed_steps == list(range(len(found.steps)))  # every step undecided
    assert result.to_dict()["scenarios"][0]["unchecked"] is True


def test_an_internal_error_in_planning_is_kept_in_the_result(monkeypatch):
    learner = MFRLFalsify([GridWorld("low"), GridWorld("high")], ["low", "high"], LearnerSettings(), seed=0)
    calls = {"n": 0}
    plan = learner.plan

    def failing_plan(d):
        calls["n"] += 1
        if calls["n"] > 3:
            raise FloatingPointError("boom")
        return plan(d)

    monkeypatch.setattr(learner, "plan", failing_plan)
    result = learner.search((0, 0, 3, 0), 500)
    assert result.stopped_early and result.error_code == "internal" and "FloatingPointError" in result.error
    assert exits.exit_code_of_code(result.error_code) == 1


def cli(*args: str, cwd, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mfrl.learner", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env={**os.environ, **(env or {})})


def config(tmp_path, high: str, iterations: int = 50) -> str:
    path = tmp_path / "c.toml"
    path.write_text(textwrap.dedent(f"""\
        algorithm = "mf"
        iterations = {iterations}
        initial_state = [0, 0, 3, 0]
        [[fidelities]]
        name = "low"
        simulator = "gridworld"
        options = {{ fidelity = "low" }}
        [[fidelities]]
        name = "high"
        {high}
        [output]
        json = "{tmp_path / 'out.json'}"
        """))
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize("high,key,words", [
    ('simulator = "gridworld"\noptions = { fidelity = "high", sise = 4 }', "fidelities[1].options", "sise"),
    ('simulator = "no_such_module_xyz:Sim"', "fidelities[1].simulator", "cannot import"),
    ('simulator = "gym"\noptions = { env_id = "FrozenLake-v1", mode = "set_state" }', "fidelities[1].options",
     "mode"),
    ('simulator = "gym"\noptions = { env_id = "FrozenLake-v1", failure = { no_such_field = 1 } }',
     "fidelities[1].options", "failure"),
])
def test_configuration_errors_exit_2_naming_the_key_and_write_the_result(tmp_path, high, key, words):
    p = cli("run", config(tmp_path, high), "--quiet", cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert key in p.stderr and words in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    d = json.loads((tmp_path / "out.json").read_text())
    assert d["error_code"] == "config" and key in d["error"] and d["iterations"] == 0


def test_a_plugin_whose_module_fails_to_import_is_a_configuration_error(tmp_path):
    (tmp_path / "broken_plugin.py").write_text("raise RuntimeError('half-installed dependency')\n")
    p = cli("run", config(tmp_path, 'simulator = "broken_plugin:Sim"'), "--quiet", cwd=tmp_path,
            env={"PYTHONPATH": str(tmp_path)})
    assert p.returncode == 2, p.stderr
    assert "fidelities[1].simulator" in p.stderr and "half-installed dependency" in p.stderr


def test_a_simulator_error_exits_3_with_the_result_so_far(tmp_path):
    (tmp_path / "dying_plugin.py").write_text(textwrap.dedent("""\
        from mfrl.protocol.errors import SimulatorError
        from mfrl.services.gridworld import GridWorld

        class Dying(GridWorld):
            def __init__(self):
                super().__init__("high")
                self.n = 0

            def sample(self, state, action, seed):
                self.n += 1
                if self.n > 300:
                    raise SimulatorError("the licence server went away")
                return super().sample(state, action, seed)
        """))
    p = cli("run", config(tmp_path, 'simulator = "dying_plugin:Dying"', iterations=1000), "--quiet", cwd=tmp_path,
            env={"PYTHONPATH": str(tmp_path)})
    assert p.returncode == 3, p.stderr
    assert "licence server" in p.stderr and "Traceback" not in p.stderr
    d = json.loads((tmp_path / "out.json").read_text())
    assert d["error_code"] == "simulator" and d["stopped_early"] and 0 < d["iterations"] < 1000
    assert d["n_failures"] >= 1 and d["samples"]["high"] + d["plausibility_samples"] == 300
