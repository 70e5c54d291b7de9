"""The client half of the wire: a simulator service seen through Zenoh, as one more ``Simulator``.

``RemoteSimulator`` implements the same contract as a local simulator (``info``, ``reset``,
``sample``, plus ``sample_batch``; for an episodic service ``begin``, ``step`` and ``end``,
one open episode per proxy), so the learner cannot tell them apart; with the seed of every
sample passed along, a run gives the same results locally and remotely. Failures
become the project's typed errors, each naming the simulator instance:

* no live instance, or an instance that died (empty reply) -> ``SimulatorUnavailable``
  (with a hint when this session reached no peer at all: refused or unreachable)
* no reply while the instance's liveliness token is up       -> ``SimulatorSilent``
* no reply within ``timeout`` (frozen or overloaded)       -> ``SimulatorTimeout``
* an error reply                                           -> the class of its code
  (``error_from_code``), with ``remote_code`` and ``remote_message`` attributes

``RetryingSimulator`` survives a simulator crash: every call is a pure function of its
arguments (the seed travels with it), so a failed call is repeated - on a restarted instance
or on another live instance of the same name and fidelity - with the same answer. An
episode is a pure function of its begin arguments and its (action, seed) steps: when the
instance holding it dies (or forgets it: ``unknown_episode``), the episode is begun again
on the instance that takes over and its steps replayed, then the step is taken.

Open the session with ``open_session(ZenohOptions.from_args(args))`` (the options of
``add_zenoh_arguments``), inside a ``with`` so it is always closed.
"""
from __future__ import annotations

import itertools
import random
import sys
import time
from typing import Any, Callable

import msgspec
import zenoh

from mfrl.protocol import keys
from mfrl.protocol.errors import (InvalidRequest, MfrlError, ProtocolError, SimulatorError, SimulatorSilent,
                                  SimulatorTimeout, SimulatorUnavailable, UnknownEpisode, bounded, error_from_code)
from mfrl.protocol.keys import SimInstance
from mfrl.protocol.messages import (MAX_BATCH, BeginReply, BeginRequest, EndReply, EndRequest, ErrorReply,
                                    InfoReply, InfoRequest, Reply, ResetReply, ResetRequest, SampleBatchReply,
                                    SampleBatchRequest, SampleReply, SampleRequest, StepReply, StepRequest, UNSET,
                                    decode_reply, encode_request)
from mfrl.protocol.secret import AUTH_HINT
from mfrl.protocol.simulator import AnySimulator, SimulatorInfo, State, Transition
from mfrl.protocol.zenoh_config import ZenohOptions, add_zenoh_arguments, open_session, zenoh_config

__all__ = ["RemoteSimulator", "RetryingSimulator", "discover", "wait_for_instances", "SimInstance", "ZenohOptions", "add_zenoh_arguments",
           "open_session", "zenoh_config"]

_NONE = zenoh.ConsolidationMode.NONE
SILENT_RECHECK_S = 0.3  # seconds before the liveliness token is looked at again (see _no_reply)
_SEED_MAX = 2**63 - 1


def discover(session: zenoh.Session, name: str | None = None, fidelity: str | None = None,
             timeout: float = 2.0) -> list[SimInstance]:
    """The live simulator instances (by their liveliness tokens), sorted; None matches any."""
    found = set()
    for reply in session.liveliness().get(keys.sim_alive_pattern(name, fidelity), timeout=timeout):
        sample = reply.ok
        if sample is not None:
            sim = keys.parse_sim_alive_key(str(sample.key_expr))
            if sim is not None:
                found.add(sim)
    return sorted(found)


WAIT_REPORT_EVERY_S = 5.0  # how often wait_for_instances tells its caller it is still waiting


def wait_for_instances(session: zenoh.Session, name: str, fidelity: str, wait: float, instance: str | None = None,
                       on_wait: Callable[[float], None] | None = None) -> list[SimInstance]:
    """The live instances of ``name/fidelity`` (only ``instance``, if given), waiting up to ``wait``
    seconds for one to appear; ``SimulatorUnavailable`` if none does.

    A service declares its liveliness token once its simulator is built, so the token is its
    readiness signal; building one can take tens of seconds (highway-env's imports on a loaded
    machine). ``on_wait(seconds_waited)`` is called about every ``WAIT_REPORT_EVERY_S`` while
    nothing is live, so a command can show that it waits rather than look stuck.
    """
    start = time.monotonic()
    deadline = start + wait
    reported = 0
    while True:
        live = [s for s in discover(session, name, fidelity, timeout=min(2.0, max(wait, 0.1)))
                if instance is None or s.instance == instance]
        if live:
            return live
        now = time.monotonic()
        if now >= deadline:
            what = f"{name}/{fidelity}" + (f"/{instance}" if instance else "")
            raise SimulatorUnavailable(
                f"simulator {what}: no live instance (no liveliness token on "
                f"{keys.sim_alive_pattern(name, fidelity)} after {wait:g} s); start one with "
                f"`mfrl-sim serve ...` and check the --connect/--listen endpoints"
                + (connection_hint(session) or "; if it runs, the service may be refusing this learner "
                   "(credentials, TLS, access list)"))
        if on_wait is not None and int((now - start) // WAIT_REPORT_EVERY_S) > reported:
            reported = int((now - start) // WAIT_REPORT_EVERY_S)
            on_wait(now - start)
        time.sleep(0.05)


def connection_hint(session: zenoh.Session) -> str:
    """A hint for "nothing answers": if this session reached no peer or router at all, the
    endpoints are wrong or the other side refuses the connection."""
    try:
        connected = any(True for _ in session.info.peers_zid()) or any(True for _ in session.info.routers_zid())
    except zenoh.ZError:
        return ""
    if connected:
        return ""
    return ("; this session is connected to no peer or router: check the --connect/--listen endpoints, and "
            "whether the service may be refusing the connection (credentials, TLS, access list; " + AUTH_HINT + ")")


class RemoteSimulator:
    """Proxy for one instance of simulator ``name`` at ``fidelity``.

    With ``instance=None`` the instance is found by liveliness, waiting up to ``wait``
    seconds for one to appear; if several are live, the first in sorted order is used (a
    deterministic choice; there is no load balancing or fail-over). ``timeout`` bounds each
    call, in seconds.
    """

    def __init__(self, session: zenoh.Session, name: str, fidelity: str, instance: str | None = None,
                 *, timeout: float = 10.0, wait: float = 5.0) -> None:
        keys.check_chunk(name, "simulator name")
        keys.check_chunk(fidelity, "fidelity")
        if timeout <= 0:
            raise ValueError(f"timeout must be positive, got {timeout}")
        self.session = session
        self.timeout = float(timeout)
        if instance is None:
            instance = self._find(session, name, fidelity, wait)
        self.ref = SimInstance(name, fidelity, instance)
        # declared key expressions travel as small ids instead of strings: ~30 us less per query
        self._keys = {op: session.declare_keyexpr(keys.sim_key(self.ref, op)) for op in keys.OPERATIONS}
        self._info: SimulatorInfo | None = None
        self.episode: str | None = None  # the id of this proxy's open episode
        self._echo = False  # the service echoes request ids (its info says echo_id)
        self._ids = itertools.count(1)
        self.stale_replies = 0  # replies that answered another request (their id was not ours): dropped
        self.duplicate_replies = 0  # queries answered more than once (the same answer again: kept)

    @staticmethod
    def _find(session: zenoh.Session, name: str, fidelity: str, wait: float) -> str:
        return wait_for_instances(session, name, fidelity, wait)[0].instance

    def __repr__(self) -> str:
        return f"RemoteSimulator({self.ref})"

    def instances_used(self) -> list[str]:
        """The instance this proxy talks to (a result's provenance)."""
        return [self.ref.instance]

    def close(self) -> None:
        """Undeclare this proxy's key expressions (closing the session does it too)."""
        for key in self._keys.values():
            try:
                self.session.undeclare(key)
            except zenoh.ZError:  # the session is already closed
                pass
        self._keys = {}

    # -- the Simulator protocol ------------------------------------------------------

    def info(self) -> SimulatorInfo:
        """The service's handshake (asked once, then remembered)."""
        if self._info is None:
            reply = self._call("info", InfoRequest(), InfoReply)
            info = reply.to_info()
            if (info.name, info.fidelity) != (self.ref.name, self.ref.fidelity):
                raise ProtocolError(f"simulator {self.ref} announces itself as {info.name}/{info.fidelity}; "
                                    "a service must answer under the name and fidelity of its keys")
            self._info, self._echo = info, reply.echo_id
        return self._info

    def reset(self, seed: int) -> State:
        self._check_seed(seed)
        return self._call("reset", ResetRequest(seed=seed), ResetReply).state

    def sample(self, state: State, action: int, seed: int) -> Transition:
        self._check_seed(seed)
        return self._call("sample", SampleRequest(state=state, action=action, seed=seed), SampleReply).to_transition()

    def sample_batch(self, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
        """Many samples in few queries (at most ``MAX_BATCH`` per query), results in order."""
        if not len(states) == len(actions) == len(seeds):
            raise InvalidRequest(f"{self.ref}: sample_batch needs as many actions and seeds as states, got "
                                 f"{len(states)}, {len(actions)}, {len(seeds)}")
        out: list[Transition] = []
        for i in range(0, len(states), MAX_BATCH):
            j = i + MAX_BATCH
            request = SampleBatchRequest.from_lists(states[i:j], actions[i:j], seeds[i:j])
            out.extend(self._call("sample_batch", request, SampleBatchReply).to_transitions())
        return out

    # -- the EpisodicSimulator protocol ---------------------------------------------------

    def begin(self, initial_state: State | None, seed: int) -> State:
        """Start an episode on the service (ending this proxy's open one first)."""
        self._check_seed(seed)
        self.end()
        state = None if initial_state is None else tuple(initial_state)
        reply = self._call("begin", BeginRequest(seed=seed, initial_state=state), BeginReply)
        self.episode = reply.episode
        # a service that leaves binning to the learner sends its observation (PROTOCOL.md 9.4)
        return reply.state if reply.observation is UNSET else reply.observation  # type: ignore[return-value]

    def step(self, action: int, seed: int) -> Transition:
        """One step of the open episode; after a terminal step the episode is over."""
        self._check_seed(seed)
        if self.episode is None:
            raise InvalidRequest(f"{self.ref}: no open episode to step (call begin first)")
        t = self._call("step", StepRequest(episode=self.episode, action=action, seed=seed), StepReply).to_transition()
        if t.terminal:
            self.episode = None  # the service closed it
        return t

    def end(self) -> None:
        """Tell the service this proxy is done with its open episode (if it has one)."""
        if self.episode is not None:
            eid, self.episode = self.episode, None
            self._call("end", EndRequest(episode=eid), EndReply)

    def raw(self, op: str, payload: bytes) -> tuple[bool, bytes] | None:
        """Send ``payload`` as it is as a request of ``op`` (the conformance checker's malformed
        requests): (True, reply bytes), (False, error reply bytes), or None when no reply came."""
        key = self._keys.get(op)
        if key is None:
            raise SimulatorUnavailable(f"simulator {self.ref}: this proxy was closed")
        for reply in self.session.get(key, payload=payload, timeout=self.timeout, consolidation=_NONE):
            sample = reply.ok
            if sample is not None:
                return True, sample.payload.to_bytes()
            data = reply.err.payload.to_bytes() if reply.err is not None else b""
            if data == b"Timeout":
                raise SimulatorTimeout(f"simulator {self.ref}: no reply to {op!r} within {self.timeout:g} s")
            return False, data
        return None

    # -- one query -----------------------------------------------------------------------

    def _check_seed(self, seed: Any) -> None:
        if type(seed) is not int or not 0 <= seed <= _SEED_MAX:
            raise InvalidRequest(f"{self.ref}: seed {seed!r} is not an int in [0, 2**63)")

    def _call(self, op: str, request: Any, expected: type) -> Any:
        """One query, its replies read to the end: the one whose id is this request's is the answer.

        A reply with another id (stale, or meant for another request) is dropped and counted; a
        second, different answer to one query (two services on one instance key, or a service
        answering twice) is a ``ProtocolError``; the same answer twice is counted and kept.
        """
        if self._info is None and op != "info":
            self.info()  # the handshake first: whether the service echoes ids, that it is the one named
        rid = next(self._ids) if self._echo else None
        try:
            payload = encode_request(request if rid is None else msgspec.structs.replace(request, id=rid))
        except ProtocolError as e:
            raise InvalidRequest(f"simulator {self.ref}: cannot send this {op!r} request: {e}") from None
        key = self._keys.get(op)
        if key is None:
            raise SimulatorUnavailable(f"simulator {self.ref}: this proxy was closed")
        handler = self.session.get(key, payload=payload, timeout=self.timeout, consolidation=_NONE)
        answers: list[Reply] = []
        stale_id: int | None = None
        for reply in handler:  # (ends when every queryable that got the query has finished with it)
            try:
                message = self._message(reply, op)
            except SimulatorTimeout:
                if answers:  # answered, and something else on these keys never finished: keep the answer
                    break
                raise
            if rid is not None and message.id is not UNSET and message.id != rid:
                self.stale_replies += 1
                stale_id = message.id
                continue
            if answers:
                self.duplicate_replies += 1
                if message != answers[0]:
                    raise ProtocolError(f"simulator {self.ref}: two different replies to one {op!r} query - two "
                                        "services answer on this instance's keys (an instance id shared, or an "
                                        "impostor), or the service answered twice; neither can be trusted")
                continue
            answers.append(message)
        if not answers:
            if stale_id is not None:
                raise ProtocolError(f"simulator {self.ref}: the reply to {op!r} answers another request (id "
                                    f"{stale_id}; this request's id is {rid}): a stale or misrouted reply")
            raise self._no_reply(op)
        message = answers[0]
        if isinstance(message, ErrorReply):
            error = error_from_code(message.code, f"simulator {self.ref}: {message.message}")
            error.remote_message = bounded(message.message)  # type: ignore[attr-defined]
            raise error
        if not isinstance(message, expected):
            raise ProtocolError(f"simulator {self.ref}: expected a {expected.__name__} to {op!r}, "
                                f"got a {type(message).__name__}")
        return message

    def _message(self, reply: zenoh.Reply, op: str) -> Reply:
        """The message of one reply (an error reply holds an ``error``); a Zenoh timeout is raised."""
        sample = reply.ok  # (each attribute access builds a new Python object: read it once)
        if sample is not None:
            return self._decode(sample.payload.to_bytes(), op)
        err = reply.err
        raw = err.payload.to_bytes() if err is not None else b""
        if raw == b"Timeout":  # Zenoh's own error reply when the timeout expires
            raise SimulatorTimeout(f"simulator {self.ref}: no reply to {op!r} within {self.timeout:g} s "
                                   "(frozen or overloaded)")
        message = self._decode(raw, op)
        if not isinstance(message, ErrorReply):
            raise ProtocolError(f"simulator {self.ref}: an error reply to {op!r} holds a "
                                f"{type(message).__name__} instead of an error")
        return message

    def _no_reply(self, op: str) -> SimulatorError:
        """Why a query got no reply: a dead instance, or a live one whose handler stayed silent."""
        def token_up() -> bool:
            return any(r.ok is not None for r in
                       self.session.liveliness().get(keys.sim_alive_key(self.ref), timeout=min(self.timeout, 1.0)))

        # a killed instance's token can outlive its queryables by a moment: look again before
        # calling it silent (a dead instance is retried elsewhere, a silent one is not)
        alive = token_up() and (time.sleep(SILENT_RECHECK_S) or token_up())
        if alive:
            return SimulatorSilent(
                f"simulator {self.ref} is alive (its liveliness token is up) but gave no reply to {op!r}: its query "
                "handler most likely raised an exception without answering - a service must answer every failure "
                "with an error reply (PROTOCOL.md); see the service's log. (An access-control rule that denies "
                "this query looks the same.)")
        return SimulatorUnavailable(f"simulator {self.ref} did not answer {op!r}: no live instance on "
                                    f"{keys.sim_key(self.ref, op)} (not started, killed, or unreachable)"
                                    + connection_hint(self.session))

    def _decode(self, raw: bytes, op: str) -> Reply:
        try:
            return decode_reply(raw)
        except ProtocolError as e:
            raise ProtocolError(f"simulator {self.ref} sent a bad reply to {op!r}: {e}") from None


# -- surviving a crash -----------------------------------------------------------------


class RetryingSimulator:
    """A simulator around ``connect()``, which returns a fresh proxy to a live instance.

    Generative calls are repeated as they are; an episode's step that finds its instance
    dead (or its episode forgotten) begins the episode again on the instance that takes
    over, replays its steps (``replayed_steps`` counts them; they are not samples of the
    learner), and takes the step: the same seeds give the same episode.

    Retries back off: a pause from ``pause`` doubling up to ``max_pause``, each drawn with
    jitter (a random share of it, so that learners that lost one service do not come back
    in step; the jitter moves only wall time, never a result). The log says it once at the
    start, then at most once per ``LOG_EVERY_S`` with the count of failed attempts.
    """

    LOG_EVERY_S = 5.0  # seconds between two lines of one retry loop

    def __init__(self, connect: Callable[[], AnySimulator], retry_for: float, *, label: str = "simulator",
                 pause: float = 0.2, max_pause: float = 5.0, log: Callable[[str], None] | None = None,
                 jitter: Callable[[], float] = random.random) -> None:
        self._connect = connect
        self.retry_for = retry_for
        self.label = label
        self.pause, self.max_pause, self.jitter = pause, max_pause, jitter
        self.log = log or (lambda msg: print(msg, file=sys.stderr))
        self.sim = connect()
        self._used: set[str] = set()  # instances of proxies replaced after a crash
        self.retries = 0
        self.replayed_steps = 0
        self._episode: tuple[State | None, int, list[tuple[int, int]]] | None = None  # begin args, steps

    def __repr__(self) -> str:
        return f"RetryingSimulator({self.sim!r})"

    def _call(self, op: str, *args: Any, replay: bool = False) -> Any:
        """``op(*args)`` on the proxy; on a dead instance (or, with ``replay``, a forgotten
        episode) back off, reconnect, replay the open episode if ``replay``, and call again."""
        recoverable: tuple[type[MfrlError], ...] = (SimulatorUnavailable, UnknownEpisode) if replay else (SimulatorUnavailable,)
        try:
            return getattr(self.sim, op)(*args)
        except recoverable as first:
            if self.retry_for <= 0:
                raise
            self.log(f"mfrl-learner: {bounded(str(first))}; retrying on a live instance for up to {self.retry_for:g} s")
            start = logged = time.monotonic()
            deadline, last, pause, failed = start + self.retry_for, first, self.pause, 0
            while True:
                now = time.monotonic()
                if now >= deadline:
                    break
                time.sleep(min(pause * (0.5 + 0.5 * self.jitter()), deadline - now))
                pause = min(self.max_pause, 2 * pause)
                try:
                    if isinstance(last, SimulatorUnavailable):
                        self._reconnect()
                    replayed = self._replay() if replay else 0
                    result = getattr(self.sim, op)(*args)
                except recoverable as e:
                    last, failed = e, failed + 1
                    if time.monotonic() - logged >= self.LOG_EVERY_S:
                        self.log(f"mfrl-learner: {self.label}: {failed} more attempts failed in "
                                 f"{time.monotonic() - logged:.0f} s (last: {bounded(str(e))}); still retrying")
                        logged, failed = time.monotonic(), 0
                    continue
                self.retries += 1
                self.log(f"mfrl-learner: {self.label} answers again ({self.sim!r})"
                         + (f", replayed the open episode ({replayed} steps)" if replay else ""))
                return result
            raise type(last)(f"{bounded(str(last))} (gave up after retrying for {self.retry_for:g} s)") from None

    def _replay(self) -> int:
        """Begin the open episode again on the current proxy and replay its steps; how many."""
        assert self._episode is not None
        initial_state, seed, steps = self._episode
        self.sim.begin(initial_state, seed)  # type: ignore[union-attr]
        for action, z in steps:
            self.sim.step(action, z)  # type: ignore[union-attr]
            self.replayed_steps += 1
        return len(steps)

    def instances_used(self) -> list[str]:
        """Every instance this simulator has talked to, across reconnects."""
        used = getattr(self.sim, "instances_used", None)
        return sorted(self._used | set(used() if callable(used) else []))

    def _reconnect(self) -> None:
        used = getattr(self.sim, "instances_used", None)
        self._used.update(used() if callable(used) else [])
        old, self.sim = self.sim, self._connect()
        close = getattr(old, "close", None)
        if close is not None:
            close()  # a proxy holds declarations on the session: release them

    def close(self) -> None:
        close = getattr(self.sim, "close", None)
        if close is not None:
            close()

    def info(self) -> SimulatorInfo:
        return self._call("info")

    def reset(self, seed: int) -> State:
        return self._call("reset", seed)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        return self._call("sample", state, action, seed)

    def sample_batch(self, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
        return self._call("sample_batch", states, actions, seeds)

    def begin(self, initial_state: State | None, seed: int) -> State:
        self._episode = None
        state = self._call("begin", initial_state, seed)
        self._episode = (initial_state, seed, [])
        return state

    def step(self, action: int, seed: int) -> Transition:
        if self._episode is None:
            raise InvalidRequest(f"{self.label}: no open episode to step (call begin first)")
        t = self._call("step", action, seed, replay=True)
        self._episode[2].append((action, seed))
        if t.terminal:
            self._episode = None
        return t

    def end(self) -> None:
        """Done with the episode; a dead instance took it with it, so that is not an error."""
        self._episode = None
        end = getattr(self.sim, "end", None)
        if end is not None:
            try:
                end()
            except SimulatorUnavailable:
                pass
