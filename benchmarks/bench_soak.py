#!/usr/bin/env python3
"""Soak: 10^4 malformed queries against a live service, then rounds of heavy payloads; its memory.

    python benchmarks/bench_soak.py [--n 10000] [--warmup 1000] [--heavy-rounds 8] [--out FILE.json]

Starts ``mfrl-sim serve gridworld --fidelity high`` on a free 127.0.0.1 port (multicast
scouting off) and sends, one at a time, ``--n`` malformed queries spread over the four
operations: nesting 2,000 deep, invalid UTF-8, array shapes beyond every limit, bad
versions, truncated and random bytes, oversized states. Every query must be answered with
an error reply of code ``protocol``; a valid ``sample`` must still be answered at the end.
The service's RSS (VmRSS of /proc/PID/status) is read after ``--warmup`` queries (the
reference, same run) and at the end. Target: growth under 20 MB after warm-up, no crash,
every query answered. It also counts the service's log lines (rate-limited warnings).

Then ``--heavy-rounds`` rounds of heavy payloads, each ``--heavy-per-round`` of every kind:
a valid ``sample_batch`` of the largest batch (MAX_BATCH items, a reply of about 1.5 MB), a
15 MiB request whose unknown field is a 15 MiB bin (read, then refused), a request over
MAX_PAYLOAD_BYTES (refused unread) and a 2,000-deep one. The RSS after each round shows
whether memory plateaus: target, the RSS of the last half of the rounds within
``PLATEAU_MB`` of the round in the middle. ``--out`` writes every figure as JSON
(docs/results/soak.json is that file). This is a benchmark, never a test: it prints.
"""
from __future__ import annotations

import argparse
import json
import platform
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import zenoh

from mfrl.learner.campaign.embedded import free_loopback_port
from mfrl.protocol import keys
from mfrl.protocol.client import RemoteSimulator
from mfrl.protocol.messages import (MAX_BATCH, MAX_PAYLOAD_BYTES, ErrorReply, SampleBatchReply, SampleBatchRequest,
                                    decode_reply, encode_request)
from mfrl.protocol.zenoh_config import ZenohOptions, open_session

TARGET_MB = 20.0
PLATEAU_MB = 10.0  # the last half of the heavy rounds stays within this of the middle round
REPLY_HEAD = b"\x87" + msgpack.packb({"type": "sample_reply", "v": 1, "next_state": [0, 0, 0, 0], "reward": 0.0,
                                      "terminal": False, "failure": False})[1:] + b"\xa4info"


def malformed(rng: random.Random, i: int) -> bytes:
    """The i-th malformed payload: one of several kinds, with random parts."""
    sample = {"type": "sample", "v": 1, "state": [0, 0, 3, 0], "action": 1, "seed": rng.randrange(2**62)}
    kind = i % 8
    if kind == 0:
        return b"\x86" + msgpack.packb(sample)[1:] + b"\xa4info" + b"\x81\xa1a" * 2000 + b"\xc0"
    if kind == 1:
        return msgpack.packb({**sample, "type": "samplx"}).replace(b"samplx", b"sampl\xff")  # invalid UTF-8
    if kind == 2:
        shape = [2**40, 2**40, 0] if rng.random() < 0.5 else [rng.randrange(2**21, 2**40), 0]
        arr = {"dtype": "<i8", "shape": shape, "data": b""}
        return msgpack.packb({"type": "sample_batch", "v": 1, "states": arr, "actions": arr, "seeds": arr})
    if kind == 3:
        return msgpack.packb({**sample, "v": rng.randrange(2, 1000)})
    if kind == 4:
        data = msgpack.packb(sample)
        return data[: rng.randrange(1, len(data))]
    if kind == 5:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    if kind == 6:
        return msgpack.packb({**sample, "state": [0] * 5000})
    return REPLY_HEAD + b"\x91" * 3000 + b"\xc0"  # a reply sent as a request, and deep


def heavy(kind: int, rng: random.Random) -> tuple[str, bytes, str]:
    """(operation, payload, expected reply: "ok" or an error code) of a heavy query of ``kind``."""
    if kind == 0:
        states = [(rng.randrange(4), rng.randrange(4), rng.randrange(4), rng.randrange(4)) for _ in range(MAX_BATCH)]
        request = SampleBatchRequest.from_lists(states, [rng.randrange(5) for _ in states],
                                                [rng.randrange(2**62) for _ in states])
        return "sample_batch", encode_request(request), "ok"
    if kind == 1:
        big = {"type": "sample", "v": 1, "state": [0, 0, 3, 0], "action": 1, "seed": 1,
               "padding": rng.randbytes(15 * 1024 * 1024)}
        return "sample", msgpack.packb(big), "protocol"
    if kind == 2:
        return "reset", b"\x82" + rng.randbytes(MAX_PAYLOAD_BYTES + 1024), "protocol"
    return "sample", malformed(rng, 0), "protocol"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for {pid}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--heavy-rounds", type=int, default=8)
    ap.add_argument("--heavy-per-round", type=int, default=10)
    ap.add_argument("--out", metavar="FILE.json", help="write every figure there (e.g. docs/results/soak.json)")
    args = ap.parse_args()
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = Path("results/bench_soak-service.log")
    log.parent.mkdir(exist_ok=True)
    with log.open("w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "mfrl.services.cli", "serve", "gridworld", "--fidelity", "high",
                                 "--instance", "soak", "--listen", endpoint], stdout=subprocess.PIPE, stderr=out,
                                text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("mfrl-sim: serving"):
            raise SystemExit(f"bench_soak: the service did not start: {line!r}")
        rng = random.Random(args.seed)
        answered = protocol_errors = 0
        other: dict[str, int] = {}
        with open_session(ZenohOptions(connect=(endpoint,))) as session:
            sim = RemoteSimulator(session, "gridworld", "high", "soak", timeout=10.0)
            ref = keys.SimInstance("gridworld", "high", "soak")
            key_of = {op: session.declare_keyexpr(keys.sim_key(ref, op)) for op in keys.OPERATIONS}
            rss_start = rss_mb(proc.pid)
            rss_warm = rss_start
            t0 = time.perf_counter()
            for i in range(args.n):
                if i == args.warmup:
                    rss_warm = rss_mb(proc.pid)
                op = keys.OPERATIONS[i % len(keys.OPERATIONS)]
                replies = list(session.get(key_of[op], payload=malformed(rng, i), timeout=10.0,
                                           consolidation=zenoh.ConsolidationMode.NONE))
                for reply in replies[:1]:
                    answered += 1
                    raw = (reply.err or reply.ok).payload.to_bytes()
                    msg = decode_reply(raw) if reply.err is not None else None
                    if isinstance(msg, ErrorReply) and msg.code == "protocol":
                        protocol_errors += 1
                    else:
                        code = msg.code if isinstance(msg, ErrorReply) else "not an error reply"
                        other[code] = other.get(code, 0) + 1
            elapsed = time.perf_counter() - t0
            rss_end = rss_mb(proc.pid)
            heavy_rss, heavy_bad, t1 = [], 0, time.perf_counter()
            for r in range(args.heavy_rounds):
                for k in range(args.heavy_per_round * 4):
                    op, payload, expected = heavy(k % 4, rng)
                    replies = list(session.get(key_of[op], payload=payload, timeout=60.0,
                                               consolidation=zenoh.ConsolidationMode.NONE))
                    got = "no reply"
                    if replies:
                        reply = replies[0]
                        msg = decode_reply((reply.err or reply.ok).payload.to_bytes())
                        got = msg.code if isinstance(msg, ErrorReply) else "ok" if isinstance(
                            msg, SampleBatchReply) and msg.rewards.shape[0] == MAX_BATCH else type(msg).__name__
                    heavy_bad += got != expected
                heavy_rss.append(rss_mb(proc.pid))
                print(f"  heavy round {r + 1}: RSS {heavy_rss[-1]:.1f} MB", flush=True)
            heavy_s = time.perf_counter() - t1
            still_serves = sim.sample((0, 0, 3, 0), 1, 7).next_state is not None
            sim.close()
        alive = proc.poll() is None
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    log_lines = len(log.read_text().splitlines())
    growth = rss_end - rss_warm
    print(f"bench_soak: {args.n} malformed queries in {elapsed:.1f} s ({args.n / elapsed:.0f}/s)")
    print(f"  answered: {answered}/{args.n}; error replies of code protocol: {protocol_errors}"
          + (f"; other: {other}" if other else ""))
    print(f"  service RSS: {rss_start:.1f} MB at start, {rss_warm:.1f} MB after {args.warmup} queries (warm-up), "
          f"{rss_end:.1f} MB at the end: growth after warm-up {growth:+.1f} MB (target < {TARGET_MB:g} MB)")
    print(f"  service alive after the soak: {alive}; answers a valid sample: {still_serves}; "
          f"log lines written: {log_lines} ({log})")
    middle = heavy_rss[len(heavy_rss) // 2 - 1] if len(heavy_rss) > 1 else rss_end
    late = heavy_rss[len(heavy_rss) // 2:]
    drift = max(abs(x - middle) for x in late) if late else 0.0
    print(f"  heavy payloads: {args.heavy_rounds} rounds of {args.heavy_per_round} x 4 kinds in {heavy_s:.1f} s, "
          f"{heavy_bad} answered otherwise than expected; RSS by round "
          + ", ".join(f"{x:.1f}" for x in heavy_rss) + f" MB: the last half within {drift:.1f} MB of round "
          f"{len(heavy_rss) // 2} (target < {PLATEAU_MB:g} MB: a plateau)")
    ok = answered == args.n == protocol_errors and alive and still_serves and growth < TARGET_MB
    plateau = heavy_bad == 0 and drift < PLATEAU_MB
    print("  targets met" if ok and plateau else "  TARGET MISSED")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({
            "malformed": {"n": args.n, "answered": answered, "protocol_errors": protocol_errors, "other": other,
                          "seconds": round(elapsed, 1)},
            "rss_mb": {"start": round(rss_start, 1), "after_warmup": round(rss_warm, 1),
                       "after_malformed": round(rss_end, 1), "growth_after_warmup": round(growth, 1),
                       "target_growth": TARGET_MB},
            "heavy": {"rounds": args.heavy_rounds, "per_round_per_kind": args.heavy_per_round,
                      "kinds": ["sample_batch of MAX_BATCH (ok)", "15 MiB unknown field (protocol)",
                                "over MAX_PAYLOAD_BYTES (protocol)", "2,000 deep (protocol)"],
                      "answered_otherwise": heavy_bad, "rss_mb_by_round": [round(x, 1) for x in heavy_rss],
                      "late_drift_mb": round(drift, 1), "target_drift_mb": PLATEAU_MB, "seconds": round(heavy_s, 1)},
            "alive": alive, "still_serves": still_serves, "log_lines": log_lines, "targets_met": ok and plateau,
            "python": platform.python_version()}, indent=1) + "\n")
        print(f"  figures written to {args.out}")
    return 0 if ok and plateau else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    sys.exit(run(main))
