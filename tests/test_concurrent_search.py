"""Concurrent search within one campaign (``workers`` = N, learner/concurrent.py; issue 21 item 2)."""
from __future__ import annotations

from pathlib import Path

import pytest
from episodic_fakes import Line
from procs import REPO

from mfrl.learner import checkpoint, mfrl
from mfrl.learner.campaign.build import build_simulators, initial_state, make_learner, run_campaign
from mfrl.learner.campaign.cli import build_parser
from mfrl.learner.campaign.config import load_config, parse_config, with_overrides
from mfrl.learner.concurrent import Rounds, Slot
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.keys import SimInstance
from mfrl.protocol.pool import instance_stats

MF = REPO / "examples" / "gridworld-mf.toml"
CROSSING = REPO / "examples" / "crossing" / "crossing-mf.toml"
TIMINGS = ("wall_time_s", "first_failure_wall_s")


def comparable(d: dict) -> dict:
    """The result without timings, and without its config (which records ``workers``)."""
    return {k: v for k, v in d.items() if k not in TIMINGS + ("config", "versions")}


def fresh(cfg):
    sims = build_simulators(cfg)
    return make_learner(cfg, sims), initial_state(cfg, sims)


def search(cfg) -> dict:
    learner, s0 = fresh(cfg)
    return comparable(learner.search(s0, cfg.iteration_limit).to_dict())


def hf_used(r: dict) -> int:
    return r["samples"]["high"] + r["plausibility_samples"] + r["reproduction_samples"]


def test_workers_1_is_the_search_without_the_key():
    plain = load_config(MF)
    assert plain.learner.workers == 1
    cfg = with_overrides(plain, iterations=150)
    assert search(cfg) == search(with_overrides(cfg, workers=1))


@pytest.mark.parametrize("path,profile", [(MF, "paper"), (MF, "product"), (CROSSING, "paper")])
def test_rounds_of_one_trajectory_are_the_sequential_search(path, profile, monkeypatch):
    """The round logic itself, run one trajectory at a time, is Algorithm 1's loop bit for bit
    (what differs with N > 1 is only that N trajectories interleave)."""
    cfg = with_overrides(load_config(path), iterations=0, hf_budget=400)
    if profile == "product":
        data = cfg.to_dict()
        data["learner"] = {"profile": "product"}
        cfg = parse_config(data)
    reference = search(cfg)

    def one_slot(learner, width):  # (rounds of PER_SLOT)
        learner.plausibility.width = 1  # a check's draws one a pair a round, as with workers = 1
        return Rounds(learner, 1)

    monkeypatch.setattr(mfrl, "Rounds", one_slot)
    assert search(with_overrides(cfg, workers=2)) == reference


def test_workers_4_is_reproducible_finds_failures_and_keeps_the_budget():
    cfg = with_overrides(load_config(MF), iterations=0, hf_budget=600, workers=4)
    a, b = search(cfg), search(cfg)
    assert a == b
    sequential = search(with_overrides(cfg, workers=1))
    assert a != sequential  # interleaved trajectories: another search ...
    assert a["failures"] and a["first_failure_high_fidelity_samples"] is not None  # ... that finds confirmed failures
    assert all(f["witness"]["fidelity"] == "high" for f in a["failures"])  # each produced by D itself
    assert a["stopped_on"] == sequential["stopped_on"] == "hf_budget"
    assert hf_used(a) <= 600
    # one record per trajectory, numbered in the order they ended
    assert [r["iteration"] for r in a["log"]] == list(range(1, len(a["log"]) + 1))


@pytest.mark.parametrize("budget", [1, 7, 10, 33])
def test_the_hf_budget_is_never_exceeded_wherever_it_cuts_a_round(budget):
    cfg = with_overrides(load_config(MF), iterations=0, hf_budget=budget, workers=8)
    r = search(cfg)
    assert r["stopped_on"] == "hf_budget"
    assert hf_used(r) <= budget
    assert all(rec["samples"]["high"] + rec["plausibility_samples"] <= budget for rec in r["log"])


def claimed_actions(known_samples: int, n: int) -> list[int]:
    """The actions n trajectories at the start state choose at the low fidelity (known after ``known_samples``)."""
    cfg = load_config(MF)
    data = cfg.to_dict()
    for f in data["fidelities"]:
        f["known_samples"] = known_samples
    data["learner"]["workers"] = n
    learner, s0 = fresh(parse_config(data))
    learner.progress = mfrl.SearchProgress(s0=s0, n=None)
    rounds = Rounds(learner, n)
    slots = [Slot(j, learner.runs[j], s0, learner.K.index(s0)) for j in range(n)]
    assert rounds.choose(slots) == 0
    return [slot.a for slot in slots]


def test_trajectories_at_one_state_take_different_unknown_actions():
    # every pair unknown, Q ties everywhere: greedy alone would send all four the same way
    assert claimed_actions(1, 4) == [0, 1, 2, 3]
    assert claimed_actions(2, 4) == [0, 0, 1, 1]  # two samples make a pair known: two trajectories each
    assert claimed_actions(12, 4) == [0, 0, 0, 0]  # (the paper's m: the four samples do not)
    assert claimed_actions(1, 7) == [0, 1, 2, 3, 4, 0, 0]  # five actions: the rest keep the greedy one


def test_an_unknown_pair_met_by_one_slot_resets_every_slots_known_run():
    """m_k counts a slot's own known pairs in a row, while no trajectory meets an unknown pair of d;
    m_u stays the slot's own (learner/concurrent.py, "slots")."""
    cfg = load_config(MF)
    data = cfg.to_dict()
    for f in data["fidelities"]:
        f["known_samples"] = 1  # one sample makes a pair known
    data["learner"]["workers"] = 2
    learner, s0 = fresh(parse_config(data))
    rounds = Rounds(learner, 2)
    si = learner.K.index(s0)
    a, b = Slot(0, learner.runs[0], s0, si), Slot(1, learner.runs[1], s0, si)
    a.a = b.a = 1
    learner.runs[0][:], learner.runs[1][:] = [5, 0], [3, 0]
    rounds.apply(0, b, learner.sims[0].sample(s0, 1, 7), 7)  # (s0, 1): unknown
    assert learner.runs == [[0, 0], [0, 1]]
    rounds.apply(0, a, learner.sims[0].sample(s0, 1, 8), 8)  # the same pair, now known: a's own run only
    assert learner.runs == [[1, 0], [0, 1]]


@pytest.mark.slow
@pytest.mark.parametrize("path,workers,iterations,at", [
    (MF, 4, 120, 1), (MF, 4, 120, 60),  # (trajectories in lockstep here: each round ends with its last)
    (CROSSING, 4, 400, "trajectories"), (CROSSING, 8, 600, "checks")])
def test_a_checkpoint_at_a_round_boundary_resumes_to_the_same_result(path, workers, iterations, at, tmp_path):
    """A round ends once its trajectories have begun and a slot is free: the trajectories still
    running, the queued checks and the background batch go on in the next round, and a checkpoint
    at the boundary holds them; a search resumed from it is the one never stopped. ``at``: stop at
    the first boundary past that iteration, or at the first with trajectories / checks in flight."""
    cfg = with_overrides(load_config(path), iterations=iterations, workers=workers)
    reference = search(cfg)

    def run(k: int | None, ck=None) -> tuple[mfrl.SearchResult, list[tuple[int, int, int]]]:
        learner, s0 = fresh(cfg)
        held = []  # at each boundary: iterations recorded, trajectories running, checks queued

        def boundary(final: bool) -> None:
            c = learner.progress.carry
            held.append((learner.progress.iteration, len(c.slots), len(c.pending) + len(c.batch)))
            if ck is not None:
                checkpoint.save(ck, learner, cfg.to_dict())

        stop = None if k is None else (lambda: learner.progress.iteration >= k)
        return learner.search(s0, cfg.iterations, should_stop=stop, on_boundary=boundary), held

    if isinstance(at, int):
        k = at
    else:  # the first boundary with them in flight (the search is deterministic: the stopped run meets it)
        k = next(i for i, slots, queued in run(None)[1] if (slots if at == "trajectories" else queued))
    stopped, held = run(k, tmp_path / "c.ck")
    done, slots, queued = held[-1]  # (the stop's checkpoint)
    assert done >= k and [i for i, *_ in held] == sorted(i for i, *_ in held)
    assert slots > 0 if at == "trajectories" else queued > 0 if at == "checks" else True
    # the stopped search's result has the queued checks judged; its checkpoint keeps them queued
    assert stopped.iterations == done + queued
    resumed, s0 = fresh(cfg)
    checkpoint.restore(tmp_path / "c.ck", resumed, cfg.to_dict())
    assert resumed.progress.iteration == done
    assert comparable(resumed.search(s0, cfg.iterations, resume=True).to_dict()) == reference


def test_checkpoints_every_n_iterations_are_written_when_a_round_passes_a_multiple(tmp_path, monkeypatch):
    from mfrl.learner.campaign.build import CheckpointPlan

    cfg = with_overrides(load_config(CROSSING), iterations=400, workers=4)
    written, boundaries = [], []
    real_save, real_search = checkpoint.save, MFRLFalsify.search

    def search_seen(self, *args, on_boundary=None, **kw):  # the rounds' boundaries, as the search reports them
        def seen(final: bool) -> None:
            boundaries.append((self.progress.iteration, final))
            on_boundary(final)
        return real_search(self, *args, on_boundary=seen, **kw)

    monkeypatch.setattr(MFRLFalsify, "search", search_seen)
    monkeypatch.setattr(checkpoint, "save", lambda path, learner, config, extra=None: (
        written.append((extra["iteration"], extra["final"])), real_save(path, learner, config, extra)))
    run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(tmp_path / "c.ck", every=50, log=lambda m: None))
    expected, last = [], 0
    for done, final in boundaries:  # a boundary that passes a multiple of 50 since the last write, and the stop
        if final or done // 50 > last // 50:
            expected.append((done, final))
            last = done
    assert written == expected and written[-1] == (400, True) and len(written) >= 6


def test_an_episodic_fidelity_with_workers_above_1_needs_an_object_per_slot():
    # (tests/test_concurrent_episodic.py: the search with one object per slot)
    with pytest.raises(ConfigError, match=r"workers = 2: episodic fidelities \(low, high\) need one simulator object"):
        MFRLFalsify([Line("low"), Line("high")], settings=LearnerSettings(workers=2))
    MFRLFalsify([Line("low"), Line("high")], settings=LearnerSettings(workers=1))  # (one at a time: fine)
    with pytest.raises(ValueError, match="workers must be at least 1"):
        LearnerSettings(workers=0)


def test_a_baseline_with_workers_above_1_is_a_config_error():
    cfg = with_overrides(load_config(MF), algorithm="random", workers=2)
    with pytest.raises(ConfigError, match="not the random baseline's"):
        fresh(cfg)


def test_workers_on_the_command_line():
    args = build_parser().parse_args(["run", str(MF), "--workers", "3"])
    from mfrl.learner.campaign.cli import _overridden

    assert _overridden(load_config(MF), args).learner.workers == 3


@pytest.mark.slow
def test_over_four_instances_the_samples_spread_and_the_result_is_the_in_process_one(start_service, zenoh_session):
    services = [start_service("gridworld", "--fidelity", "high", "--instance", f"c{i}", "--delay-ms", "20")
                for i in range(4)]
    session = zenoh_session(*[s.endpoint for s in services])
    local = with_overrides(load_config(MF), iterations=0, hf_budget=200, workers=4)
    data = local.to_dict()
    data["fidelities"][1] = {"name": "high", "remote": {"name": "gridworld", "fidelity": "high", "wait": 30.0}}
    remote = parse_config(data)
    sims = build_simulators(remote, session)
    try:
        got = run_campaign(remote, sims)
    finally:
        for sim in sims:
            getattr(sim, "close", lambda: None)()
    assert got.error is None
    same = run_campaign(local, build_simulators(local))
    assert got.comparable() | {"config": None} == same.comparable() | {"config": None}
    stats = instance_stats(session, [SimInstance("gridworld", "high", f"c{i}") for i in range(4)], timeout=5)
    served = sorted(stats[ref].samples for ref in stats)
    assert sum(served) == 200
    assert served[0] >= 200 / 4 / 3, served  # every instance took a fair part of the samples


@pytest.mark.slow
def test_the_daemon_runs_a_campaign_with_workers_as_the_in_process_one(start_service, tmp_path):
    import json
    import signal

    from test_daemon import REMOTE, finish, start_daemon, submit, wait_result
    from test_learner_remote import gridworld_services, same_search

    low, high = gridworld_services(start_service)
    daemon = start_daemon(tmp_path, [low, high])
    try:
        path = tmp_path / "w.toml"
        path.write_text(REMOTE.read_text().replace("iterations = 1000", "iterations = 200")
                        .replace("r_inc = 5.0", "r_inc = 5.0\nworkers = 4"))
        cid = submit(str(path), daemon.endpoint)
        assert wait_result(cid, daemon.endpoint, tmp_path / "w.json") == 0
        result = json.loads((tmp_path / "w.json").read_text())
        assert result["config"]["learner"]["workers"] == 4
        local = with_overrides(load_config(MF), iterations=200, workers=4)
        same_search(result, run_campaign(local, build_simulators(local)))
    finally:
        daemon.proc.send_signal(signal.SIGTERM)
        assert finish(daemon, 30) == 0, daemon.text


def test_workers_n_runs_a_failures_reproduction_tries_side_by_side(monkeypatch):
    """(product profile: 3 re-runs of every confirmed failure) the learner asks for them together."""
    from mfrl.learner import reproduction

    asked = []

    def spy(*args, **kw):
        asked.append(kw.get("together"))
        return reproduction.reproduce(*args, **kw)

    monkeypatch.setattr(mfrl, "reproduce", spy)
    data = with_overrides(load_config(MF), iterations=0, hf_budget=400).to_dict()
    data["learner"] = {"profile": "product", "workers": 2}
    r = search(parse_config(data))
    assert r["failures"] and asked == [True] * len(r["failures"])
    assert all(f["reproduction"]["tries"] == 3 for f in r["failures"][:-1])  # (the last may meet the budget)


class CountedBatches:
    """A simulator whose ``sample_batch`` calls are counted (the check's round trips to D)."""

    def __init__(self, sim) -> None:
        self.sim, self.batches = sim, 0

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def sample_batch(self, states, actions, seeds):
        self.batches += 1
        return self.sim.sample_batch(states, actions, seeds)


def checked_search(cfg, monkeypatch, queued: bool = True) -> tuple[dict, int, list, list]:
    """The search; the checker's round trips to D; the iterations' records; the sample counts as
    each trajectory ended (in the order they ended)."""
    learner, s0 = fresh(cfg)
    learner.plausibility.sim = counted = CountedBatches(learner.plausibility.sim)
    at_end = []
    finish = learner.finish_trajectory

    def spy(steps, met_unknown):
        at_end.append(learner.sample_counts())
        return finish(steps, met_unknown)

    with monkeypatch.context() as m:
        m.setattr(learner, "finish_trajectory", spy)
        if not queued:  # every step's checks at once (before the queue)
            m.setattr(Rounds, "flush", Rounds.record)
        result = learner.search(s0, cfg.iteration_limit)
    return comparable(result.to_dict()), counted.batches, result.log, at_end


def test_checks_of_failures_found_below_d_are_queued_into_fuller_batches(monkeypatch):
    """With N > 1 the checks of failure scenarios found below D wait until the pairs they would draw
    fill a batch of N (or the search samples D, or the round ends): fewer round trips to D. The
    iterations' records keep the counts as each trajectory ended, not as they were when its check ran."""
    cfg = with_overrides(load_config(CROSSING), iterations=0, hf_budget=1000, workers=8, seed=5)
    queued, queued_trips, log, at_end = checked_search(cfg, monkeypatch)
    at_once, at_once_trips, _, _ = checked_search(cfg, monkeypatch, queued=False)
    assert queued["failures"] and queued_trips < at_once_trips
    # (below D the search draws no D sample while checks wait: the first confirmation costs the same)
    assert queued["first_failure_high_fidelity_samples"] == at_once["first_failure_high_fidelity_samples"]
    assert [r.iteration for r in log] == list(range(1, len(log) + 1))
    assert [r.samples for r in log] == at_end[: len(log)]


class Gated:
    """A simulator whose calls from the queued checks' thread wait (up to ``patience`` s) until the
    search has sampled ``other`` meanwhile: the checks' draws then overlap the search below D."""

    def __init__(self, sim, other: CountedBatches, patience: float = 0.05) -> None:
        self.sim, self.other, self.patience = sim, other, patience
        self.background = self.overlapped = 0

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def _wait(self) -> None:
        import threading
        import time

        if not threading.current_thread().name.startswith("mfrl-checks"):
            return
        self.background += 1
        seen, deadline = self.other.batches, time.monotonic() + self.patience
        while self.other.batches == seen and time.monotonic() < deadline:
            time.sleep(0.001)
        self.overlapped += self.other.batches > seen

    def sample(self, state, action, seed):
        self._wait()
        return self.sim.sample(state, action, seed)

    def sample_batch(self, states, actions, seeds):
        self._wait()
        return self.sim.sample_batch(states, actions, seeds)


def test_queued_checks_draw_while_the_search_goes_on_below_d_and_the_result_does_not_depend_on_when():
    """The queue's draws run on a thread of their own while the search samples the lower fidelities;
    their verdicts come at a join point fixed by the search, not by the threads: the same result
    whether the draws are quick or wait for the search."""
    cfg = with_overrides(load_config(CROSSING), iterations=0, hf_budget=600, workers=8, seed=5)
    quick = search(cfg)
    learner, s0 = fresh(cfg)
    learner.sims[0] = low = CountedBatches(learner.sims[0])
    learner.plausibility.sim = gated = Gated(learner.plausibility.sim, low)
    slow = comparable(learner.search(s0, cfg.iteration_limit).to_dict())
    assert gated.background > 0 and gated.overlapped > 0
    assert slow == quick and quick["failures"]
