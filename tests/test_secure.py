"""Secure when asked: the examples/secure setup (mutual TLS, user/password, access list) works,
and every refusal is refused - and explained as a possible refusal, not only "no live instance".

Secure by default: no session listens beyond loopback unless told, with or without a file.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest
from procs import REPO, free_port, marked_env

from mfrl.protocol.zenoh_config import ZenohOptions, zenoh_config

SECURE = REPO / "examples" / "secure"
CORRIDOR = '''algorithm = "sf"
iterations = 30
initial_state = [0, 0, 3, 0]
[[fidelities]]
name = "high"
remote = {{ name = "gridworld", fidelity = "high", wait = 4, retry_for = 0 }}
[output]
json = "{out}"
'''


def listen(options: ZenohOptions) -> object:
    return json.loads(zenoh_config(options).get_json("listen/endpoints"))


def test_no_session_listens_beyond_loopback_unless_told(tmp_path):
    bare = tmp_path / "bare.json5"
    bare.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    assert listen(ZenohOptions()) == []
    assert listen(ZenohOptions(config_file=str(bare))) == []  # a file without `listen`: still nowhere
    assert listen(ZenohOptions(config_file=str(bare), default_listen=("tcp/127.0.0.1:0",))) == ["tcp/127.0.0.1:0"]
    assert listen(ZenohOptions(mode="router")) == ["tcp/127.0.0.1:7447"]
    router_file = tmp_path / "router.json5"
    router_file.write_text('{ mode: "router" }')
    assert listen(ZenohOptions(config_file=str(router_file))) == ["tcp/127.0.0.1:7447"]
    assert json.loads(zenoh_config(ZenohOptions(config_file=str(bare))).get_json("scouting/multicast/enabled")) is False
    # explicit choices are kept: the option, or the file's own `listen`
    wide = tmp_path / "wide.json5"
    wide.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7999"] } }')
    assert listen(ZenohOptions(config_file=str(wide))) == ["tcp/0.0.0.0:7999"]
    assert listen(ZenohOptions(listen=("tcp/0.0.0.0:7998",))) == ["tcp/0.0.0.0:7998"]


@pytest.fixture
def secure(tmp_path):
    """examples/secure with fresh certificates in tmp_path and a free port (paths rewritten)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the certificates")
    certs = tmp_path / "certs"
    subprocess.run(["sh", str(SECURE / "make-certs.sh"), str(certs)], check=True, capture_output=True, timeout=60)
    port = free_port()
    out = {}
    for name in ("service.json5", "learner.json5", "credentials.txt"):
        text = (SECURE / name).read_text()
        text = text.replace("examples/secure/certs/", f"{certs}/").replace(
            "examples/secure/credentials.txt", str(tmp_path / "credentials.txt")).replace("7460", str(port)).replace(
            "7461", str(free_port()) if name == "learner.json5" else "7461")
        (tmp_path / name).write_text(text)
        out[name] = tmp_path / name
    learner = out["learner.json5"].read_text()
    variants = {
        "wrong-password": learner.replace('password: "change-me-learner-password"', 'password: "guessed"'),
        "plain-tcp": learner.replace(f"tls/127.0.0.1:{port}", f"tcp/127.0.0.1:{port}"),
        "denied-by-acl": learner.replace('user: "learner", password: "change-me-learner-password"',
                                         'user: "guest", password: "change-me-guest-password"'),
    }
    for name, text in variants.items():
        assert text != learner, name
        (tmp_path / f"{name}.json5").write_text(text)
        out[name] = tmp_path / f"{name}.json5"
    return out


def run_learner(tmp_path, zenoh_file, tag: str) -> tuple[subprocess.CompletedProcess, dict]:
    result = tmp_path / f"{tag}.json"
    cfg = tmp_path / f"{tag}.toml"
    cfg.write_text(CORRIDOR.format(out=result))
    p = subprocess.run([sys.executable, "-m", "mfrl.learner", "run", str(cfg), "--quiet", "--zenoh-config",
                        str(zenoh_file)], capture_output=True, text=True, timeout=180, env=marked_env())
    return p, json.loads(result.read_text())


@pytest.mark.slow
def test_tls_password_and_access_list_admit_the_learner_and_refuse_everyone_else(secure, start_service, tmp_path):
    start_service("gridworld", "--fidelity", "high", "--instance", "secure", "--zenoh-config",
                  str(secure["service.json5"]), listen=False)
    p, result = run_learner(tmp_path, secure["learner.json5"], "ok")
    assert p.returncode == 0, p.stderr
    assert result["error"] is None and result["samples"]["high"] > 0
    for refused in ("wrong-password", "plain-tcp", "denied-by-acl"):
        p, result = run_learner(tmp_path, secure[refused], refused)
        assert p.returncode == 3, (refused, p.stderr)
        assert result["error_code"] == "unavailable" and result["iterations"] == 0, refused
        assert "no live instance" in p.stderr, refused
        assert "may be refusing" in p.stderr and "credentials, TLS, access list" in p.stderr, (refused, p.stderr)


def documented_commands(path) -> list[str]:
    """The commands a config's header comment prints under "From the repository root:"."""
    lines = path.read_text().splitlines()
    start = lines.index("# From the repository root:") + 1
    commands = []
    for line in lines[start:]:
        if not line.startswith("#   "):
            break
        commands.append(line[4:].strip())
    return commands


@pytest.mark.slow
def test_the_secure_example_runs_both_fidelities_as_printed(start_service, tmp_path):
    """examples/secure/gridworld-mf-secure.toml's commands, in a copy of examples/secure whose
    paths are absolute and whose two ports are free ones: the campaign reaches both services
    over mutual TLS with its password and finds what the in-process run finds."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the certificates")
    from test_learner_remote import in_process, same_search
    from procs import mfrl_sim_command

    copy = tmp_path / "examples" / "secure"
    shutil.copytree(SECURE, copy, ignore=shutil.ignore_patterns("certs"))
    ports = {"7460": str(free_port()), "7461": str(free_port())}

    def rewrite(text: str) -> str:
        text = text.replace("examples/secure/", f"{copy}/")
        for old, new in ports.items():
            text = text.replace(old, new)
        return text

    for f in copy.iterdir():
        if f.suffix in (".json5", ".toml"):
            f.write_text(rewrite(f.read_text()))
    commands = [rewrite(c) for c in documented_commands(SECURE / "gridworld-mf-secure.toml")]
    assert len(commands) == 4 and commands[0].endswith("make-certs.sh"), commands
    subprocess.run(["sh", commands[0]], check=True, capture_output=True, timeout=60)
    for command in commands[1:3]:
        argv = command.rstrip("&").split()
        assert argv[:2] == ["mfrl-sim", "serve"], command
        start_service(*argv[2:], listen=False, command=[*mfrl_sim_command(), "serve"])
    argv = commands[3].split()
    assert argv[:2] == ["mfrl-learner", "run"], commands[3]
    p = subprocess.run([sys.executable, "-m", "mfrl.learner", "run", *argv[2:], "--iterations", "60", "--quiet"],
                       capture_output=True, text=True, timeout=300, env=marked_env(), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    result = json.loads((tmp_path / "results" / "gridworld-mf-secure.json").read_text())
    assert result["error"] is None and result["samples"]["low"] > 0
    # both services answered (the high fidelity's first sample comes later than 60 iterations)
    assert [(s["fidelity"], s["description"] != "") for s in result["simulators"]] == [("low", True), ("high", True)]
    same_search(result, in_process(60))
