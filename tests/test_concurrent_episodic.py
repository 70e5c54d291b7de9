"""Concurrent search (``workers`` = N > 1) with episodic fidelities: one simulator object per slot
(learner/slots.py), the slots' episodes stepped and replayed at once (learner/concurrent.py)."""
from __future__ import annotations

import msgspec
import threading
import time

import pytest
from episodic_fakes import Line
from test_replay import replay_cli

from mfrl.learner import mfrl
from mfrl.learner.campaign.build import build_simulators, close_simulators, run_campaign
from mfrl.learner.campaign.cli import write_json
from mfrl.learner.campaign.config import load_config, parse_config, with_overrides
from mfrl.learner.concurrent import Rounds
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.reproduction import same_as_witness, witness_transitions
from mfrl.learner.results import SearchResult
from mfrl.learner.settings import LearnerSettings
from mfrl.learner.slots import SlotSimulators, run_all
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.keys import SimInstance
from mfrl.protocol.pool import instance_stats
from mfrl.protocol.simulator import Transition
from mfrl.services.episodic import EpisodicView
from mfrl.services.gridworld import GridWorld
from procs import REPO

S0 = (0, 0, 3, 0)  # the grid world example's start
FROZEN = REPO / "examples" / "frozenlake" / "frozenlake-mf.toml"
GRID = load_config(REPO / "examples" / "gridworld-mf.toml")


class Board:
    """What every watched object shares: the steps in flight now, and the most ever at once."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.in_flight = self.most = 0


class Watched(EpisodicView):
    """The grid world seen episodic, recording its begins, steps and ends and whether an episode is
    open; each step takes ``delay`` seconds (so that steps of several objects overlap when run at once)."""

    def __init__(self, fidelity: str, board: Board, delay: float = 0.0) -> None:
        super().__init__(GridWorld(fidelity=fidelity))
        self.board, self.delay = board, delay
        self.begins = self.steps = self.ends = 0
        self.open = False

    def begin(self, initial_state, seed):
        self.begins += 1
        self.open = True
        return super().begin(initial_state, seed)

    def step(self, action: int, seed: int) -> Transition:
        b = self.board
        with b.lock:
            b.in_flight += 1
            b.most = max(b.most, b.in_flight)
        try:
            if self.delay:
                time.sleep(self.delay)
            t = super().step(action, seed)
        finally:
            with b.lock:
                b.in_flight -= 1
        self.steps += 1
        if t.terminal:
            self.open = False
        return t

    def end(self) -> None:
        self.ends += 1
        self.open = False
        super().end()


def grid(workers: int, episodic_low: bool = False, delay: float = 0.0, hf_budget: int = 400, **settings):
    """MF on the grid world, high (and with ``episodic_low`` low too) episodic, one object per slot."""
    board = Board()
    objects = {d: [Watched(d, board, delay) for _ in range(workers)] for d in ("low", "high")}
    sims = [SlotSimulators(objects["low"]) if episodic_low else GridWorld(fidelity="low"),
            SlotSimulators(objects["high"])]
    if workers == 1:
        sims = [s.objects[0] if isinstance(s, SlotSimulators) else s for s in sims]
    learner = MFRLFalsify(sims, ["low", "high"], msgspec.structs.replace(GRID.learner, workers=workers, **settings),
                          seed=0, hf_budget=hf_budget)
    used = objects["high"] + (objects["low"] if episodic_low else [])
    return learner, used, board


def search(workers: int, **kw) -> tuple[SearchResult, list[Watched], Board, list[bool]]:
    learner, used, board = grid(workers, **kw)
    open_at_boundaries: list[bool] = []
    result = learner.search(S0, None, on_boundary=lambda final: open_at_boundaries.append(any(o.open for o in used)))
    return result, used, board, open_at_boundaries


@pytest.mark.parametrize("episodic_low", [False, True])
@pytest.mark.parametrize("switch", ["replay", "end"])
def test_rounds_of_one_trajectory_over_slot_objects_are_the_sequential_search(episodic_low, switch, monkeypatch):
    """The round logic with episodic fidelities (episodes begun, replayed at a switch, ended), run one
    trajectory at a time on slot 0's objects, is the sequential search bit for bit."""
    reference = search(1, episodic_low=episodic_low, episodic_switch=switch)[0].comparable()
    monkeypatch.setattr(mfrl, "Rounds", lambda learner, width: Rounds(learner, 1))
    got, used, _, _ = search(2, episodic_low=episodic_low, episodic_switch=switch)
    assert got.comparable() == reference
    assert reference["failures"] and reference["samples"]["high"] > 0
    assert used[0].steps > 0 and used[1].steps == 0  # (slot 0 alone)


@pytest.mark.parametrize("workers", [2, 4])
@pytest.mark.parametrize("episodic_low", [False, True])
def test_workers_n_with_episodic_fidelities_is_reproducible_and_finds_failures_that_replay(workers, episodic_low):
    result, used, board, boundaries = search(workers, episodic_low=episodic_low, delay=0.001)
    a = result.comparable()
    assert a == search(workers, episodic_low=episodic_low)[0].comparable()  # same seed and N: the same run
    assert a["error"] is None and a["stopped_on"] == "hf_budget"
    assert a["samples"]["high"] > 0 and a["failures"]
    assert a["samples"]["high"] + a["plausibility_samples"] + a["reproduction_samples"] <= 400
    assert [r["iteration"] for r in a["log"]] == list(range(1, len(a["log"]) + 1))
    assert a != search(1, episodic_low=episodic_low)[0].comparable()  # N trajectories interleaved: another search
    for f in result.failures:  # each a real episode of high, replayed bit for bit on a fresh object
        w = f.witness
        assert w.fidelity == "high" and w.kind == "episodic"
        assert same_as_witness(w, witness_transitions(EpisodicView(GridWorld(fidelity="high")), w))
    # every slot's object was stepped, steps of several ran at once, and every episode ended with
    # its trajectory: none open at any round boundary, nor at the end
    assert all(o.steps > 0 for o in used)
    assert board.most >= 2
    assert boundaries and not any(boundaries)
    assert not any(o.open for o in used)


def test_the_slots_episodes_are_stepped_at_once():
    """(Concurrency, not speed: a speed-up is a benchmark's figure, never a timed test.)"""
    learner, used, board = grid(4, episodic_low=True, delay=0.01, hf_budget=40)
    result = learner.search(S0, 16)
    steps = sum(o.steps for o in used)
    assert result.error is None and steps >= 100
    assert board.most == 4  # four slots' steps in flight together (each sleeps 10 ms inside its step)


def test_run_all_returns_in_order_and_raises_the_first_error_once_all_have_returned():
    from concurrent.futures import ThreadPoolExecutor

    done = []

    def slow(i):
        def call():
            time.sleep(0.01 * (3 - i))
            done.append(i)
            if i in (1, 2):
                raise ValueError(i)
            return i
        return call

    with ThreadPoolExecutor(3) as ex:
        assert run_all(ex, [lambda i=i: i * 10 for i in range(3)]) == [0, 10, 20]
        with pytest.raises(ValueError, match="1"):
            run_all(ex, [slow(i) for i in range(3)])
        assert sorted(done) == [0, 1, 2]  # (no call left running)


def test_episodic_fidelities_without_an_object_per_slot_are_a_config_error():
    with pytest.raises(ConfigError, match=r"workers = 2: episodic fidelities \(low, high\) need one simulator object "
                                          r"per slot, 2 each"):
        MFRLFalsify([Line("low"), Line("high")], settings=LearnerSettings(workers=2))
    with pytest.raises(ValueError, match="3 slot simulators for workers = 2"):
        MFRLFalsify([Line("low"), Line("high")], settings=LearnerSettings(workers=2),
                    slot_simulators=[[Line("low"), Line("low")], [Line("high")] * 3])
    learner = MFRLFalsify([Line("low"), Line("high")], settings=LearnerSettings(workers=2),
                          slot_simulators=[[Line("low"), Line("low")], [Line("high"), Line("high")]])
    assert len(learner.slot_episodes) == 2
    assert MFRLFalsify([Line("low"), Line("high")], settings=LearnerSettings(workers=1)).slot_episodes == []


def frozen(workers: int, iterations: int = 60):
    return with_overrides(load_config(FROZEN), iterations=iterations, workers=workers)


def test_a_campaign_builds_one_object_per_slot_for_each_episodic_fidelity_and_closes_them():
    sims = build_simulators(frozen(3))
    assert all(isinstance(s, SlotSimulators) and len(s.objects) == 3 for s in sims)
    assert len({id(o.sim) for o in sims[-1].objects}) == 3  # three environments, not one thrice
    assert [type(s).__name__ for s in build_simulators(frozen(1))] == ["ValidatedSimulator"] * 2  # workers = 1: as before
    sf = parse_config({**frozen(3).to_dict(), "algorithm": "sf"})
    assert [type(s).__name__ for s in build_simulators(sf)] == ["ValidatedSimulator", "SlotSimulators"]
    closed = []
    for o in sims[-1].objects:
        o.close = lambda o=o: closed.append(o)
    close_simulators(sims)
    assert closed == sims[-1].objects


def test_a_gymnasium_campaign_with_workers_2_is_reproducible_and_its_failures_replay(tmp_path):
    pytest.importorskip("gymnasium")
    cfg = frozen(2, iterations=80)
    a = run_campaign(cfg, build_simulators(cfg))
    assert a.error is None and a.failures
    assert a.comparable() == run_campaign(cfg, build_simulators(cfg)).comparable()
    path = tmp_path / "w2.json"
    write_json(a, str(path))
    for f in a.failures[:3]:
        code, text = replay_cli(str(path), "--failure", str(f.id), "--no-render")
        assert code == 0 and "every transition as recorded (bit for bit)" in text, text


@pytest.mark.slow
def test_an_episodic_high_fidelity_on_two_instances_is_searched_by_two_slots_at_once(start_service, zenoh_session):
    low = start_service("gridworld", "--fidelity", "low", "--instance", "l0")
    highs = [start_service("gridworld", "--fidelity", "high", "--episodic", "--instance", f"h{i}")
             for i in range(2)]
    session = zenoh_session(low.endpoint, *[s.endpoint for s in highs])
    local = with_overrides(load_config(REPO / "examples" / "gridworld-mf.toml"), iterations=0, hf_budget=300,
                           workers=2)
    data = local.to_dict()
    data["fidelities"] = [{"name": "low", "remote": {"name": "gridworld", "fidelity": "low", "wait": 30.0}},
                          {"name": "high", "remote": {"name": "gridworld", "fidelity": "high", "wait": 30.0}}]
    remote = parse_config(data)
    sims = build_simulators(remote, session)
    try:
        high = sims[-1]
        assert isinstance(high, SlotSimulators) and len(high.objects) == 2
        before = instance_stats(session, [SimInstance("gridworld", "high", f"h{i}") for i in range(2)], timeout=5)
        got = run_campaign(remote, sims)
        # the two connections, one per instance
        assert sorted(i for o in high.objects for i in o.instances_used()) == ["h0", "h1"]
    finally:
        close_simulators(sims)
    assert got.error is None and got.samples["high"] > 0 and got.failures
    after = instance_stats(session, [SimInstance("gridworld", "high", f"h{i}") for i in range(2)], timeout=5)
    served = [after[ref].calls - before[ref].calls for ref in after]
    assert min(served) >= 0.2 * sum(served), served  # both instances served the slots' steps
    # an episode step counts as a transition served; the search's and its checks' steps in D
    # (re-runs with reproduction_tries 0 and no replays of a lost episode here) are every one
    steps = sum(after[ref].samples - before[ref].samples for ref in after)
    assert steps == got.samples["high"] + got.plausibility_samples, (steps, got.samples, got.plausibility_samples)
    # the same search as with the episodic high fidelity in-process, one object per slot
    board = Board()
    same = MFRLFalsify([GridWorld(fidelity="low"), SlotSimulators([Watched("high", board) for _ in range(2)])],
                       ["low", "high"], local.learner, seed=local.seed, hf_budget=300,
                       known_samples=local.known_samples()).search(S0, None)
    ignored = {"simulators": None, "config": None, "versions": None}
    assert got.comparable() | ignored == same.comparable() | ignored


def test_whole_episode_tries_on_the_free_slots_objects_give_the_sequential_verdict():
    from concurrent.futures import ThreadPoolExecutor

    from mfrl.learner.plausibility import EpisodeCheck
    from mfrl.learner.results import Step

    # three steps right: "high" reaches the failure cell 6 only when every seed is divisible by 3
    scenario = [Step((x,), 1, (x + 1,), 0.0, "low", False, seed=x) for x in range(2)] + [
        Step((2,), 1, (6,), 1.0, "low", True, seed=2)]

    class Ending(Line):
        def end(self) -> None:
            self.x = None

    def check(spare: int, tries: int = 200):
        sims = [Ending("high") for _ in range(1 + spare)]
        c = EpisodeCheck(sims[0], "high", lambda: ((0,), 7), tries, seed=3, mode="open-loop")
        if spare:
            c.spare, c.executor = sims[1:], ThreadPoolExecutor(spare + 1)
        v = c.judge(scenario)
        assert all(s.x is None for s in sims)  # every try's episode ended
        return v, c.samples, sims

    alone, n_alone, _ = check(0)
    assert alone.confirmed and alone.how == "open-loop" and n_alone > 3 * 3  # (not at the first try)
    at_once, n_at_once, sims = check(3)
    assert at_once.witness == alone.witness  # the same first failing try
    assert n_alone <= n_at_once < n_alone + 3 * 3  # (at most the batch's three later tries more)
    assert all(s.steps for s in sims)  # every object took tries
    never, n_never, _ = check(3, tries=5)  # too few tries: none fails, the same open step either way
    assert never.open_steps == check(0, tries=5)[0].open_steps == [2] and n_never <= 5 * 3


def test_a_search_checks_by_whole_episodes_on_the_free_slots_objects_reproducibly(monkeypatch):
    from mfrl.learner.plausibility import EpisodeCheck

    batches = []
    real = EpisodeCheck._episodes_at_once
    monkeypatch.setattr(EpisodeCheck, "_episodes_at_once",
                        lambda self, steps, mode, width: (batches.append(width), real(self, steps, mode, width))[1])
    result, used, _, boundaries = search(4, episodic_low=True, episodic_check=("open-loop",))
    assert batches and max(batches) >= 2  # checks ran on several objects at once
    assert result.comparable() == search(4, episodic_low=True, episodic_check=("open-loop",))[0].comparable()
    assert result.failures and all(f.check == "open-loop" or f.check == "sampled" for f in result.failures)
    for f in result.failures:
        assert same_as_witness(f.witness, witness_transitions(EpisodicView(GridWorld(fidelity="high")), f.witness))
    assert not any(boundaries) and not any(o.open for o in used)
