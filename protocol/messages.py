"""Every message of the simulator protocol, and the one encoder and decoder per direction.

A message is a msgpack map with a ``type`` tag and the protocol version ``v``; the rest of
its fields are listed by the classes below (PROTOCOL.md is the same list for other
languages). Requests go learner -> simulator, replies simulator -> learner.

Decoding is strict and checks every field before anything reaches a simulator or the
learner: the payload must be msgpack, at most ``MAX_PAYLOAD_BYTES`` long, one map, of our
version, of a known type, with every required field, no unknown field (decision: v1 is
pre-release and gains optional fields with defaults; after the first release a field added
later comes with a new protocol version, never silently), values of the declared
types and ranges, and batch arrays whose dtype, shape and byte length agree. Anything else
raises ``ProtocolError`` naming the problem. Error replies are readable at any version, so
that a version mismatch can itself be reported.

Arrays (``sample_batch``) travel as raw little-endian bytes with a dtype and a shape: a
1000-element array costs microseconds this way and tens of microseconds as a list.

The bytes are standard msgpack, read and written by msgspec's msgpack codec: it decodes
and validates in one C pass, 5-10x faster than ``msgpack.unpackb`` + ``msgspec.convert``,
which is a visible share of the per-sample budget. Any msgpack library interoperates (the
simulator in tests/foreign_sim uses the ``msgpack`` package).
"""
from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

import msgspec
import numpy as np

from mfrl.protocol.errors import InvalidRequest, MfrlError, ProtocolError, SimulatorError, bounded
from mfrl.protocol.simulator import GENERATIVE, SimulatorInfo, State, StateSpace, Transition

PROTOCOL_VERSION = 1

# -- the decoding limits: every message, request or reply, is held to all of them ------------
# A violation is a ProtocolError whose message names the limit (e.g. "MAX_DEPTH = 32").
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024  # bytes of any one message
MAX_DEPTH = 32  # nesting of arrays and maps inside a message (an ``info`` is plain data, not a tree)
MAX_BATCH = 16_384  # items of one sample_batch request
MAX_ARRAY_DIM = 2**20  # any dimension of a batch array (states have up to this many components)
MAX_STATE_DIM = 4096  # components of one state
# Strings must be valid UTF-8 (msgpack's str type); binary data travels as bin.
LIMITS: dict[str, int] = {"MAX_PAYLOAD_BYTES": MAX_PAYLOAD_BYTES, "MAX_DEPTH": MAX_DEPTH, "MAX_BATCH": MAX_BATCH,
                          "MAX_ARRAY_DIM": MAX_ARRAY_DIM, "MAX_STATE_DIM": MAX_STATE_DIM}

Int64 = Annotated[int, msgspec.Meta(ge=-(2**63), le=2**63 - 1)]
Seed = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
NonEmptyStr = Annotated[str, msgspec.Meta(min_length=1)]
MAX_EPISODE_ID = 128  # characters of an episode id
EpisodeId = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_EPISODE_ID)]  # chosen by the service

# dtype of every batch array, as NumPy array-interface type strings (little-endian)
INT64, FLOAT64, BOOL = "<i8", "<f8", "|b1"
_ITEMSIZE = {INT64: 8, FLOAT64: 8, BOOL: 1}


_SCALARS = (type(None), bool, int, float, str, bytes)


def check_plain(value: Any, where: str, depth: int = 1) -> None:
    """Raise ValueError unless ``value`` is plain msgpack: nil, bool, int, float, str, bin,
    array, or map with str keys (an ``info`` travels as such; tuples come back as lists),
    nested at most ``MAX_DEPTH`` deep in the message (the message itself is level 1)."""
    if type(value) in _SCALARS or isinstance(value, _SCALARS):
        return
    if depth >= MAX_DEPTH:
        raise ValueError(f"{where} is nested deeper than the limit MAX_DEPTH = {MAX_DEPTH}")
    if type(value) is dict and all(type(k) is str and type(v) in _SCALARS for k, v in value.items()):
        return  # a flat map of scalars, the usual info
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            check_plain(item, f"{where}[{i}]", depth + 1)
        return
    if isinstance(value, dict):
        for k, item in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{where} has a map key {k!r} that is not a str")
            check_plain(item, f"{where}.{k}", depth + 1)
        return
    raise ValueError(f"{where} holds a {type(value).__name__}, not a plain msgpack value")


class Array(msgspec.Struct, forbid_unknown_fields=True, frozen=True, gc=False):
    """An n-dimensional array as raw bytes: ``len(data) == prod(shape) * itemsize(dtype)``."""

    dtype: str
    shape: tuple[Annotated[int, msgspec.Meta(ge=0)], ...]
    data: bytes

    def __post_init__(self) -> None:
        if len(self.shape) > 2 or any(n > MAX_ARRAY_DIM for n in self.shape):
            raise ValueError(f"array shape {list(self.shape)} exceeds the limits: at most 2 dimensions of at most "
                             f"MAX_ARRAY_DIM = {MAX_ARRAY_DIM}")
        if self.dtype not in _ITEMSIZE:
            raise ValueError(f"dtype {self.dtype!r} is not allowed (allowed: {sorted(_ITEMSIZE)})")
        expected = math.prod(self.shape) * _ITEMSIZE[self.dtype]
        if len(self.data) != expected:
            raise ValueError(f"array of dtype {self.dtype} and shape {list(self.shape)} needs "
                             f"{expected} bytes, got {len(self.data)}")
        if self.dtype == BOOL and self.data.translate(None, b"\x00\x01"):
            raise ValueError("a bool array may hold only the bytes 0x00 and 0x01")

    @classmethod
    def from_numpy(cls, a: np.ndarray, dtype: str) -> "Array":
        a = np.ascontiguousarray(a, dtype=dtype)
        return cls(dtype=dtype, shape=tuple(a.shape), data=a.tobytes())

    def numpy(self) -> np.ndarray:
        """A read-only view of the bytes (no copy)."""
        return np.frombuffer(self.data, dtype=self.dtype).reshape(self.shape)

    def expect(self, dtype: str, ndim: int, field: str) -> None:
        if self.dtype != dtype or len(self.shape) != ndim:
            raise ValueError(f"{field} must be a {ndim}-d array of dtype {dtype}, "
                             f"got dtype {self.dtype} and shape {list(self.shape)}")


class _Message(msgspec.Struct, tag_field="type", forbid_unknown_fields=True, frozen=True, kw_only=True, gc=False):
    v: int = PROTOCOL_VERSION


RequestId = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
UNSET = msgspec.UNSET  # a field left out of the message (never written as nil, so old receivers never see it)


class _Request(_Message, kw_only=True):
    """A simulator request: ``id`` (optional) is echoed by a service whose info says ``echo_id``."""

    id: RequestId | msgspec.UnsetType = UNSET


class _Reply(_Message, kw_only=True):
    """A simulator reply: ``id`` is the request's (left out by old services and for requests without one)."""

    id: RequestId | msgspec.UnsetType = UNSET


# -- requests: learner -> simulator ------------------------------------------------------

class InfoRequest(_Request, tag="info"):
    """Ask for the simulator's description (the handshake)."""


class ResetRequest(_Request, tag="reset"):
    seed: Seed


StateTuple = Annotated[tuple[Int64, ...], msgspec.Meta(max_length=MAX_STATE_DIM)]


class SampleRequest(_Request, tag="sample"):
    state: StateTuple
    action: Int64
    seed: Seed


class SampleBatchRequest(_Request, tag="sample_batch"):
    """``n`` samples in one query: states (n, dim) int64, actions (n,) int64, seeds (n,) int64."""

    states: Array
    actions: Array
    seeds: Array

    def __post_init__(self) -> None:
        self.states.expect(INT64, 2, "states")
        self.actions.expect(INT64, 1, "actions")
        self.seeds.expect(INT64, 1, "seeds")
        n, dim = self.states.shape
        if n > MAX_BATCH:
            raise ValueError(f"a batch holds at most {MAX_BATCH} samples, got {n}")
        if dim < 1:
            raise ValueError("states must have at least one component")
        if self.actions.shape[0] != n or self.seeds.shape[0] != n:
            raise ValueError(f"states, actions and seeds must have the same length, got "
                             f"{n}, {self.actions.shape[0]}, {self.seeds.shape[0]}")
        if n and int(self.seeds.numpy().min()) < 0:
            raise ValueError("seeds must be non-negative")

    @classmethod
    def from_lists(cls, states: list[State], actions: list[int], seeds: list[int]) -> "SampleBatchRequest":
        """Pack Python lists; raise InvalidRequest if they are not ints of matching lengths."""
        s, a, z = _int_array(states, "states", 2), _int_array(actions, "actions", 1), _int_array(seeds, "seeds", 1)
        if not len(s) == len(a) == len(z):
            raise InvalidRequest(f"states, actions and seeds must have the same length, got {len(s)}, {len(a)}, {len(z)}")
        if len(z) and (int(z.min()) < 0):
            raise InvalidRequest("seeds must be non-negative ints below 2**63")
        return cls(states=Array.from_numpy(s, INT64), actions=Array.from_numpy(a, INT64),
                   seeds=Array.from_numpy(z, INT64))

    def items(self) -> list[tuple[State, int, int]]:
        """The (state, action, seed) triples as Python ints."""
        states = [tuple(row) for row in self.states.numpy().tolist()]
        return list(zip(states, self.actions.numpy().tolist(), self.seeds.numpy().tolist()))


class BeginRequest(_Request, tag="begin"):
    """Start an episode: from ``initial_state`` if given, else from the simulator's reset drawn from ``seed``."""

    seed: Seed
    initial_state: tuple[Int64, ...] | None = None


class StepRequest(_Request, tag="step"):
    """Take ``action`` in the open episode ``episode``; its randomness comes from ``seed``."""

    episode: EpisodeId
    action: Int64
    seed: Seed


class EndRequest(_Request, tag="end"):
    """The client is done with ``episode`` (ending one that is not open is not an error)."""

    episode: EpisodeId


def _int_array(values: list, field: str, ndim: int) -> np.ndarray:
    """``values`` as an int64 array of ``ndim`` dimensions; never truncates a float silently."""
    if len(values) == 0:
        return np.zeros((0, 1) if ndim == 2 else (0,), dtype=np.int64)
    expected = "a list of equal-length tuples of ints" if ndim == 2 else "a list of ints"
    try:
        arr = np.array(values)
    except (ValueError, OverflowError) as e:
        raise InvalidRequest(f"{field} must be {expected}: {e}") from e
    if arr.dtype.kind not in "iu" or arr.ndim != ndim:
        raise InvalidRequest(f"{field} must be {expected}, got an array of {arr.dtype} with shape {arr.shape}")
    if arr.dtype.kind == "u" and arr.size and int(arr.max()) > 2**63 - 1:
        raise InvalidRequest(f"{field} must fit in a signed 64-bit int")
    return arr.astype(np.int64)


# -- replies: simulator -> learner -------------------------------------------------------

class StateSpaceMsg(msgspec.Struct, forbid_unknown_fields=True, frozen=True, gc=False):
    names: tuple[str, ...]
    low: tuple[Int64, ...]
    high: tuple[Int64, ...]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.low) == len(self.high)) or not self.names:
            raise ValueError("state_space names, low and high must have the same, non-zero length")
        if any(lo > hi for lo, hi in zip(self.low, self.high)):
            raise ValueError("state_space low must not exceed high")


class InfoReply(_Reply, tag="info_reply"):
    name: NonEmptyStr
    fidelity: NonEmptyStr
    state_space: StateSpaceMsg
    n_actions: Annotated[int, msgspec.Meta(ge=1)]
    reward_min: float
    reward_max: float
    action_names: tuple[str, ...] = ()
    description: str = ""
    deterministic: bool = False  # every seed gives the same transition (optional; old services leave it out)
    kind: Literal["generative", "episodic"] = GENERATIVE
    discretization: dict[str, Any] | None = None
    version: Annotated[str, msgspec.Meta(max_length=200)] = ""  # the simulator's own version (optional; provenance)
    echo_id: bool = False  # the service echoes every request's ``id`` in its reply (old services: no)

    def __post_init__(self) -> None:
        if self.action_names and len(self.action_names) != self.n_actions:
            raise ValueError(f"action_names must name all {self.n_actions} actions or be empty")
        if self.discretization is not None:
            check_plain(self.discretization, "discretization")

    @classmethod
    def from_info(cls, info: SimulatorInfo) -> "InfoReply":
        ss = info.state_space
        return cls(name=info.name, fidelity=info.fidelity,
                   state_space=StateSpaceMsg(tuple(ss.names), tuple(ss.low), tuple(ss.high)),
                   n_actions=info.n_actions, reward_min=float(info.reward_min), reward_max=float(info.reward_max),
                   action_names=tuple(info.action_names), description=info.description,
                   deterministic=bool(info.deterministic),
                   kind=info.kind, discretization=info.discretization, version=info.version)  # type: ignore[arg-type]

    def to_info(self) -> SimulatorInfo:
        ss = self.state_space
        return SimulatorInfo(name=self.name, fidelity=self.fidelity,
                             state_space=StateSpace(ss.names, ss.low, ss.high), n_actions=self.n_actions,
                             reward_min=self.reward_min, reward_max=self.reward_max,
                             action_names=self.action_names, description=self.description,
                             deterministic=self.deterministic,
                             kind=self.kind, discretization=self.discretization, version=self.version)


class ResetReply(_Reply, tag="reset_reply"):
    state: StateTuple


class SampleReply(_Reply, tag="sample_reply"):
    next_state: StateTuple
    reward: float
    terminal: bool
    failure: bool
    info: dict[str, Any] = {}

    def __post_init__(self) -> None:
        check_plain(self.info, "info")

    @classmethod
    def from_transition(cls, t: Transition) -> "SampleReply":
        return cls(next_state=t.next_state, reward=t.reward, terminal=t.terminal, failure=t.failure, info=t.info)

    def to_transition(self) -> Transition:
        return Transition(self.next_state, self.reward, self.terminal, self.failure, self.info)


Observation = Annotated[tuple[float, ...], msgspec.Meta(max_length=MAX_STATE_DIM)]


class BeginReply(_Reply, tag="begin_reply"):
    """The episode's id (opaque, unique: never reused by the instance or its restarts) and first state.

    A service whose info says ``discretization.binned_by == "learner"`` sends ``state: []`` and
    its raw ``observation`` instead (PROTOCOL.md 9.4); the learner bins it."""

    episode: EpisodeId
    state: tuple[Int64, ...]
    observation: Observation | msgspec.UnsetType = UNSET  # (left out unless sent: old peers never see it)


class StepReply(SampleReply, tag="step_reply"):
    """One step of an episode: the fields of ``sample_reply``. After a terminal step the episode is over.

    With ``discretization.binned_by == "learner"``: ``next_state: []`` and the raw ``observation``."""

    observation: Observation | msgspec.UnsetType = UNSET  # (left out unless sent: old peers never see it)

    @classmethod
    def from_observation(cls, t: Transition) -> "StepReply":
        """The reply of a service that leaves binning to the learner: ``t.next_state`` is the observation."""
        return cls(next_state=(), reward=t.reward, terminal=t.terminal, failure=t.failure, info=t.info,
                   observation=tuple(float(x) for x in t.next_state))

    def to_transition(self) -> Transition:
        """The transition; its next_state is the observation when the service sent one (the learner bins it)."""
        state = self.next_state if self.observation is UNSET else self.observation
        return Transition(state, self.reward, self.terminal, self.failure, self.info)  # type: ignore[arg-type]


class EndReply(_Reply, tag="end_reply"):
    """``was_open``: the episode was open until this request (false: already ended or expired)."""

    was_open: bool


class SampleBatchReply(_Reply, tag="sample_batch_reply"):
    """Results in request order: next_states (n, dim) int64, rewards float64, terminal/failure bool."""

    next_states: Array
    rewards: Array
    terminal: Array
    failure: Array
    infos: list[dict[str, Any]] | None = None  # one per sample, or absent (then every info is {})

    def __post_init__(self) -> None:
        self.next_states.expect(INT64, 2, "next_states")
        self.rewards.expect(FLOAT64, 1, "rewards")
        self.terminal.expect(BOOL, 1, "terminal")
        self.failure.expect(BOOL, 1, "failure")
        n = self.next_states.shape[0]
        lengths = [self.rewards.shape[0], self.terminal.shape[0], self.failure.shape[0]]
        if self.infos is not None:
            lengths.append(len(self.infos))
        if any(m != n for m in lengths):
            raise ValueError(f"next_states, rewards, terminal, failure (and infos) must have the same length, "
                             f"got {[n, *lengths]}")
        if self.infos is not None:
            for i, info in enumerate(self.infos):
                check_plain(info, f"infos[{i}]")

    @classmethod
    def from_transitions(cls, ts: list[Transition], dim: int) -> "SampleBatchReply":
        next_states = np.array([t.next_state for t in ts], dtype=np.int64).reshape(len(ts), dim)
        return cls(next_states=Array.from_numpy(next_states, INT64),
                   rewards=Array.from_numpy(np.array([t.reward for t in ts], dtype=np.float64), FLOAT64),
                   terminal=Array.from_numpy(np.array([t.terminal for t in ts], dtype=bool), BOOL),
                   failure=Array.from_numpy(np.array([t.failure for t in ts], dtype=bool), BOOL),
                   infos=[t.info for t in ts])

    def to_transitions(self) -> list[Transition]:
        infos = self.infos if self.infos is not None else [{} for _ in range(self.rewards.shape[0])]
        return [Transition(tuple(s), r, te, f, i) for s, r, te, f, i in zip(
            self.next_states.numpy().tolist(), self.rewards.numpy().tolist(), self.terminal.numpy().tolist(),
            self.failure.numpy().tolist(), infos)]


class StatsRequest(_Request, tag="stats"):
    """Ask a service what it has served so far (no fields)."""


NonNegInt = Annotated[int, msgspec.Meta(ge=0)]
NonNegFloat = Annotated[float, msgspec.Meta(ge=0)]


class StatsReply(_Reply, tag="stats_reply"):
    """What one service instance has served since it started (``info`` and ``stats`` not counted)."""

    calls: NonNegInt  # reset, sample and sample_batch queries answered (errors included)
    samples: NonNegInt  # transitions served (a batch counts its items, an episode step one)
    errors: NonNegInt  # queries answered with an error reply
    mean_latency_ms: NonNegFloat  # mean time from query to reply inside the service, per call
    uptime_s: NonNegFloat


class ErrorReply(_Reply, tag="error"):
    """The request failed: ``code`` is one of the codes of mfrl.protocol.errors."""

    code: NonEmptyStr
    message: str


Request = Union[InfoRequest, ResetRequest, SampleRequest, SampleBatchRequest, BeginRequest, StepRequest, EndRequest,
                StatsRequest]
Reply = Union[InfoReply, ResetReply, SampleReply, SampleBatchReply, BeginReply, StepReply, EndReply, StatsReply,
              ErrorReply]

# type tag -> class; converting to one class is ~10x faster than to the Union
REQUEST_TYPES: dict[str, type] = {c.__struct_config__.tag: c for c in Request.__args__}  # type: ignore[attr-defined]
REPLY_TYPES: dict[str, type] = {c.__struct_config__.tag: c for c in Reply.__args__}  # type: ignore[attr-defined]


# -- the codec ---------------------------------------------------------------------------

def encode_request(msg: Request) -> bytes:
    return _encode(msg)


def encode_reply(msg: Reply) -> bytes:
    return _encode(msg)


def decode_request(payload: bytes) -> Request:
    return _decode(payload, REQUEST_TYPES, "request")  # type: ignore[return-value]


def decode_reply(payload: bytes) -> Reply:
    return _decode(payload, REPLY_TYPES, "reply")  # type: ignore[return-value]


class _Envelope(msgspec.Struct, gc=False):
    """The two fields read before anything else: which message, which version."""

    type: Any = None
    v: Any = msgspec.UNSET


_ENCODER = msgspec.msgpack.Encoder()
_ENVELOPE = msgspec.msgpack.Decoder(_Envelope)
_DECODERS: dict[type, msgspec.msgpack.Decoder] = {}  # one typed decoder per message class, made on first use


def _decoder(cls: type) -> msgspec.msgpack.Decoder:
    decoder = _DECODERS.get(cls)
    if decoder is None:
        decoder = _DECODERS[cls] = msgspec.msgpack.Decoder(cls)
    return decoder


def _encode(msg: msgspec.Struct) -> bytes:
    try:
        data = _ENCODER.encode(msg)
    except (TypeError, ValueError, OverflowError) as e:
        raise ProtocolError(f"cannot encode a {type(msg).__name__}: {e}") from e
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"a {type(msg).__name__} of {len(data)} bytes exceeds the limit MAX_PAYLOAD_BYTES = "
                            f"{MAX_PAYLOAD_BYTES} bytes (send smaller batches)")
    return data


def _decode(payload: bytes, types: dict[str, type], what: str) -> msgspec.Struct:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"{what} of {len(payload)} bytes exceeds the limit MAX_PAYLOAD_BYTES = "
                            f"{MAX_PAYLOAD_BYTES} bytes")
    if not payload:
        raise ProtocolError(f"{what} is empty (expected a msgpack map)")
    try:
        envelope = _ENVELOPE.decode(payload)
    except msgspec.ValidationError as e:  # (a subclass of DecodeError)
        raise ProtocolError(f"{what} must be a msgpack map with str keys: {e}") from None
    except (msgspec.DecodeError, RecursionError, ValueError, MemoryError) as e:
        raise _undecodable(what, e) from None
    kind, v = envelope.type, envelope.v
    if kind != "error":  # error replies are readable at any version
        if v is msgspec.UNSET:
            raise ProtocolError(f"{what} has no protocol version field 'v'")
        if type(v) is not int or v != PROTOCOL_VERSION:
            raise ProtocolError(f"protocol version mismatch: the {what} has v={v!r}, "
                                f"this side speaks v={PROTOCOL_VERSION}")
    if kind is None:
        raise ProtocolError(f"{what} has no field 'type'")
    if not isinstance(kind, str) or kind not in types:
        raise ProtocolError(f"unknown {what} type {kind!r} (expected one of {', '.join(types)})")
    try:
        return _decoder(types[kind]).decode(payload)
    except msgspec.ValidationError as e:
        raise ProtocolError(f"malformed {what}: {e}") from None
    except (msgspec.DecodeError, RecursionError, ValueError, MemoryError) as e:
        raise _undecodable(what, e) from None


def _undecodable(what: str, e: BaseException) -> ProtocolError:
    """The protocol error for bytes the decoder cannot read; it names the limit broken."""
    text = str(e)
    if isinstance(e, RecursionError):
        return ProtocolError(f"{what} is nested deeper than the decoder allows (limit MAX_DEPTH = {MAX_DEPTH})")
    if "UTF-8" in text:
        return ProtocolError(f"{what} holds a string that is not valid UTF-8 (msgpack str must be UTF-8; "
                             "send binary data as bin)")
    if isinstance(e, MemoryError) or "too big" in text or "too large" in text:
        return ProtocolError(f"{what} declares a size beyond the limits (MAX_PAYLOAD_BYTES = {MAX_PAYLOAD_BYTES}): "
                             f"{text}")
    return ProtocolError(f"{what} is not valid msgpack: {text}")


def error_reply(err: BaseException, request_id: "int | msgspec.UnsetType" = UNSET) -> bytes:
    """The encoded error reply for an exception (an MfrlError keeps its code), echoing ``request_id``."""
    if isinstance(err, MfrlError):
        code, text = err.code, str(err)
    else:
        code, text = SimulatorError.code, f"{type(err).__name__}: {err}"
    return encode_reply(ErrorReply(code=code, message=bounded(text), id=request_id))


# -- the learner daemon's status (published on .../progress, replied on .../status) ------------

class LearnerStatus(_Message, tag="learner_status"):
    """Where a learner daemon's campaign stands; counts are cumulative."""

    instance: NonEmptyStr
    state: Annotated[str, msgspec.Meta(pattern="^(running|finished|stopped|failed)$")]
    algorithm: NonEmptyStr
    iteration: Annotated[int, msgspec.Meta(ge=0)]
    iterations: Annotated[int, msgspec.Meta(ge=0)]
    seed: Seed
    samples: dict[str, Annotated[int, msgspec.Meta(ge=0)]]
    plausibility_samples: Annotated[int, msgspec.Meta(ge=0)]
    failures: Annotated[int, msgspec.Meta(ge=0)]  # distinct failure scenarios found
    confirmed_failures: Annotated[int, msgspec.Meta(ge=0)]  # distinct failures the highest fidelity confirmed
    fidelity: NonEmptyStr  # fidelity in use
    elapsed_s: float
    error: str | None = None


LEARNER_TYPES: dict[str, type] = {"learner_status": LearnerStatus}


def encode_learner_status(msg: LearnerStatus) -> bytes:
    return _encode(msg)


def decode_learner_status(payload: bytes) -> LearnerStatus:
    return _decode(payload, LEARNER_TYPES, "learner status")  # type: ignore[return-value]


# -- the campaign daemon (mfrl-learner daemon; keys.daemon_key) ---------------------------------

CampaignId = Annotated[str, msgspec.Meta(pattern="^[0-9a-z-]{1,64}$")]
CampaignState = Annotated[str, msgspec.Meta(pattern="^(queued|running|done|failed|cancelled)$")]


class CampaignSubmit(_Message, tag="campaign_submit"):
    """A whole campaign config (the TOML file's tables as a map), never code."""

    config: dict[str, Any]


class CampaignQuery(_Message, tag="campaign_query"):
    """Which campaign a ``status``, ``result`` or ``cancel`` query is about (None: every one)."""

    id: CampaignId | None = None


class CampaignInfo(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True, gc=False):
    """One campaign as the daemon's queue holds it."""

    id: CampaignId
    state: CampaignState
    algorithm: NonEmptyStr
    iterations: NonNegInt
    seed: NonNegInt
    submitted: str  # ISO 8601, UTC
    attempts: NonNegInt  # times it was started (a restart of the daemon starts it again)
    error: str | None = None
    iteration: NonNegInt | None = None  # a running campaign's last published iteration


class CampaignList(_Message, tag="campaign_list"):
    """The daemon's answer to ``submit``, ``status`` and ``cancel``: the campaigns concerned."""

    daemon: NonEmptyStr
    campaigns: list[CampaignInfo]


class CampaignResult(_Message, tag="campaign_result"):
    """A finished campaign's result: the JSON text ``mfrl-learner run --json`` writes."""

    campaign: CampaignInfo
    json: str | None = None


DAEMON_TYPES: dict[str, type] = {c.__struct_config__.tag: c for c in
                                 (CampaignSubmit, CampaignQuery, CampaignList, CampaignResult, ErrorReply)}


def encode_daemon(msg: msgspec.Struct) -> bytes:
    return _encode(msg)


def decode_daemon(payload: bytes) -> msgspec.Struct:
    return _decode(payload, DAEMON_TYPES, "daemon message")
