"""End to end in-process: the examples, determinism, the command line and its errors."""
import json
import os
import subprocess
import sys

import pytest

from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.config import load_config, parse_config, with_overrides
from mfrl.protocol.errors import ConfigError


def run(repo, name, **overrides):
    cfg = with_overrides(load_config(repo / "examples" / f"gridworld-{name}.toml"), **overrides)
    return run_campaign(cfg, build_simulators(cfg))


def test_examples_find_confirmed_failures_and_mf_needs_fewer_high_fidelity_samples(repo):
    sf, mf = run(repo, "sf"), run(repo, "mf")
    assert sf.iterations == mf.iterations == 1000
    assert sf.initial_state == mf.initial_state
    assert sf.failures and mf.failures
    assert sf.first_failure_high_fidelity_samples is not None
    assert mf.first_failure_high_fidelity_samples < sf.first_failure_high_fidelity_samples
    # every failure scenario ends in a failure step and starts from the initial state
    for res in (sf, mf):
        for f in res.scenarios:
            assert f.steps[0].state == res.initial_state and f.steps[-1].failure
        for f in res.failures:  # and every confirmed failure is one of high fidelity's own
            assert f.witness.steps[0].state == res.initial_state and f.witness.steps[-1].failure
            assert {s.fidelity for s in f.witness.steps} == {"high"}
    # MF also takes fewer high-fidelity samples over the whole search
    assert mf.samples["high"] + mf.plausibility_samples < sf.samples["high"]


@pytest.mark.slow
def test_same_config_and_seed_give_identical_results(repo):
    a, b = run(repo, "mf", iterations=300), run(repo, "mf", iterations=300)
    assert a.comparable() == b.comparable()
    c = run(repo, "mf", iterations=300, seed=5)
    assert c.config["seed"] == 5 and a.config["seed"] == 0


def test_result_records_config_and_versions(repo):
    res = run(repo, "sf", iterations=5, r_inc=2.0)
    assert res.config["learner"]["r_inc"] == 2.0 and res.config["iterations"] == 5
    assert res.versions["numpy"] and res.versions["mfrl-falsify"] != "not installed"
    d = res.to_dict()
    for key in ("algorithm", "iterations", "seed", "samples", "plausibility_samples", "failures",
                "first_failure_high_fidelity_samples", "config", "versions"):
        assert key in d
    assert len(d["log"]) == 5 and d["log"][-1]["samples"] == d["samples"]


BASE = {"algorithm": "sf", "fidelities": [{"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}]}


@pytest.mark.parametrize("patch, message", [
    ({"learner": {"gama": 0.9}}, "unknown config key 'learner.gama'"),
    ({"iteration": 3}, "unknown config key 'iteration'"),
    ({"iterations": "many"}, "Expected `int`, got `str` (at config key 'iterations')"),
    ({"learner": {"m_known": 2.5}}, "at config key 'learner.m_known'"),
    ({"learner": {"gamma": 1.5}}, "gamma must be in (0, 1)"),
    ({"algorithm": "mf"}, "needs at least two fidelities"),
    ({"algorithm": "bogus"}, "at config key 'algorithm'"),
    ({"fidelities": [{"name": "high", "simulator": "gridworld", "option": {}}]}, "unknown config key 'fidelities[0].option'"),
])
def test_bad_config_keys_are_rejected_by_name(patch, message):
    with pytest.raises(ConfigError) as e:
        parse_config({**BASE, **patch})
    assert message in str(e.value)


def test_bad_simulator_options_and_initial_state_are_reported(repo):
    cfg = parse_config({**BASE, "fidelities": [{"name": "high", "simulator": "gridworld", "options": {"sise": 4}}]})
    with pytest.raises(ConfigError, match="sise"):
        build_simulators(cfg)
    cfg = parse_config({**BASE, "initial_state": [9, 9, 9, 9]})
    with pytest.raises(ConfigError, match="initial_state"):
        run_campaign(cfg, build_simulators(cfg))
    with pytest.raises(ConfigError, match="unknown simulator 'nope'"):
        build_simulators(parse_config({**BASE, "fidelities": [{"name": "x", "simulator": "nope"}]}))


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "mfrl.learner", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.slow
def test_cli_run_overrides_and_writes_json(repo, tmp_path):
    out = tmp_path / "r.json"
    p = cli("run", str(repo / "examples/gridworld-mf.toml"), "--iterations", "50", "--seed", "3",
            "--r-inc", "1", "--json", str(out), "--quiet", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "failure scenarios found:" in p.stdout and str(out) in p.stdout
    d = json.loads(out.read_text())
    assert d["iterations"] == 50 and d["seed"] == 3 and d["config"]["learner"]["r_inc"] == 1.0
    assert set(d["samples"]) == {"low", "high"}
    for f in d["scenarios"]:
        assert isinstance(f["confirmed"], bool) and f["steps"] and f["first_found_at_iteration"] >= 1
    for f in d["failures"]:
        assert f["witness"]["steps"] and f["witness"]["steps"][-1]["failure"] is True


@pytest.mark.slow
def test_cli_config_error_names_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('algorithm = "sf"\nitertions = 5\n[[fidelities]]\nname = "high"\nsimulator = "gridworld"\n')
    p = cli("run", str(bad), cwd=tmp_path)
    assert p.returncode == 2
    assert "unknown config key 'itertions'" in p.stderr
    p = cli("run", str(tmp_path / "missing.toml"), cwd=tmp_path)
    assert p.returncode == 2 and "does not exist" in p.stderr


def test_installed_as_one_namespace(tmp_path):
    code = ("import importlib.util, mfrl.learner, mfrl.services, mfrl.protocol;"
            "print([importlib.util.find_spec(m) is None for m in ('learner', 'services', 'protocol')])")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[True, True, True]"
