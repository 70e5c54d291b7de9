"""Serve any ``Simulator`` object as a Zenoh simulator service (see protocol/PROTOCOL.md).

``SimulatorService`` owns the protocol side: ``handle(op, payload)`` turns request bytes into
reply bytes and never raises, so it is testable without Zenoh. ``serve`` declares one
queryable per operation on the instance's own keys plus a liveliness token, and waits for
``stop``. ``run_service`` is the process around it: one session, SIGINT/SIGTERM set ``stop``,
and the session is always closed so the process never hangs at exit.

Every query gets a reply: an error inside a Zenoh callback would otherwise look like "no
simulator" to the learner. A lock serialises calls into the simulator, so plug-ins need
not be thread-safe (Zenoh may run callbacks of different queryables concurrently).
"""
from __future__ import annotations

import dataclasses
import logging
import signal
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import numpy as np
import zenoh

from mfrl.protocol import keys
from mfrl.protocol.errors import ConfigError, MfrlError, ProtocolError, SimulatorError
from mfrl.protocol.messages import (InfoReply, InfoRequest, ResetReply, ResetRequest,
                                    SampleBatchReply, SampleBatchRequest, SampleReply, SampleRequest,
                                    StatsReply, StatsRequest, decode_request, encode_reply, error_reply)
from mfrl.protocol.simulator import Simulator, SimulatorInfo, State, Transition
from mfrl.protocol.zenoh_config import ZenohOptions, open_session

log = logging.getLogger("mfrl.services")

EXPECTED_REQUEST = {"info": InfoRequest, "reset": ResetRequest, "sample": SampleRequest,
                    "sample_batch": SampleBatchRequest, "stats": StatsRequest}
UNCOUNTED = ("info", "stats")  # operations the served-call statistics leave out


class RateLimitedLog:
    """Warnings of one kind at most once per ``interval`` seconds; the next says how many were
    suppressed, so a client sending bad queries in a loop cannot grow the log without bound."""

    def __init__(self, logger: logging.Logger, interval: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger, self.interval, self.clock = logger, interval, clock
        self._last: dict[str, tuple[float, int]] = {}  # kind -> (time logged, suppressed since)
        self._guard = threading.Lock()

    def warning(self, kind: str, message: str, *args: Any) -> bool:
        """Log ``message % args`` unless one of ``kind`` was logged within ``interval``; True if logged."""
        now = self.clock()
        with self._guard:
            last, suppressed = self._last.get(kind, (None, 0))
            if last is not None and now - last < self.interval:
                self._last[kind] = (last, suppressed + 1)
                return False
            self._last[kind] = (now, 0)
        if suppressed:
            message += f" ({suppressed} more like it suppressed in the last {now - last:.0f} s)"
        self.logger.warning(message, *args)
        return True

    def flush(self) -> None:
        """Report what is still suppressed (at stop)."""
        with self._guard:
            pending = [(kind, n) for kind, (_, n) in self._last.items() if n]
            self._last.clear()
        for kind, n in pending:
            self.logger.warning("%d more warnings of kind %s were suppressed", n, kind)


class SimulatorService:
    """The protocol side of one simulator instance: request bytes in, reply bytes out."""

    def __init__(self, sim: Simulator, name: str | None = None, fidelity: str | None = None,
                 instance: str | None = None) -> None:
        info = sim.info()
        if not isinstance(info, SimulatorInfo):
            raise ConfigError(f"the simulator's info() returned {type(info).__name__}, expected SimulatorInfo")
        self.sim = sim
        # The service answers under the name and fidelity it is addressed by.
        self.info = dataclasses.replace(info, name=name or info.name, fidelity=fidelity or info.fidelity)
        self.ref = keys.SimInstance(self.info.name, self.info.fidelity, instance or keys.default_instance())
        self._info_reply = encode_reply(InfoReply.from_info(self.info))
        self._dim = self.info.state_space.dim
        self._lock = threading.Lock()
        self.warnings = RateLimitedLog(log)
        self._started = time.monotonic()
        self._stats_lock = threading.Lock()
        self.calls = self.samples = self.errors = 0
        self.busy_s = 0.0  # summed time from query to reply of the counted calls

    # -- protocol ------------------------------------------------------------------------

    def handle(self, op: str, payload: bytes) -> tuple[bool, bytes]:
        """Answer one request: ``(True, reply)`` or ``(False, error reply)``; never raises."""
        if op in UNCOUNTED:
            return self._handle(op, payload)
        start = time.perf_counter()
        ok, reply = self._handle(op, payload)
        with self._stats_lock:  # (queryables of different operations may answer concurrently)
            self.busy_s += time.perf_counter() - start
            self.calls += 1
            self.errors += not ok
        return ok, reply

    def stats(self) -> StatsReply:
        """What this instance has served since it started."""
        return StatsReply(calls=self.calls, samples=self.samples, errors=self.errors,
                          mean_latency_ms=1000 * self.busy_s / self.calls if self.calls else 0.0,
                          uptime_s=time.monotonic() - self._started)

    def _handle(self, op: str, payload: bytes) -> tuple[bool, bytes]:
        try:
            request = decode_request(payload)
            if type(request) is not EXPECTED_REQUEST[op]:
                raise ProtocolError(f"a {type(request).__name__} was sent to the {op!r} key; "
                                    f"that key takes a {EXPECTED_REQUEST[op].__name__}")
            match request:
                case InfoRequest():
                    return True, self._info_reply
                case StatsRequest():
                    return True, encode_reply(self.stats())
                case ResetRequest(seed=seed):
                    with self._lock:
                        state = self.sim.reset(seed)
                    return True, self._encode(ResetReply(state=self._state(state, "reset")))
                case SampleRequest(state=state, action=action, seed=seed):
                    with self._lock:
                        t = self.sim.sample(state, action, seed)
                        self.samples += 1
                    return True, self._encode(self._build(SampleReply.from_transition, self._transition(t)))
                case SampleBatchRequest():
                    with self._lock:
                        ts = [self._sample_item(i, s, a, z) for i, (s, a, z) in enumerate(request.items())]
                        self.samples += len(ts)
                    return True, self._encode(self._build(SampleBatchReply.from_transitions, ts, self._dim))
        except Exception as e:  # noqa: BLE001 - every failure becomes an error reply
            if isinstance(e, ProtocolError):  # a client's fault, but worth knowing about (rate-limited)
                self.warnings.warning(f"protocol:{op}", "%s: refused a malformed %s request: %s", self.ref, op, e)
            elif not isinstance(e, MfrlError):
                self.warnings.warning(f"{op}:{type(e).__name__}", "%s: %s raised %s: %s", self.ref, op,
                                      type(e).__name__, e)
            return False, error_reply(e)
        raise AssertionError("unreachable")  # pragma: no cover

    def _sample_item(self, i: int, state: State, action: int, seed: int) -> Transition:
        try:
            return self._transition(self.sim.sample(state, action, seed))
        except MfrlError as e:
            e.args = (f"batch item {i}: {e}",)
            raise
        except Exception as e:  # noqa: BLE001
            raise SimulatorError(f"batch item {i}: {type(e).__name__}: {e}") from e

    def _build(self, make: Callable[..., Any], *args: Any) -> Any:
        """A reply from the simulator's results; an info that is not plain data is its fault."""
        try:
            return make(*args)
        except ValueError as e:
            raise SimulatorError(f"{self.ref}: sample returned an info that cannot be sent: {e}") from e

    def _encode(self, reply: Any) -> bytes:
        try:
            return encode_reply(reply)
        except ProtocolError as e:
            raise SimulatorError(f"{self.ref}: the simulator's result cannot be sent: {e}") from e

    def _state(self, state: Any, where: str) -> State:
        """A state as a tuple of Python ints of the announced dimension (NumPy ints accepted)."""
        dim = self._dim
        if (not isinstance(state, (tuple, list)) or len(state) != dim
                or not all(isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_)) for x in state)):
            raise SimulatorError(f"{self.ref}: {where} returned the state {state!r}, "
                                 f"not a tuple of {dim} ints")
        return tuple(int(x) for x in state)

    def _transition(self, t: Any) -> Transition:
        """Check what the simulator returned before it goes on the wire; say what is wrong."""
        if not isinstance(t, Transition):
            raise SimulatorError(f"{self.ref}: sample returned a {type(t).__name__}, expected a Transition")
        if not isinstance(t.info, dict):  # (its content is checked when the reply is built)
            raise SimulatorError(f"{self.ref}: sample returned an info that is a {type(t.info).__name__}, not a dict")
        if (type(t.reward) is float and type(t.terminal) is bool and type(t.failure) is bool
                and type(t.next_state) is tuple and len(t.next_state) == self._dim
                and all(type(x) is int for x in t.next_state)):
            return t  # plain Python values already: the common case, and the cheap one
        reward = t.reward
        if isinstance(reward, (bool, np.bool_)) or not isinstance(reward, (float, int, np.floating, np.integer)):
            raise SimulatorError(f"{self.ref}: sample returned the reward {reward!r}, not a number")
        if not all(isinstance(flag, (bool, np.bool_)) for flag in (t.terminal, t.failure)):
            raise SimulatorError(f"{self.ref}: sample returned terminal={t.terminal!r}, failure={t.failure!r}; "
                                 "both must be bools")
        return Transition(self._state(t.next_state, "sample"), float(reward), bool(t.terminal), bool(t.failure), t.info)

    # -- Zenoh ---------------------------------------------------------------------------

    def _callback(self, key: zenoh.KeyExpr, op: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            try:
                payload = query.payload
                ok, data = self.handle(op, b"" if payload is None else payload.to_bytes())
                if ok:
                    query.reply(key, data)
                else:
                    query.reply_err(data)
            except BaseException as e:  # noqa: BLE001 - never let an exception reach Zenoh
                log.error("%s: cannot answer a %s query: %s: %s", self.ref, op, type(e).__name__, e)
                try:
                    query.reply_err(error_reply(e))
                except BaseException:  # noqa: BLE001
                    pass

        return on_query

    def serve(self, session: zenoh.Session, stop: threading.Event,
              ready: Callable[["SimulatorService"], None] | None = None) -> None:
        """Declare the queryables and the liveliness token, wait for ``stop``, undeclare."""
        alive = keys.sim_alive_key(self.ref)
        if any(r.ok is not None for r in session.liveliness().get(alive, timeout=1.0)):
            raise ConfigError(f"instance {self.ref} is already being served; give this one another --instance")
        # declared key expressions travel as small ids instead of strings
        declared = {op: session.declare_keyexpr(keys.sim_key(self.ref, op)) for op in keys.OPERATIONS}
        queryables = [session.declare_queryable(key, self._callback(key, op)) for op, key in declared.items()]
        token = session.liveliness().declare_token(alive)
        try:
            if ready is not None:
                ready(self)
            wait_for(stop)
        finally:
            token.undeclare()  # first, so no new client picks this instance while it goes
            for q in queryables:
                q.undeclare()
            self.warnings.flush()


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT and SIGTERM set while inside (the old handlers come back after)."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda signum, frame: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def wait_for(stop: threading.Event) -> None:
    """Block the main thread until ``stop`` is set (waking now and then, so signals get in)."""
    while not stop.wait(0.25):
        pass


def run_service(service: SimulatorService, options: ZenohOptions,
                ready: Callable[[SimulatorService], None] | None = None) -> int:
    """Serve until SIGINT or SIGTERM; return the process exit code (0 on a clean stop)."""
    if not options.has_endpoints:
        log.warning("no --listen, --connect, --zenoh-config or --multicast-scouting given: "
                    "no learner will find this service")
    with stop_on_signals() as stop, open_session(options) as session:
        service.serve(session, stop, ready)
    return 0


def print_ready(service: SimulatorService) -> None:
    """The line a supervisor (or a test) waits for before it sends queries."""
    print(f"mfrl-sim: serving {service.ref} on {keys.sim_prefix(service.ref)}/{{{','.join(keys.OPERATIONS)}}}",
          flush=True)

