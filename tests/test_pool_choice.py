"""How InstancePool chooses, sets aside and takes back instances - in one process.

The instances are real ``SimulatorService`` objects served in this process, each on a Zenoh
session of its own on a loopback port, so these tests are fast enough for the mutation run (dev/mutate.py) and each pins one rule of the pool: the home
rotation, the slow factor, the back-off and its growth, a restarted instance's fresh
start, and instances that each failed once being tried again within ``retry_for``.
"""
from __future__ import annotations

import threading
import time

import pytest

from mfrl.protocol.errors import SimulatorTimeout
from mfrl.protocol.pool import InstancePool
from mfrl.protocol.server import SimulatorService
from mfrl.protocol.zenoh_config import ZenohOptions, open_session
from mfrl.services.costly import CostlySimulator
from mfrl.services.gridworld import GridWorld
from procs import endpoint, free_port

HIGH = GridWorld("high")
S = [(x, y, 3, 0) for x in range(4) for y in range(4)]


NAMES = ("a", "b", "c")


class Freezable(GridWorld):
    """The grid world, which holds every sample for ``HOLD_S`` while ``frozen`` is set (a frozen
    instance: its liveliness token stays up, its answers come after the pool's timeout)."""

    HOLD_S = 3.0

    def __init__(self) -> None:
        super().__init__("high")
        self.frozen = threading.Event()

    def sample(self, state, action, seed):
        if self.frozen.is_set():
            time.sleep(self.HOLD_S)
        return super().sample(state, action, seed)


class Instances:
    """Grid-world services by instance name, each on a session of its own listening on its own
    loopback port (so one's slowness does not hold up another's callbacks); start, stop, restart."""

    def __init__(self) -> None:
        self.endpoints = {name: endpoint(free_port()) for name in NAMES}
        self.running: dict[str, tuple[threading.Event, threading.Thread, object]] = {}

    def start(self, name: str, delay_s: float = 0.0, sim=None):
        ready = threading.Event()
        stop = threading.Event()
        sim = sim or (CostlySimulator(GridWorld("high"), delay_s) if delay_s else GridWorld("high"))
        service = SimulatorService(sim, name="gridworld", fidelity="high", instance=name)
        session = open_session(ZenohOptions(listen=(self.endpoints[name],)))
        thread = threading.Thread(target=service.serve, args=(session, stop, lambda _: ready.set()), daemon=True)
        thread.start()
        assert ready.wait(10)
        self.running[name] = (stop, thread, session)
        return sim

    def stop(self, name: str) -> None:
        stop, thread, session = self.running.pop(name)
        stop.set()
        thread.join(10)
        session.close()

    def close(self) -> None:
        for name in list(self.running):
            self.stop(name)


@pytest.fixture
def world():
    instances = Instances()
    pools: list[InstancePool] = []
    try:
        with open_session(ZenohOptions(connect=tuple(instances.endpoints.values()))) as session:
            def pool(*names: str, **options) -> InstancePool:
                for name in names:
                    if name not in instances.running:
                        instances.start(name)
                p = InstancePool(session, "gridworld", "high", wait=5, **options)
                pools.append(p)
                deadline = time.monotonic() + 10
                while len(p.instances()) < len(instances.running) and time.monotonic() < deadline:
                    time.sleep(0.01)
                return p

            try:
                yield instances, pool
            finally:
                for p in pools:
                    p.close()
    finally:
        instances.close()


def calls(pool: InstancePool) -> dict[str, int]:
    return {k: v for k, v in pool.stats().calls.items() if v}


def test_sequential_calls_go_home_and_the_rotation_reaches_instances_sorted_before_it(world):
    instances, make = world
    pool = make("a", "b", "c", home=1)
    assert pool.sample(S[0], 1, 3) == HIGH.sample(S[0], 1, 3)
    assert calls(pool) == {"b": 1}  # home 1 of the sorted [a, b, c]
    instances.stop("b")
    instances.stop("c")
    assert [pool.sample(s, 2, 5) for s in S[:4]] == [HIGH.sample(s, 2, 5) for s in S[:4]]
    assert calls(pool)["a"] == 4  # the one before home takes over when the others are gone
    home2 = make(home=2)
    instances.start("b")
    instances.start("c")
    time.sleep(0.3)
    got = home2.sample_batch(S * 3, [k % 5 for k in range(len(S) * 3)], list(range(len(S) * 3)))
    assert got == [HIGH.sample(s, k % 5, k) for k, s in enumerate(S * 3)]
    assert set(calls(home2)) == {"a", "b", "c"}  # the batch's parts went to every idle instance


@pytest.mark.slow
def test_a_slow_instance_is_passed_over_by_the_slow_factor_only(world):
    instances, make = world
    instances.start("a", delay_s=0.1)  # home, but 100 ms a call
    instances.start("b")
    for factor, expect in ((3.0, "b"), (1e6, "a")):
        pool = make(home=0, slow_factor=factor, forget_s=1e6)
        barrier = threading.Barrier(2)

        def warm(k: int) -> None:  # both busy at once: both answer enough calls to be measured
            barrier.wait()
            for i in range(4):
                pool.sample(S[i], k, i)

        threads = [threading.Thread(target=warm, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert min(pool.stats().calls.values()) >= 3, pool.stats()
        before = dict(pool.stats().calls)
        for i in range(6):
            pool.sample(S[i], 3, 100 + i)
        after = pool.stats().calls
        assert after[expect] - before.get(expect, 0) == 6, (factor, before, after)


@pytest.mark.slow
def test_a_frozen_instance_is_set_aside_for_a_back_off_that_starts_small_and_doubles(world):
    instances, make = world
    a = instances.start("a", sim=Freezable())
    logs: list[str] = []
    pool = make("b", home=0, timeout=1.0, backoff_s=0.2, max_backoff_s=0.8, log_fn=logs.append, jitter=lambda: 1.0)
    pool.sample(S[0], 0, 1)
    a.frozen.set()
    pauses = []
    for k in range(4):
        assert pool.sample(S[k], 1, k) == HIGH.sample(S[k], 1, k)  # b answers once a timed out
        pauses += [line.split("set aside for ")[1].split(" s")[0] for line in logs if "set aside" in line]
        logs.clear()
        time.sleep(0.9)  # every pause so far is over: a is tried first again, and times out again
    assert pauses == ["0.2", "0.4", "0.8", "0.8"]
    c = instances.start("c", sim=Freezable())  # frozen from the start, and first for home 2 of [a, b, c]
    c.frozen.set()
    logs.clear()
    half = make(home=2, timeout=1.0, backoff_s=0.2, jitter=lambda: 0.0, log_fn=logs.append)
    assert half.sample(S[1], 0, 1) == HIGH.sample(S[1], 0, 1)
    assert any("gridworld/high/c" in line and "set aside for 0.1 s" in line for line in logs), logs  # jitter: half


@pytest.mark.slow
def test_a_restarted_instance_starts_afresh_without_its_back_off(world):
    instances, make = world
    a = instances.start("a", sim=Freezable())
    pool = make("b", home=0, timeout=1.0, backoff_s=30.0, max_backoff_s=30.0)
    pool.sample(S[0], 0, 1)
    a.frozen.set()
    pool.sample(S[1], 0, 1)  # a timed out: set aside for 15-30 s
    assert pool.stats().failures["a"] == 1
    a.frozen.clear()
    instances.stop("a")
    instances.start("a")  # its liveliness token goes and comes back: a fresh chance
    deadline = time.monotonic() + 5
    while pool._members["a"].down_until > time.monotonic() and time.monotonic() < deadline:
        time.sleep(0.02)
    before = pool.stats().calls.get("a", 0)
    pool.sample(S[2], 0, 1)
    assert pool.stats().calls["a"] == before + 1  # home again at once, not after the back-off


@pytest.mark.slow
def test_instances_that_each_failed_once_are_tried_again_within_retry_for(world):
    instances, make = world
    a = instances.start("a", sim=Freezable())
    pool = make(home=0, retry_for=10.0, timeout=1.0, backoff_s=0.05, max_backoff_s=0.05)
    pool.sample(S[0], 0, 1)
    a.frozen.set()
    timer = threading.Timer(1.0, a.frozen.clear)
    timer.start()
    try:
        start = time.monotonic()
        assert pool.sample(S[3], 4, 9) == HIGH.sample(S[3], 4, 9)  # the only instance, failed, tried again
        assert time.monotonic() - start < 8 and pool.stats().failures["a"] >= 1
    finally:
        timer.join()
    short = make(retry_for=0.8, timeout=1.0, backoff_s=0.05)
    a.frozen.set()
    try:
        with pytest.raises(SimulatorTimeout, match="no instance answered 'sample'.*gave up after 0.8 s"):
            short.sample(S[0], 0, 1)  # a frozen one stays a timeout
    finally:
        a.frozen.clear()


@pytest.mark.slow
def test_an_instance_whose_info_differs_is_left_out(world):
    instances, make = world
    a = instances.start("a", sim=Freezable())
    instances.start("b", sim=GridWorld("low"))  # announced as gridworld/high, but another simulator
    logs: list[str] = []
    pool = make(home=0, timeout=1.0, backoff_s=0.2, max_backoff_s=0.2, log_fn=logs.append, jitter=lambda: 1.0)
    pool.sample(S[0], 0, 1)  # a's info is the pool's
    a.frozen.set()  # a times out: the call goes to b, whose info differs: left out, and a answers once thawed
    timer = threading.Timer(0.8, a.frozen.clear)
    timer.start()
    try:
        assert pool.sample(S[1], 1, 2) == HIGH.sample(S[1], 1, 2)
    finally:
        timer.join()
    assert [r.instance for r in pool.instances()] == ["a"] and any("its info differs" in line for line in logs)
    assert pool.stats().calls.get("b", 0) == 0


def test_instance_stats_asks_every_instance_at_once_and_says_why_one_did_not_answer(world):
    from mfrl.protocol.keys import SimInstance
    from mfrl.protocol.messages import StatsReply
    from mfrl.protocol.pool import instance_stats

    instances, make = world
    pool = make("a", "b", home=0)
    for k in range(3):
        pool.sample(S[k], 0, k)
    refs = [SimInstance("gridworld", "high", n) for n in ("a", "b", "gone")]
    stats = instance_stats(pool.session, refs, timeout=1.0)
    assert isinstance(stats[refs[0]], StatsReply) and stats[refs[0]].calls == 3 and stats[refs[0]].samples == 3
    assert isinstance(stats[refs[1]], StatsReply) and stats[refs[1]].calls == 0
    assert stats[refs[2]] == "no reply"
