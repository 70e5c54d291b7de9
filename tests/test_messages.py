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


def test_error_replies_keep_max_message_characters_and_say_how_many_were_cut():
    from mfrl.protocol.errors import MAX_MESSAGE

    reply = m.decode_reply(m.error_reply(ValueError("x" * 5000)))
    kept = "ValueError: " + "x" * (MAX_MESSAGE - len("ValueError: "))
    assert reply.message == f"{kept}... ({5012 - MAX_MESSAGE} more characters cut)"
    assert m.decode_reply(m.error_reply(ValueError("short"))).message == "ValueError: short"


def test_learner_status_round_trips_at_zero_and_with_an_error():
    for error in (None, "boom"):
        st = m.LearnerStatus(instance="i", state="running", algorithm="mf", iteration=0, iterations=0, seed=0,
                             samples={"low": 0}, plausibility_samples=0, failures=0, confirmed_failures=0,
                             fidelity="low", elapsed_s=0.0, error=error)
        assert m.decode_learner_status(m.encode_learner_status(st)) == st
    with pytest.raises(ProtocolError, match="state"):
        m.decode_learner_status(msgpack.packb({**msgspec.to_builtins(st), "state": "sleeping"}))


# -- the limits at their documented values (PROTOCOL.md's table), each at its edge -----------

def nested_lists(levels: int, value=1):
    """``levels`` lists, one inside the other, around ``value``."""
    for _ in range(levels):
        value = [value]
    return value


def test_the_limits_have_the_values_protocol_md_documents():
    assert (m.MAX_PAYLOAD_BYTES, m.MAX_DEPTH, m.MAX_BATCH, m.MAX_ARRAY_DIM, m.MAX_STATE_DIM, m.MAX_EPISODE_ID) == (
        16_777_216, 32, 16_384, 1_048_576, 4096, 128)
    assert m.LIMITS == {"MAX_PAYLOAD_BYTES": 16_777_216, "MAX_DEPTH": 32, "MAX_BATCH": 16_384,
                        "MAX_ARRAY_DIM": 1_048_576, "MAX_STATE_DIM": 4096}


def test_check_plain_allows_32_levels_counting_the_message():
    """The message is level 1, so an info's containers may go 31 levels deep: 31 nested lists
    pass, 32 do not; the same with maps (30 maps around a list: 31 containers)."""
    m.check_plain(nested_lists(31), "info")
    with pytest.raises(ValueError, match=r"^info(\[0\]){31} is nested deeper than the limit MAX_DEPTH = 32$"):
        m.check_plain(nested_lists(32), "info")
    maps = nested_lists(1)
    for _ in range(30):
        maps = {"a": maps}
    m.check_plain(maps, "info")
    with pytest.raises(ValueError, match=r"^info(\.a){31} is nested deeper than the limit MAX_DEPTH = 32$"):
        m.check_plain({"a": maps}, "info")
    # a flat map of scalars is a container like any other: 30 lists around one pass, 31 do not
    m.check_plain(nested_lists(30, {"k": 1}), "info")
    with pytest.raises(ValueError, match=r"^info(\[0\]){31} is nested deeper than the limit MAX_DEPTH = 32$"):
        m.check_plain(nested_lists(31, {"k": 1}), "info")
    # the same edge on the wire: a sample reply (level 1) whose info map (2) holds 30 / 31 lists
    head = b"\x87" + msgpack.packb({"type": "sample_reply", "v": 1, "next_state": [0], "reward": 0.0,
                                    "terminal": False, "failure": False})[1:] + b"\xa4info\x81\xa1a"
    assert m.decode_reply(head + b"\x91" * 30 + b"\xc0").info == {"a": nested_lists(30, None)}
    with pytest.raises(ProtocolError, match="MAX_DEPTH = 32"):
        m.decode_reply(head + b"\x91" * 31 + b"\xc0")


def test_arrays_have_at_most_two_dimensions_of_at_most_max_array_dim():
    # a zero dimension keeps the data empty, so the edges cost nothing
    assert m.Array(dtype=m.INT64, shape=(2**20, 0), data=b"").shape == (1_048_576, 0)
    assert m.Array(dtype=m.INT64, shape=(0, 2**20), data=b"").shape == (0, 1_048_576)
    for shape in ((2**20 + 1, 0), (0, 2**20 + 1), (1, 1, 1), (0, 0, 0)):
        with pytest.raises(ValueError, match=r"exceeds the limits: at most 2 dimensions of at most "
                                             r"MAX_ARRAY_DIM = 1048576"):
            m.Array(dtype=m.INT64, shape=shape, data=b"\x00" * 8 * int(np.prod(shape)))


def test_a_state_may_have_4096_components_not_4097():
    ok = msgpack.packb({"type": "sample", "v": 1, "state": [0] * 4096, "action": 0, "seed": 0})
    assert len(m.decode_request(ok).state) == 4096
    with pytest.raises(ProtocolError, match="4096"):
        m.decode_request(msgpack.packb({"type": "sample", "v": 1, "state": [0] * 4097, "action": 0, "seed": 0}))


# -- the episodic messages: begin / step / end -----------------------------------------------

def test_episode_ids_have_1_to_128_characters():
    for n in (1, 128):
        step = m.decode_request(msgpack.packb({"type": "step", "v": 1, "episode": "e" * n, "action": 2, "seed": 9}))
        assert step == m.StepRequest(episode="e" * n, action=2, seed=9)
        assert m.decode_request(msgpack.packb({"type": "end", "v": 1, "episode": "e" * n})) == m.EndRequest(
            episode="e" * n)
        assert m.decode_reply(m.encode_reply(m.BeginReply(episode="e" * n, state=(1,)))).episode == "e" * n
    for bad in ("", "e" * 129):
        for raw in ({"type": "step", "v": 1, "episode": bad, "action": 2, "seed": 9},
                    {"type": "end", "v": 1, "episode": bad}):
            with pytest.raises(ProtocolError, match=r"malformed request: Expected `str` of length (>= 1|<= 128)"
                                                    r" - at `\$.episode`"):
                m.decode_request(msgpack.packb(raw))
        with pytest.raises(ProtocolError, match=r"at `\$.episode`"):
            m.decode_reply(msgpack.packb({"type": "begin_reply", "v": 1, "episode": bad, "state": [1]}))


def test_begin_round_trips_with_and_without_an_initial_state():
    for msg, raw in ((m.BeginRequest(seed=5), {"type": "begin", "seed": 5, "initial_state": None, "v": 1}),
                     (m.BeginRequest(seed=5, initial_state=(1, 3, 2, 3)),
                      {"type": "begin", "seed": 5, "initial_state": [1, 3, 2, 3], "v": 1})):
        assert msgpack.unpackb(m.encode_request(msg)) == raw
        assert m.decode_request(m.encode_request(msg)) == msg
    assert m.decode_request(msgpack.packb({"type": "begin", "v": 1, "seed": 5, "initial_state": None})) == \
        m.BeginRequest(seed=5)
    with pytest.raises(ProtocolError, match=r"at `\$.initial_state\[1\]`"):
        m.decode_request(msgpack.packb({"type": "begin", "v": 1, "seed": 5, "initial_state": [1, "x"]}))


def test_step_and_end_replies_round_trip():
    t = Transition((1, 3, 3, 3), -2.0, False, False, {"sut_at_goal": False})
    reply = m.decode_reply(m.encode_reply(m.StepReply.from_transition(t)))
    assert type(reply) is m.StepReply and reply.to_transition() == t
    for was_open in (True, False):
        assert m.decode_reply(m.encode_reply(m.EndReply(was_open=was_open))) == m.EndReply(was_open=was_open)
    with pytest.raises(ProtocolError, match="was_open"):
        m.decode_reply(msgpack.packb({"type": "end_reply", "v": 1}))


# -- other replies ------------------------------------------------------------------------------

def test_an_info_reply_checks_its_discretization():
    space = StateSpace(("x",), (0,), (3,))
    plain = SimulatorInfo("s", "f", space, 2, 0.0, 1.0, discretization={"method": "bins", "bins": [4]})
    assert m.decode_reply(m.encode_reply(m.InfoReply.from_info(plain))).to_info() == plain
    none = SimulatorInfo("s", "f", space, 2, 0.0, 1.0)
    assert m.decode_reply(m.encode_reply(m.InfoReply.from_info(none))).to_info().discretization is None
    with pytest.raises(ValueError, match=r"^discretization\.bins holds a object, not a plain msgpack value$"):
        m.InfoReply.from_info(SimulatorInfo("s", "f", space, 2, 0.0, 1.0, discretization={"bins": object()}))


def test_stats_replies_take_zero_and_refuse_negative_counts():
    zero = m.StatsReply(calls=0, samples=0, errors=0, mean_latency_ms=0.0, uptime_s=0.0)
    assert m.decode_reply(m.encode_reply(zero)) == zero
    raw = msgpack.unpackb(m.encode_reply(zero))
    for field, bad in (("calls", -1), ("samples", -1), ("errors", -1), ("mean_latency_ms", -0.5), ("uptime_s", -1.0)):
        with pytest.raises(ProtocolError, match=rf"Expected `(int|float)` >= 0(\.0)? - at `\$.{field}`"):
            m.decode_reply(msgpack.packb({**raw, field: bad}))


def test_a_missing_batch_info_list_means_empty_infos():
    reply = m.SampleBatchReply.from_transitions([Transition((1,), 0.0, False, False), Transition((2,), 1.0, True, True)], 1)
    raw = msgpack.unpackb(m.encode_reply(reply))
    del raw["infos"]
    assert m.decode_reply(msgpack.packb(raw)).to_transitions() == [Transition((1,), 0.0, False, False, {}),
                                                                     Transition((2,), 1.0, True, True, {})]


# -- bytes the decoder cannot read ---------------------------------------------------------------

SAMPLE_REPLY_INFO = b"\x87" + msgpack.packb({"type": "sample_reply", "v": 1, "next_state": [0], "reward": 0.0,
                                             "terminal": False, "failure": False})[1:] + b"\xa4info"


def test_a_string_that_is_not_utf8_is_named():
    # the envelope skips the info; the message's own decoder finds the bad bytes (a str "\xff\xfe")
    with pytest.raises(ProtocolError, match=r"^reply holds a string that is not valid UTF-8 \(msgpack str must be "
                                            r"UTF-8; send binary data as bin\)$"):
        m.decode_reply(SAMPLE_REPLY_INFO + b"\x81\xa1a\xa2\xff\xfe")
    # the same bytes sent as bin are fine
    assert m.decode_reply(SAMPLE_REPLY_INFO + b"\x81\xa1a\xc4\x02\xff\xfe").info == {"a": b"\xff\xfe"}


def test_nesting_beyond_the_decoder_is_named_with_the_limit():
    with pytest.raises(ProtocolError, match=r"^reply is nested deeper than the decoder allows "
                                            r"\(limit MAX_DEPTH = 32\)$"):
        m.decode_reply(SAMPLE_REPLY_INFO + b"\x81\xa1a" + b"\x91" * 5000 + b"\xc0")


def test_each_kind_of_undecodable_bytes_gets_its_message():
    assert str(m._undecodable("request", MemoryError())) == (
        "request declares a size beyond the limits (MAX_PAYLOAD_BYTES = 16777216): ")
    assert str(m._undecodable("reply", ValueError("array is too big"))) == (
        "reply declares a size beyond the limits (MAX_PAYLOAD_BYTES = 16777216): array is too big")
    assert str(m._undecodable("reply", ValueError("size too large"))).startswith("reply declares a size beyond")
    assert str(m._undecodable("reply", msgspec.DecodeError("Input data was truncated"))) == (
        "reply is not valid msgpack: Input data was truncated")


# -- the campaign daemon's messages ----------------------------------------------------------------

def campaign(**fields) -> m.CampaignInfo:
    return m.CampaignInfo(**{"id": "c-1", "state": "running", "algorithm": "mfrl", "iterations": 10, "seed": 0,
                             "submitted": "2026-12-15T06:00:00Z", "attempts": 1, **fields})


def test_daemon_messages_round_trip_with_and_without_their_optional_fields():
    for msg in (m.CampaignQuery(), m.CampaignQuery(id="c-1"), m.CampaignSubmit(config={"learner": {"seed": 1}}),
                m.CampaignList(daemon="d", campaigns=[campaign(), campaign(error="boom", iteration=3)]),
                m.CampaignResult(campaign=campaign(state="done")), m.CampaignResult(campaign=campaign(), json="{}"),
                m.ErrorReply(code="invalid_request", message="no")):
        assert m.decode_daemon(m.encode_daemon(msg)) == msg
    assert msgpack.unpackb(m.encode_daemon(m.CampaignQuery())) == {"type": "campaign_query", "id": None, "v": 1}
    with pytest.raises(ProtocolError, match=r"at `\$.id`"):
        m.decode_daemon(msgpack.packb({"type": "campaign_query", "v": 1, "id": "Not Valid"}))
    with pytest.raises(ProtocolError, match="unknown daemon message type 'stats'"):
        m.decode_daemon(m.encode_request(m.StatsRequest()))


def test_a_campaign_info_is_strict_frozen_and_keyword_only():
    raw = msgpack.unpackb(m.encode_daemon(m.CampaignResult(campaign=campaign())))
    raw["campaign"]["extra"] = 1
    with pytest.raises(ProtocolError, match=r"unknown field `extra` - at `\$.campaign`"):
        m.decode_daemon(msgpack.packb(raw))
    with pytest.raises(AttributeError):
        campaign().state = "done"
    with pytest.raises(TypeError):
        m.CampaignInfo("c-1", "running", "mfrl", 10, 0, "2026-12-15T06:00:00Z", 1)  # type: ignore[misc]
