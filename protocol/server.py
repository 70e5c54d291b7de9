"""Serve any ``Simulator`` object as a Zenoh simulator service (see protocol/PROTOCOL.md).

``SimulatorService`` owns the protocol side: ``handle(op, payload)`` turns request bytes into
reply bytes and never raises, so it is testable without Zenoh. ``serve`` declares one
queryable per operation on the instance's own keys plus a liveliness token, and waits for
``stop``. ``run_service`` is the process around it: one session, SIGINT/SIGTERM set ``stop``,
and the session is always closed so the process never hangs at exit.

An episodic simulator's episodes live here, in an ``EpisodeTable``: the service hands out
an id per episode, holds at most ``max_episodes`` open ones, forgets those idle for more
than ``idle_timeout`` seconds (so a learner that dies leaks nothing), and since the one
simulator object holds one episode at a time, a step of another open episode first
replays that episode's begin and steps (the simulator is a function of its seeds).

Every query gets a reply: an error inside a Zenoh callback would otherwise look like "no
simulator" to the learner. A lock serialises calls into the simulator, so plug-ins need
not be thread-safe (Zenoh may run callbacks of different queryables concurrently).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import signal
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import msgspec
import numpy as np
import zenoh

from mfrl.protocol import keys
from mfrl.protocol.errors import (ConfigError, InvalidRequest, MfrlError, ProtocolError, SimulatorError,
                                  TooManyEpisodes, UnknownEpisode, UnsupportedOperation)
from mfrl.protocol.discretization import learner_bins
from mfrl.protocol.messages import (BeginReply, BeginRequest, EndReply, EndRequest, InfoReply, InfoRequest,
                                    ResetReply, ResetRequest, SampleBatchReply, SampleBatchRequest, SampleReply,
                                    SampleRequest, StatsReply, StatsRequest, StepReply, StepRequest, UNSET,
                                    decode_request, encode_reply, error_reply)
from mfrl.protocol.simulator import AnySimulator, SimulatorInfo, State, Transition
from mfrl.protocol.zenoh_config import ZenohOptions, open_session

log = logging.getLogger("mfrl.services")

EXPECTED_REQUEST = {"info": InfoRequest, "reset": ResetRequest, "sample": SampleRequest,
                    "sample_batch": SampleBatchRequest, "begin": BeginRequest, "step": StepRequest,
                    "end": EndRequest, "stats": StatsRequest}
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


MAX_EPISODES = 64  # open episodes per service instance
IDLE_TIMEOUT = 300.0  # seconds after its last request that an open episode is forgotten
MAX_EPISODE_STEPS = 100_000  # steps one episode may take


@dataclass
class Episode:
    """One open episode: what it takes to replay it, and when it was last used."""

    initial_state: State | None
    seed: int
    last_used: float
    steps: list[tuple[int, int]] = field(default_factory=list)  # (action, seed)


class EpisodeTable:
    """The open episodes of one service: bounded in number, forgotten when idle.

    ``clock`` and ``new_id`` are injectable so that tests can move time instead of sleeping
    and documents can show fixed ids.
    """

    def __init__(self, max_episodes: int = MAX_EPISODES, idle_timeout: float = IDLE_TIMEOUT,
                 max_steps: int = MAX_EPISODE_STEPS, clock: Callable[[], float] = time.monotonic,
                 new_id: Callable[[], str] = lambda: uuid.uuid4().hex) -> None:
        if max_episodes < 1 or idle_timeout <= 0 or max_steps < 1:
            raise ConfigError(f"max_episodes ({max_episodes}) and max_steps ({max_steps}) must be at least 1 "
                              f"and idle_timeout ({idle_timeout}) positive")
        self.max_episodes, self.idle_timeout, self.max_steps, self.clock = max_episodes, idle_timeout, max_steps, clock
        self.new_id = new_id  # random 128-bit ids: never reused, not even by a restart of this instance
        self.episodes: dict[str, Episode] = {}
        self.expired = 0  # episodes forgotten for being idle, since the start

    def __len__(self) -> int:
        return len(self.episodes)

    def sweep(self) -> None:
        """Forget the episodes idle for more than ``idle_timeout``."""
        now = self.clock()
        for eid in [e for e, ep in self.episodes.items() if now - ep.last_used > self.idle_timeout]:
            del self.episodes[eid]
            self.expired += 1

    def open(self, initial_state: State | None, seed: int) -> str:
        self.sweep()
        if len(self.episodes) >= self.max_episodes:
            raise TooManyEpisodes(f"{len(self.episodes)} episodes are open, the most this service allows "
                                  f"(--max-episodes {self.max_episodes}); end some, or wait until those idle for "
                                  f"{self.idle_timeout:g} s are forgotten")
        eid = self.new_id()
        self.episodes[eid] = Episode(initial_state, seed, self.clock())
        return eid

    def get(self, eid: str) -> Episode:
        self.sweep()
        ep = self.episodes.get(eid)
        if ep is None:
            raise UnknownEpisode(f"episode {eid!r} is not open on this instance (never begun here, ended, "
                                 f"ended by a terminal step, or idle for more than {self.idle_timeout:g} s)")
        if len(ep.steps) >= self.max_steps:
            raise InvalidRequest(f"episode {eid!r} has taken {len(ep.steps)} steps, the most this service allows")
        ep.last_used = self.clock()
        return ep

    def close(self, eid: str) -> bool:
        return self.episodes.pop(eid, None) is not None


class SimulatorService:
    """The protocol side of one simulator instance: request bytes in, reply bytes out."""

    def __init__(self, sim: AnySimulator, name: str | None = None, fidelity: str | None = None,
                 instance: str | None = None, episodes: EpisodeTable | None = None) -> None:
        info = sim.info()
        if not isinstance(info, SimulatorInfo):
            raise ConfigError(f"the simulator's info() returned {type(info).__name__}, expected SimulatorInfo")
        needs = ("begin", "step") if info.episodic else ("reset", "sample")
        missing = [m for m in needs if not callable(getattr(sim, m, None))]
        if missing:
            raise ConfigError(f"a simulator of kind {info.kind!r} needs the methods {', '.join(needs)}; "
                              f"{type(sim).__name__} has no {', '.join(missing)}")
        self.sim = sim
        self.episodes = episodes if episodes is not None else EpisodeTable()
        self._live: str | None = None  # the episode the simulator object holds now
        # The service answers under the name and fidelity it is addressed by.
        self.info = dataclasses.replace(info, name=name or info.name, fidelity=fidelity or info.fidelity)
        self.ref = keys.SimInstance(self.info.name, self.info.fidelity, instance or keys.default_instance())
        self._info = msgspec.structs.replace(InfoReply.from_info(self.info), echo_id=True)  # it echoes request ids
        self._info_reply = encode_reply(self._info)
        self._dim = self.info.state_space.dim
        # the learner bins this simulator's observations (PROTOCOL.md 9.4): replies carry them raw
        self._learner_bins = learner_bins(self.info)
        self._obs_dim = len(self.info.discretization["low"]) if self._learner_bins else 0  # type: ignore[index]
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
        rid: Any = UNSET  # the request's id, echoed in the reply (unknown until the request decodes)
        try:
            request = decode_request(payload)
            rid = request.id
            if type(request) is not EXPECTED_REQUEST[op]:
                raise ProtocolError(f"a {type(request).__name__} was sent to the {op!r} key; "
                                    f"that key takes a {EXPECTED_REQUEST[op].__name__}")
            other_kind = keys.GENERATIVE_OPERATIONS if self.info.episodic else keys.EPISODIC_OPERATIONS
            if op in other_kind:
                raise UnsupportedOperation(
                    f"{self.ref} is {self.info.kind}: it does not answer {op!r} (a generative simulator answers "
                    "reset, sample, sample_batch; an episodic one begin, step, end)")
            match request:
                case InfoRequest():
                    return True, self._info_reply if rid is UNSET else self._encode(self._info, rid)
                case StatsRequest():
                    return True, self._encode(self.stats(), rid)
                case BeginRequest(seed=seed, initial_state=initial_state):
                    with self._lock:
                        return True, self._encode(self._begin(initial_state, seed), rid)
                case StepRequest(episode=eid, action=action, seed=seed):
                    with self._lock:
                        reply = self._step(eid, action, seed)
                        self.samples += 1  # (the step's transition; a replay to reach it is not counted)
                        return True, self._encode(reply, rid)
                case EndRequest(episode=eid):
                    with self._lock:
                        was_open = self.episodes.close(eid)
                        if eid == self._live:
                            self._live = None
                    return True, self._encode(EndReply(was_open=was_open), rid)
                case ResetRequest(seed=seed):
                    with self._lock:
                        state = self.sim.reset(seed)
                    return True, self._encode(ResetReply(state=self._state(state, "reset")), rid)
                case SampleRequest(state=state, action=action, seed=seed):
                    with self._lock:
                        t = self.sim.sample(state, action, seed)
                        self.samples += 1
                    return True, self._encode(self._build(SampleReply.from_transition, self._transition(t)), rid)
                case SampleBatchRequest():
                    with self._lock:
                        ts = [self._sample_item(i, s, a, z) for i, (s, a, z) in enumerate(request.items())]
                        self.samples += len(ts)
                    return True, self._encode(self._build(SampleBatchReply.from_transitions, ts, self._dim), rid)
        except Exception as e:  # noqa: BLE001 - every failure becomes an error reply
            if isinstance(e, ProtocolError):  # a client's fault, but worth knowing about (rate-limited)
                self.warnings.warning(f"protocol:{op}", "%s: refused a malformed %s request: %s", self.ref, op, e)
            elif not isinstance(e, MfrlError):
                self.warnings.warning(f"{op}:{type(e).__name__}", "%s: %s raised %s: %s", self.ref, op,
                                      type(e).__name__, e)
            return False, error_reply(e, rid)
        raise AssertionError("unreachable")  # pragma: no cover

    # -- episodes --------------------------------------------------------------------

    def _begin(self, initial_state: State | None, seed: int) -> BeginReply:
        if initial_state is not None and self._learner_bins:
            raise InvalidRequest(f"{self.ref}: the learner bins this service's observations, so a cell cannot be "
                                 "an initial state; begin with none (the scene the seed draws)")
        if initial_state is not None and not self.info.state_space.contains(initial_state):
            raise InvalidRequest(f"{self.ref}: initial state {list(initial_state)} is not in the state space "
                                 f"{list(zip(self.info.state_space.low, self.info.state_space.high))}")
        eid = self.episodes.open(initial_state, seed)
        try:
            self._live = None
            raw = self.sim.begin(initial_state, seed)  # type: ignore[union-attr]
            observation = self._observation(raw, "begin") if self._learner_bins else UNSET
            state = () if self._learner_bins else self._state(raw, "begin")
        except BaseException:
            self.episodes.close(eid)
            raise
        self._live = eid
        return BeginReply(episode=eid, state=state, observation=observation)

    def _step(self, eid: str, action: int, seed: int) -> StepReply:
        ep = self.episodes.get(eid)
        if not 0 <= action < self.info.n_actions:
            raise InvalidRequest(f"{self.ref}: action {action} is not an int in [0, {self.info.n_actions - 1}]")
        sim = self.sim
        try:
            if self._live != eid:  # the simulator holds another episode: replay this one
                self._live = None
                sim.begin(ep.initial_state, ep.seed)  # type: ignore[union-attr]
                for a, z in ep.steps:
                    sim.step(a, z)  # type: ignore[union-attr]
                self._live = eid
            t = self._transition(sim.step(action, seed), "step")  # type: ignore[union-attr]
        except BaseException:
            self._live = None  # where the simulator stands is unknown now
            raise
        ep.steps.append((action, seed))
        reply = self._build(StepReply.from_observation if self._learner_bins else StepReply.from_transition, t)
        if t.terminal:
            self.episodes.close(eid)
            self._live = None
        return reply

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

    def _encode(self, reply: Any, rid: Any = UNSET) -> bytes:
        """The reply's bytes, echoing the request's id ``rid`` (PROTOCOL.md section 3.5)."""
        try:
            return encode_reply(reply if rid is UNSET else msgspec.structs.replace(reply, id=rid))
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

    def _observation(self, obs: Any, where: str) -> tuple[float, ...]:
        """An observation the learner bins (``discretization.binned_by == "learner"``): finite numbers."""
        try:
            values = tuple(float(x) for x in np.asarray(obs, dtype=np.float64).reshape(-1))
        except (TypeError, ValueError):
            raise SimulatorError(f"{self.ref}: {where} returned the observation {obs!r}, not a vector of numbers") from None
        if len(values) != self._obs_dim or not all(math.isfinite(x) for x in values):
            raise SimulatorError(f"{self.ref}: {where} returned the observation {list(values)}, not {self._obs_dim} "
                                 "finite numbers (its discretization's dimensions)")
        return values

    def _transition(self, t: Any, where: str = "sample") -> Transition:
        """Check what the simulator returned before it goes on the wire; say what is wrong."""
        if not isinstance(t, Transition):
            raise SimulatorError(f"{self.ref}: {where} returned a {type(t).__name__}, expected a Transition")
        if self._learner_bins:  # the next state is an observation; the other fields as usual
            t = Transition(self._observation(t.next_state, where), t.reward, t.terminal, t.failure, t.info)
        if not isinstance(t.info, dict):  # (its content is checked when the reply is built)
            raise SimulatorError(f"{self.ref}: sample returned an info that is a {type(t.info).__name__}, not a dict")
        if (type(t.reward) is float and type(t.terminal) is bool and type(t.failure) is bool
                and (self._learner_bins or (type(t.next_state) is tuple and len(t.next_state) == self._dim
                                            and all(type(x) is int for x in t.next_state)))):
            return t  # plain Python values already: the common case, and the cheap one
        reward = t.reward
        if isinstance(reward, (bool, np.bool_)) or not isinstance(reward, (float, int, np.floating, np.integer)):
            raise SimulatorError(f"{self.ref}: sample returned the reward {reward!r}, not a number")
        if not all(isinstance(flag, (bool, np.bool_)) for flag in (t.terminal, t.failure)):
            raise SimulatorError(f"{self.ref}: sample returned terminal={t.terminal!r}, failure={t.failure!r}; "
                                 "both must be bools")
        state = t.next_state if self._learner_bins else self._state(t.next_state, where)
        return Transition(state, float(reward), bool(t.terminal), bool(t.failure), t.info)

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
        # declared key expressions travel as small ids instead of strings; every operation is
        # declared, those of the other kind answer "unsupported"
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

