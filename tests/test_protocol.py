"""The wire protocol without a network: keys, messages, the codec, Zenoh options, and the
service's request handling (bytes in, bytes out)."""
from __future__ import annotations

import argparse
import json
import math
import re
import struct
from pathlib import Path

import msgpack
import numpy as np
import pytest

from mfrl.protocol import keys, messages as m
from mfrl.protocol.errors import ConfigError, InvalidRequest, ProtocolError
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition
from mfrl.protocol.zenoh_config import ZenohOptions, add_zenoh_arguments, zenoh_config
from mfrl.services.gridworld import GridWorld
from mfrl.protocol.server import SimulatorService

# -- keys -------------------------------------------------------------------------------


def test_sim_keys_follow_the_documented_scheme() -> None:
    sim = keys.SimInstance("gridworld", "high", "host-1")
    assert keys.sim_key(sim, "sample") == "mfrl/v1/sim/gridworld/high/host-1/sample"
    assert keys.sim_alive_key(sim) == "mfrl/v1/alive/sim/gridworld/high/host-1"
    assert keys.sim_alive_pattern("gridworld") == "mfrl/v1/alive/sim/gridworld/*/*"
    assert keys.parse_sim_alive_key(keys.sim_alive_key(sim)) == sim
    assert keys.parse_sim_alive_key("mfrl/v1/alive/learner/x") is None
    assert keys.parse_sim_alive_key("mfrl/v1/alive/sim/a/b") is None
    with pytest.raises(ValueError, match="unknown operation"):
        keys.sim_key(sim, "jump")


def test_learner_keys() -> None:
    assert keys.learner_progress_key("run1") == "mfrl/v1/learner/run1/progress"
    assert keys.learner_status_key("run1") == "mfrl/v1/learner/run1/status"
    assert keys.learner_alive_key("run1") == "mfrl/v1/alive/learner/run1"
    assert keys.parse_learner_alive_key("mfrl/v1/alive/learner/run1") == "run1"
    assert keys.parse_learner_alive_key("mfrl/v1/alive/sim/a/b/c") is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a#b", "what?", "a b", "@admin", "tab\t"])
def test_key_chunks_are_validated(bad: str) -> None:
    with pytest.raises(ConfigError, match="instance"):
        keys.SimInstance("gridworld", "high", bad)
    with pytest.raises(ConfigError):
        keys.learner_alive_key(bad)


# -- messages: round trips --------------------------------------------------------------

INFO = SimulatorInfo("corridor", "high", StateSpace(("cell",), (0,), (8,)), 3, -10.0, 10.0,
                     ("a", "b", "c"), "a corridor")

ROUND_TRIPS = [
    m.InfoRequest(),
    m.ResetRequest(seed=2**63 - 1),
    m.SampleRequest(state=(-(2**63), 0, 2**63 - 1), action=-1, seed=0),
    m.SampleBatchRequest.from_lists([(1, 2), (3, 4), (5, 6)], [0, 1, 2], [7, 8, 2**63 - 1]),
    m.InfoReply.from_info(INFO),
    m.ResetReply(state=(1, 2, 3)),
    m.SampleReply(next_state=(3,), reward=0.1, terminal=True, failure=True,
                  info={"a": [1, 2.5, None, "x", b"\x00"], "b": {"c": False}}),
    m.SampleBatchReply.from_transitions([Transition((1, 2), 1e-300, False, False, {"k": 1}),
                                         Transition((3, 4), -0.0, True, True, {})], 2),
    m.ErrorReply(code="invalid_request", message="bad action 9"),
]


@pytest.mark.parametrize("msg", ROUND_TRIPS, ids=lambda msg: type(msg).__name__)
def test_every_message_round_trips(msg) -> None:
    decode = m.decode_request if type(msg) in m.REQUEST_TYPES.values() else m.decode_reply
    encode = m.encode_request if type(msg) in m.REQUEST_TYPES.values() else m.encode_reply
    data = encode(msg)
    assert isinstance(data, bytes)
    assert decode(data) == msg


def test_values_round_trip_exactly_with_python_types() -> None:
    t = Transition((1, 3, 3, 3), 0.1 + 0.2, False, True, {"sut_at_goal": False})
    back = m.decode_reply(m.encode_reply(m.SampleReply.from_transition(t))).to_transition()
    assert back == t
    assert struct.pack("<d", back.reward) == struct.pack("<d", 0.1 + 0.2)
    assert type(back.next_state) is tuple and all(type(x) is int for x in back.next_state)
    assert type(back.terminal) is bool and type(back.failure) is bool
    info = m.decode_reply(m.encode_reply(m.InfoReply.from_info(INFO))).to_info()
    assert info == INFO


def test_batch_round_trips_bit_exactly() -> None:
    rewards = [math.pi, -0.0, 5e-324, -1e308, float("inf")]
    ts = [Transition((i, -i), r, i % 2 == 0, i == 3, {"i": i}) for i, r in enumerate(rewards)]
    back = m.decode_reply(m.encode_reply(m.SampleBatchReply.from_transitions(ts, 2))).to_transitions()
    assert [struct.pack("<d", t.reward) for t in back] == [struct.pack("<d", r) for r in rewards]
    assert [(t.next_state, t.terminal, t.failure, t.info) for t in back] == \
        [(t.next_state, t.terminal, t.failure, t.info) for t in ts]
    assert all(type(x) is int for t in back for x in t.next_state)
    assert all(type(t.reward) is float and type(t.terminal) is bool for t in back)


def test_batch_request_items_are_python_ints() -> None:
    req = m.decode_request(m.encode_request(m.SampleBatchRequest.from_lists([(1, 2), (3, 4)], [0, 1], [5, 6])))
    assert req.items() == [((1, 2), 0, 5), ((3, 4), 1, 6)]
    assert all(type(x) is int for s, a, z in req.items() for x in (*s, a, z))


def test_batch_reply_without_infos_means_empty_infos() -> None:
    raw = msgpack.unpackb(m.encode_reply(m.SampleBatchReply.from_transitions([Transition((1,), 1.0, False, False)], 1)))
    del raw["infos"]
    assert m.decode_reply(msgpack.packb(raw)).to_transitions() == [Transition((1,), 1.0, False, False, {})]


# -- messages: rejection ----------------------------------------------------------------

def _sample(**changes):
    base = {"type": "sample", "v": 1, "state": [1, 3, 2, 3], "action": 1, "seed": 5}
    base.update(changes)
    return {k: v for k, v in base.items() if v is not _DROP}


_DROP = object()


@pytest.mark.parametrize("obj, problem", [
    (_sample(state="1,3"), "state"),
    (_sample(state=[1, 2.0]), r"state\[1\]"),
    (_sample(state=[1, True]), r"state\[1\]"),
    (_sample(action="1"), "action"),
    (_sample(action=True), "action"),
    (_sample(action=1.0), "action"),
    (_sample(seed=-1), "seed"),
    (_sample(seed=2**63), "seed"),
    (_sample(seed=None), "seed"),
    (_sample(state=[2**63]), "state"),
])
def test_wrong_types_and_ranges_are_rejected(obj, problem) -> None:
    with pytest.raises(ProtocolError, match=problem):
        m.decode_request(msgpack.packb(obj))


@pytest.mark.parametrize("field", ["state", "action", "seed"])
def test_missing_fields_are_rejected(field) -> None:
    with pytest.raises(ProtocolError, match=f"missing required field `{field}`"):
        m.decode_request(msgpack.packb(_sample(**{field: _DROP})))


def test_unknown_fields_are_rejected() -> None:
    with pytest.raises(ProtocolError, match="unknown field `sed`"):
        m.decode_request(msgpack.packb(_sample(sed=5)))


@pytest.mark.parametrize("v", [2, 0, "1", 1.0, None])
def test_unknown_version_is_rejected_naming_both_versions(v) -> None:
    with pytest.raises(ProtocolError, match=rf"protocol version mismatch: the request has v={v!r}, this side speaks v=1"):
        m.decode_request(msgpack.packb(_sample(v=v)))
    with pytest.raises(ProtocolError, match="version mismatch"):
        m.decode_reply(msgpack.packb({"type": "reset_reply", "v": v, "state": [1]}))


def test_missing_version_or_type_is_rejected() -> None:
    with pytest.raises(ProtocolError, match="no protocol version"):
        m.decode_request(msgpack.packb(_sample(v=_DROP)))
    with pytest.raises(ProtocolError, match="no field 'type'"):
        m.decode_request(msgpack.packb(_sample(type=_DROP)))
    with pytest.raises(ProtocolError, match="unknown request type 'jump'"):
        m.decode_request(msgpack.packb(_sample(type="jump")))
    with pytest.raises(ProtocolError, match="unknown request type 'sample_reply'"):
        m.decode_request(msgpack.packb(_sample(type="sample_reply")))


def test_error_replies_are_read_at_any_version() -> None:
    msg = m.decode_reply(msgpack.packb({"type": "error", "v": 7, "code": "protocol", "message": "speak v7"}))
    assert msg == m.ErrorReply(code="protocol", message="speak v7", v=7)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"not msgpack at all", b"\x92\x01", b"\x81\xa1",
                                     msgpack.packb(_sample()) + b"\x00"])
def test_bytes_that_are_not_one_msgpack_value_are_rejected(payload) -> None:
    with pytest.raises(ProtocolError, match="msgpack"):
        m.decode_request(payload)


@pytest.mark.parametrize("obj", [[1, 2], 3, "sample", None])
def test_a_message_must_be_a_map(obj) -> None:
    with pytest.raises(ProtocolError, match="must be a msgpack map"):
        m.decode_request(msgpack.packb(obj))


def test_oversize_payloads_are_rejected_unread() -> None:
    with pytest.raises(ProtocolError, match="exceeds the limit MAX_PAYLOAD_BYTES = 16777216 bytes"):
        m.decode_request(b"\x00" * (m.MAX_PAYLOAD_BYTES + 1))
    big = m.SampleReply(next_state=(1,), reward=0.0, terminal=False, failure=False,
                        info={"blob": b"x" * m.MAX_PAYLOAD_BYTES})
    with pytest.raises(ProtocolError, match="exceeds the limit MAX_PAYLOAD_BYTES"):
        m.encode_reply(big)


def test_extension_types_are_rejected() -> None:
    obj = _sample()
    data = msgpack.packb({**obj, "state": msgpack.ExtType(5, b"x")})
    with pytest.raises(ProtocolError, match=r"Expected `array`, got `ext` - at `\$.state`"):
        m.decode_request(data)
    reply = {"type": "sample_reply", "v": 1, "next_state": [1], "reward": 0.0, "terminal": False, "failure": False}
    with pytest.raises(ProtocolError, match="info.t holds a datetime"):
        m.decode_reply(msgpack.packb({**reply, "info": {"t": msgpack.Timestamp(1, 0)}}))
    with pytest.raises(ProtocolError, match=r"info.t\[0\] holds a Ext"):
        m.decode_reply(msgpack.packb({**reply, "info": {"t": [msgpack.ExtType(5, b"x")]}}))


def _batch(n=2, dim=2, **arrays):
    def arr(dtype, shape, data=None):
        size = {"<i8": 8, "<f8": 8, "|b1": 1}.get(dtype, 8)
        return {"dtype": dtype, "shape": shape, "data": data if data is not None else b"\x00" * (size * math.prod(shape))}
    msg = {"type": "sample_batch", "v": 1, "states": arr("<i8", [n, dim]), "actions": arr("<i8", [n]),
           "seeds": arr("<i8", [n])}
    for name, spec in arrays.items():
        msg[name] = spec if isinstance(spec, dict) and "dtype" in spec else arr(*spec)
    return msgpack.packb(msg)


@pytest.mark.parametrize("payload, problem", [
    (_batch(states=("<i8", [2, 2], b"\x00" * 31)), "needs 32 bytes, got 31"),
    (_batch(actions=("<i8", [2], b"\x00" * 24)), "needs 16 bytes, got 24"),
    (_batch(states=("<f8", [2, 2])), "states must be a 2-d array of dtype <i8"),
    (_batch(states=(">i8", [2, 2])), "dtype '>i8' is not allowed"),
    (_batch(states=("<i4", [2, 2])), "dtype '<i4' is not allowed"),
    (_batch(states=("<i8", [4])), "states must be a 2-d array"),
    (_batch(actions=("<i8", [3])), "same length"),
    (_batch(seeds=("<i8", [2], struct.pack("<2q", 1, -1))), "seeds must be non-negative"),
    (_batch(states={"dtype": "<i8", "shape": [-1, 2], "data": b""}), "shape"),
    (_batch(states={"dtype": "<i8", "shape": [1, 1], "data": b"\x00" * 8, "order": "C"}), "unknown field `order`"),
    (_batch(n=m.MAX_BATCH + 1, dim=1), f"at most {m.MAX_BATCH} samples"),
    (_batch(states=("<i8", [2, 0])), "at least one component"),
])
def test_bad_batch_arrays_are_rejected(payload, problem) -> None:
    with pytest.raises(ProtocolError, match=problem):
        m.decode_request(payload)


def test_bad_bool_arrays_and_mismatched_reply_lengths_are_rejected() -> None:
    good = msgpack.unpackb(m.encode_reply(m.SampleBatchReply.from_transitions(
        [Transition((1,), 1.0, False, False), Transition((2,), 2.0, True, True)], 1)))
    bad = {**good, "terminal": {"dtype": "|b1", "shape": [2], "data": b"\x00\x02"}}
    with pytest.raises(ProtocolError, match="only the bytes 0x00 and 0x01"):
        m.decode_reply(msgpack.packb(bad))
    bad = {**good, "infos": [{}]}
    with pytest.raises(ProtocolError, match="same length"):
        m.decode_reply(msgpack.packb(bad))
    bad = {**good, "rewards": {"dtype": "<i8", "shape": [2], "data": b"\x00" * 16}}
    with pytest.raises(ProtocolError, match="rewards must be a 1-d array of dtype <f8"):
        m.decode_reply(msgpack.packb(bad))


def test_bad_info_replies_are_rejected() -> None:
    good = msgpack.unpackb(m.encode_reply(m.InfoReply.from_info(INFO)))
    for change, problem in [({"n_actions": 0}, "n_actions"), ({"action_names": ["a"]}, "action_names"),
                            ({"state_space": {"names": ["a"], "low": [1], "high": [0]}}, "low must not exceed high"),
                            ({"state_space": {"names": [], "low": [], "high": []}}, "non-zero length"),
                            ({"name": ""}, "name")]:
        with pytest.raises(ProtocolError, match=problem):
            m.decode_reply(msgpack.packb({**good, **change}))


@pytest.mark.parametrize("states, actions, seeds, problem", [
    ([(1, 2), (3,)], [0, 1], [0, 1], "equal-length tuples of ints"),
    ([(1.5, 2)], [0], [0], "equal-length tuples of ints"),
    ([(1, 2)], [0.0], [0], "actions must be a list of ints"),
    ([(1, 2)], [0], [-1], "non-negative"),
    ([(1, 2)], [0], [2**63], "signed 64-bit"),
    ([(1, 2)], [0, 1], [0], "same length"),
])
def test_batch_requests_refuse_bad_lists_before_sending(states, actions, seeds, problem) -> None:
    with pytest.raises(InvalidRequest, match=problem):
        m.SampleBatchRequest.from_lists(states, actions, seeds)


def test_error_reply_keeps_the_code_of_project_errors() -> None:
    assert m.decode_reply(m.error_reply(InvalidRequest("bad"))) == m.ErrorReply(code="invalid_request", message="bad")
    assert m.decode_reply(m.error_reply(KeyError("x"))) == m.ErrorReply(code="simulator", message="KeyError: 'x'")


def test_the_worked_example_of_protocol_md_is_what_the_code_sends() -> None:
    """PROTOCOL.md section 8 shows bytes; they must stay the bytes of this implementation."""
    text = (Path(m.__file__).parent / "PROTOCOL.md").read_text()
    example = text[text.index("## 8. Worked example"):text.index("## 9.")]
    blocks = [bytes.fromhex(b.replace("\n", " ")) for b in re.findall(r"```\n([0-9a-f \n]+)```", example)]
    request, reply, error = blocks
    service = SimulatorService(GridWorld("high"), instance="x")
    assert m.decode_request(request) == m.SampleRequest(state=(1, 3, 2, 3), action=1, seed=5)
    assert m.encode_request(m.SampleRequest(state=(1, 3, 2, 3), action=1, seed=5)) == request
    assert service.handle("sample", request) == (True, reply)
    bad = m.encode_request(m.SampleRequest(state=(1, 3, 2, 3), action=9, seed=5))
    assert service.handle("sample", bad) == (False, error)


# -- the service's request handling (no network) ------------------------------------------

class Broken:
    """A simulator with bugs, to check the service names them instead of going silent."""

    def __init__(self) -> None:
        self.gw = GridWorld("low")

    def info(self) -> SimulatorInfo:
        return self.gw.info()

    def reset(self, seed: int):
        return [1.5, 0, 0, 0] if seed == 1 else self.gw.reset(seed)

    def sample(self, state, action, seed):
        if seed == 1:
            raise RuntimeError("the physics engine exploded")
        if seed == 2:
            return Transition((1.0, 0, 0, 0), 0.0, False, False)
        if seed == 3:
            return Transition((0, 0, 0, 0), 0.0, False, False, {"x": np.zeros(2)})
        if seed == 4:
            return Transition((np.int64(0), 0, 0, 0), np.float64(0.5), np.bool_(False), False)
        return self.gw.sample(state, action, seed)


def _handle(service: SimulatorService, op: str, payload: bytes):
    ok, data = service.handle(op, payload)
    return ok, m.decode_reply(data)


def test_service_answers_every_bad_request_with_an_error_reply_and_keeps_working() -> None:
    service = SimulatorService(GridWorld("high"), instance="t")
    s0 = (1, 3, 2, 3)
    good = m.encode_request(m.SampleRequest(state=s0, action=1, seed=5))
    expected = GridWorld("high").sample(s0, 1, 5)
    bad_requests = [(b"\xc1\xc1", "protocol"), (b"", "protocol"), (msgpack.packb(_sample(v=2)), "protocol"),
                    (msgpack.packb(_sample(seed="x")), "protocol"), (m.encode_request(m.ResetRequest(seed=1)), "protocol"),
                    (m.encode_request(m.SampleRequest(state=s0, action=9, seed=5)), "invalid_request"),
                    (m.encode_request(m.SampleRequest(state=(9, 9, 9, 9), action=1, seed=5)), "invalid_request")]
    for payload, code in bad_requests:
        ok, reply = _handle(service, "sample", payload)
        assert not ok and isinstance(reply, m.ErrorReply) and reply.code == code, (payload, reply)
        ok, reply = _handle(service, "sample", good)
        assert ok and reply.to_transition() == expected


def test_service_names_simulator_bugs() -> None:
    service = SimulatorService(Broken(), instance="t")
    s0 = (0, 0, 3, 3)
    cases = [(1, "RuntimeError: the physics engine exploded"), (2, "not a tuple of 4 ints"),
             (3, "info that cannot be sent: info.x holds a ndarray")]
    for seed, text in cases:
        ok, reply = _handle(service, "sample", m.encode_request(m.SampleRequest(state=s0, action=0, seed=seed)))
        assert not ok and reply.code == "simulator" and text in reply.message, reply
    ok, reply = _handle(service, "reset", m.encode_request(m.ResetRequest(seed=1)))
    assert not ok and reply.code == "simulator" and "reset returned the state [1.5, 0, 0, 0]" in reply.message
    # NumPy scalars are accepted and sent as plain values
    ok, reply = _handle(service, "sample", m.encode_request(m.SampleRequest(state=s0, action=0, seed=4)))
    assert ok and reply.to_transition() == Transition((0, 0, 0, 0), 0.5, False, False)
    # a bug inside one batch item names the item
    req = m.SampleBatchRequest.from_lists([s0, s0], [0, 0], [7, 1])
    ok, reply = _handle(service, "sample_batch", m.encode_request(req))
    assert not ok and reply.code == "simulator" and reply.message.startswith("batch item 1: RuntimeError")


def test_service_answers_under_its_served_name() -> None:
    service = SimulatorService(GridWorld("low"), name="grid-big", instance="i1")
    ok, reply = _handle(service, "info", m.encode_request(m.InfoRequest()))
    assert ok and reply.name == "grid-big" and reply.fidelity == "low"
    assert str(service.ref) == "grid-big/low/i1"


# -- Zenoh options ----------------------------------------------------------------------

def _get(conf, path: str):
    return json.loads(conf.get_json(path))


def _parse(*argv: str) -> ZenohOptions:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    return ZenohOptions.from_args(parser.parse_args(list(argv)))


def test_zenoh_options_map_onto_one_config() -> None:
    options = _parse("--mode", "client", "--connect", "tcp/127.0.0.1:7447", "-e", "tcp/127.0.0.1:7448",
                     "--listen", "tcp/127.0.0.1:7449")
    assert options == ZenohOptions(mode="client", connect=("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"),
                                   listen=("tcp/127.0.0.1:7449",))
    conf = zenoh_config(options)
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7449"]
    assert _get(conf, "connect/retry")["period_init_ms"] == 100
    assert _get(conf, "connect/retry")["period_max_ms"] == 500


def test_multicast_scouting_is_off_unless_asked(tmp_path) -> None:
    assert _get(zenoh_config(_parse()), "scouting/multicast/enabled") is False
    file = tmp_path / "z.json5"
    file.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    assert _get(zenoh_config(_parse("--zenoh-config", str(file))), "scouting/multicast/enabled") is False
    conf = zenoh_config(_parse("--multicast-scouting", "lo"))
    assert _get(conf, "scouting/multicast/enabled") is True
    assert _get(conf, "scouting/multicast/interface") == "lo"


def test_peers_listen_only_where_told() -> None:
    assert _get(zenoh_config(_parse("--connect", "tcp/127.0.0.1:7447")), "listen/endpoints") == []
    assert _get(zenoh_config(_parse("--mode", "client")), "listen/endpoints") == []
    router = _get(zenoh_config(_parse("--mode", "router")), "listen/endpoints")
    # a router listens on Zenoh's port 7447, but on loopback only (Zenoh's default is every interface)
    assert router == ["tcp/127.0.0.1:7447"]


def test_command_line_overrides_the_config_file(tmp_path) -> None:
    file = tmp_path / "z.json5"
    file.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] } }')
    conf = zenoh_config(_parse("--zenoh-config", str(file), "--connect", "tcp/127.0.0.1:2"))
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:2"]


def test_bad_zenoh_options_are_config_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="cannot read the Zenoh config file"):
        zenoh_config(ZenohOptions(config_file=str(tmp_path / "missing.json5")))
    with pytest.raises(ConfigError, match="mode"):
        zenoh_config(ZenohOptions(mode="server"))
    with pytest.raises(ConfigError, match="connect/endpoints"):
        zenoh_config(ZenohOptions(connect=("not an endpoint",)))
