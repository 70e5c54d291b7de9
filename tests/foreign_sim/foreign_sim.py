#!/usr/bin/env python3
"""A simulator service written from protocol/PROTOCOL.md alone: plain zenoh + msgpack.

It imports nothing of mfrl-falsify, on purpose: it stands for a service written in another
language, and shows that the protocol document is enough.

The simulator: a cart on a corridor of cells 1..LENGTH with a cliff at cell 0. The system
under test drives the cart one cell towards the goal (cell LENGTH) per step; in fidelity
"high" its wheels slip and it stays put with probability SLIP. The adversary (the learner)
pushes the cart back by 0, 1 or 2 cells. Reaching cell 0 means it fell off the cliff: a
failure. Reaching the goal ends the episode without one.

    python foreign_sim.py --listen tcp/127.0.0.1:7450 [--connect ...] [--fidelity low|high]
                          [--name corridor] [--instance ID] [--episodic] [--secret-file FILE]

With --episodic it is an episodic service (PROTOCOL.md section 9): it answers begin, step
and end, holds at most MAX_EPISODES open episodes, forgets those idle for IDLE_TIMEOUT
seconds, and answers reset, sample and sample_batch with "unsupported".

Prints one line "foreign-sim: serving NAME/FIDELITY/INSTANCE" once it answers queries;
SIGINT or SIGTERM stop it cleanly (exit code 0).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import threading
import time
import uuid

import msgpack
import zenoh

VERSION = 1
MAX_PAYLOAD = 16 * 1024 * 1024
MAX_BATCH = 16384
LENGTH = 8
SLIP = 0.3
ACTIONS = ("push0", "push1", "push2")
FAILURE_REWARD, GOAL_REWARD, STEP_REWARD = 10.0, -10.0, -1.0
MASK64 = (1 << 64) - 1
MAX_EPISODES, IDLE_TIMEOUT = 16, 60.0
EPISODES: dict[str, dict] = {}  # episode id -> {"cell": int, "used": monotonic time}
# deliberate breaks of the contract, for the conformance checker's tests (all off by default)
FAULTS: set[str] = set()
SLIP_BEYOND = 0  # fidelity "high" slips only in cells beyond this one (0: everywhere)
DECLARED_HIGH = LENGTH  # the state space's declared high bound


KNOWN_FAULTS = {
    "same-episode-id": "every begin answers the same episode id",
    "wrong-unknown-code": "an episode that is not open is invalid_request, not unknown_episode",
    "terminal-stays-open": "a terminal step leaves its episode open",
    "claim-deterministic": "info says deterministic (false for fidelity high)",
    "accept-unknown-fields": "requests with unknown fields are accepted",
    "any-version": "requests of any protocol version are accepted",
    "bad-discretization": "info declares a malformed discretization",
    "end-always-open": "end always answers was_open: true",
    "fixed-start": "every reset and begin starts in cell 2",
    "weird-error": "every sample and step is answered with the error code weird_code and a 1,000,055-character message",
    "forget-episodes": "every step is answered unknown_episode (a service that forgets its episodes at once)",
}


class Reject(Exception):
    """A request we answer with an error reply carrying ``code``."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


# -- the simulator -------------------------------------------------------------------------

def uniform(seed: int) -> float:
    """One uniform in [0, 1) from the seed (splitmix64)."""
    x = (seed + 0x9E3779B97F4A7C15) & MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK64
    return ((x ^ (x >> 31)) >> 11) / float(1 << 53)


def reset(seed: int) -> list[int]:
    if "fixed-start" in FAULTS:
        return [2]
    return [2 + int(uniform(seed) * 3)]  # start in cells 2..4


def sample(fidelity: str, state: list[int], action: int, seed: int) -> tuple[list[int], float, bool, bool, dict]:
    if len(state) != 1 or not 0 <= state[0] <= LENGTH:
        raise Reject("invalid_request", f"corridor: state {state} is not [cell] with 0 <= cell <= {LENGTH}")
    if not 0 <= action < len(ACTIONS):
        raise Reject("invalid_request", f"corridor: action {action} is not in [0, {len(ACTIONS) - 1}]")
    cell = state[0]
    if cell == 0:
        return [0], FAILURE_REWARD, True, True, {"slipped": False}
    if cell == LENGTH:
        return [LENGTH], GOAL_REWARD, True, False, {"slipped": False}
    slipped = fidelity == "high" and cell > SLIP_BEYOND and uniform(seed) < SLIP
    nxt = max(0, min(LENGTH, cell + (0 if slipped else 1) - action))
    if nxt == 0:
        return [0], FAILURE_REWARD, True, True, {"slipped": slipped}
    if nxt == LENGTH:
        return [LENGTH], GOAL_REWARD, True, False, {"slipped": slipped}
    return [nxt], STEP_REWARD, False, False, {"slipped": slipped}


# -- the protocol --------------------------------------------------------------------------

def is_int(x: object) -> bool:
    return type(x) is int and -(2**63) <= x < 2**63


def is_seed(x: object) -> bool:
    return type(x) is int and 0 <= x < 2**63


def fields(msg: dict, required: set[str], optional: set[str] = frozenset()) -> None:
    keys = set(msg) - {"type", "v", "id"}  # id: optional in every request, echoed in the reply
    if required - keys:
        raise Reject("protocol", f"missing field(s) {sorted(required - keys)}")
    if keys - required - optional and "accept-unknown-fields" not in FAULTS:
        raise Reject("protocol", f"unknown field(s) {sorted(keys - required - optional)}")


def array(msg: dict, field: str, dtype: str, ndim: int) -> tuple[list[int], bytes]:
    a = msg[field]
    if not isinstance(a, dict) or set(a) != {"dtype", "shape", "data"}:
        raise Reject("protocol", f"{field} must be a map with exactly dtype, shape, data")
    shape, data = a["shape"], a["data"]
    if a["dtype"] != dtype:
        raise Reject("protocol", f"{field} must have dtype {dtype}, got {a['dtype']!r}")
    if not isinstance(shape, list) or len(shape) != ndim or not all(type(s) is int and s >= 0 for s in shape):
        raise Reject("protocol", f"{field} must have a shape of {ndim} non-negative ints, got {shape!r}")
    if not isinstance(data, bytes):
        raise Reject("protocol", f"{field}.data must be bin")
    n = 1
    for s in shape:
        n *= s
    if len(data) != 8 * n:
        raise Reject("protocol", f"{field}: shape {shape} of {dtype} needs {8 * n} bytes, got {len(data)}")
    return shape, data


def episode_id(msg: dict) -> str:
    eid = msg["episode"]
    if not isinstance(eid, str) or not 1 <= len(eid) <= 128:
        raise Reject("protocol", f"episode must be a str of 1 to 128 characters, got {eid!r}")
    return eid


def handle_episodic(fidelity: str, op: str, msg: dict) -> dict:
    """begin / step / end of an episodic service; episodes live in EPISODES."""
    now = time.monotonic()
    for eid in [e for e, ep in EPISODES.items() if now - ep["used"] > IDLE_TIMEOUT]:
        del EPISODES[eid]
    if op == "begin":
        fields(msg, {"seed"}, {"initial_state"})
        if not is_seed(msg["seed"]):
            raise Reject("protocol", f"seed must be an int in [0, 2**63), got {msg['seed']!r}")
        initial = msg.get("initial_state")
        if initial is not None:
            if not isinstance(initial, list) or not all(is_int(x) for x in initial):
                raise Reject("protocol", f"initial_state must be an array of ints or nil, got {initial!r}")
            if len(initial) != 1 or not 0 <= initial[0] <= LENGTH:
                raise Reject("invalid_request", f"corridor: initial state {initial} is not [cell], 0 <= cell <= {LENGTH}")
        if len(EPISODES) >= MAX_EPISODES:
            raise Reject("too_many_episodes", f"{len(EPISODES)} episodes are open, the most this service allows")
        state = initial if initial is not None else reset(msg["seed"])
        eid = "the-episode" if "same-episode-id" in FAULTS else uuid.uuid4().hex
        EPISODES[eid] = {"cell": state[0], "used": now}
        return {"type": "begin_reply", "v": VERSION, "episode": eid, "state": state}
    if op == "step":
        fields(msg, {"episode", "action", "seed"})
        eid, action, seed = episode_id(msg), msg["action"], msg["seed"]
        if not is_int(action):
            raise Reject("protocol", f"action must be an int, got {action!r}")
        if not is_seed(seed):
            raise Reject("protocol", f"seed must be an int in [0, 2**63), got {seed!r}")
        if eid not in EPISODES:
            code = "invalid_request" if "wrong-unknown-code" in FAULTS else "unknown_episode"
            raise Reject(code, f"episode {eid!r} is not open on this instance")
        ep = EPISODES[eid]
        nxt, reward, terminal, failure, info = sample(fidelity, [ep["cell"]], action, seed)
        if terminal and "terminal-stays-open" not in FAULTS:
            del EPISODES[eid]
        else:
            ep["cell"], ep["used"] = nxt[0], now
        return {"type": "step_reply", "v": VERSION, "next_state": nxt, "reward": reward,
                "terminal": terminal, "failure": failure, "info": info}
    fields(msg, {"episode"})
    was_open = EPISODES.pop(episode_id(msg), None) is not None
    return {"type": "end_reply", "v": VERSION, "was_open": was_open or "end-always-open" in FAULTS}


def handle(fidelity: str, name: str, op: str, payload: bytes, episodic: bool = False) -> dict:
    """One request -> one reply message (raises Reject for an error reply)."""
    if len(payload) > MAX_PAYLOAD:
        raise Reject("protocol", f"request of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    try:
        msg = msgpack.unpackb(payload)
    except Exception as e:  # noqa: BLE001 - any decoding failure is the sender's
        raise Reject("protocol", f"request is not valid msgpack: {type(e).__name__}") from None
    if not isinstance(msg, dict):
        raise Reject("protocol", "request must be a msgpack map")
    if "v" not in msg:
        raise Reject("protocol", "request has no protocol version field 'v'")
    if (msg["v"] != VERSION or type(msg["v"]) is not int) and "any-version" not in FAULTS:
        raise Reject("protocol", f"protocol version mismatch: the request has v={msg['v']!r}, this side speaks v={VERSION}")
    if msg.get("type") != op:
        raise Reject("protocol", f"a {msg.get('type')!r} request was sent to the {op!r} key")
    if op != "info" and (op in ("begin", "step", "end")) != episodic:
        raise Reject("unsupported", f"corridor is {'episodic' if episodic else 'generative'}: it does not answer {op!r}")
    if op in ("sample", "step") and "weird-error" in FAULTS:
        raise Reject("weird_code", "x" * 1_000_055)
    if op == "step" and "forget-episodes" in FAULTS:
        raise Reject("unknown_episode", "episode is not open on this instance (forgotten at once)")
    if op in ("begin", "step", "end"):
        return handle_episodic(fidelity, op, msg)
    if op == "info":
        fields(msg, set())
        info = {"type": "info_reply", "v": VERSION, "name": name, "fidelity": fidelity,
                "state_space": {"names": ["cell"], "low": [0], "high": [DECLARED_HIGH]},
                "n_actions": len(ACTIONS), "reward_min": GOAL_REWARD, "reward_max": FAILURE_REWARD,
                "action_names": list(ACTIONS),
                "description": f"corridor of {LENGTH} cells with a cliff at 0 (written from PROTOCOL.md)",
                "kind": "episodic" if episodic else "generative", "echo_id": True}
        if "claim-deterministic" in FAULTS:
            info["deterministic"] = True
        if "bad-discretization" in FAULTS:
            info["discretization"] = {"method": "bins", "low": [0.0], "high": [0.0], "bins": [0]}
        return info
    if op == "reset":
        fields(msg, {"seed"})
        if not is_seed(msg["seed"]):
            raise Reject("protocol", f"seed must be an int in [0, 2**63), got {msg['seed']!r}")
        return {"type": "reset_reply", "v": VERSION, "state": reset(msg["seed"])}
    if op == "sample":
        fields(msg, {"state", "action", "seed"})
        state, action, seed = msg["state"], msg["action"], msg["seed"]
        if not isinstance(state, list) or not all(is_int(x) for x in state):
            raise Reject("protocol", f"state must be an array of ints, got {state!r}")
        if not is_int(action):
            raise Reject("protocol", f"action must be an int, got {action!r}")
        if not is_seed(seed):
            raise Reject("protocol", f"seed must be an int in [0, 2**63), got {seed!r}")
        nxt, reward, terminal, failure, info = sample(fidelity, state, action, seed)
        return {"type": "sample_reply", "v": VERSION, "next_state": nxt, "reward": reward,
                "terminal": terminal, "failure": failure, "info": info}
    if op == "sample_batch":
        fields(msg, {"states", "actions", "seeds"})
        (n, dim), states = array(msg, "states", "<i8", 2)
        (na,), actions = array(msg, "actions", "<i8", 1)
        (nz,), seeds = array(msg, "seeds", "<i8", 1)
        if not n == na == nz or n > MAX_BATCH or dim < 1:
            raise Reject("protocol", f"batch lengths {n}, {na}, {nz} must agree, be at most {MAX_BATCH}, dim >= 1")
        s = struct.unpack(f"<{n * dim}q", states)
        a = struct.unpack(f"<{n}q", actions)
        z = struct.unpack(f"<{n}q", seeds)
        if any(x < 0 for x in z):
            raise Reject("protocol", "seeds must be non-negative")
        out = []
        for i in range(n):
            try:
                out.append(sample(fidelity, list(s[i * dim:(i + 1) * dim]), a[i], z[i]))
            except Reject as e:
                raise Reject(e.code, f"batch item {i}: {e}") from None
        return {"type": "sample_batch_reply", "v": VERSION,
                "next_states": {"dtype": "<i8", "shape": [n, 1],
                                "data": struct.pack(f"<{n}q", *(t[0][0] for t in out))},
                "rewards": {"dtype": "<f8", "shape": [n], "data": struct.pack(f"<{n}d", *(t[1] for t in out))},
                "terminal": {"dtype": "|b1", "shape": [n], "data": bytes(t[2] for t in out)},
                "failure": {"dtype": "|b1", "shape": [n], "data": bytes(t[3] for t in out)},
                "infos": [t[4] for t in out]}
    raise Reject("protocol", f"unknown operation {op!r}")


def request_id_of(payload: bytes) -> int | None:
    """The request's ``id`` (an int), if it is a map that has one."""
    try:
        msg = msgpack.unpackb(payload)
    except Exception:  # noqa: BLE001
        return None
    rid = msg.get("id") if isinstance(msg, dict) else None
    return rid if type(rid) is int and 0 <= rid < 2**63 else None


def error(code: str, message: str, payload: bytes) -> bytes:
    reply = {"type": "error", "v": VERSION, "code": code, "message": message}
    request_id = request_id_of(payload)
    if request_id is not None:
        reply["id"] = request_id
    return msgpack.packb(reply)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--mode", default="peer")
    parser.add_argument("--name", default="corridor")
    parser.add_argument("--fidelity", choices=["low", "high"], default="high")
    parser.add_argument("--instance", default=f"foreign-{os.getpid()}")
    # faults for the tests: a batch that always fails; an operation whose handler dies without a reply
    parser.add_argument("--fail-batch", action="store_true", help="answer every sample_batch with an error")
    parser.add_argument("--silent", action="append", default=[], metavar="OP",
                        help="never answer OP (its handler raises, as a careless service's would)")
    parser.add_argument("--hostile-info", action="store_true",
                        help="every sample reply's info is nested 2,000 deep (a hostile or buggy service)")
    parser.add_argument("--episodic", action="store_true", help="serve begin/step/end instead of reset/sample")
    parser.add_argument("--fault", action="append", default=[], choices=sorted(KNOWN_FAULTS),
                        help="break the contract on purpose (repeatable): " + "; ".join(
                            f"{k}: {v}" for k, v in sorted(KNOWN_FAULTS.items())))
    parser.add_argument("--slip-beyond", type=int, default=0, metavar="CELL",
                        help="fidelity high slips only in cells beyond CELL (default 0: everywhere)")
    parser.add_argument("--declared-high", type=int, default=LENGTH, metavar="CELL",
                        help=f"declare the cells up to CELL only (default {LENGTH}: all; less: cells beyond it "
                             "are reached outside the declared bounds)")
    parser.add_argument("--secret-file", metavar="FILE",
                        help="authenticate as the project's commands do: Zenoh user/password from FILE's one "
                             "USER:PASSWORD line, FILE also the dictionary incoming connections are checked against")
    args = parser.parse_args()
    global SLIP_BEYOND, DECLARED_HIGH
    FAULTS.update(args.fault)
    SLIP_BEYOND, DECLARED_HIGH = args.slip_beyond, args.declared_high

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if args.secret_file:  # PROTOCOL.md section 7: an authenticated deployment
        with open(args.secret_file) as f:
            user, _, password = f.read().strip().partition(":")
        conf.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": user, "password": password, "dictionary_file": args.secret_file}))

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    base = f"mfrl/v1/sim/{args.name}/{args.fidelity}/{args.instance}"
    lock = threading.Lock()

    def callback(op: str):
        def on_query(query: zenoh.Query) -> None:
            if op in args.silent:
                return  # the fault under test: no reply at all
            try:  # every query gets a reply: an exception here would look like "no simulator"
                payload = query.payload.to_bytes() if query.payload is not None else b""
                if op == "sample_batch" and args.fail_batch:
                    raise Reject("simulator", "this service's batches always fail (--fail-batch)")
                with lock:
                    reply = handle(args.fidelity, args.name, op, payload, args.episodic)
                request_id = request_id_of(payload)
                if request_id is not None:  # echo the request's id (PROTOCOL.md section 3.5)
                    reply["id"] = request_id
                data = msgpack.packb(reply)
                if args.hostile_info and op == "sample":  # too deep for msgpack.packb: written by hand
                    reply.pop("info")
                    data = bytes([0x80 + len(reply) + 1]) + msgpack.packb(reply)[1:] + b"\xa4info" + \
                        b"\x81\xa1a" * 2000 + b"\xc0"
                query.reply(f"{base}/{op}", data)
            except Reject as e:
                query.reply_err(error(e.code, str(e), payload))
            except Exception as e:  # noqa: BLE001
                query.reply_err(error("simulator", f"{type(e).__name__}: {e}", payload))
        return on_query

    with zenoh.open(conf) as session:
        alive = f"mfrl/v1/alive/sim/{args.name}/{args.fidelity}/{args.instance}"
        if any(r.ok is not None for r in session.liveliness().get(alive, timeout=1.0)):
            raise SystemExit(f"foreign-sim: {alive} is already live")
        queryables = [session.declare_queryable(f"{base}/{op}", callback(op))
                      for op in ("info", "reset", "sample", "sample_batch", "begin", "step", "end")]
        token = session.liveliness().declare_token(alive)
        print(f"foreign-sim: serving {args.name}/{args.fidelity}/{args.instance}", flush=True)
        while not stop.wait(0.25):
            pass
        token.undeclare()
        for q in queryables:
            q.undeclare()


if __name__ == "__main__":
    main()
