#!/usr/bin/env python3
"""Soak: 10^4 malformed queries against a live service; its memory before and after.

    python benchmarks/bench_soak.py [--n 10000] [--warmup 1000]

Starts ``mfrl-sim serve gridworld --fidelity high`` on a free 127.0.0.1 port (multicast
scouting off) and sends, one at a time, ``--n`` malformed queries spread over the four
operations: nesting 2,000 deep, invalid UTF-8, array shapes beyond every limit, bad
versions, truncated and random bytes, oversized states. Every query must be answered with
an error reply of code ``protocol``; a valid ``sample`` must still be answered at the end.
The service's RSS (VmRSS of /proc/PID/status) is read after ``--warmup`` queries (the
reference, same run) and at the end. Target: growth under 20 MB after warm-up, no crash,
every query answered. It also counts the service's log lines (rate-limited warnings).
This is a benchmark, never a test: it prints.
"""
from __future__ import annotations

import argparse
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
from mfrl.protocol.messages import ErrorReply, decode_reply
from mfrl.protocol.zenoh_config import ZenohOptions, open_session

TARGET_MB = 20.0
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
    ok = answered == args.n == protocol_errors and alive and still_serves and growth < TARGET_MB
    print("  target met" if ok else "  TARGET MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
