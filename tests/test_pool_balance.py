"""Load spread across independent callers (issue 21 item 1): pools in different sessions that share
instances move their home to the instance least busy with *other* callers, by the ``stats`` the
services report (protocol/pool.py ``_Balancer``); an episodic caller connects to the quietest
instance (``quietest_instance``).

Real services on loopback sessions in this process (as tests/test_pool_choice.py), each pool on a
session of its own - as learners in different processes are. Each instance takes 20 ms a sample,
so a caller that keeps one busy shows in its stats.
"""
from __future__ import annotations

import threading
import time
import zlib
from contextlib import contextmanager

from mfrl.protocol.keys import SimInstance
from mfrl.protocol.pool import BALANCE_MARGIN, InstancePool, quietest_instance, session_home
from mfrl.protocol.zenoh_config import ZenohOptions, open_session
from test_pool_choice import S, Instances

DELAY_S = 0.02


class Calling:
    """A thread that keeps ``pool`` sampling until stopped."""

    def __init__(self, pool: InstancePool) -> None:
        self.pool, self.stop = pool, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        k = 0
        while not self.stop.is_set():
            self.pool.sample(S[k % len(S)], k % 4, k)
            k += 1

    def end(self) -> None:
        self.stop.set()
        self.thread.join(10)


@contextmanager
def running(names: str, n_sessions: int, delay_s: float = DELAY_S):
    """Services ``names`` (one instance each, ``delay_s`` a sample) and ``n_sessions`` sessions to
    them, one per caller; everything closed at the end."""
    instances = Instances()
    opened = []
    try:
        for name in names:
            instances.start(name, delay_s=delay_s)
        for _ in range(n_sessions):
            opened.append(open_session(ZenohOptions(connect=tuple(instances.endpoints.values()))))
        yield opened
    finally:
        for session in opened:
            session.close()
        instances.close()


def pool_on(session, **options) -> InstancePool:
    pool = InstancePool(session, "gridworld", "high", wait=5, **options)
    deadline = time.monotonic() + 10
    while len(pool.instances()) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    return pool


def calls_now(pool: InstancePool) -> dict[str, int]:
    return dict(pool.stats().calls)


def since(pool: InstancePool, before: dict[str, int]) -> dict[str, int]:
    return {k: v - before.get(k, 0) for k, v in pool.stats().calls.items() if v - before.get(k, 0)}


def test_two_callers_on_one_instance_spread_over_two_by_the_services_stats():
    """Two pools (two sessions) both start on instance a. The one whose coin says move (jitter 0:
    also the shortest period) moves to b, the idle one, once it sees a busy with the other's
    calls; the other measures too but keeps its home (its coin says stay). From then on each
    keeps its own instance: a pool does not count its own calls as another's load."""
    with running("ab", 2) as (s1, s2):
        mover = pool_on(s1, home=0, balance_s=0.2, jitter=lambda: 0.0)
        stayer = pool_on(s2, home=0, balance_s=0.2, jitter=lambda: 0.9)
        callers = [Calling(mover), Calling(stayer)]
        deadline = time.monotonic() + 10
        while mover.preferred is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert mover.preferred == "b" and stayer.preferred is None
        time.sleep(0.2)  # (the call in flight when it moved ends on a)
        m0, s0 = calls_now(mover), calls_now(stayer)
        time.sleep(1.5)  # several more rounds of both
        for c in callers:
            c.end()
        assert mover.preferred == "b" and stayer.preferred is None
        assert set(since(mover, m0)) == {"b"} and set(since(stayer, s0)) == {"a"}
        assert stayer._balancer.rounds >= 3  # it measured, and did not move
        mover.close()
        stayer.close()
        assert not mover._balancer._thread.is_alive() and not stayer._balancer._thread.is_alive()
        # the next pool of the mover's session (a study worker's next trial) starts where it moved to
        for session, first in ((s1, "b"), (s2, "a")):
            nxt = pool_on(session, home=0, balance_s=None)
            nxt.sample(S[0], 0, 1)
            assert nxt.preferred == (None if first == "a" else "b") and set(since(nxt, {})) == {first}
            nxt.close()


def test_a_caller_alone_keeps_its_home_however_busy_it_keeps_it():
    """One pool keeping instance a busy all the time (its own calls, subtracted) never moves, even
    with a coin that always says move."""
    with running("ab", 1) as (s1,):
        pool = pool_on(s1, home=0, balance_s=0.2, jitter=lambda: 0.0)
        caller = Calling(pool)
        time.sleep(1.5)
        caller.end()
        assert pool._balancer.rounds >= 5 and pool.preferred is None
        assert set(calls_now(pool)) == {"a", "b"} and pool.stats().calls["b"] == 0
        pool.close()


def test_a_round_moves_only_past_the_margin_and_on_the_coin(monkeypatch):
    """``_Balancer.round`` on measured figures: the home busier with others than the best by no more
    than BALANCE_MARGIN stays; by more, it moves when the coin (jitter) is below one half, not at
    one half. Instances that did not answer, or answered fewer calls than before (restarted), are
    left out of the round."""
    from mfrl.protocol import pool as pool_module
    from mfrl.protocol.messages import StatsReply

    with running("ab", 1, delay_s=0.0) as (s1,):
        coin = [0.0]
        pool = pool_on(s1, home=0, balance_s=None, jitter=lambda: coin[0])
        answers: dict[str, object] = {}

        def stats(calls_a: int, busy_a: float, calls_b: int, busy_b: float, t: float):
            answers.clear()
            for n, calls, busy in (("a", calls_a, busy_a), ("b", calls_b, busy_b)):
                answers[n] = StatsReply(calls=calls, samples=calls, errors=0,
                                        mean_latency_ms=busy * 1000 / calls if calls else 0.0, uptime_s=t)

        monkeypatch.setattr(pool_module, "instance_stats", lambda session, rs, timeout: {
            r: answers[r.instance] for r in rs if r.instance in answers})
        clock = [100.0]
        bal = pool_module._Balancer(pool, 1.0, clock=lambda: clock[0])
        stats(0, 0.0, 0, 0.0, 0)
        assert bal.round() is None  # a first answer only sets the reference
        clock[0] += 1.0
        stats(100, 0.05 + BALANCE_MARGIN - 0.01, 100, 0.05, 1)  # a busier by less than the margin
        assert bal.round() is None and pool.preferred is None
        clock[0] += 1.0
        stats(200, 0.2 + 0.06 + BALANCE_MARGIN, 200, 0.1, 2)  # by more than it, coin at 0.5: stays
        coin[0] = 0.5
        assert bal.round() is None and pool.preferred is None
        clock[0] += 2.0  # (per second: the same busy time over twice the time is half as busy)
        stats(300, 0.4 + 0.06 + 2 * BALANCE_MARGIN, 300, 0.15, 4)
        assert bal.round() is None and pool.preferred is None  # 0.5 busier: coin 0.5 still stays
        clock[0] += 1.0
        stats(400, 0.6 + 0.06 + 2 * BALANCE_MARGIN, 400, 0.2, 5)
        coin[0] = 0.49
        assert bal.round() == "b" and pool.preferred == "b"
        pool.preferred = None
        clock[0] += 1.0
        stats(10, 0.9, 500, 0.25, 6)  # a restarted: left out, nothing to compare with
        assert bal.round() is None and pool.preferred is None
        clock[0] += 1.0
        answers.pop("a")  # no answer: left out
        assert bal.round() is None and "a" not in bal._seen
        assert bal.rounds == 7
        pool.close()


def test_the_quietest_instance_is_the_one_nobody_keeps_busy_and_ties_go_in_order_from_home():
    with running("abc", 2) as (s1, s2):
        refs = [SimInstance("gridworld", "high", n) for n in "abc"]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            from mfrl.protocol.client import discover
            if len(discover(s2, "gridworld", "high")) == 3:
                break
        assert [quietest_instance(s2, refs, home).instance for home in (0, 1, 2, 4)] == ["a", "b", "c", "b"]
        assert quietest_instance(s2, refs[:1], 5) == refs[0]
        busy = pool_on(s1, home=1, balance_s=None)  # keeps b busy
        caller = Calling(busy)
        time.sleep(0.2)
        try:
            assert quietest_instance(s2, refs, 1).instance == "c"
            assert quietest_instance(s2, refs, 0).instance == "a"
        finally:
            caller.end()
            busy.close()


def test_a_pool_given_no_home_starts_from_its_sessions_hash():
    with running("abc", 2, delay_s=0.0) as (s1, s2):
        for s in (s1, s2):
            assert session_home(s) == zlib.crc32(str(s.info.zid()).encode())
            pool = InstancePool(s, "gridworld", "high", wait=5, balance_s=None)
            deadline = time.monotonic() + 10
            while len(pool.instances()) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            pool.sample(S[0], 0, 1)
            assert {k for k, v in pool.stats().calls.items() if v} == {"abc"[session_home(s) % 3]}
            pool.close()
