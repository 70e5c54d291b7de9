"""Authenticated by default: one secret per user (or per run), Zenoh user/password from it.

What the installed eclipse-zenoh does with credentials is measured here, not assumed: a
session without the secret, or with another, reaches none of ours - whichever side
listens. The target: on the default one-host deployment (services and learner as
documented, the per-user secret created on first use) an impostor peer gets zero calls;
the same deployment with ``--no-auth`` hands it calls (so the test can fail).
"""
from __future__ import annotations

import json
import stat
import subprocess
import sys
import time

import pytest
import zenoh
from procs import REPO, endpoint, free_port, marked_env, mfrl_sim_command, spawn

from mfrl.protocol.errors import ConfigError
from mfrl.protocol.secret import ENV_VAR, USER, default_secret_path, ensure_secret, read_secret
from mfrl.protocol.zenoh_config import ZenohOptions, file_sets_security, open_session, zenoh_config


def _reaches(server: ZenohOptions, client: ZenohOptions) -> bool:
    """Whether ``client`` (connecting) and ``server`` (listening) open a session and a query crosses."""
    with open_session(server) as a:
        queryable = a.declare_queryable("h20/q", lambda q: q.reply("h20/q", b"yes"))
        try:
            with open_session(client) as b:
                deadline = time.monotonic() + 1.5
                while time.monotonic() < deadline:
                    if any(r.ok is not None for r in b.get("h20/q", timeout=0.5)):
                        return True
                    time.sleep(0.1)
                return False
        finally:
            queryable.undeclare()


@pytest.mark.slow
def test_zenoh_refuses_a_session_without_the_secret_whichever_side_listens(tmp_path):
    ours, other = str(tmp_path / "ours"), str(tmp_path / "other")
    ensure_secret(ours), ensure_secret(other)

    def side(listen: bool, **kw) -> ZenohOptions:
        ep = endpoint(port)
        return ZenohOptions(listen=(ep,), **kw) if listen else ZenohOptions(connect=(ep,), **kw)

    cases = [  # (listener's auth, connector's auth, reaches?)
        (dict(secret_file=ours), dict(secret_file=ours), True),
        (dict(secret_file=ours), dict(auth=False), False),  # an impostor connects to a service or the learner
        (dict(auth=False), dict(secret_file=ours), False),  # an impostor listens where ours connect
        (dict(secret_file=ours), dict(secret_file=other), False),  # another user's (or host's) secret
        (dict(secret_file=other), dict(secret_file=ours), False),
        (dict(auth=False), dict(auth=False), True),  # --no-auth on both: plain Zenoh
    ]
    for server, client, expected in cases:
        port = free_port()
        assert _reaches(side(True, **server), side(False, **client)) is expected, (server, client)


def test_the_per_user_secret_is_made_on_first_use_mode_0600(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    path = default_secret_path()
    assert path == tmp_path / "config" / "mfrl-falsify" / "secret" and not path.exists()
    first = ensure_secret()
    assert first.path == path and first.user == USER and len(first.password) == 64
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    assert ensure_secret() == first  # made once, then read
    assert [p.name for p in path.parent.iterdir()] == ["secret"]  # no temporary file left
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "elsewhere"))
    assert default_secret_path() == tmp_path / "elsewhere"


def test_a_secret_file_others_can_read_or_of_another_shape_is_refused(tmp_path):
    path = tmp_path / "secret"
    ensure_secret(path)
    path.chmod(0o640)
    with pytest.raises(ConfigError, match=r"open to other users \(mode 0640\).*chmod 600"):
        read_secret(path)
    path.write_text("no colon here\n")
    path.chmod(0o600)
    with pytest.raises(ConfigError, match="one line USER:PASSWORD"):
        read_secret(path)
    with pytest.raises(ConfigError, match="cannot read the secret file"):
        read_secret(tmp_path / "missing")
    with pytest.raises(ConfigError, match="contradict"):
        zenoh_config(ZenohOptions(auth=False, secret_file=str(path)))


def test_a_config_file_with_its_own_security_is_used_as_it_is(tmp_path):
    secure = REPO / "examples" / "secure"
    for name in ("service.json5", "learner.json5"):
        conf = zenoh.Config.from_file(str(secure / name))
        assert file_sets_security(conf), name
        built = json.loads(zenoh_config(ZenohOptions(config_file=str(secure / name))).get_json("transport/auth/usrpwd"))
        assert built["user"] in ("mfrl-sim", "learner"), name  # the file's own credentials, not the secret's
    plain = tmp_path / "plain.json5"
    plain.write_text('{ mode: "peer" }')
    assert not file_sets_security(zenoh.Config.from_file(str(plain)))
    built = json.loads(zenoh_config(ZenohOptions(config_file=str(plain))).get_json("transport/auth/usrpwd"))
    assert built == read_secret(default_secret_path()).usrpwd()  # a file without security: the secret
    acl = tmp_path / "acl.json5"
    acl.write_text('{ access_control: { enabled: true, default_permission: "deny" } }')
    assert file_sets_security(zenoh.Config.from_file(str(acl)))
    assert json.loads(zenoh_config(ZenohOptions(auth=False)).get_json("transport/auth/usrpwd")) == {
        "user": None, "password": None, "dictionary_file": None}


def test_a_wildcard_listen_is_warned_about(caplog):
    zenoh_config(ZenohOptions(listen=("tcp/0.0.0.0:7999",)))
    assert "listening on every interface (tcp/0.0.0.0:7999)" in caplog.text
    caplog.clear()
    zenoh_config(ZenohOptions(listen=("tcp/127.0.0.1:7999",)))
    assert "every interface" not in caplog.text


CAMPAIGN = ["--seed", "0", "--iterations", "150", "--quiet"]


def _deployment(tmp_path, auth: bool) -> tuple[int, dict, str]:
    """The README's one-host deployment (two services, the learner), plus an impostor connected to
    all three; returns the impostor's calls, the learner's result and its stderr."""
    env = marked_env()  # (secret_env: a fresh user, whose secret is made on first use)
    flag = [] if auth else ["--no-auth"]
    ports = [free_port() for _ in range(3)]
    services = []
    impostor = None
    try:
        for fidelity, port in zip(("low", "high"), ports):
            sp = spawn([*mfrl_sim_command(), "serve", "gridworld", "--fidelity", fidelity, "--instance",
                        f"real-{fidelity}", "--listen", endpoint(port), *flag], port)
            services.append(sp)
        for sp in services:
            sp.wait_for_line("mfrl-sim: serving")
        impostor = spawn([sys.executable, str(REPO / "tests" / "impostor.py"),
                          *(a for p in ports for a in ("--connect", endpoint(p)))])
        impostor.wait_for_line("impostor: serving")
        if not auth:
            deadline = time.monotonic() + 20
            while "impostor: peers 2" not in impostor.text and time.monotonic() < deadline:
                time.sleep(0.1)
        out = tmp_path / f"result-{auth}.json"
        p = subprocess.run([sys.executable, "-m", "mfrl.learner", "run", "examples/gridworld-mf-remote.toml",
                            *CAMPAIGN, "--connect", endpoint(ports[0]), "--connect", endpoint(ports[1]),
                            "--listen", endpoint(ports[2]), "--json", str(out), *flag],
                           cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
        impostor.proc.terminate()
        calls_line = impostor.wait_for_line("impostor: calls", timeout=30)
        assert p.returncode == 0, p.stderr
        return int(calls_line.split()[-1]), json.loads(out.read_text()), impostor.text
    finally:
        for sp in [*services, *([impostor] if impostor else [])]:
            sp.cleanup()


@pytest.fixture
def secret_env(tmp_path, monkeypatch):
    """spawn() takes os.environ: point the children at a fresh user's config, no run secret."""
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "home-config"))
    return tmp_path / "home-config" / "mfrl-falsify" / "secret"


@pytest.mark.slow
def test_an_impostor_peer_gets_no_call_of_the_default_deployment(tmp_path, secret_env):
    calls, result, impostor_log = _deployment(tmp_path, auth=True)
    assert calls == 0, impostor_log
    assert "impostor: peers 0" in impostor_log and "impostor: peers 1" not in impostor_log
    assert secret_env.exists() and stat.S_IMODE(secret_env.stat().st_mode) == 0o600  # made on first use
    # the same campaign in-process: the result is the real simulators', nothing forged in it
    local = tmp_path / "local.json"
    subprocess.run([sys.executable, "-m", "mfrl.learner", "run", "examples/gridworld-mf.toml", *CAMPAIGN,
                    "--json", str(local)], cwd=REPO, env=marked_env(), check=True, capture_output=True, timeout=300)
    expected = json.loads(local.read_text())
    for key in ("samples", "failures", "plausibility_samples", "first_failure_high_fidelity_samples"):
        assert result[key] == expected[key], key


@pytest.mark.slow
def test_without_authentication_the_same_impostor_gets_calls(tmp_path, secret_env):
    calls, result, impostor_log = _deployment(tmp_path, auth=False)
    assert calls > 0, impostor_log  # what the default prevents: a forger answering the high fidelity
    assert not secret_env.exists()  # --no-auth makes no secret


@pytest.mark.slow
def test_the_quick_setup_of_docs_security_md_through_a_router_and_a_refused_stranger(tmp_path, secret_env):
    """docs/security.md's shared-secret deployment, on loopback: `mfrl-sim secret FILE`, a router,
    a service and the learner as clients naming the file; a learner with its own secret is refused
    with the documented hint (exit 3)."""
    shared = tmp_path / "campaign.secret"
    p = subprocess.run([*mfrl_sim_command(), "secret", str(shared)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == str(shared) and stat.S_IMODE(shared.stat().st_mode) == 0o600
    port = free_port()
    router = spawn([*mfrl_sim_command(), "router", "--listen", endpoint(port), "--secret-file", str(shared)], port)
    service = None
    try:
        router.wait_for_line("mfrl-sim: router running")  # (a client that finds no router exits at once)
        service = spawn([*mfrl_sim_command(), "serve", "gridworld", "--fidelity", "high", "--instance", "shared",
                         "--mode", "client", "--connect", endpoint(port), "--secret-file", str(shared)])
        service.wait_for_line("mfrl-sim: serving")
        cfg = tmp_path / "sf.toml"
        cfg.write_text('algorithm = "sf"\niterations = 20\ninitial_state = [0, 0, 3, 0]\n[[fidelities]]\nname = "high"\n'
                       'remote = { name = "gridworld", fidelity = "high", wait = 5, retry_for = 0 }\n')
        run = [sys.executable, "-m", "mfrl.learner", "run", str(cfg), "--quiet", "--mode", "client",
               "--connect", endpoint(port), "--json", str(tmp_path / "r.json")]
        ok = subprocess.run([*run, "--secret-file", str(shared)], cwd=REPO, env=marked_env(), capture_output=True,
                            text=True, timeout=300)
        assert ok.returncode == 0 and json.loads((tmp_path / "r.json").read_text())["samples"]["high"] > 0, ok.stderr
        stranger = subprocess.run(run, cwd=REPO, env=marked_env(), capture_output=True, text=True, timeout=300)
        assert stranger.returncode == 3, stranger.stderr  # its own per-user secret: the router refuses it
        assert "both sides need the same secret file" in stranger.stderr and "docs/security.md" in stranger.stderr
    finally:
        if service is not None:
            service.cleanup()
        router.cleanup()
