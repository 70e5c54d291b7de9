"""Every live instance of one simulator name and fidelity, seen as one ``Simulator``.

Every call is a pure function of its arguments (the seed travels with it), so any instance
may answer any call and the results are bit-identical whichever answers. ``InstancePool``
uses that to keep every instance busy:

* it follows the instances' liveliness tokens (a subscriber with history), so instances
  that start later join the pool and instances that stop leave it;
* a call goes to an idle instance (no call of this pool in flight there) that is not slow,
  trying instances in order from the pool's *home*: at first the instance ``home`` indexes
  (a study's worker slot; unset, a hash of the Zenoh session's id, so that independent
  learners start out on different instances), then, every ``balance_s`` seconds or so, the
  instance least busy with *other* callers' queries: each instance's ``stats`` (calls and
  mean latency served) give the time it spent serving in the last period, less the calls of
  this pool (``_Balancer``). A pool moves home only when its home is busier with others by
  more than ``BALANCE_MARGIN`` of the time, and then only with probability one half, so that
  two pools that both see the other on their shared instance do not both move every period.
  A new pool of a session starts on the home its session's last pool moved to (a study
  worker's trials are short: each trial's pool would start over from the hash otherwise);
* an instance is *slow* when its recent latency (an exponential average of this pool's
  calls, once it has answered ``MIN_CALLS``) is more than ``slow_factor`` times the best
  instance's; the gap decays with time
  unused (``forget_s``), so a slow instance is skipped and retried later;
* a *dead* instance (no reply, or no reply in time) is set aside for a back-off that
  doubles from ``backoff_s`` up to ``max_backoff_s`` (each period drawn with jitter, between
  half and all of it, so that pools that lost one instance do not all come back to it at
  once; it moves only wall time, never a result), and the call is repeated at once on
  another instance; with no instance left, the pool waits up to ``retry_for`` seconds for
  one to appear before it gives up with ``SimulatorUnavailable``;
* ``sample_batch`` splits a batch over the idle instances and sends the parts concurrently
  (results in request order).

An error *reply* (the simulator rejected the request) is not retried elsewhere: every
instance would answer it the same way.
"""
from __future__ import annotations

import logging
import math
import random
import threading
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

import zenoh

from mfrl.protocol import keys
from mfrl.protocol.client import RemoteSimulator, connection_hint, discover
from mfrl.protocol.errors import InvalidRequest, ProtocolError, SimulatorTimeout, SimulatorUnavailable, bounded
from mfrl.protocol.keys import SimInstance
from mfrl.protocol.messages import ErrorReply, StatsReply, StatsRequest, decode_reply, encode_request
from mfrl.protocol.simulator import SimulatorInfo, State, Transition

log = logging.getLogger("mfrl.pool")
MIN_CALLS = 3  # calls an instance must have answered before its latency can make it "slow"
BALANCE_MARGIN = 0.1  # how much busier with other callers (fraction of the time) the home must be to move
_LAST_HOME: dict[tuple[str, str, str], str] = {}  # (session id, name, fidelity) -> the home its last pool moved to


@dataclass
class _Member:
    """What the pool knows of one instance."""

    ref: SimInstance
    proxy: RemoteSimulator | None = None
    alive: bool = True
    inflight: int = 0
    latency: float | None = None  # seconds per call (per item for batches), exponential average
    last_used: float = 0.0
    down_until: float = 0.0
    backoff: float = 0.0
    calls: int = 0
    served: int = 0  # calls of this pool the service counts in its stats (all but info)
    failures: int = 0
    checked: bool = False  # its info() was compared with the pool's
    excluded: str | None = None  # why it is never used (it disagrees with the others)


@dataclass
class PoolStats:
    """Per-instance counts of this pool's calls (for logs and tests)."""

    calls: dict[str, int] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)


class InstancePool:
    """A ``Simulator`` over every live instance of ``name``/``fidelity`` (see the module doc)."""

    def __init__(self, session: zenoh.Session, name: str, fidelity: str, *, timeout: float = 10.0,
                 wait: float = 5.0, retry_for: float = 30.0, home: int | None = None, slow_factor: float = 3.0,
                 forget_s: float = 5.0, backoff_s: float = 0.5, max_backoff_s: float = 10.0,
                 balance_s: float | None = 1.0, log_fn: Callable[[str], None] | None = None,
                 jitter: Callable[[], float] = random.random) -> None:
        keys.check_chunk(name, "simulator name")
        keys.check_chunk(fidelity, "fidelity")
        if timeout <= 0:
            raise ValueError(f"timeout must be positive, got {timeout}")
        self.session, self.name, self.fidelity = session, name, fidelity
        if balance_s is not None and not balance_s > 0:
            raise ValueError(f"balance_s must be positive (or None: no balancing), got {balance_s}")
        self.timeout, self.retry_for = float(timeout), float(retry_for)
        self.home = session_home(session) if home is None else int(home)
        # the home instance the balancer chose (None: the one ``home`` indexes); a new pool of the same
        # session, name and fidelity starts where the last one's balancer left it (a worker's next trial)
        self._homes_key = (str(session.info.zid()), name, fidelity)
        self.preferred: str | None = _LAST_HOME.get(self._homes_key)
        self.slow_factor, self.forget_s = slow_factor, forget_s
        self.backoff_s, self.max_backoff_s, self.jitter = backoff_s, max_backoff_s, jitter
        self.log = log_fn or log.warning
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._members: dict[str, _Member] = {}
        self._info: SimulatorInfo | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._balancer = None if balance_s is None else _Balancer(self, float(balance_s))
        self._subscriber = session.liveliness().declare_subscriber(
            keys.sim_alive_pattern(name, fidelity), self._on_token, history=True)
        # the subscriber's history comes in over a while; one liveliness get has the whole list now,
        # so the first calls already know every instance (and go to their home)
        for ref in discover(session, name, fidelity, timeout=min(2.0, max(wait, 0.1))):
            with self._changed:
                self._members.setdefault(ref.instance, _Member(ref))
                self._changed.notify_all()
        self._wait_for_member(wait, "at start")

    def __repr__(self) -> str:
        return f"InstancePool({self.name}/{self.fidelity}: {', '.join(sorted(self._members)) or 'no instance'})"

    # -- membership --------------------------------------------------------------------------

    def _on_token(self, sample: zenoh.Sample) -> None:
        ref = keys.parse_sim_alive_key(str(sample.key_expr))
        if ref is None:
            return
        with self._changed:
            member = self._members.get(ref.instance)
            if sample.kind == zenoh.SampleKind.PUT:
                if member is None:
                    self._members[ref.instance] = _Member(ref)
                else:  # back (restarted): give it a fresh chance
                    member.alive, member.down_until, member.backoff, member.latency = True, 0.0, 0.0, None
            elif member is not None:
                member.alive = False
            self._changed.notify_all()

    def instances(self) -> list[SimInstance]:
        """The instances currently believed live, sorted."""
        with self._lock:
            return sorted(m.ref for m in self._members.values() if m.alive and m.excluded is None)

    def instances_used(self) -> list[str]:
        """The instances that answered at least one of this pool's calls (a result's provenance)."""
        with self._lock:
            return sorted(i for i, m in self._members.items() if m.calls > 0)

    def stats(self) -> PoolStats:
        with self._lock:
            return PoolStats({i: m.calls for i, m in self._members.items()},
                             {i: m.failures for i, m in self._members.items()})

    def _usable(self, now: float) -> list[_Member]:
        """Live members not set aside, in order from ``home`` (call with the lock held)."""
        names = sorted(i for i, m in self._members.items() if m.alive and m.excluded is None and m.down_until <= now)
        if not names:
            return []
        k = names.index(self.preferred) if self.preferred in names else self.home % len(names)
        return [self._members[i] for i in names[k:] + names[:k]]

    def _wait_for_member(self, wait: float, when: str) -> None:
        deadline = time.monotonic() + wait
        with self._changed:
            while not self._usable(time.monotonic()):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SimulatorUnavailable(
                        f"simulator {self.name}/{self.fidelity}: no live instance {when} (no liveliness token on "
                        f"{keys.sim_alive_pattern(self.name, self.fidelity)} after {wait:g} s); start one with "
                        "`mfrl-sim serve ...` and check the --connect/--listen endpoints"
                        + (connection_hint(self.session) or "; if it runs, the service may be refusing this learner "
                           "(credentials, TLS, access list)"))
                self._changed.wait(min(left, 0.1))

    # -- choosing an instance ----------------------------------------------------------------

    def _effective_latency(self, m: _Member, best: float, now: float) -> float:
        """The member's latency, its excess over the best forgotten with time unused."""
        if m.latency is None:
            return best
        return best + (m.latency - best) * math.exp(-(now - m.last_used) / self.forget_s)

    def _pick(self, exclude: set[str]) -> _Member | None:
        """Reserve the instance for the next call (call with the lock held); None if none is usable."""
        now = time.monotonic()
        usable = [m for m in self._usable(now) if m.ref.instance not in exclude]
        if not usable:
            return None
        known = [m.latency for m in usable if m.latency is not None and m.calls >= MIN_CALLS]
        best = min(known) if known else 0.0
        fast = [m for m in usable if m.calls < MIN_CALLS or  # one slow first call says little
                self._effective_latency(m, best, now) <= self.slow_factor * best + 1e-3]
        idle = [m for m in fast if m.inflight == 0]
        chosen = idle[0] if idle else min(fast or usable, key=lambda m: m.inflight)
        chosen.inflight += 1
        return chosen

    def _release(self, m: _Member, elapsed: float | None, items: int = 1, served: bool = True) -> None:
        with self._lock:
            m.inflight -= 1
            m.last_used = time.monotonic()
            if elapsed is not None:
                per_item = elapsed / max(items, 1)
                m.latency = per_item if m.latency is None else 0.7 * m.latency + 0.3 * per_item
                m.calls += 1
                m.served += served
                m.backoff = 0.0

    def _set_aside(self, m: _Member, why: Exception) -> None:
        with self._lock:
            m.inflight -= 1
            m.failures += 1
            m.backoff = min(self.max_backoff_s, max(self.backoff_s, 2 * m.backoff))
            pause = m.backoff * (0.5 + 0.5 * self.jitter())
            m.down_until = time.monotonic() + pause
            m.last_used = time.monotonic()
        self.log(f"mfrl: {bounded(str(why))}; set aside for {pause:.2g} s, the call goes to another instance")

    def _proxy(self, m: _Member) -> RemoteSimulator:
        if m.proxy is None:
            m.proxy = RemoteSimulator(self.session, m.ref.name, m.ref.fidelity, m.ref.instance, timeout=self.timeout)
        if not m.checked:  # every instance must describe the same simulator
            info = m.proxy.info()
            if self._info is None:
                self._info = info
            elif info != self._info:
                m.excluded = "its info differs from the other instances'"
                raise ProtocolError(f"simulator {m.ref}: its info differs from that of the other instances of "
                                    f"{self.name}/{self.fidelity}; it is left out")
            m.checked = True
        return m.proxy

    def _call(self, op: str, *args: Any, items: int = 1) -> Any:
        """Run ``op`` on one instance, moving to another when one is dead or frozen."""
        if self._balancer is not None:
            self._balancer.start()
        deadline = time.monotonic() + self.retry_for
        tried: set[str] = set()
        last: Exception | None = None
        waited = False
        while True:
            with self._lock:
                m = self._pick(tried)
            if m is None:
                if tried:  # every usable instance failed this call once: start over
                    tried.clear()
                    with self._lock:
                        m = self._pick(tried)
            if m is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise (type(last) if last else SimulatorUnavailable)(  # a frozen one stays a timeout
                        f"simulator {self.name}/{self.fidelity}: no instance answered {op!r}"
                        + (f" (last: {last})" if last else "") + f"; gave up after {self.retry_for:g} s") from None
                if not waited:
                    waited = True
                    self.log(f"mfrl: no usable instance of {self.name}/{self.fidelity}; retrying on a live instance "
                             f"for up to {self.retry_for:g} s")
                with self._changed:
                    self._changed.wait(min(left, 0.1))
                continue
            try:
                proxy = self._proxy(m)  # (its first use asks for info: not part of the latency)
                start = time.perf_counter()
                result = getattr(proxy, op)(*args)
            except ProtocolError as e:
                if m.excluded is None:
                    self._release(m, None)
                    raise
                self._release(m, None)
                self.log(f"mfrl: {e}")
                tried.add(m.ref.instance)
                continue
            except (SimulatorUnavailable, SimulatorTimeout) as e:
                self._set_aside(m, e)
                tried.add(m.ref.instance)
                last = e
                continue
            except BaseException:
                self._release(m, None)
                raise
            self._release(m, time.perf_counter() - start, items, served=op != "info")
            if waited:
                self.log(f"mfrl: simulator {self.name}/{self.fidelity} answers again ({m.ref})")
            return result

    # -- the Simulator protocol --------------------------------------------------------------

    def info(self) -> SimulatorInfo:
        if self._info is None:
            self._call("info")
        assert self._info is not None
        return self._info

    def reset(self, seed: int) -> State:
        return self._call("reset", seed)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        return self._call("sample", state, action, seed)

    def sample_batch(self, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
        """The samples, in order; split over the idle instances and sent concurrently."""
        n = len(states)
        if not n == len(actions) == len(seeds):
            raise InvalidRequest(f"{self.name}/{self.fidelity}: sample_batch needs as many actions and seeds as "
                                 f"states, got {len(states)}, {len(actions)}, {len(seeds)}")
        with self._lock:
            now = time.monotonic()
            parts = max(1, min(n, sum(1 for m in self._usable(now) if m.inflight == 0)))
        if parts == 1:
            return self._call("sample_batch", states, actions, seeds, items=n)
        bounds = [n * k // parts for k in range(parts + 1)]
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=16, thread_name_prefix="mfrl-pool")
        futures = [self._executor.submit(self._call, "sample_batch", states[i:j], actions[i:j], seeds[i:j],
                                         items=j - i) for i, j in zip(bounds, bounds[1:])]
        out: list[Transition] = []
        for fut in futures:
            out.extend(fut.result())
        return out

    def close(self) -> None:
        """Stop the balancer; undeclare the liveliness subscriber and the proxies' key expressions."""
        if self._balancer is not None:
            self._balancer.stop()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        try:
            self._subscriber.undeclare()
        except zenoh.ZError:  # the session is already closed
            pass
        with self._lock:
            for m in self._members.values():
                if m.proxy is not None:
                    m.proxy.close()
                    m.proxy = None


def served_s(st: StatsReply) -> float:
    """Seconds an instance has spent serving calls since it started (its calls x their mean latency):
    two answers apart, how busy it was in between."""
    return st.calls * st.mean_latency_ms / 1000.0


def session_home(session: zenoh.Session) -> int:
    """A pool's first choice of instance when its caller gives none: a hash of the session's id (so
    that learners in different processes and hosts start out spread over the instances)."""
    return zlib.crc32(str(session.info.zid()).encode())


class _Balancer:
    """Moves a pool's home to the instance least busy with other callers (see the module doc).

    A thread, started by the pool's first call and stopped by ``close``, asks every usable instance
    for its ``stats`` about every ``period`` seconds (drawn between half and one and a half of it,
    so that pools do not ask in step). Between two answers of an instance, the time it spent
    serving is the growth of calls x mean latency; the share of it spent on other callers' calls is
    that time scaled by (its calls - this pool's calls there) / its calls, where this pool's calls
    in flight at either answer count as its own (the service may have counted them, the pool not
    yet). An instance restarted
    (fewer calls than before) or without an answer is left out of that round."""

    def __init__(self, pool: InstancePool, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.pool, self.period, self.clock = pool, period, clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seen: dict[str, tuple[float, int, float, int, int]] = {}  # instance -> time, calls, busy s,
        # our calls there answered and in flight
        self.rounds = 0

    def start(self) -> None:
        if self._thread is None and not self._stop.is_set():
            self._thread = threading.Thread(target=self._run, name="mfrl-pool-balance", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(self.period * (0.5 + self.pool.jitter())):
            try:
                self.round()
            except Exception as e:  # noqa: BLE001 - balancing only moves load, never a result
                if self._stop.is_set():
                    return
                log.debug("mfrl: load balancing round failed: %s", e)

    def round(self) -> str | None:
        """Ask the usable instances for their stats; move the pool's home if one is less busy with
        other callers by ``BALANCE_MARGIN``, with probability one half. The new home, or None."""
        pool = self.pool
        with pool._lock:
            members = pool._usable(time.monotonic())
        if len(members) < 2:
            return None
        answers = instance_stats(pool.session, [m.ref for m in members], timeout=min(1.0, self.period))
        now = self.clock()
        with pool._lock:  # (a call of ours in flight now may be in the service's count and not yet in ours)
            ours = {m.ref.instance: (m.served, m.inflight) for m in members}
        others: dict[str, float] = {}
        for m in members:
            st, name = answers.get(m.ref), m.ref.instance
            if not isinstance(st, StatsReply):
                self._seen.pop(name, None)
                continue
            busy, (served, inflight) = served_s(st), ours[name]
            before, self._seen[name] = self._seen.get(name), (now, st.calls, busy, served, inflight)
            if before is None or st.calls < before[1] or now <= before[0]:
                continue
            calls, mine = st.calls - before[1], served - before[3]
            share = max(calls - mine - inflight - before[4], 0) / calls if calls else 0.0
            others[name] = max(busy - before[2], 0.0) * share / (now - before[0])
        self.rounds += 1
        home = members[0].ref.instance  # (in order from the home)
        if home not in others:
            return None
        best = min(others, key=lambda name: (others[name], [m.ref.instance for m in members].index(name)))
        if others[home] - others[best] <= BALANCE_MARGIN or pool.jitter() >= 0.5:
            return None
        with pool._lock:
            pool.preferred = _LAST_HOME[pool._homes_key] = best
        log.info("mfrl: %s/%s: home moves from %s (%.0f%% busy with others) to %s (%.0f%%)", pool.name,
                 pool.fidelity, home, 100 * others[home], best, 100 * others[best])
        return best


def quietest_instance(session: zenoh.Session, refs: list[SimInstance], home: int, window: float = 0.25) -> SimInstance:
    """The instance of ``refs`` (sorted) that spent the least time serving in ``window`` seconds (two
    ``stats`` answers apart); ties, and instances that do not answer, in order from ``home``. For a
    caller that keeps to one instance (an episodic fidelity's episodes live on one)."""
    return quiet_order(session, refs, home, window)[0]


def quiet_order(session: zenoh.Session, refs: list[SimInstance], home: int, window: float = 0.25) -> list[SimInstance]:
    """``refs`` (sorted) from the quietest to the busiest, as ``quietest_instance`` ranks them: the
    instances for N connections that each keep to one (the slots of a concurrent search over an
    episodic fidelity, learner/slots.py), the quietest first."""
    if not refs:
        raise ValueError("quiet_order needs at least one instance")
    k = home % len(refs)
    ordered = refs[k:] + refs[:k]
    if len(ordered) == 1:
        return ordered
    first = instance_stats(session, ordered, timeout=1.0)
    time.sleep(window)
    second = instance_stats(session, ordered, timeout=1.0)

    def busy(ref: SimInstance) -> float:
        a, b = first.get(ref), second.get(ref)
        if not isinstance(a, StatsReply) or not isinstance(b, StatsReply) or b.calls < a.calls:
            return math.inf
        return served_s(b) - served_s(a)

    return sorted(ordered, key=lambda ref: (busy(ref), ordered.index(ref)))


def instance_stats(session: zenoh.Session, refs: list[SimInstance],
                   timeout: float = 2.0) -> dict[SimInstance, StatsReply | str]:
    """Ask every instance in ``refs`` for its ``stats`` at once; a str says why one did not answer."""
    payload = encode_request(StatsRequest())
    pending = [(ref, session.get(keys.sim_key(ref, "stats"), payload=payload, timeout=timeout,
                                 consolidation=zenoh.ConsolidationMode.NONE)) for ref in refs]
    out: dict[SimInstance, StatsReply | str] = {}
    for ref, handler in pending:  # every get is in flight already; recv waits for its own reply
        try:
            reply = handler.recv()
        except zenoh.ZError:
            out[ref] = "no reply"
            continue
        ok = reply.ok
        raw = ok.payload.to_bytes() if ok is not None else reply.err.payload.to_bytes()
        try:
            message = decode_reply(raw)
        except ProtocolError as e:
            out[ref] = "timeout" if raw == b"Timeout" else f"bad reply: {e}"
            continue
        out[ref] = message if isinstance(message, StatsReply) else (
            message.message if isinstance(message, ErrorReply) else f"unexpected {type(message).__name__}")
    return out
