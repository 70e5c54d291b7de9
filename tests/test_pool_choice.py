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


class Counting(GridWorld):
    """The grid world, counting the samples it answers (a batch's items each count); ``delay_s``
    a sample keeps a part of a batch busy long enough that the next part finds it busy."""

    def __init__(self, delay_s: float = 0.0) -> None:
        super().__init__("high")
        self.samples, self.delay_s = 0, delay_s

    def sample(self, state, action, seed):
        self.samples += 1
        if self.delay_s:
            time.sleep(self.delay_s)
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
                options = {"home": 0, "balance_s": None, **options}  # (the rules of choosing, unmoved by balancing)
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


def sample_thawing(pool: InstancePool, sim: Freezable, after_s: float, state, action: int, seed: int):
    """``pool.sample`` while ``sim`` is frozen, thawed ``after_s`` seconds after the call began."""
    sim.frozen.set()
    timer = threading.Timer(after_s, sim.frozen.clear)
    timer.start()
    try:
        return pool.sample(state, action, seed)
    finally:
        timer.join()


def lone_instance_gone(world, **options) -> InstancePool:
    """A pool of the one instance b, after b stopped and the pool saw its token go."""
    instances, make = world
    pool = make("b", home=0, **options)
    instances.stop("b")
    deadline = time.monotonic() + 10
    while pool.instances() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pool.instances() == []
    return pool


def test_sequential_calls_go_home_and_the_rotation_reaches_instances_sorted_before_it(world):
    instances, make = world
    pool = make("a", "b", "c", home=1)
    with pool._lock:  # the order calls try instances in: from home round the sorted list, each once
        assert [m.ref.instance for m in pool._usable(time.monotonic())] == ["b", "c", "a"]
    assert pool.sample(S[0], 1, 3) == HIGH.sample(S[0], 1, 3)
    assert calls(pool) == {"b": 1}  # home 1 of the sorted [a, b, c]
    instances.stop("b")
    instances.stop("c")
    deadline = time.monotonic() + 10  # their liveliness tokens go: the pool no longer counts them live
    while len(pool.instances()) > 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [r.instance for r in pool.instances()] == ["a"]
    assert [pool.sample(s, 2, 5) for s in S[:4]] == [HIGH.sample(s, 2, 5) for s in S[:4]]
    assert calls(pool)["a"] == 4  # the one before home takes over when the others are gone
    assert pool.stats().failures.get("b", 0) == 0  # (never tried: known gone, not found dead)
    home2 = make(home=2)
    b, c = instances.start("b", sim=Counting()), instances.start("c", sim=Counting())
    time.sleep(0.3)
    got = home2.sample_batch(S * 3, [k % 5 for k in range(len(S) * 3)], list(range(len(S) * 3)))
    assert got == [HIGH.sample(s, k % 5, k) for k, s in enumerate(S * 3)]
    assert set(calls(home2)) == {"a", "b", "c"}  # the batch's parts went to every idle instance
    # ... and each part holds items (a split that gives one instance every item and the others
    # empty batches would still call all three): three times S in three parts of len(S)
    assert (b.samples, c.samples) == (len(S), len(S)), (b.samples, c.samples)
    assert sum(calls(home2).values()) == 3  # one call per part, no empty part sent


@pytest.mark.slow
def test_a_slow_instance_is_passed_over_by_the_slow_factor_only(world):
    instances, make = world
    instances.start("a", delay_s=0.5)  # home, but 500 ms a call: over 3x a fast one even on a loaded machine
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


def test_a_call_with_no_live_instance_says_so_once_waits_retry_for_and_names_what_it_waited_for(world):
    """No instance failed (none is live): the call logs that it waits once, not at every poll, and
    gives up after ``retry_for`` with SimulatorUnavailable (there is no last error to pass on)."""
    from mfrl.protocol.errors import SimulatorUnavailable

    logs: list[str] = []
    pool = lone_instance_gone(world, retry_for=0.5, log_fn=logs.append)
    with pytest.raises(SimulatorUnavailable, match=r"^simulator gridworld/high: no instance answered 'sample'; "
                                                   r"gave up after 0.5 s$"):
        pool.sample(S[0], 0, 1)
    waits = [m for m in logs if "no usable instance" in m]
    assert waits == ["mfrl: no usable instance of gridworld/high; retrying on a live instance for up to 0.5 s"], logs


@pytest.mark.slow
def test_an_instance_whose_info_differs_is_left_out(world):
    instances, make = world
    a = instances.start("a", sim=Freezable())
    instances.start("b", sim=GridWorld("low"))  # announced as gridworld/high, but another simulator
    logs: list[str] = []
    pool = make(home=0, timeout=1.0, backoff_s=0.2, max_backoff_s=0.2, log_fn=logs.append, jitter=lambda: 1.0)
    pool.sample(S[0], 0, 1)  # a's info is the pool's
    # a times out: the call goes to b, whose info differs: left out, and a answers once thawed
    assert sample_thawing(pool, a, 0.8, S[1], 1, 2) == HIGH.sample(S[1], 1, 2)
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


def test_the_defaults_and_the_rules_of_choosing_at_their_edges(world):
    """The pool's defaults (the README's: slow at more than 3x the best latency, a back-off of
    0.5 s doubling to 10 s; a reply's timeout 10 s, 5 s to wait for a first instance, 30 s of
    retrying) and the edges of choosing: an instance is judged slow from its third answer on
    (``MIN_CALLS``), and its excess latency fades as exp(-unused / forget_s)."""
    import inspect
    import math

    params = inspect.signature(InstancePool).parameters
    assert {k: params[k].default for k in ("timeout", "wait", "retry_for", "home", "slow_factor", "forget_s",
                                           "backoff_s", "max_backoff_s", "balance_s")} == {
        "timeout": 10.0, "wait": 5.0, "retry_for": 30.0, "home": None, "slow_factor": 3.0, "forget_s": 5.0,
        "backoff_s": 0.5, "max_backoff_s": 10.0, "balance_s": 1.0}
    instances, make = world
    pool = make("a", "b", "c", log_fn=lambda _: None)  # every default but wait (the fixture's 5 s) and the log
    a, b, c = (pool._members[n] for n in "abc")
    pool.jitter = lambda: 1.0  # the whole period, to read it
    backoffs = []
    for _ in range(7):
        a.inflight += 1  # as a call that _pick reserved
        pool._set_aside(a, SimulatorTimeout("no reply"))
        backoffs.append(a.backoff)
    assert backoffs == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0] and a.inflight == 0
    a.down_until = 0.0

    def pick(b_latency: float, b_calls: int = 3, unused_s: float = 0.0) -> str:
        now = time.monotonic()
        for m, latency, calls in ((a, 1.0, 3), (b, b_latency, b_calls), (c, 2.9, 3)):
            m.latency, m.calls, m.last_used, m.inflight = latency, calls, now, 0
        b.last_used = now - unused_s
        a.inflight = 1  # home is busy: the first idle instance that is not slow is chosen
        with pool._lock:
            chosen = pool._pick(set())
        chosen.inflight -= 1
        return chosen.ref.instance

    assert pick(3.5) == "c"  # b is slow (3.5 > 3 x 1.0); c (2.9) is not
    assert pick(2.9) == "b"
    assert pick(3.5, b_calls=2) == "b"  # too few answers (MIN_CALLS, 3) to be judged slow
    assert pick(3.5, unused_s=1.0) == "c"  # 1 + 2.5 exp(-1/5) = 3.05: still slow
    assert pick(3.5, unused_s=1.2) == "b"  # 1 + 2.5 exp(-1.2/5) = 2.97: forgiven
    now = time.monotonic()
    b.latency, b.last_used = 3.5, now - 5.0
    assert pool._effective_latency(b, 1.0, now) == pytest.approx(1.0 + 2.5 * math.exp(-1.0))


def test_the_pool_as_a_simulator_and_what_it_refuses(world):
    """Every call of the Simulator protocol goes through the pool (info before any call, reset);
    a pool is refused a bad name or a non-positive timeout, and sample_batch lists of unequal
    lengths; repr, instances_used and close say and do what they claim."""
    from mfrl.protocol.errors import ConfigError, InvalidRequest

    instances, make = world
    pool = make("a", "b", home=0, timeout=0.5)  # a timeout below 1 s is a timeout
    assert repr(pool) == "InstancePool(gridworld/high: a, b)"
    assert pool.info() == HIGH.info() and pool.info() is pool.info()  # asked once, before any other call
    assert pool.reset(7) == HIGH.reset(7) and pool.reset(8) == HIGH.reset(8)
    assert pool.instances_used() == ["a"]  # b never answered
    with pytest.raises(InvalidRequest, match=r"needs as many actions and seeds as states, got 2, 1, 2"):
        pool.sample_batch(S[:2], [0], [1, 2])
    with pytest.raises(InvalidRequest, match=r"got 2, 2, 3"):
        pool.sample_batch(S[:2], [0, 1], [1, 2, 3])
    assert pool.sample_batch([S[0]], [1], [2]) == [HIGH.sample(S[0], 1, 2)]
    assert pool.sample_batch(S[:4], [1] * 4, [2] * 4) == [HIGH.sample(s, 1, 2) for s in S[:4]]  # in two parts
    assert pool._executor is not None
    session = pool.session
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match=f"timeout must be positive, got {bad}"):
            InstancePool(session, "gridworld", "high", timeout=bad, wait=0)
    for timeout in (1.0, 0.0):  # a bad name is named first, whatever else is wrong
        with pytest.raises(ConfigError, match="simulator name 'grid/world'"):
            InstancePool(session, "grid/world", "high", wait=0, timeout=timeout)
        with pytest.raises(ConfigError, match="fidelity 'hi gh'"):
            InstancePool(session, "gridworld", "hi gh", wait=0, timeout=timeout)
    proxies = [m.proxy for m in pool._members.values() if m.proxy is not None]  # (b's, if a part went to it)
    assert proxies and all(proxy._keys for proxy in proxies)
    pool.close()
    assert all(m.proxy is None for m in pool._members.values()) and pool._executor is None
    assert all(proxy._keys == {} for proxy in proxies)  # their key expressions undeclared
    assert not [t for t in threading.enumerate() if t.name.startswith("mfrl-pool")]  # the parts' threads ended
    instances.start("c")  # the liveliness subscriber is gone: a new instance is not followed any more
    time.sleep(1.0)
    assert sorted(pool._members) == ["a", "b"]
    pool.close()  # twice: nothing left to close


def test_latency_is_an_exponential_average_per_item_and_an_answer_ends_the_back_off(world):
    """_release: the latency of a call (per item of a batch) enters as 0.3 of the new average; an
    answer counts a call and clears the back-off, a failed call (no elapsed time) neither; a
    restarted instance's next back-off starts again from backoff_s."""
    instances, make = world
    pool = make("a", log_fn=lambda _: None, jitter=lambda: 1.0)
    a = pool._members["a"]
    a.inflight, a.latency, a.calls, a.backoff = 1, None, 0, 4.0
    a.last_used = 0.0
    pool._release(a, 2.0, items=4)
    assert (a.latency, a.calls, a.backoff, a.inflight) == (0.5, 1, 0.0, 0)
    assert time.monotonic() - a.last_used < 1.0  # used now: its excess latency fades from now on
    a.inflight, a.backoff = 1, 4.0
    pool._release(a, 1.5)
    assert a.latency == pytest.approx(0.7 * 0.5 + 0.3 * 1.5) and a.calls == 2 and a.backoff == 0.0
    a.inflight = 1
    pool._release(a, 0.0, items=0)  # (an empty batch counts as one item)
    assert a.latency == pytest.approx(0.7 * 0.8) and a.calls == 3
    a.inflight, a.backoff = 1, 4.0
    pool._release(a, None)
    assert a.calls == 3 and a.backoff == 4.0 and a.latency == pytest.approx(0.56) and a.inflight == 0
    a.last_used = 0.0
    for _ in range(3):
        a.inflight += 1
        pool._set_aside(a, SimulatorTimeout("no reply"))
    assert time.monotonic() - a.last_used < 1.0  # a failed call is a use too
    assert a.backoff == 10.0 and pool.stats().failures["a"] == 3  # 8, then the cap
    instances.stop("a")
    instances.start("a")  # its token goes and comes back: a fresh start
    deadline = time.monotonic() + 5
    while a.backoff and time.monotonic() < deadline:
        time.sleep(0.02)
    assert (a.alive, a.backoff, a.down_until, a.latency) == (True, 0.0, 0.0, None)
    a.inflight += 1
    pool._set_aside(a, SimulatorTimeout("no reply"))
    assert a.backoff == 0.5  # from backoff_s again, not doubled from what it had


class _Payload:
    def __init__(self, raw: bytes) -> None:
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


class _Reply:
    """A zenoh Reply as instance_stats reads it: ``ok`` (a sample) or ``err``, each with a payload."""

    def __init__(self, raw: bytes, ok: bool) -> None:
        sample = type("Sample", (), {"payload": _Payload(raw)})()
        self.ok, self.err = (sample, None) if ok else (None, sample)


class _StatsSession:
    """A session whose gets answer with the replies given per key (a unit test of how
    instance_stats reads each kind of answer; the across-the-wire cases are the test above)."""

    def __init__(self, replies: dict[str, "_Reply | None"]) -> None:
        self.replies, self.gets = replies, []

    def get(self, key, payload, timeout, consolidation):
        import zenoh

        self.gets.append((str(key), timeout))
        reply = self.replies[str(key).split("/")[-2]]  # .../{instance}/stats

        class Handler:
            def recv(self):
                if reply is None:
                    raise zenoh.ZError("no reply")
                return reply
        return Handler()


def test_instance_stats_names_each_kind_of_answer_it_cannot_use():
    from mfrl.protocol import keys
    from mfrl.protocol.keys import SimInstance
    from mfrl.protocol.messages import ErrorReply, ResetReply, encode_reply
    from mfrl.protocol.pool import instance_stats

    session = _StatsSession({"t": _Reply(b"Timeout", ok=False), "g": _Reply(b"\xc1garbage", ok=True),
                             "e": _Reply(encode_reply(ErrorReply(code="internal", message="it broke")), ok=False),
                             "r": _Reply(encode_reply(ResetReply(state=(1, 2, 3, 0))), ok=True), "n": None})
    refs = [SimInstance("gridworld", "high", n) for n in "ntger"]  # (one that does not answer first: the rest still count)
    out = instance_stats(session, refs, timeout=0.7)
    assert [k for k, _ in session.gets] == [str(keys.sim_key(r, "stats")) for r in refs]
    assert {t for _, t in session.gets} == {0.7}
    assert out[refs[0]] == "no reply" and out[refs[1]] == "timeout"
    assert out[refs[2]].startswith("bad reply: ")
    assert out[refs[3]] == "it broke" and out[refs[4]] == "unexpected ResetReply"


def test_a_new_pool_knows_every_live_instance_before_its_first_call_and_refuses_to_start_without_one(world):
    """The constructor's liveliness get: the first call of a new pool already goes to its home
    (not to whichever instance's token the subscriber happened to deliver first: without the get,
    a pool on a new session often knows one instance only at its first call - a race, so this
    catches its loss most times, not every time); with no live instance at all, the constructor
    gives up after ``wait`` naming what it waited for."""
    from mfrl.protocol.errors import SimulatorUnavailable

    instances, make = world
    session = make("a", "b", "c").session  # (starts the three instances)
    for home in (2, 1, 2, 1, 2):  # each on a new session (a subscriber alone often knows one instance first)
        with open_session(ZenohOptions(connect=tuple(instances.endpoints.values()))) as fresh:
            pool = InstancePool(fresh, "gridworld", "high", home=home, wait=5)
            try:
                assert pool.sample(S[0], 0, home) == HIGH.sample(S[0], 0, home)
                assert calls(pool) == {NAMES[home]: 1}, (home, calls(pool))
                assert pool.instances_used() == [NAMES[home]]  # one answered call is enough
            finally:
                pool.close()
    # this session reaches the instances' peers, so the message says what else may be wrong
    with pytest.raises(SimulatorUnavailable, match=r"gridworld/nobody: no live instance at start .* after 0.3 s.*; if it "
                                                   r"runs, the service may be refusing this learner \(credentials"):
        InstancePool(session, "gridworld", "nobody", wait=0.3)


def test_choosing_among_busy_slow_and_barely_measured_instances(world):
    """_pick when the simple cases do not decide: a latency measured on fewer than MIN_CALLS
    answers does not set the best; within 1 ms of the slow bound an instance is not slow (the
    bound of very fast instances); with none idle, the least busy instance that is not slow."""
    instances, make = world
    pool = make("a", "b", "c", log_fn=lambda _: None)

    def pick(**members: tuple[float, int, int]) -> str:  # name: (latency, calls, calls in flight)
        now = time.monotonic()
        for name, (latency, n, inflight) in members.items():
            m = pool._members[name]
            m.latency, m.calls, m.inflight, m.last_used = latency, n, inflight, now
        with pool._lock:
            chosen = pool._pick(set())
        chosen.inflight -= 1
        return chosen.ref.instance

    # b answered twice, fast: not yet the best, so c (2.9x a's) is not slow, and the idle one
    assert pick(a=(1.0, 3, 1), b=(0.2, 2, 1), c=(2.9, 3, 0)) == "c"
    # 0.9 ms against a best of 0.1 ms: more than 3x, but within 1 ms of it (2 ms is slow)
    assert pick(a=(1e-4, 3, 1), b=(2e-3, 3, 0), c=(9e-4, 3, 0)) == "c"
    # all busy: the least busy one that is not slow (b is the least busy, but slow)
    assert pick(a=(1.0, 3, 2), b=(5.0, 3, 1), c=(1.0, 3, 3)) == "a"
    assert pick(a=(1.0, 3, 3), b=(1.0, 3, 1), c=(1.0, 3, 2)) == "b"


def test_an_error_the_simulator_answers_reaches_the_caller_once_and_frees_its_instance(world):
    """An error *reply* (the simulator refuses an action it does not have) is raised as it is and
    not repeated on another instance (every instance would answer it the same way); the instance
    it went to is free again, so the next call goes home, and the refused call is not counted."""
    from mfrl.protocol.errors import InvalidRequest
    from mfrl.protocol.keys import SimInstance
    from mfrl.protocol.messages import StatsReply
    from mfrl.protocol.pool import instance_stats

    instances, make = world
    pool = make("a", "b", home=0)
    with pytest.raises(InvalidRequest):
        pool.sample(S[0], 99, 1)
    assert pool._members["a"].inflight == 0 and pool._members["b"].inflight == 0
    assert pool.sample(S[1], 0, 1) == HIGH.sample(S[1], 0, 1)
    assert calls(pool) == {"a": 1}
    b = SimInstance("gridworld", "high", "b")
    stats = instance_stats(pool.session, [b], timeout=2.0)
    assert isinstance(stats[b], StatsReply) and stats[b].calls == 0  # never asked


def test_a_protocol_error_or_another_exception_of_a_call_reaches_the_caller_and_frees_the_instance(world):
    """A ProtocolError of an instance that is not left out (a reply the proxy cannot read) and any
    other exception of a call go to the caller as they are, after one try, with the instance freed."""
    from mfrl.protocol.errors import ProtocolError

    instances, make = world
    pool = make("a", "b", home=0, log_fn=lambda _: None)
    assert pool.sample(S[0], 0, 1) == HIGH.sample(S[0], 0, 1)  # a's proxy exists, its info checked
    a = pool._members["a"]
    for error in (ProtocolError("a reply of another protocol"), RuntimeError("boom")):
        asked: list[tuple] = []

        def broken(*args, error=error):
            asked.append(args)
            raise error

        a.proxy.sample = broken
        with pytest.raises(type(error), match=str(error)):
            pool.sample(S[1], 0, 2)
        assert len(asked) == 1 and a.inflight == 0 and pool._members["b"].inflight == 0, (error, asked)
        assert calls(pool) == {"a": 1}  # the failed call not counted, b never asked


def test_with_no_back_off_a_dead_instance_is_not_asked_again_by_the_same_call(world):
    """backoff_s = 0 sets a dead instance aside for no time at all; the call still moves on to
    another instance rather than asking the dead one again and again."""
    instances, make = world
    a = instances.start("a", sim=Freezable())
    pool = make("b", home=0, timeout=0.5, backoff_s=0.0, max_backoff_s=0.0, log_fn=lambda _: None)
    assert pool.sample(S[0], 0, 1) == HIGH.sample(S[0], 0, 1)
    a.frozen.set()
    try:
        assert pool.sample(S[1], 0, 1) == HIGH.sample(S[1], 0, 1)
        assert pool.stats().failures["a"] == 1 and calls(pool) == {"a": 1, "b": 1}
    finally:
        a.frozen.clear()


def test_a_call_that_waited_for_an_instance_says_when_one_answers_again(world):
    instances, _ = world
    logs: list[str] = []
    pool = lone_instance_gone(world, retry_for=15.0, log_fn=logs.append)
    timer = threading.Timer(0.3, instances.start, args=("b",))
    timer.start()
    try:
        assert pool.sample(S[2], 1, 3) == HIGH.sample(S[2], 1, 3)
    finally:
        timer.join()
    assert [m for m in logs if "usable" in m or "again" in m] == [
        "mfrl: no usable instance of gridworld/high; retrying on a live instance for up to 15 s",
        "mfrl: simulator gridworld/high answers again (gridworld/high/b)"], logs


def test_each_instance_is_asked_for_its_info_once(world):
    instances, make = world
    pool = make("a", home=0)
    assert pool.sample(S[0], 0, 1) == HIGH.sample(S[0], 0, 1)
    proxy = pool._members["a"].proxy
    asked: list[int] = []
    real = proxy.info
    proxy.info = lambda: asked.append(1) or real()
    for k in range(3):
        assert pool.sample(S[k], 1, k) == HIGH.sample(S[k], 1, k)
    assert pool.sample_batch(S[:2], [0, 1], [5, 6]) == [HIGH.sample(S[0], 0, 5), HIGH.sample(S[1], 1, 6)]
    assert asked == []  # checked once, at its first call


def test_a_batch_goes_whole_to_a_lone_idle_instance_and_in_halves_to_two(world):
    instances, make = world
    a = instances.start("a", sim=Counting(delay_s=0.01))
    pool = make(home=0)
    assert pool.sample_batch([], [], []) == []  # an empty batch is one (empty) call
    items, actions, seeds = S[:10], [k % 5 for k in range(10)], list(range(10))
    expect = [HIGH.sample(s, u, k) for s, u, k in zip(items, actions, seeds)]
    assert pool.sample_batch(items, actions, seeds) == expect
    assert calls(pool) == {"a": 2} and a.samples == 10  # one call, not parts sent to the same instance
    b = instances.start("b", sim=Counting(delay_s=0.01))
    deadline = time.monotonic() + 10
    while len(pool.instances()) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pool.sample_batch(items, actions, seeds) == expect
    assert calls(pool) == {"a": 3, "b": 1} and (a.samples, b.samples) == (15, 5)


def test_latency_is_measured_per_item_of_each_part_of_a_split_batch(world):
    """Every instance sleeps 100 ms a sample, so a latency per item below 100 ms is a miscount: a
    single call's whole time is its latency (not half of it), and each part of a split batch is
    divided by its own number of items (not by more)."""
    instances, make = world
    instances.start("a", delay_s=0.1)
    instances.start("b", delay_s=0.1)
    pool = make(home=0)
    assert pool.sample(S[0], 0, 1) == HIGH.sample(S[0], 0, 1)
    assert pool._members["a"].latency >= 0.1
    assert pool.sample_batch(S[:4], [0] * 4, list(range(4))) == [HIGH.sample(s, 0, k) for k, s in enumerate(S[:4])]
    assert calls(pool) == {"a": 2, "b": 1}
    assert pool._members["a"].latency >= 0.1 and pool._members["b"].latency >= 0.1, pool._members


@pytest.mark.slow
def test_with_no_back_off_an_instance_that_failed_is_asked_again_at_once_not_after_a_wait(world):
    """The only instance times out; with backoff_s = 0 it is usable again at once, so the call
    asks it again straight away (no "no usable instance" wait) until it answers."""
    instances, make = world
    a = instances.start("a", sim=Freezable())
    logs: list[str] = []
    pool = make(home=0, timeout=0.5, backoff_s=0.0, max_backoff_s=0.0, retry_for=15.0, log_fn=logs.append)
    assert pool.sample(S[0], 0, 1) == HIGH.sample(S[0], 0, 1)
    assert sample_thawing(pool, a, 0.8, S[1], 2, 4) == HIGH.sample(S[1], 2, 4)
    assert pool.stats().failures["a"] >= 1 and any("set aside for 0 s" in line for line in logs), logs
    assert not [line for line in logs if "no usable instance" in line], logs
