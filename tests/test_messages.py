"""Edges of the message checks: each limit accepted at its value and rejected just past it."""
import msgpack
import msgspec
import numpy as np
import pytest

from mfrl.protocol import messages as m
from mfrl.protocol.errors import InvalidRequest, ProtocolError
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition


def arr(values, dtype):
    a = np.asarray(values, dtype=np.dtype(dtype))
    return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}


def batch_request(states, actions, seeds, override=None):
    fields = {"type": "sample_batch", "v": 1, "states": arr(states, m.INT64), "actions": arr(actions, m.INT64),
              "seeds": arr(seeds, m.INT64)}
    fields.update(override or {})
    return msgpack.packb(fields)


def test_the_batch_limit_is_16384_samples():
    assert m.MAX_BATCH == 16_384
    n = m.MAX_BATCH
    ok = m.decode_request(batch_request(np.zeros((n, 1)), np.zeros(n), np.zeros(n)))
    assert ok.states.shape == (n, 1)
    with pytest.raises(ProtocolError, match="at most 16384 samples, got 16385"):
        m.decode_request(batch_request(np.zeros((n + 1, 1)), np.zeros(n + 1), np.zeros(n + 1)))


def test_batch_request_fields_are_each_checked():
    good = m.decode_request(batch_request([[3]], [1], [0]))  # one component, seed 0: both allowed
    assert good.items() == [((3,), 1, 0)]
    with pytest.raises(ProtocolError, match="actions must be a 1-d array of dtype <i8"):
        m.decode_request(batch_request([[3]], [1], [0], {"actions": arr([1.0], m.FLOAT64)}))
    with pytest.raises(ProtocolError, match="seeds must be a 1-d array of dtype <i8"):
        m.decode_request(batch_request([[3]], [1], [0], {"seeds": arr([[0]], m.INT64)}))
    with pytest.raises(ProtocolError, match="at least one component"):
        m.decode_request(batch_request(np.zeros((1, 0)), [1], [0]))
    with pytest.raises(ProtocolError, match="seeds must be non-negative"):
        m.decode_request(batch_request([[3]], [1], [-1]))


def test_batch_requests_from_lists():
    empty = m.SampleBatchRequest.from_lists([], [], [])
    assert empty.states.shape == (0, 1) and empty.actions.shape == (0,) and empty.items() == []
    assert m.SampleBatchRequest.from_lists([(1, 2)], [0], [0]).items() == [((1, 2), 0, 0)]
    top = m.SampleBatchRequest.from_lists([(0,)], [0], np.array([2**63 - 1], dtype=np.uint64))
    assert top.items() == [((0,), 0, 2**63 - 1)]
    with pytest.raises(InvalidRequest, match="seeds must fit in a signed 64-bit int"):
        m.SampleBatchRequest.from_lists([(0,)], [0], np.array([2**63], dtype=np.uint64))
    with pytest.raises(InvalidRequest, match="seeds must be non-negative"):
        m.SampleBatchRequest.from_lists([(0,)], [0], [-1])
    a = m.Array.from_numpy(np.arange(3, dtype=np.int32)[::-1], m.INT64)  # converted and made contiguous
    assert a.numpy().tolist() == [2, 1, 0] and len(a.data) == 24


def test_check_plain_accepts_subclasses_of_scalars_and_rejects_bad_keys_and_values():
    for ok in (np.float64(1.5), True, 3, "x", b"y", None, {"a": 1}, {"a": {"b": [1, 2]}}, [1, (2, 3)]):
        m.check_plain(ok, "info")
    with pytest.raises(ValueError, match=r"info has a map key 1 that is not a str"):
        m.check_plain({1: 2}, "info")
    with pytest.raises(ValueError, match=r"info\.a has a map key 1 that is not a str"):
        m.check_plain({"a": {1: 2}}, "info")
    with pytest.raises(ValueError, match=r"info\.b holds a object"):
        m.check_plain({"a": 1, "b": object()}, "info")
    with pytest.raises(ValueError, match=r"infos\[0\]\.a holds a object"):
        m.SampleBatchReply.from_transitions([Transition((0,), 0.0, False, False, {"a": object()})], 1)


def test_structs_are_frozen_and_strict():
    a = m.Array.from_numpy(np.zeros(1), m.FLOAT64)
    with pytest.raises(AttributeError):
        a.dtype = m.INT64
    with pytest.raises(AttributeError):
        m.ResetRequest(seed=1).seed = 2
    ss = m.StateSpaceMsg(("x",), (0,), (1,))
    with pytest.raises(AttributeError):
        ss.names = ("y",)
    info = m.encode_reply(m.InfoReply.from_info(SimulatorInfo("s", "f", StateSpace(("x",), (0,), (1,)), 1, 0.0, 1.0)))
    raw = msgpack.unpackb(info)
    raw["state_space"]["extra"] = 1
    with pytest.raises(ProtocolError, match="extra"):
        m.decode_reply(msgpack.packb(raw))
    with pytest.raises(ProtocolError, match="extra"):
        m.decode_request(msgpack.packb({"type": "reset", "v": 1, "seed": 1, "extra": 2}))
    raw = msgpack.unpackb(m.encode_request(m.SampleBatchRequest.from_lists([(0,)], [0], [0])))
    raw["states"]["extra"] = 1
    with pytest.raises(ProtocolError, match="extra"):
        m.decode_request(msgpack.packb(raw))


def test_info_reply_edges():
    one = SimulatorInfo("a", "b", StateSpace(("x", "y"), (0, 5), (3, 5)), 1, 0.0, 1.0)  # low == high is allowed
    assert m.decode_reply(m.encode_reply(m.InfoReply.from_info(one))).to_info() == one
    with pytest.raises(ValueError, match="low must not exceed high"):
        m.StateSpaceMsg(("x", "y"), (0, 6), (3, 5))


def test_reply_arrays_are_each_checked():
    good = m.SampleBatchReply.from_transitions([Transition((1,), 2.0, True, False)], 1)
    raw = msgpack.unpackb(m.encode_reply(good))
    for field, bad, problem in (("next_states", arr([1], m.INT64), "next_states must be a 2-d"),
                                ("terminal", arr([1], m.INT64), "terminal must be a 1-d array of dtype |b1"),
                                ("failure", arr([1.0], m.FLOAT64), "failure must be a 1-d array of dtype |b1")):
        with pytest.raises(ProtocolError, match=problem.replace("|", r"\|")):
            m.decode_reply(msgpack.packb(dict(raw, **{field: bad})))
    assert m.decode_reply(m.encode_reply(good)).to_transitions() == [Transition((1,), 2.0, True, False, {})]


def test_payload_size_limits_are_inclusive():
    # exactly MAX_PAYLOAD_BYTES is read (and then found not to be a message); one more is refused unread
    with pytest.raises(ProtocolError) as e:
        m.decode_request(b"\x00" * m.MAX_PAYLOAD_BYTES)
    assert "exceeds" not in str(e.value)
    with pytest.raises(ProtocolError, match="request is empty"):
        m.decode_request(b"")
    # an error reply of exactly the maximum encodes; one byte more does not
    base = len(m.encode_reply(m.ErrorReply(code="x", message="a" * 70_000))) - 70_000
    k = m.MAX_PAYLOAD_BYTES - base
    assert len(m.encode_reply(m.ErrorReply(code="x", message="a" * k))) == m.MAX_PAYLOAD_BYTES
    with pytest.raises(ProtocolError, match="exceeds the limit MAX_PAYLOAD_BYTES"):
        m.encode_reply(m.ErrorReply(code="x", message="a" * (k + 1)))
    with pytest.raises(ProtocolError, match="cannot encode a ResetRequest"):
        m.encode_request(m.ResetRequest(seed=object()))  # type: ignore[arg-type]


def test_error_replies_keep_4000_characters():
    reply = m.decode_reply(m.error_reply(ValueError("x" * 5000)))
    assert reply.message == "ValueError: " + "x" * (4000 - len("ValueError: "))


def test_learner_status_round_trips_at_zero_and_with_an_error():
    for error in (None, "boom"):
        st = m.LearnerStatus(instance="i", state="running", algorithm="mf", iteration=0, iterations=0, seed=0,
                             samples={"low": 0}, plausibility_samples=0, failures=0, plausible_failures=0,
                             fidelity="low", elapsed_s=0.0, error=error)
        assert m.decode_learner_status(m.encode_learner_status(st)) == st
    with pytest.raises(ProtocolError, match="state"):
        m.decode_learner_status(msgpack.packb({**msgspec.to_builtins(st), "state": "sleeping"}))
