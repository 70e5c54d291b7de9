"""What a checkpoint costs as a campaign goes on: its size and write time after N iterations.

    python benchmarks/bench_checkpoint.py                 # the paper's grid world, 1,000 iterations
    python benchmarks/bench_checkpoint.py --config examples/crossing/crossing-mf.toml
    python benchmarks/bench_checkpoint.py --record        # also writes docs/results/bench/bench_checkpoint.md

A checkpoint holds the learner's whole state and the per-iteration log, so it grows with the
iterations done. At every quarter of the run the benchmark writes the checkpoint ``--writes``
times (the real ``checkpoint.save``: encode, checksum, write to a temporary file, fsync, rename)
and prints the file's size and the median write time. Reference, measured in the same run: the
mean wall time of one search iteration up to that point, so the figure to read is the write
time in iterations (what ``--checkpoint-every`` should be large against).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import run  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="examples/gridworld-mf.toml", help="campaign config (local fidelities)")
    p.add_argument("--iterations", type=int, default=1000, help="iterations of the search")
    p.add_argument("--writes", type=int, default=5, help="checkpoint writes timed at each point (median)")
    args = p.parse_args()

    from mfrl.learner import checkpoint as checkpoints
    from mfrl.learner.campaign.build import build_simulators, initial_state, make_learner
    from mfrl.learner.campaign.config import load_config, with_overrides

    cfg = with_overrides(load_config(ROOT / args.config if not Path(args.config).exists() else args.config),
                         iterations=args.iterations)
    sims = build_simulators(cfg)
    learner = make_learner(cfg, sims)
    config = cfg.to_dict()
    points = sorted({max(1, args.iterations * k // 4) for k in (1, 2, 3, 4)})
    rows: list[tuple[int, int, float, float]] = []
    started = time.perf_counter()
    writing = [0.0]  # seconds spent in the timed writes (left out of the search's time)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "campaign.ckpt"

        def on_boundary(final: bool) -> None:
            assert learner.progress is not None
            done = learner.progress.iteration
            if done not in points or any(r[0] == done for r in rows):
                return
            searching = time.perf_counter() - started - writing[0]
            times = []
            for _ in range(args.writes):
                t0 = time.perf_counter()
                checkpoints.save(path, learner, config, extra={"iteration": done, "final": final})
                times.append(time.perf_counter() - t0)
            writing[0] += sum(times)
            rows.append((done, path.stat().st_size, statistics.median(times), searching / done))

        learner.search(initial_state(cfg, sims), cfg.iteration_limit, on_boundary=on_boundary)

    print(f"{args.config}: {args.iterations:,} iterations, {args.writes} timed writes per point\n")
    print("| iterations done | checkpoint size | write time (median) | one search iteration (mean, reference) "
          "| write time in iterations |")
    print("| --- | --- | --- | --- | --- |")
    for done, size, write, per_iter in rows:
        print(f"| {done:,} | {size / 1024:,.0f} KiB | {write * 1000:.1f} ms | {per_iter * 1000:.2f} ms "
              f"| {write / per_iter:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
