#!/usr/bin/env python3
"""Cost of a remote simulator: per-sample latency against the raw Zenoh floor, and batch throughput.

    python benchmarks/bench_remote.py [--n 2000] [--rounds 5] [--batches 200]

(a) The learner's remote ``sample`` (RemoteSimulator -> an ``mfrl-sim serve gridworld``
    process -> reply), sequential, per-sample median. Reference: the raw round-trip floor
    of ``benchmarks/zenoh_floor.py`` (a bare echo queryable in plain zenoh, ~100-byte
    msgpack), run by this command in the same run. Rounds alternate floor and ours, and the ratio is the median of the
    per-round ratios, so that drift of a shared machine hits both sides of each ratio.
    Target: ours / floor <= 1.5.
(b) ``sample_batch`` throughput with batches of 256, one learner and one local service.
    Reference: the per-sample rate of (a). Target: >= 20,000 samples/s.

Both use peer-to-peer TCP on 127.0.0.1 with multicast scouting off, as the floor does.
For the reading, two more figures of the same run: the same remote ``sample`` against a
service whose simulator returns one constant transition (``ConstantSimulator``: the cost
of the protocol layer alone), and the grid world's own ``sample`` called in-process.
This is a benchmark, never a test: it prints.
"""
from __future__ import annotations

import argparse
import json
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from mfrl.protocol.client import RemoteSimulator
from mfrl.learner.seeding import SeedStream
from mfrl.protocol.simulator import SimulatorInfo, State, Transition
from mfrl.protocol.zenoh_config import ZenohOptions, open_session
from mfrl.services.gridworld import GridWorld

FLOOR_SCRIPT = Path(__file__).resolve().parent / "zenoh_floor.py"
TARGET_RATIO, TARGET_THROUGHPUT, BATCH = 1.5, 20_000, 256


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_floor(n: int) -> dict:
    """One run of zenoh_floor.py (its own processes, a fresh port): its JSON line."""
    out = subprocess.run([sys.executable, str(FLOOR_SCRIPT), "--n", str(n), "--port", str(free_port())],
                         capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


class ConstantSimulator:
    """The grid world's interface and reply sizes, with no dynamics: one fixed transition."""

    def __init__(self) -> None:
        self._info = GridWorld("high").info()
        self._t = GridWorld("high").sample((1, 3, 2, 3), 1, 5)

    def info(self) -> SimulatorInfo:
        return self._info

    def reset(self, seed: int) -> State:
        return (0, 0, 3, 3)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        return self._t


def start_service(port: int, *simulator: str) -> subprocess.Popen:
    script = shutil.which("mfrl-sim", path=str(Path(sys.executable).parent))
    cmd = [script] if script else [sys.executable, "-m", "mfrl.services.cli"]
    # run in this folder: the service imports --plugin bench_remote:... from its current folder
    proc = subprocess.Popen([*cmd, "serve", *simulator, "--fidelity", "high", "--instance", "bench",
                             "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parent)
    line = proc.stdout.readline()
    if not line.startswith("mfrl-sim: serving"):
        proc.kill()
        raise SystemExit(f"bench_remote: the service did not start: {line!r}")
    return proc


def learner_workload(n: int, seed: int) -> list[tuple]:
    """(state, action, seed) triples as a learner sends them: varied states and fresh seeds."""
    gw, seeds = GridWorld("high"), SeedStream(seed, "search")
    starts = [gw.reset(z) for z in range(64)]
    return [(starts[i % 64], i % 5, seeds.next()) for i in range(n)]


def sample_median_us(remote: RemoteSimulator, work: list[tuple], warmup: int) -> float:
    for s, a, z in work[:warmup]:
        remote.sample(s, a, z)
    lat = []
    for s, a, z in work[warmup:]:
        t = time.perf_counter_ns()
        remote.sample(s, a, z)
        lat.append(time.perf_counter_ns() - t)
    return statistics.median(lat) / 1e3


def batch_throughput(remote: RemoteSimulator, work: list[tuple], batches: int) -> tuple[float, float]:
    chunks = [work[i:i + BATCH] for i in range(0, len(work) - BATCH + 1, BATCH)]
    args = [([w[0] for w in c], [w[1] for w in c], [w[2] for w in c]) for c in chunks]
    for s, a, z in args[:5]:
        remote.sample_batch(s, a, z)
    per_batch = []
    start = time.perf_counter()
    for k in range(batches):
        s, a, z = args[k % len(args)]
        t = time.perf_counter_ns()
        remote.sample_batch(s, a, z)
        per_batch.append(time.perf_counter_ns() - t)
    wall = time.perf_counter() - start
    return batches * BATCH / wall, statistics.median(per_batch) / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="timed samples per round (and floor round trips)")
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5, help="alternating floor / ours rounds")
    parser.add_argument("--batches", type=int, default=200, help="timed batches of 256")
    args = parser.parse_args()

    ports = free_port(), free_port()
    services = [start_service(ports[0], "gridworld"),
                start_service(ports[1], "--plugin", "bench_remote:ConstantSimulator", "--name", "constant")]
    floors, ours, constant = [], [], []
    try:
        # like the floor: a peer that connects to the services and listens nowhere
        options = ZenohOptions(mode="peer", connect=tuple(f"tcp/127.0.0.1:{p}" for p in ports))
        with open_session(options) as session:
            remote = RemoteSimulator(session, "gridworld", "high", "bench", timeout=10.0)
            remote_constant = RemoteSimulator(session, "constant", "high", "bench", timeout=10.0)
            for r in range(args.rounds):
                work = learner_workload(args.warmup + args.n, r)
                floors.append(run_floor(args.n))
                ours.append(sample_median_us(remote, work, args.warmup))
                constant.append(sample_median_us(remote_constant, work, args.warmup))
            throughput, batch_us = batch_throughput(remote, learner_workload(BATCH * 64, 99), args.batches)
    finally:
        for service in services:
            service.send_signal(signal.SIGTERM)
            try:
                service.wait(15)
            except subprocess.TimeoutExpired:
                service.kill()
                service.wait()
    gw, work = GridWorld("high"), learner_workload(20_000, 7)
    start = time.perf_counter()
    for s, a, z in work:
        gw.sample(s, a, z)
    local_us = (time.perf_counter() - start) / len(work) * 1e6

    floor_us = statistics.median(f["median_us"] for f in floors)
    ours_us = statistics.median(ours)
    ratios = [o / f["median_us"] for o, f in zip(ours, floors)]
    ratio = statistics.median(ratios)
    constant_us = statistics.median(constant)
    constant_ratio = statistics.median(c / f["median_us"] for c, f in zip(constant, floors))
    per_sample_rate = 1e6 / ours_us
    rows = [
        ("remote sample, per-sample median", f"{ours_us:.1f} us", f"floor {floor_us:.1f} us",
         f"ratio {ratio:.2f} <= {TARGET_RATIO}", ratio <= TARGET_RATIO),  # ratio: median of the rounds' ratios
        ("  the same, constant simulator", f"{constant_us:.1f} us", f"floor {floor_us:.1f} us",
         f"ratio {constant_ratio:.2f}", None),
        ("  the grid world's sample, in-process", f"{local_us:.1f} us", "-", "-", None),
        (f"sample_batch throughput (batch {BATCH})", f"{throughput:,.0f} samples/s",
         f"sequential sample {per_sample_rate:,.0f}/s", f">= {TARGET_THROUGHPUT:,}", throughput >= TARGET_THROUGHPUT),
        ("sample_batch, per-batch median", f"{batch_us:.0f} us", f"{BATCH} x sample {BATCH * ours_us:,.0f} us",
         "-", None),
    ]
    headers = ("measure", "figure", "reference (same run)", "target", "met")
    table = [headers] + [(a, b, c, d, "-" if e is None else ("yes" if e else "NO")) for a, b, c, d, e in rows]
    widths = [max(len(row[i]) for row in table) for i in range(5)]
    print(f"bench_remote: gridworld/high over tcp/127.0.0.1, {args.rounds} rounds x {args.n} samples; "
          f"floor: benchmarks/zenoh_floor.py")
    for k, row in enumerate(table):
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print("rounds: floor " + ", ".join(f"{f['median_us']:.1f}" for f in floors)
          + " us; ours " + ", ".join(f"{o:.1f}" for o in ours) + " us; ratios "
          + ", ".join(f"{r:.2f}" for r in ratios) + " (ratio = their median)")
    print(json.dumps({"sample_median_us": round(ours_us, 1), "floor_median_us": floor_us, "ratio": round(ratio, 3),
                      "constant_sample_median_us": round(constant_us, 1), "constant_ratio": round(constant_ratio, 3),
                      "local_gridworld_sample_us": round(local_us, 2),
                      "batch_throughput_sps": round(throughput), "batch_median_us": round(batch_us, 1),
                      "rounds_floor_us": [f["median_us"] for f in floors], "rounds_ours_us": [round(o, 1) for o in ours],
                      "rounds_ratio": [round(r, 3) for r in ratios]}))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    sys.exit(run(main))
