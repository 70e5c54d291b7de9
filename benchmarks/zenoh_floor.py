#!/usr/bin/env python3
"""The floor of a Zenoh query round trip between two processes on 127.0.0.1, with no project code.

    python benchmarks/zenoh_floor.py [--n 5000] [--warmup 300] [--port PORT]

A spawned child process declares a bare queryable that echoes each query's payload; this
process, a peer that connects to it and listens nowhere (multicast scouting off), times N
sequential get -> reply round trips of a ~100-byte msgpack payload (the size of a
``sample`` request) and decodes each reply. It prints one JSON line: median_us, p99_us,
qps, n, endpoint. ``bench_remote.py`` runs it as the reference of its own figures, in the
same run. Plain ``zenoh`` and ``msgpack`` only, so it measures Zenoh, not this project.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import socket
import statistics
import time

KEY = "bench/floor/echo"


def peer_config(listen: list[str], connect: list[str]):
    """A peer's config: only the given endpoints, multicast scouting off."""
    import zenoh

    conf = zenoh.Config()
    for path, value in (("mode", "peer"), ("listen/endpoints", listen), ("connect/endpoints", connect),
                        ("scouting/multicast/enabled", False)):
        conf.insert_json5(path, json.dumps(value))
    return conf


def echo(endpoint: str, ready, stop) -> None:
    """The child: one queryable that replies with the query's own payload, until ``stop``."""
    import zenoh

    with zenoh.open(peer_config([endpoint], [])) as session:
        queryable = session.declare_queryable(KEY, lambda query: query.reply(query.key_expr, query.payload))
        ready.set()
        stop.wait()
        queryable.undeclare()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(endpoint: str, n: int, warmup: int) -> list[float]:
    """Round-trip times in microseconds of ``n`` sequential queries to the echo at ``endpoint``."""
    import msgpack
    import zenoh

    request = msgpack.packb({"state": [1, 2, 3, 4], "action": 3, "seed": 2**62 + 12345, "pad": "x" * 60})
    single = zenoh.ConsolidationMode.NONE
    with zenoh.open(peer_config([], [endpoint])) as session:
        deadline = time.monotonic() + 30
        while not any(r.ok is not None for r in session.get(KEY, payload=request, timeout=1.0)):
            if time.monotonic() > deadline:
                raise SystemExit(f"zenoh_floor: the echo on {endpoint} is not reachable")
            time.sleep(0.05)
        times = []
        for i in range(warmup + n):
            start = time.perf_counter_ns()
            reply = session.get(KEY, payload=request, timeout=5.0, consolidation=single).recv()
            msgpack.unpackb(reply.ok.payload.to_bytes())
            if i >= warmup:
                times.append((time.perf_counter_ns() - start) / 1e3)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=5000, help="timed round trips (default 5000)")
    parser.add_argument("--warmup", type=int, default=300, help="untimed round trips first (default 300)")
    parser.add_argument("--port", type=int, help="loopback port of the echo (default: a free one)")
    args = parser.parse_args()

    endpoint = f"tcp/127.0.0.1:{args.port or free_port()}"
    ctx = mp.get_context("spawn")  # a Zenoh session does not survive fork()
    ready, stop = ctx.Event(), ctx.Event()
    child = ctx.Process(target=echo, args=(endpoint, ready, stop), daemon=True)
    child.start()
    try:
        if not ready.wait(60):
            raise SystemExit("zenoh_floor: the echo process did not start")
        start = time.perf_counter()
        times = measure(endpoint, args.n, args.warmup)
        wall = time.perf_counter() - start
    finally:
        stop.set()
        child.join(10)
        if child.is_alive():
            child.terminate()
            child.join()
    times.sort()
    print(json.dumps({"median_us": round(statistics.median(times), 1), "p99_us": round(times[int(0.99 * (len(times) - 1))], 1),
                      "qps": round(len(times) / wall, 1), "n": len(times), "endpoint": endpoint}))


if __name__ == "__main__":
    main()
