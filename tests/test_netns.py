"""Many hosts on one machine: a campaign across Linux network namespaces, one host killed mid-run.

Five namespaces - a router, the low-fidelity host, two high-fidelity hosts, the learner -
joined by veth pairs to a bridge in the router's namespace, with addresses 10.77.0.0/24
that exist inside those namespaces only (every process binds or connects to them; nothing
is routed outside). The router is ``mfrl-sim router``; the services and the learner are
Zenoh clients of it. The learner runs the remote grid-world campaign; once it is under
way the high-fidelity host it uses is SIGKILLed; the other takes over, and the result
must equal the in-process run. Every namespace is deleted by name at the end (their veths
go with them), whatever happened. Skipped, with the reason, where namespaces cannot be
made (not root, no ``ip``, no permission).
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from netns_hosts import hosts_in_namespaces, in_ns, unavailable
from procs import REPO, spawn

from test_learner_remote import finish, in_process, same_search

SUBNET = "10.77.0"
ROUTER = f"tcp/{SUBNET}.1:7447"
HOSTS = ("rt", "low", "h1", "h2", "ln")  # router, low fidelity, two high fidelities, learner
ITERATIONS = 1500


@pytest.fixture
def namespaces():
    yield from made_namespaces(HOSTS)


def made_namespaces(hosts: tuple[str, ...]):
    reason = unavailable()
    if reason:
        pytest.skip(reason)
    with hosts_in_namespaces(hosts, SUBNET) as names:
        yield names


def py(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


@pytest.mark.slow
def test_a_campaign_across_five_hosts_survives_losing_a_high_fidelity_host(namespaces, tmp_path):
    ns = namespaces
    client = ("--mode", "client", "--connect", ROUTER)
    started = []

    def start(host: str, *cmd: str, ready: str | None = "mfrl-sim: "):
        sp = spawn(in_ns(ns[host], *cmd))
        started.append(sp)
        if ready:
            sp.wait_for_line(ready)
        return sp

    try:
        start("rt", *py("mfrl.services.cli", "router", "--listen", ROUTER))
        start("low", *py("mfrl.services.cli", "serve", "gridworld", "--fidelity", "low", "--instance", "n-low", *client))
        highs = {h: start(h, *py("mfrl.services.cli", "serve", "gridworld", "--fidelity", "high", "--instance",
                                  f"n-{h}", *client)) for h in ("h1", "h2")}
        out = tmp_path / "netns.json"
        learner = start("ln", *py("mfrl.learner", "run", str(REPO / "examples" / "gridworld-mf-remote.toml"),
                                  "--iterations", str(ITERATIONS), "--instance", "n-learner", "--quiet",
                                  "--wait-for-simulators", "60", "--json", str(out), *client), ready=None)

        def listing() -> dict[str, list[str]]:
            p = subprocess.run(in_ns(ns["low"], *py("mfrl.services.cli", "list", "--timeout", "3", *client)),
                               capture_output=True, text=True, timeout=60, cwd=REPO)
            return {row[3]: row for row in (line.split() for line in p.stdout.splitlines()[1:])}

        deadline = time.monotonic() + 120
        used = None
        while used is None:  # until the learner is well into its search on one high host (its first choice)
            assert learner.proc.poll() is None, learner.text
            assert time.monotonic() < deadline, "the learner never got going"
            rows = listing()
            used = next((h for h in ("h1", "h2") if f"n-{h}" in rows and rows[f"n-{h}"][4] != "-"
                         and int(rows[f"n-{h}"][4]) >= 50), None)
            time.sleep(0.3)
        other = "h2" if used == "h1" else "h1"
        assert "n-learner" in rows and rows[f"n-{other}"][1:3] == ["gridworld", "high"]  # every host reached the router
        highs[used].proc.kill()  # the high-fidelity host in use dies mid-run
        highs[used].proc.wait()
        assert finish(learner, 300) == 0, learner.text
        result = json.loads(out.read_text())
        rows = listing()
        assert f"n-{used}" not in rows and int(rows[f"n-{other}"][4]) > 0, rows  # the other took over
        assert result["iterations"] == ITERATIONS and result["error"] is None
        same_search(result, in_process(ITERATIONS))  # as if nothing had happened
    finally:
        for sp in reversed(started):
            sp.cleanup()


# -- a study on a Dask cluster across hosts (issue 21 item 4) -------------------------------------

CLUSTER_HOSTS = ("head", "low", "high", "w1", "w2")  # router + scheduler + the client, simulators, workers
SCHEDULER = f"tcp://{SUBNET}.1:8786"
CLUSTER_STUDY = """
[study]
name = "cluster"
seed = 5
trials = 3
iterations = 40
r_inc = [0.0, 5.0]
algorithms = ["sf", "mf"]
high_fidelity_delay_s = 0.01

[[fidelities]]
name = "low"
{low}

[[fidelities]]
name = "high"
{high}
"""


@pytest.fixture
def cluster_namespaces():
    yield from made_namespaces(CLUSTER_HOSTS)


@pytest.mark.slow
def test_a_study_on_a_dask_cluster_across_hosts_survives_losing_a_worker_host(cluster_namespaces, tmp_path):
    """A head (the Zenoh router, the Dask scheduler, ``mfrl-learner experiment --executor dask``), the
    two fidelities' services on hosts of their own, two worker hosts; once trials are being stored one
    worker host is SIGKILLed: the study completes on the other, every trial stored once, each equal to
    the in-process run of the same trial."""
    pytest.importorskip("distributed")
    from mfrl.learner.study.db import StudyDB
    from mfrl.learner.study.runner import enumerate_trials, load_study_config, run_trial

    ns = cluster_namespaces
    client = ("--mode", "client", "--connect", ROUTER)
    local = tmp_path / "local.toml"
    local.write_text(CLUSTER_STUDY.format(low='simulator = "gridworld"\noptions = { fidelity = "low" }',
                                          high='simulator = "gridworld"\noptions = { fidelity = "high" }'))
    remote = tmp_path / "remote.toml"
    remote.write_text(CLUSTER_STUDY.format(low='remote = { name = "gridworld", fidelity = "low", wait = 60 }',
                                           high='remote = { name = "gridworld", fidelity = "high", wait = 60 }')
                      + f'\n[zenoh]\nmode = "client"\nconnect = ["{ROUTER}"]\n')
    cfg = load_study_config(local)
    expected = {s.key: run_trial(cfg, s).comparable() for s in enumerate_trials(cfg)}
    started = []

    def start(host: str, *cmd: str, ready: str | None = None):
        if cmd[2].startswith("distributed."):  # Dask logs on stderr: one stream, the same process (exec)
            cmd = ("sh", "-c", f"DASK_TEMPORARY_DIRECTORY={tmp_path} exec " + " ".join(cmd) + " 2>&1")
        sp = spawn(in_ns(ns[host], *cmd))
        started.append(sp)
        if ready:
            sp.wait_for_line(ready, anywhere=True)  # (Dask's lines begin with a time)
        return sp

    try:
        start("head", *py("mfrl.services.cli", "router", "--listen", ROUTER), ready="mfrl-sim: ")
        start("head", *py("distributed.cli.dask_scheduler", "--host", f"{SUBNET}.1", "--port", "8786",
                          "--no-dashboard"), ready="Scheduler at")
        start("low", *py("mfrl.services.cli", "serve", "gridworld", "--fidelity", "low", "--instance", "c-low",
                         *client), ready="mfrl-sim: ")
        start("high", *py("mfrl.services.cli", "serve", "gridworld", "--fidelity", "high", "--instance", "c-high",
                          *client), ready="mfrl-sim: ")
        workers = {h: start(h, *py("distributed.cli.dask_worker", SCHEDULER, "--host", f"{SUBNET}.{k}",
                                   "--nworkers", "1", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                   "--local-directory", str(tmp_path / h)), ready="Registered to")
                   for k, h in ((4, "w1"), (5, "w2"))}
        db = tmp_path / "cluster.sqlite"
        experiment = start("head", *py("mfrl.learner", "experiment", str(remote), "--db", str(db), "--executor",
                                       "dask", "--address", SCHEDULER, "--quiet"))
        deadline = time.monotonic() + 180
        while True:  # until trials are being stored
            assert experiment.proc.poll() is None, experiment.text
            assert time.monotonic() < deadline, "no trial was stored"
            if db.exists():
                try:
                    with StudyDB(db) as d:
                        sid = d.studies()[0].study_id if d.studies() else None
                        done = sum(v == "done" for v in d.trial_status(sid).values()) if sid else 0
                except Exception:  # noqa: BLE001 - (the database is being created)
                    done = 0
                if done >= 2:
                    break
            time.sleep(0.2)
        assert done < len(expected), "the study ended before a worker could be lost; make it longer"
        workers["w1"].proc.kill()  # a worker host dies mid-study
        workers["w1"].proc.wait()
        assert finish(experiment, 300) == 0, experiment.text
        assert f"{len(expected)}/{len(expected)} trials done" in experiment.text, experiment.text
        with StudyDB(db) as d:
            assert d.integrity() == []
            sid = d.studies()[0].study_id
            assert sorted(t["trial_key"] for t in d.trials(sid)) == sorted(expected)  # each trial once
            for key, want in expected.items():
                got = d.read_trial(sid, key).comparable()
                assert {k: v for k, v in got.items() if k not in ("config", "versions")} == \
                    {k: v for k, v in want.items() if k not in ("config", "versions")}, key
    finally:
        for sp in reversed(started):
            sp.cleanup()
