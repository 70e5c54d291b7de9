"""Decoding that cannot be broken: generated and mutated payloads against both decoders.

Whatever the bytes, ``decode_request`` and ``decode_reply`` return a message or raise a
``ProtocolError`` - never RecursionError, DecodeError, ValueError or MemoryError - and the
service answers every one of them with an error reply of code ``protocol``.
"""
from __future__ import annotations

import logging

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mfrl.protocol import messages as m
from mfrl.protocol.errors import ProtocolError
from mfrl.protocol.server import RateLimitedLog, SimulatorService
from mfrl.protocol.simulator import Transition
from mfrl.services.gridworld import GridWorld

SAMPLE_REPLY = {"type": "sample_reply", "v": 1, "next_state": [0, 0, 0, 0], "reward": 0.0, "terminal": False,
                "failure": False}
# a sample reply whose last field is ``info``: append any bytes as its value
INFO_HEAD = b"\x87" + msgpack.packb(SAMPLE_REPLY)[1:] + b"\xa4info"
VALID = [m.encode_request(r) for r in (m.InfoRequest(), m.ResetRequest(seed=3),
                                       m.SampleRequest(state=(0, 0, 3, 0), action=1, seed=5),
                                       m.SampleBatchRequest.from_lists([(0, 0, 3, 0)] * 3, [0, 1, 2], [1, 2, 3]))]
VALID += [m.encode_reply(r) for r in (m.SampleReply.from_transition(Transition((1, 0, 3, 0), 1.5, False, False,
                                                                               {"k": [1, 2, {"x": "y"}]})),
                                      m.ErrorReply(code="simulator", message="boom"),
                                      m.SampleBatchReply.from_transitions([Transition((1,), 0.0, True, True)], 1))]


def decoded_or_protocol_error(payload: bytes) -> None:
    for decode in (m.decode_request, m.decode_reply):
        try:
            decode(payload)
        except ProtocolError:
            pass


@pytest.mark.parametrize("payload,limit", [
    (INFO_HEAD + b"\x81\xa1a" * 2000 + b"\xc0", "MAX_DEPTH"),  # the 2,000-deep info
    (INFO_HEAD + b"\x81\xa1a" + b"\x91" * 5000 + b"\xc0", "MAX_DEPTH"),
    (INFO_HEAD + b"\x81\xa1a" * 40 + b"\xc0", "MAX_DEPTH"),  # decodable, but over our limit
    (b"\x81\xa1x" + b"\x91" * 5000 + b"\xc0", "MAX_DEPTH"),  # deep before the type is even known
    (INFO_HEAD + b"\x81\xa1a\xa3\xff\xfe\xfd", "UTF-8"),
    (INFO_HEAD + b"\x81\xa3\xff\xfe\xfd\xc0", "UTF-8"),
    (b"\x00" * (m.MAX_PAYLOAD_BYTES + 1), "MAX_PAYLOAD_BYTES"),
])
def test_each_limit_is_a_protocol_error_naming_it(payload, limit):
    with pytest.raises(ProtocolError, match=limit):
        m.decode_reply(payload)


def test_a_huge_declared_array_shape_is_a_protocol_error_naming_the_limit():
    req = {"type": "sample_batch", "v": 1, "states": {"dtype": "<i8", "shape": [2**40, 0], "data": b""},
           "actions": {"dtype": "<i8", "shape": [0], "data": b""},
           "seeds": {"dtype": "<i8", "shape": [0], "data": b""}}
    with pytest.raises(ProtocolError, match="MAX_ARRAY_DIM"):
        m.decode_request(msgpack.packb(req))
    req["states"]["shape"] = [2**40, 2**40, 0]  # numpy: "array is too big"
    with pytest.raises(ProtocolError, match="MAX_ARRAY_DIM"):
        m.decode_request(msgpack.packb(req))


def test_a_state_longer_than_the_limit_is_refused():
    with pytest.raises(ProtocolError, match=str(m.MAX_STATE_DIM)):
        m.decode_request(msgpack.packb({"type": "sample", "v": 1, "state": [0] * (m.MAX_STATE_DIM + 1),
                                        "action": 0, "seed": 0}))


plain = st.recursive(st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text()
                     | st.binary(), lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(), kids,
                                                                                              max_size=4),
                     max_leaves=30)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(["type", "v", "state", "action", "seed", "next_state", "reward", "terminal",
                                        "failure", "info", "states", "actions", "seeds", "code", "message"]),
                       plain, max_size=8),
       st.sampled_from(sorted(m.REQUEST_TYPES) + sorted(m.REPLY_TYPES)))
def test_generated_messages_decode_or_raise_protocol_error(fields, kind):
    fields.setdefault("type", kind)
    decoded_or_protocol_error(msgpack.packb(fields))


@pytest.mark.slow
@settings(max_examples=600, deadline=None)
@given(st.sampled_from(VALID), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1,
                                        max_size=6), st.integers(0, 10**6), st.binary(max_size=8))
def test_mutated_valid_payloads_decode_or_raise_protocol_error(payload, flips, cut, tail):
    data = bytearray(payload)
    for pos, byte in flips:
        data[pos % len(data)] = byte
    decoded_or_protocol_error(bytes(data))
    decoded_or_protocol_error(bytes(data[: cut % (len(data) + 1)]) + tail)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64))
def test_random_bytes_decode_or_raise_protocol_error(data):
    decoded_or_protocol_error(data)
    decoded_or_protocol_error(INFO_HEAD + data)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=64), st.sampled_from(["info", "reset", "sample", "sample_batch"]))
def test_the_service_answers_every_malformed_request_with_a_protocol_error(data, op):
    service = SimulatorService(GridWorld("high"), instance="fuzz")
    ok, reply = service.handle(op, INFO_HEAD + data)
    assert not ok
    err = m.decode_reply(reply)
    assert isinstance(err, m.ErrorReply) and err.code == "protocol", err


def test_warnings_of_one_kind_are_rate_limited_with_a_count(caplog):
    now = [0.0]
    limiter = RateLimitedLog(logging.getLogger("mfrl.test.ratelimit"), interval=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="mfrl.test.ratelimit"):
        logged = [limiter.warning("bad", "bad query %d", i) for i in range(1000)]
        assert logged.count(True) == 1
        assert limiter.warning("other", "another kind") is True  # kinds are limited apart
        now[0] = 11.0
        assert limiter.warning("bad", "bad query again") is True
        limiter.warning("bad", "one more")
        limiter.flush()
    lines = [r.getMessage() for r in caplog.records]
    assert lines[:2] == ["bad query 0", "another kind"]
    assert lines[2] == "bad query again (999 more like it suppressed in the last 11 s)"
    assert lines[3] == "1 more warnings of kind bad were suppressed"


def test_a_service_flooded_with_bad_requests_logs_a_bounded_number_of_lines(caplog):
    service = SimulatorService(GridWorld("high"), instance="flood")
    with caplog.at_level(logging.WARNING, logger="mfrl.services"):
        for i in range(2000):
            ok, _ = service.handle("sample", INFO_HEAD + b"\x81\xa1a" * (50 + i % 7) + b"\xc0")
            assert not ok
    assert 1 <= len(caplog.records) <= 2
