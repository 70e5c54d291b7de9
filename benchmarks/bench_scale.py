#!/usr/bin/env python3
"""Scaling: a study against N high-fidelity service instances that cost 20 ms per sample.

    python benchmarks/bench_scale.py [--instances 1,2,4,8] [--workers 8] [--trials 64] [--iterations 6]

For each N, N ``mfrl-sim serve gridworld --fidelity high --delay-ms 20`` processes serve
the high fidelity (a name of their own per N, so one N's instances never serve another's
study), and the same trials of a study (SF, the high fidelity only, so every sample of a
trial costs the 20 ms; ``[zenoh] connect`` to the N services) run in one pool of
``--workers`` warm worker processes, each trial in its own Zenoh session, exactly as
``mfrl-learner experiment`` runs them (``runner.run_trial`` with the worker slots). The
figures: high-fidelity samples per second (samples of all trials / wall time of the N's
trials, each worker's session opened before the clock starts) and trials per minute,
against N. Reference: N = 1 in the same run. Target: at
least 0.8 x N times the one-instance throughput, up to N = 8 (the delay is sleep, so two
cores do not limit it). Every trial's result must equal the in-process trial's; the
services' own counts (the ``stats`` operation) show how the samples were spread.
Exit status 1 if a target or an equality fails. This is a benchmark, never a test.

    python benchmarks/bench_scale.py --part independent [--rounds 5] [--budget 600]
    python benchmarks/bench_scale.py --part cluster [--hosts 3] [--trials 64] [--iterations 6]   # root

Independent callers (issue 21 item 1): two ``mfrl-learner run`` processes (SF campaigns on the
high fidelity, seeds 1 and 2, ``--budget`` HF samples each) started at once against the same two
``--delay-ms 20`` instances, which neither is told to share; each round with fresh services and
fresh learner sessions. Figure: the samples each instance served (its ``stats``) and the less
used one's share of the other's. Target: at least 30% in every round. The reference is what
main did before: every learner started on the first instance in sorted order and stayed there
while it answered (the issue's measurement: 42 against 1 CPU ticks).

    python benchmarks/bench_scale.py --part campaign [--instances 1,2,4,8] [--seeds 0,1,2] [--domains gridworld]

Concurrent search within one campaign (issue 21 item 2): one MF campaign (the paper's profile, as
examples/gridworld-mf-remote.toml; the crossing: examples/crossing/crossing-mf.toml) whose high
fidelity is N ``--delay-ms 20`` instances and whose lower fidelities are in-process, with
``workers = N`` and an HF budget of ``--hf-budget`` (2,000) samples, for N = 1, 2, 4, 8. Figures per
N: the search's wall time (its own, ``wall_time_s``) summed over the seeds and the speed-up against
N = 1 in the same run; the mean HF samples to the first confirmed failure and the mean distinct
confirmed failures. Targets: a speed-up of at least 0.7 N; HF samples to the first failure at most
15% above N = 1's, distinct failures at least 85% of N = 1's. Every remote result must equal the
in-process run with the same seed and N, and the services' stats show the spread. The issue asks
for 10 seeds and both domains: ``--seeds 0,1,2,3,4,5,6,7,8,9 --domains gridworld,crossing`` (about
40 minutes); the default, 3 seeds of the grid world, takes about 5 minutes. The first failure's
ratio to N = 1's comes with a 90% paired bootstrap interval over the seeds: the figure is
heavy-tailed, and 10 seeds' mean of it moves by more than the tolerance from one seed set to
another. ``--quality-seeds K`` adds the quality figures of seeds 0..K-1 run in-process (a timed
run equals its in-process run, so they are the remote runs' figures; about 5 minutes for 100
seeds of both domains). ``--domains gridworld-episodic`` is the grid world whose high fidelity is
episodic (``mfrl-sim serve gridworld --episodic``): with ``workers = N`` the learner holds N
connections, one per slot, and the slots' episode steps, replays and checks run at once
(recorded on its own: ``--domains gridworld-episodic --record`` writes bench_scale_campaign_episodic.md).

    python benchmarks/bench_scale.py --part profile [--instances 1,2,4,8] [--seeds 0,1,2] [--domains gridworld]

Where a campaign's wall time goes (the same campaigns as ``--part campaign``, not a target): the
high fidelity's calls timed by who made them - the search, the plausibility checks, the queued
checks drawn in the background, the reproduction re-runs - with their round trips, samples per
round trip and milliseconds per round trip; the rest of the wall time is the learner's own work
(planning, learning, the in-process lower fidelities) and its waits for checks in the background
(whose calls overlap that work, so they are not part of the sum). With ``workers = N`` the search's
batches are counted by size: a batch below N leaves instances idle. What a target of ``--part campaign`` would need is read from these: the wall time
of N = 1 over the one at N, against the round trips and the learner's time at each.

A study on a Dask cluster across hosts (issue 21 items 4-5; root, for the network namespaces of
tests/netns_hosts.py): a head (the Zenoh router, the Dask scheduler, ``mfrl-learner experiment
--executor dask``) and ``--hosts`` worker hosts, each one Dask worker of one thread and one
high-fidelity instance at 20 ms a sample. The same trials with one worker host (the reference,
in the same run), then all of them; every stored trial must equal the in-process one. Target:
at least 2.4x the one-host throughput (HF samples per second of the study's own wall time).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from mfrl.learner.campaign.embedded import free_loopback_port
from mfrl.learner.study.runner import _worker_init, enumerate_trials, parse_study_config, run_trial
from mfrl.protocol.keys import SimInstance
from mfrl.protocol.pool import instance_stats
from mfrl.protocol.zenoh_config import ZenohOptions, open_session

REPO = Path(__file__).resolve().parent.parent
DELAY_MS = 20.0
TARGET = 0.8


def study(name: str, endpoints: list[str], trials: int, iterations: int) -> dict:
    high = {"name": "high", "remote": {"name": name, "fidelity": "high", "wait": 30.0}} if endpoints else \
        {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}
    return {"study": {"name": name, "seed": 3, "trials": trials, "iterations": iterations, "r_inc": [0.0],
                      "algorithms": ["sf"]},
            "fidelities": [{"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}}, high],
            "zenoh": {"connect": endpoints}}


def warm(cfg, seconds: float) -> None:
    """Open this worker's session for ``cfg`` before the clock starts (opening one can take 0.5 s)."""
    from mfrl.learner.study import runner

    runner._worker_session(cfg)
    time.sleep(seconds)


def start_services(name: str, n: int, simulator: tuple[str, ...] = ("gridworld",)
                   ) -> tuple[list[subprocess.Popen], list[str]]:
    procs, endpoints = [], []
    for i in range(n):
        ep = f"tcp/127.0.0.1:{free_loopback_port()}"
        cmd = [sys.executable, "-m", "mfrl.services.cli", "serve", *simulator, "--fidelity", "high", "--name", name,
               "--instance", f"{name}-{i}", "--delay-ms", f"{DELAY_MS:g}", "--listen", ep]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        endpoints.append(ep)
    for p in procs:
        line = p.stdout.readline()
        if not line.startswith("mfrl-sim: serving"):
            why = f"{line}{p.stdout.read()}"
            stop(procs)  # (the ones that did start would serve on, unused)
            raise SystemExit(f"bench_scale: a service did not start: {why}")
    return procs, endpoints


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


SPREAD_TARGET = 0.3
CLUSTER_TARGET = 2.4
CLUSTER_SUBNET = "10.78.0"


def cluster(trials: int, iterations: int, hosts: int) -> bool:
    """A study on a Dask cluster across network-namespace hosts (see the module doc): one worker host,
    then ``hosts``; each worker host also serves one high-fidelity instance at 20 ms a sample."""
    import json
    import tempfile

    sys.path.insert(0, str(REPO / "tests"))
    from netns_hosts import hosts_in_namespaces, in_ns, unavailable

    reason = unavailable()
    if reason:
        print(f"bench_scale cluster: cannot run here: {reason}")
        return False
    names = ("head",) + tuple(f"w{k}" for k in range(1, hosts + 1))
    router, scheduler = f"tcp/{CLUSTER_SUBNET}.1:7447", f"tcp://{CLUSTER_SUBNET}.1:8786"
    local = parse_study_config(study("local", [], trials, iterations))
    expected = {s.key: run_trial(local, s).comparable() | {"config": None, "versions": None}
                for s in enumerate_trials(local)}
    print(f"bench_scale cluster: {len(expected)} SF trials of {iterations} iterations on a Dask cluster of network-"
          f"namespace hosts (a head: router, scheduler, client; each worker host: one Dask worker of one thread and "
          f"one high-fidelity instance at {DELAY_MS:g} ms a sample); reference: one worker host, in the same run")
    rows, ok = [], True
    with hosts_in_namespaces(names, CLUSTER_SUBNET) as ns, tempfile.TemporaryDirectory() as tmp:
        procs: list[subprocess.Popen] = []

        def start(host: str, *cmd: str, ready: str) -> None:
            p = subprocess.Popen(in_ns(ns[host], "env", f"DASK_TEMPORARY_DIRECTORY={tmp}", sys.executable, *cmd),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            procs.append(p)
            for line in p.stdout:
                if ready in line:
                    return
            raise SystemExit(f"bench_scale: {' '.join(cmd)} did not start")

        def worker_host(k: int) -> None:
            host = f"w{k}"
            start(host, "-m", "mfrl.services.cli", "serve", "gridworld", "--fidelity", "high", "--name", "cluster",
                  "--instance", f"cluster-{k}", "--delay-ms", f"{DELAY_MS:g}", "--mode", "client", "--connect",
                  router, ready="mfrl-sim: serving")
            start(host, "-m", "distributed.cli.dask_worker", scheduler, "--host", f"{CLUSTER_SUBNET}.{k + 1}",
                  "--nworkers", "1", "--nthreads", "1", "--no-nanny", "--no-dashboard", "--local-directory",
                  f"{tmp}/{host}", ready="Registered to")

        try:
            start("head", "-m", "mfrl.services.cli", "router", "--listen", router, ready="mfrl-sim: ")
            start("head", "-m", "distributed.cli.dask_scheduler", "--host", f"{CLUSTER_SUBNET}.1", "--port", "8786",
                  "--no-dashboard", ready="Scheduler at")
            config = Path(tmp) / "cluster.toml"
            data = study("cluster", [router], trials, iterations)
            data["zenoh"] = {"mode": "client", "connect": [router]}
            config.write_text(_toml(data))
            running = 0
            for n in (1, hosts):
                while running < n:  # (the reference's host stays for the larger run)
                    running += 1
                    worker_host(running)
                db = Path(tmp) / f"n{n}.sqlite"
                p = subprocess.run(in_ns(ns["head"], sys.executable, "-m", "mfrl.learner", "experiment", str(config),
                                         "--db", str(db), "--executor", "dask", "--address", scheduler, "--quiet"),
                                   capture_output=True, text=True, timeout=1800)
                if p.returncode != 0:
                    raise SystemExit(f"bench_scale: the study failed:\n{p.stdout}{p.stderr}")
                wall = float(p.stdout.rsplit(", ", 1)[1].split(" s)")[0])  # run_study's own wall time
                from mfrl.learner.study.db import StudyDB

                with StudyDB(db) as d:
                    sid = d.studies()[0].study_id
                    got = {key: d.read_trial(sid, key).comparable() | {"config": None, "versions": None}
                           for key in expected}
                same = got == expected
                ok &= same
                hf = sum(r["samples"]["high"] for r in got.values())
                rows.append((n, hf / wall, wall, same))
                print(f"  {n} worker host(s): {wall:.1f} s, {hf / wall:.1f} HF samples/s, results "
                      f"{'equal' if same else 'DIFFER'} ({json.dumps(p.stdout.strip().splitlines()[-1])})", flush=True)
        finally:
            stop(procs[::-1])  # (the workers before the scheduler and the router)
    speedup = rows[-1][1] / rows[0][1]
    met = speedup >= CLUSTER_TARGET
    print(f"\n| worker hosts | HF samples/s | wall time | speed-up | target | met |\n| --- | --- | --- | --- | --- | --- |")
    for n, rate, wall, same in rows:
        print(f"| {n} | {rate:.1f} | {wall:.1f} s | {rate / rows[0][1]:.2f}x | "
              f"{'-' if n == 1 else f'{CLUSTER_TARGET}x'} | {'-' if n == 1 else ('yes' if met else 'NO')} |")
    return ok and met


def _toml(data: dict) -> str:
    """A study config dict as TOML (tables of scalars and lists, arrays of tables of those)."""
    import json

    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return json.dumps(v)

    out = []
    for name, table in data.items():
        if isinstance(table, list):
            for item in table:
                out.append(f"[[{name}]]")
                out += [f"{k} = {value(v)}" for k, v in item.items()]
        else:
            out.append(f"[{name}]")
            out += [f"{k} = {value(v)}" for k, v in table.items()]
    return "\n".join(out) + "\n"


def independent(rounds: int, budget: int) -> bool:
    """Two campaigns in processes of their own, started at once against two instances (see the module doc)."""
    import tempfile

    print(f"bench_scale independent: {rounds} rounds of two SF campaigns (seeds 1, 2; {budget} HF samples each) "
          f"started at once against two instances at {DELAY_MS:g} ms a sample")
    print("\n| round | samples per instance | less used / more used | target | met | campaigns' wall time |")
    print("| --- | --- | --- | --- | --- | --- |")
    ok = True
    for k in range(rounds):
        name = f"indep{k}"
        procs, endpoints = start_services(name, 2)
        try:
            with tempfile.TemporaryDirectory() as tmp:
                config = Path(tmp) / "campaign.toml"
                config.write_text(
                    f'algorithm = "sf"\niterations = 0\nhf_budget = {budget}\ninitial_state = [0, 0, 3, 0]\n'
                    '[[fidelities]]\nname = "high"\n'
                    f'remote = {{ name = "{name}", fidelity = "high" }}\n'
                    f'[zenoh]\nconnect = {endpoints!r}\n'.replace("'", '"'))
                start = time.perf_counter()
                learners = [subprocess.Popen([sys.executable, "-m", "mfrl.learner", "run", str(config), "--seed", str(seed),
                                              "--quiet", "--json", str(Path(tmp) / f"r{seed}.json")],
                                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                            for seed in (1, 2)]
                outs = [p.communicate(timeout=600)[0] for p in learners]
                wall = time.perf_counter() - start
                if any(p.returncode != 0 for p in learners):
                    raise SystemExit("bench_scale: a campaign failed:\n" + "\n".join(outs))
            with open_session(ZenohOptions(connect=tuple(endpoints))) as session:
                stats = instance_stats(session, [SimInstance(name, "high", f"{name}-{i}") for i in range(2)], 5)
        finally:
            stop(procs)
        spread = [getattr(stats[r], "samples", 0) for r in sorted(stats, key=str)]
        share = min(spread) / max(spread) if max(spread) else 0.0
        met = share >= SPREAD_TARGET
        ok &= met
        print(f"| {k + 1} | {spread} | {100 * share:.0f}% | {100 * SPREAD_TARGET:.0f}% | {'yes' if met else 'NO'} | "
              f"{wall:.1f} s |", flush=True)
    return ok


CAMPAIGN_TARGET = 0.7  # x N
QUALITY_TOLERANCE = 0.15
DOMAINS = {  # the campaign's config, and how its high fidelity is served
    "gridworld": ("examples/gridworld-mf.toml", ("gridworld",)),
    "crossing": ("examples/crossing/crossing-mf.toml",
                 ("--plugin", "mfrl.services.crossing:Crossing", "--plugin-args", '{"fidelity": "high"}')),
    # the grid world with an episodic high fidelity: N connections, one per slot (learner/slots.py)
    "gridworld-episodic": ("examples/gridworld-mf.toml", ("gridworld", "--episodic")),
}
LOCAL_HIGH = {  # the in-process twin of a high fidelity served otherwise than the example's
    "gridworld-episodic": {"simulator": "bench_scale:episodic_gridworld", "options": {"fidelity": "high"}},
}


def episodic_gridworld(fidelity: str = "high"):
    """The grid world seen as an episodic simulator: ``mfrl-sim serve gridworld --episodic`` in-process."""
    from mfrl.services.episodic import EpisodicView
    from mfrl.services.gridworld import GridWorld

    return EpisodicView(GridWorld(fidelity=fidelity))


def campaign_config(domain: str, name: str | None, endpoints: list[str], workers: int, seed: int, budget: int):
    """The domain's example campaign with its highest fidelity remote (``name``; None: in-process)."""
    import tomllib

    from mfrl.learner.campaign.config import parse_config

    data = tomllib.loads((REPO / DOMAINS[domain][0]).read_text())
    data.pop("output", None)
    data.update(seed=seed, iterations=0, hf_budget=budget)
    data["learner"]["workers"] = workers
    if name is None and domain in LOCAL_HIGH:
        data["fidelities"][-1] = {"name": data["fidelities"][-1]["name"], **LOCAL_HIGH[domain]}
    if name is not None:
        data["fidelities"][-1] = {"name": data["fidelities"][-1]["name"],
                                  "remote": {"name": name, "fidelity": "high", "wait": 30.0}}
        data["zenoh"] = {"connect": endpoints}
    return parse_config(data, f"bench_scale campaign {domain}")


def campaign(domains: list[str], ns: list[int], seeds: list[int], budget: int, quality_seeds: list[int]) -> bool:
    """One MF campaign with workers = N against N high-fidelity instances (see the module doc)."""
    from statistics import mean

    from mfrl.learner.campaign.build import build_simulators, close_simulators, run_campaign

    def plain(r) -> dict:
        return r.comparable() | {"config": None, "versions": None}

    print(f"bench_scale campaign: one MF campaign per seed {seeds}, HF budget {budget}, its high fidelity N "
          f"instances at {DELAY_MS:g} ms a sample, workers = N; {os.cpu_count()} cores")
    ok = True
    for domain in domains:
        rows = []
        for n in ns:
            name = f"camp{list(DOMAINS).index(domain)}n{n}"  # (a name per domain and N)
            procs, endpoints = start_services(name, n, DOMAINS[domain][1])
            walls, firsts, distinct, same = [], [], [], True
            try:
                with open_session(ZenohOptions(connect=tuple(endpoints))) as session:
                    for seed in seeds:
                        cfg = campaign_config(domain, name, endpoints, n, seed, budget)
                        sims = build_simulators(cfg, session)
                        try:
                            r = run_campaign(cfg, sims)
                        finally:
                            close_simulators(sims)
                        if r.error:
                            raise SystemExit(f"bench_scale: the campaign failed: {r.error}")
                        local = campaign_config(domain, None, [], n, seed, budget)
                        same &= plain(r) == plain(run_campaign(local, build_simulators(local)))
                        walls.append(r.wall_time_s)
                        firsts.append(r.first_failure_high_fidelity_samples)
                        distinct.append(len(r.failures))
                    stats = instance_stats(session, [SimInstance(name, "high", f"{name}-{i}") for i in range(n)], 5)
            finally:
                stop(procs)
            ok &= same
            spread = [getattr(stats[k], "samples", "?") for k in sorted(stats, key=str)]
            found = [f for f in firsts if f is not None]
            rows.append((n, sum(walls), mean(found) if found else None, len(found), mean(distinct), firsts, distinct))
            print(f"  {domain} N={n}: {sum(walls):.1f} s ({', '.join(f'{w:.1f}' for w in walls)}), first confirmed "
                  f"failure at {firsts} HF samples, distinct confirmed failures {distinct}, samples per instance "
                  f"{spread}, results {'equal' if same else 'DIFFER'} to the in-process runs", flush=True)
        base = rows[0]
        print(f"\n{domain}: {len(seeds)} seeds\n| N | wall time | speed-up | target ({CAMPAIGN_TARGET} N) | met | "
              f"HF samples to the 1st failure (mean) | distinct failures (mean) | within {100 * QUALITY_TOLERANCE:.0f}% | "
              f"1st failure / N = {base[0]}'s (90% interval) |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for n, wall, first, found, dist, firsts, _ in rows:
            speedup = base[1] / wall
            target = CAMPAIGN_TARGET * n / base[0]
            met = speedup >= target or n == base[0]
            quality = (first is not None and found == base[3] and (base[2] is None or first <= (1 + QUALITY_TOLERANCE) * base[2])
                       and dist >= (1 - QUALITY_TOLERANCE) * base[4])
            ok &= met and quality
            first_s = "-" if first is None else f"{first:.1f}" + ("" if found == len(seeds) else f" ({found} found)")
            print(f"| {n} | {wall:.1f} s | {speedup:.2f}x | {target:.1f}x | {'yes' if met else 'NO'} | {first_s} | "
                  f"{dist:.1f} | {'yes' if quality else 'NO'} | {ratio_text(firsts, base[5], budget)} |")
        if quality_seeds:
            campaign_quality(domain, ns, quality_seeds, budget)
    return ok


BACKGROUND = "checks in the background"


class TimedCalls:
    """A simulator whose calls are timed and counted by who made them (``--part profile``): a
    plausibility check (learner/plausibility.py) - on the search's thread, or queued checks drawn in
    the background (learner/concurrent.py) -, a reproduction re-run (learner/reproduction.py), else
    the search. Everything else passes through, so the campaign runs as it does unwrapped."""

    CALLS = ("sample", "sample_batch", "begin", "step")
    CALLERS = (("plausibility.py", "checks"), ("reproduction.py", "re-runs"))

    def __init__(self, sim) -> None:
        from collections import Counter, defaultdict

        self._sim = sim
        self.seconds: dict[str, float] = defaultdict(float)
        self.trips: Counter = Counter()
        self.samples: Counter = Counter()
        self.batches: Counter = Counter()  # the search's sample_batch calls by size

    @classmethod
    def caller(cls) -> str:
        if threading.current_thread().name.startswith("mfrl-checks"):
            return BACKGROUND
        f = sys._getframe(2)
        while f is not None:
            for file, who in cls.CALLERS:
                if f.f_code.co_filename.endswith(file):
                    return who
            f = f.f_back
        return "search"

    def __getattr__(self, name: str):
        attr = getattr(self._sim, name)
        if name not in self.CALLS:
            return attr

        def timed(*args):
            who = self.caller()
            start = time.perf_counter()
            out = attr(*args)
            self.seconds[who] += time.perf_counter() - start
            n = len(args[0]) if name == "sample_batch" else int(name != "begin")
            self.trips[who] += 1
            self.samples[who] += n
            if who == "search":  # (a batch of one may go as a sample)
                self.batches[n] += 1
            return out
        return timed


def profile(domains: list[str], ns: list[int], seeds: list[int], budget: int) -> None:
    """Where the wall time of ``--part campaign``'s campaigns goes (see the module doc)."""
    from mfrl.learner.campaign.build import build_simulators, close_simulators, run_campaign

    print(f"bench_scale profile: one MF campaign per seed {seeds}, HF budget {budget}, its high fidelity N "
          f"instances at {DELAY_MS:g} ms a sample, workers = N; {os.cpu_count()} cores; per campaign (mean)")
    for domain in domains:
        for n in ns:
            name = f"prof{list(DOMAINS).index(domain)}n{n}"
            procs, endpoints = start_services(name, n, DOMAINS[domain][1])
            wall, timed = 0.0, []
            try:
                with open_session(ZenohOptions(connect=tuple(endpoints))) as session:
                    for seed in seeds:
                        cfg = campaign_config(domain, name, endpoints, n, seed, budget)
                        sims = build_simulators(cfg, session)
                        high = sims[-1]
                        sims[-1] = t = TimedCalls(high)
                        try:
                            r = run_campaign(cfg, sims)
                        finally:
                            close_simulators(sims[:-1] + [high])
                        if r.error:
                            raise SystemExit(f"bench_scale: the campaign failed: {r.error}")
                        wall += r.wall_time_s
                        timed.append(t)
            finally:
                stop(procs)
            k = len(seeds)
            waits = sum(sum(v for who, v in t.seconds.items() if who != BACKGROUND) for t in timed)
            print(f"  {domain} N={n}: wall {wall / k:.2f} s = HF calls {waits / k:.2f} s + the rest {(wall - waits) / k:.2f} s "
                  f"(the learner's own work, and its waits for checks in the background, whose calls overlap it)")
            for who in ("search", "checks", BACKGROUND, "re-runs"):
                trips = sum(t.trips[who] for t in timed)
                if not trips:
                    continue
                secs, samples = sum(t.seconds[who] for t in timed), sum(t.samples[who] for t in timed)
                print(f"    {who}: {secs / k:.2f} s, {trips / k:.1f} round trips, {samples / k:.1f} samples "
                      f"({samples / trips:.2f} a trip), {1000 * secs / trips:.1f} ms a trip")
            sizes: dict[int, int] = {}
            for t in timed:
                for size, c in t.batches.items():
                    sizes[size] = sizes.get(size, 0) + c
            if n > 1 and sizes:
                print(f"    the search's batches by size: "
                      + ", ".join(f"{size}: {c / k:.1f}" for size, c in sorted(sizes.items())), flush=True)


def ratio_text(firsts: list, reference: list, budget: int) -> str:
    """mean(firsts) / mean(reference) over the same seeds, with a 90% paired bootstrap interval
    (2,000 resamples of the seeds); a campaign without a failure counts as the HF budget."""
    import numpy as np

    a = np.array([budget if f is None else f for f in firsts], dtype=float)
    b = np.array([budget if f is None else f for f in reference], dtype=float)
    idx = np.random.default_rng(0).integers(0, len(a), size=(2000, len(a)))
    boot = a[idx].mean(axis=1) / b[idx].mean(axis=1)
    lo, hi = np.quantile(boot, [0.05, 0.95])
    return f"{a.mean() / b.mean():.2f} ({lo:.2f}-{hi:.2f})"


def campaign_quality(domain: str, ns: list[int], seeds: list[int], budget: int) -> None:
    """The quality figures over many seeds, in-process (every timed remote run above equals its
    in-process run, so these are the remote runs' figures): HF samples to the first failure is
    heavy-tailed, and 10 seeds' mean of it moves by more than the 15% tolerance from one seed set
    to another."""
    from statistics import mean, median

    from mfrl.learner.campaign.build import build_simulators, run_campaign

    runs = {}
    for n in ns:
        out = []
        for seed in seeds:
            cfg = campaign_config(domain, None, [], n, seed, budget)
            r = run_campaign(cfg, build_simulators(cfg))
            out.append((r.first_failure_high_fidelity_samples, len(r.failures)))
        runs[n] = out
    base = runs[ns[0]]
    print(f"\n{domain}: the same campaigns in-process, seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}; no failure counts "
          f"as the HF budget)\n| N | HF samples to the 1st failure: mean (median) | / N = {ns[0]}'s (90% interval) | "
          f"distinct failures (mean) | / N = {ns[0]}'s | within {100 * QUALITY_TOLERANCE:.0f}% |")
    print("| --- | --- | --- | --- | --- | --- |")
    base_first, base_dist = mean(budget if f is None else f for f, _ in base), mean(d for _, d in base)
    for n in ns:
        firsts = [budget if f is None else f for f, _ in runs[n]]
        dist = mean(d for _, d in runs[n])
        ratio = mean(firsts) / base_first
        within = ratio <= 1 + QUALITY_TOLERANCE and dist >= (1 - QUALITY_TOLERANCE) * base_dist
        print(f"| {n} | {mean(firsts):.1f} ({median(firsts):g}) | {ratio_text([f for f, _ in runs[n]], [f for f, _ in base], budget)} | "
              f"{dist:.1f} | {dist / base_dist:.2f} | {'yes' if within else 'NO'} |", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=["study", "independent", "cluster", "campaign", "profile"], default="study")
    ap.add_argument("--seeds", default="0,1,2", help="--part campaign: the campaigns' seeds (the issue's: 0..9)")
    ap.add_argument("--domains", default="gridworld", help="--part campaign: gridworld, crossing and/or gridworld-episodic")
    ap.add_argument("--hf-budget", type=int, default=2000, dest="hf_budget", help="--part campaign: HF budget")
    ap.add_argument("--quality-seeds", type=int, default=0, dest="quality_seeds",
                    help="--part campaign: also the quality figures of seeds 0..K-1 in-process (0: none)")
    ap.add_argument("--hosts", type=int, default=3, help="--part cluster: worker hosts")
    ap.add_argument("--instances", default="1,2,4,8")
    ap.add_argument("--workers", type=int, default=8)
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=5, help="--part independent: rounds with fresh processes")
    ap.add_argument("--budget", type=int, default=600, help="--part independent: HF samples of each campaign")
    args = ap.parse_args()
    if args.part == "independent":
        return 0 if independent(args.rounds, args.budget) else 1
    if args.part == "campaign":
        return 0 if campaign(args.domains.split(","), [int(x) for x in args.instances.split(",")],
                             [int(x) for x in args.seeds.split(",")], args.hf_budget,
                             list(range(args.quality_seeds))) else 1
    if args.part == "profile":
        profile(args.domains.split(","), [int(x) for x in args.instances.split(",")],
                [int(x) for x in args.seeds.split(",")], args.hf_budget)
        return 0  # (no target)
    if args.part == "cluster":
        return 0 if cluster(args.trials, args.iterations, args.hosts) else 1
    ns = [int(x) for x in args.instances.split(",")]

    local = parse_study_config(study("local", [], args.trials, args.iterations))
    specs = enumerate_trials(local)
    expected = {s.key: run_trial(local, s).comparable() for s in specs}
    hf_per_run = sum(r["samples"]["high"] for r in expected.values())
    print(f"bench_scale: {len(specs)} SF trials of {args.iterations} iterations, {hf_per_run} high-fidelity samples "
          f"per run at {DELAY_MS:g} ms each; {args.workers} warm worker processes; {os.cpu_count()} cores")

    ctx = get_context("spawn")
    rows, ok = [], True
    with ProcessPoolExecutor(args.workers, mp_context=ctx, initializer=_worker_init,
                             initargs=(os.getpid(), ctx.Value("i", 0))) as pool:
        list(pool.map(time.sleep, [0.5] * args.workers))  # start (and import) every worker first
        for n in ns:
            name = f"scale{n}"
            procs, endpoints = start_services(name, n)
            try:
                cfg = parse_study_config(study(name, endpoints, args.trials, args.iterations))
                list(pool.map(warm, [cfg] * args.workers, [1.0] * args.workers))  # one per worker
                start = time.perf_counter()
                results = list(pool.map(run_trial, [cfg] * len(specs), specs))
                wall = time.perf_counter() - start
                with open_session(ZenohOptions(connect=tuple(endpoints))) as session:
                    stats = instance_stats(session, [SimInstance(name, "high", f"{name}-{i}") for i in range(n)], 5)
            finally:
                stop(procs)
            same = all(r.comparable() | {"config": None, "versions": None} ==
                       expected[s.key] | {"config": None, "versions": None} for r, s in zip(results, specs))
            ok &= same
            hf = sum(r.samples["high"] for r in results)
            spread = [getattr(stats[k], "samples", "?") for k in sorted(stats, key=str)]
            rows.append((n, hf / wall, 60 * len(specs) / wall, wall, same, spread))
            print(f"  N={n}: {wall:.1f} s, {hf / wall:.1f} HF samples/s, samples per instance {spread}, "
                  f"results {'equal' if same else 'DIFFER'}", flush=True)

    base = rows[0][1]
    print("\n| instances | HF samples/s | trials/min | speed-up | target (0.8 N) | met |")
    print("| --- | --- | --- | --- | --- | --- |")
    for n, rate, tpm, wall, same, spread in rows:
        speedup = rate / base
        met = speedup >= TARGET * n / rows[0][0]
        ok &= met
        print(f"| {n} | {rate:.1f} | {tpm:.1f} | {speedup:.2f}x | {TARGET * n / rows[0][0]:.1f}x | "
              f"{'yes' if met else 'NO'} |")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    part = sys.argv[sys.argv.index("--part") + 1] if "--part" in sys.argv[:-1] else "study"
    domains = sys.argv[sys.argv.index("--domains") + 1] if "--domains" in sys.argv[:-1] else ""
    name = "bench_scale" if part == "study" else f"bench_scale_{part}"
    sys.exit(run(main, name=name + ("_episodic" if domains == "gridworld-episodic" else "")))
