"""Load spreading over real `mfrl-sim serve` processes: InstancePool, stats, --delay-ms, remote studies."""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import pytest
from procs import REPO, endpoint

from mfrl.learner.plausibility import TransitionCheck
from mfrl.learner.knowledge import KnowledgeBase
from mfrl.learner.results import Step
from mfrl.learner.study.runner import enumerate_trials, load_study_config, run_study, run_trial
from mfrl.learner.study.db import StudyDB
from mfrl.protocol.keys import SimInstance
from mfrl.protocol.messages import StatsReply
from mfrl.protocol.pool import InstancePool, instance_stats
from mfrl.services.gridworld import GridWorld

HIGH = GridWorld("high")
STATES = [(x, y, ax, ay) for x in range(4) for y in range(4) for ax in range(4) for ay in range(2)]


def highs(start_service, n: int, *extra: str):
    return [start_service("gridworld", "--fidelity", "high", "--instance", f"h{i}", *extra) for i in range(n)]


@contextmanager
def pool_seeing(start_service, zenoh_session, n: int, *extra: str, **pool_options):
    """n high-fidelity instances, a session to them, and a pool that has seen all n (closed at the end)."""
    services = highs(start_service, n, *extra)
    session = zenoh_session(*[s.endpoint for s in services])
    pool = InstancePool(session, "gridworld", "high", wait=10, **pool_options)
    try:
        deadline = time.monotonic() + 10
        while len(pool.instances()) < n and time.monotonic() < deadline:
            time.sleep(0.05)
        yield services, session, pool
    finally:
        pool.close()


def served(session, n: int) -> dict[str, StatsReply]:
    stats = instance_stats(session, [SimInstance("gridworld", "high", f"h{i}") for i in range(n)], timeout=5)
    assert all(isinstance(v, StatsReply) for v in stats.values()), stats
    return {ref.instance: st for ref, st in stats.items()}


@pytest.mark.slow
def test_a_batch_is_split_over_every_instance_and_equals_the_local_results(start_service, zenoh_session):
    with pool_seeing(start_service, zenoh_session, 3) as (services, session, pool):
        assert [r.instance for r in pool.instances()] == ["h0", "h1", "h2"]
        seeds = list(range(1000, 1000 + len(STATES)))
        actions = [i % 5 for i in range(len(STATES))]
        got = pool.sample_batch(STATES, actions, seeds)
        assert got == [HIGH.sample(s, a, z) for s, a, z in zip(STATES, actions, seeds)]
        stats = served(session, 3)
        assert sorted(stats[f"h{i}"].samples for i in range(3)) == [42, 43, 43]  # 128 items in three parts


@pytest.mark.slow
def test_concurrent_callers_use_different_instances(start_service, zenoh_session):
    services = highs(start_service, 2, "--delay-ms", "20")
    session = zenoh_session(*[s.endpoint for s in services])
    pool = InstancePool(session, "gridworld", "high", wait=10)
    results: dict[int, list] = {}

    def caller(k: int) -> None:
        results[k] = [pool.sample(STATES[i], 1, 7 * i + k) for i in range(15)]

    try:
        while len(pool.instances()) < 2:
            time.sleep(0.05)
        threads = [threading.Thread(target=caller, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for k in range(2):
            assert results[k] == [HIGH.sample(STATES[i], 1, 7 * i + k) for i in range(15)]
        stats = served(session, 2)
        assert stats["h0"].calls >= 5 and stats["h1"].calls >= 5, stats
        assert stats["h0"].calls + stats["h1"].calls == 30
        assert stats["h0"].mean_latency_ms >= 20  # --delay-ms is spent inside the service
    finally:
        pool.close()


@pytest.mark.slow
def test_a_dead_instance_is_skipped_and_a_restarted_one_used_again(start_service, zenoh_session):
    with pool_seeing(start_service, zenoh_session, 2, home=0, backoff_s=0.2, max_backoff_s=0.5) as (services, _, pool):
        assert pool.sample(STATES[3], 2, 9) == HIGH.sample(STATES[3], 2, 9)
        assert pool.stats().calls.get("h0", 0) >= 1  # home 0: the first instance takes sequential calls
        services[0].proc.kill()
        services[0].proc.wait()
        got = [pool.sample(s, 3, 11) for s in STATES[:40]]  # no call fails: h1 answers them
        assert got == [HIGH.sample(s, 3, 11) for s in STATES[:40]]
        assert pool.stats().calls["h1"] >= 40
        port = int(services[0].endpoint.rsplit(":", 1)[1])
        start_service("gridworld", "--fidelity", "high", "--instance", "h0", "--listen", endpoint(port), listen=False)
        deadline = time.monotonic() + 60  # a restart on a loaded machine may take a while
        while "h0" not in [r.instance for r in pool.instances()]:
            assert time.monotonic() < deadline, "the restarted instance never came back to the pool"
            time.sleep(0.1)
        before = pool.stats().calls["h0"]
        for s in STATES[:10]:
            pool.sample(s, 0, 5)
        assert pool.stats().calls["h0"] > before, (pool.stats(), pool._members)  # back home


@pytest.mark.slow
def test_a_frozen_instance_times_out_and_the_call_goes_elsewhere(start_service, zenoh_session):
    # a generous timeout for the live instances (a loaded machine may be slow to answer), a short
    # one only for the instance that will be frozen
    with pool_seeing(start_service, zenoh_session, 2, timeout=30.0, home=0, backoff_s=5.0) as (services, _, pool):
        pool.sample(STATES[0], 0, 1)  # home 0: h0's proxy is made
        pool._members["h0"].proxy.timeout = 1.0
        services[0].freeze()
        try:
            assert [pool.sample(s, 4, 2) for s in STATES[:5]] == [HIGH.sample(s, 4, 2) for s in STATES[:5]]
            assert pool.stats().failures["h0"] == 1  # set aside after one timeout, not retried at once
        finally:
            services[0].thaw()


@pytest.mark.slow
def test_mfrl_sim_list_shows_served_calls_and_mean_latency(start_service, zenoh_session):
    with pool_seeing(start_service, zenoh_session, 2, home=1) as (services, _, pool):
        for s in STATES[:7]:
            pool.sample(s, 1, 3)  # home 1: all seven go to h1
    cmd = [sys.executable, "-m", "mfrl.services.cli", "list"] + sum((["--connect", s.endpoint] for s in services), [])
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.returncode == 0, p.stderr
    rows = {line.split()[3]: line.split() for line in p.stdout.splitlines()[1:]}
    assert p.stdout.split()[:6] == ["KIND", "NAME", "FIDELITY", "INSTANCE", "CALLS", "MEAN_MS"]
    assert rows["h1"][4] == "7" and rows["h0"][4] == "0", p.stdout
    assert float(rows["h1"][5]) > 0


def test_plausibility_rounds_draw_what_one_by_one_checks_draw():
    """judge() batches draws across steps; verdicts, counts and draws equal step-by-step checks."""
    steps = [Step((0, 0, 3, 0), a, HIGH.sample((0, 0, 3, 0), a, 100 + a).next_state, -1.0, "low", False)
             for a in range(5)]
    steps += [Step((0, 0, 3, 0), 2, (3, 3, 0, 0), -1.0, "low", False),  # impossible: never drawn
              Step((1, 1, 2, 2), 0, (1, 2, 2, 1), -1.0, "low", False), Step((0, 0, 3, 0), 2, steps[2].next_state, -1.0,
                                                                             "low", False)]

    class Counting:
        def __init__(self):
            self.batches = []

        def info(self):
            return HIGH.info()

        def sample(self, s, a, z):
            return HIGH.sample(s, a, z)

        def sample_batch(self, ss, aa, zz):
            self.batches.append(len(ss))
            return [HIGH.sample(s, a, z) for s, a, z in zip(ss, aa, zz)]

    def checker(sim, budget_left=lambda: float("inf")):
        k = KnowledgeBase(1, 5, 10)  # (the steps are not a failure scenario: the next-state rule)
        return TransitionCheck(sim, "high", k.levels[0], k.states, max_samples=30, seed=4, rule="transitions",
                               budget_left=budget_left)

    rounds = checker(Counting())
    v = rounds.judge(steps)
    bad, cut = v.open_steps, v.cut
    one_by_one = checker(HIGH, budget_left=lambda: -1)  # a budget that could cut it: step by step
    assert not cut and bad == one_by_one.judge(steps).open_steps
    assert 5 in bad and rounds.samples == one_by_one.samples and rounds._draws == one_by_one._draws
    assert any(n > 1 for n in rounds.sim.batches)  # several pairs per round went out together


STUDY = """
[study]
name = "remote"
seed = 5
trials = 2
iterations = 40
r_inc = [0.0, 5.0]
algorithms = ["sf", "mf"]
workers = 2

[learner]
m_known = 10
t_max = 20

[[fidelities]]
name = "low"
{low}

[[fidelities]]
name = "high"
{high}
"""


@pytest.mark.slow
def test_a_study_over_remote_instances_equals_the_in_process_study(start_service, tmp_path):
    low = start_service("gridworld", "--fidelity", "low", "--instance", "l0")
    services = highs(start_service, 2)
    remote_toml = STUDY.format(low='remote = { name = "gridworld", fidelity = "low" }',
                               high='remote = { name = "gridworld", fidelity = "high" }')
    remote_toml += "\n[zenoh]\nconnect = [" + ", ".join(f'"{s.endpoint}"' for s in [low, *services]) + "]\n"
    local_toml = STUDY.format(low='simulator = "gridworld"\noptions = { fidelity = "low" }',
                              high='simulator = "gridworld"\noptions = { fidelity = "high" }')
    (tmp_path / "remote.toml").write_text(remote_toml)
    (tmp_path / "local.toml").write_text(local_toml)
    remote_cfg, local_cfg = load_study_config(tmp_path / "remote.toml"), load_study_config(tmp_path / "local.toml")
    specs = enumerate_trials(remote_cfg)
    assert specs == enumerate_trials(local_cfg)  # the initial states came through the services
    run = run_study(remote_cfg, tmp_path / "remote.sqlite", progress=False)
    assert run.outcome == "complete" and run.done == len(specs) == 8, run
    with StudyDB(tmp_path / "remote.sqlite") as db:
        for spec in specs:
            got = db.read_trial(run.study_id, spec.key).comparable()
            want = run_trial(local_cfg, spec).to_dict()
            for key in ("samples", "plausibility_samples", "failures", "log", "initial_state", "seed"):
                assert got[key] == want[key], (spec.key, key)
    session_stats = subprocess.run([sys.executable, "-m", "mfrl.services.cli", "list", "--fidelity", "high",
                                    *sum((["--connect", s.endpoint] for s in services), [])],
                                   capture_output=True, text=True, timeout=60, cwd=REPO).stdout
    calls = [int(line.split()[4]) for line in session_stats.splitlines()[1:]]
    assert len(calls) == 2 and min(calls) > 0, session_stats  # both workers' trials used both instances


def test_where_the_hf_budget_could_cut_a_check_it_goes_step_by_step():
    """With a budget smaller than the check's most draws, the cut falls where step-by-step puts it."""
    steps = [Step((0, 0, 3, 0), 2, (3, 3, 0, 0), -1.0, "low", False), Step((1, 1, 2, 2), 0, (3, 3, 0, 0), -1.0, "low",
                                                                          False)]

    class Batching:
        batches: list[int] = []

        def info(self):
            return HIGH.info()

        def sample(self, s, a, z):
            return HIGH.sample(s, a, z)

        def sample_batch(self, ss, aa, zz):
            self.batches.append(len(ss))
            return [HIGH.sample(s, a, z) for s, a, z in zip(ss, aa, zz)]

    def checker(sim, budget: int):
        k = KnowledgeBase(1, 5, 10)
        c = TransitionCheck(sim, "high", k.levels[0], k.states, max_samples=30, seed=4, rule="transitions",
                            may_sample=lambda: c.samples < budget, budget_left=lambda: budget - c.samples)
        return c

    def judged(c):
        v = c.judge(steps)
        return v.open_steps, v.cut

    sim = Batching()
    cut_one = checker(sim, 35)
    assert judged(cut_one) == ([0, 1], True)  # step 0 takes 30 draws (none matches), step 1 is cut at 5
    assert sim.batches == [] and cut_one.samples == 35
    reference = checker(HIGH, 35)
    assert judged(reference) == ([0, 1], True) and reference._draws == cut_one._draws
    enough = checker(sim, 60)
    assert judged(enough) == ([0, 1], False) and sim.batches and enough.samples == 60  # rounds: batched


@pytest.mark.slow
def test_two_learner_processes_started_at_once_spread_over_two_instances(start_service, zenoh_session, tmp_path):
    """Issue 21 item 1 with real processes: two ``mfrl-learner run`` campaigns (SF on the high
    fidelity, 20 ms a sample), started together against the same two instances and told nothing
    of each other, both get served; each instance serves a good part of the other's samples
    (by the services' own counts). Before load spreading every learner began on the first
    instance in sorted order and stayed there while it answered: one instance served nearly all."""
    from test_learner_remote import finish, learner

    services = highs(start_service, 2, "--delay-ms", "20")
    config = tmp_path / "sf.toml"
    config.write_text('algorithm = "sf"\niterations = 0\nhf_budget = 400\ninitial_state = [0, 0, 3, 0]\n'
                      '[[fidelities]]\nname = "high"\nremote = { name = "gridworld", fidelity = "high" }\n')
    runs = [learner("run", str(config), "--seed", str(seed), "--json", str(tmp_path / f"r{seed}.json"),
                    connect=[s.endpoint for s in services]) for seed in (1, 2)]
    for sp in runs:
        assert finish(sp) == 0, sp.text
    stats = served(zenoh_session(*[s.endpoint for s in services]), 2)
    samples = sorted(st.samples for st in stats.values())
    assert sum(samples) == 800  # (no learner's sample lost or repeated)
    assert samples[0] >= 0.3 * samples[1], samples
