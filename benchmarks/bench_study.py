#!/usr/bin/env python3
"""Wall time of the full Monte Carlo study: examples/paper-study.toml, in-process simulators.

    python benchmarks/bench_study.py [--trials N] [--iterations N] [--workers N] [--db PATH] [--json]

Runs the study (25 trials x 5 R_inc x SF, MF and unidirectional MF, plus 25 random-search
trials, 1000 iterations each: 400 trials) from scratch into a fresh database, with as many
worker processes as cores, and prints the wall time of the whole study next to the median
wall time of one trial. The reference measured in the same run is the serial time - the
sum of the trials' own wall times, what one process would need - so the parallel speed-up
(and the overhead of spawning workers and writing the database) is visible too.
Target on a 2-core machine: the full study in at most 5 minutes.
"""
from __future__ import annotations

import sys
import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from mfrl.learner.study.db import StudyDB
from mfrl.learner.study.runner import load_study_config, run_study, with_study_overrides

CONFIG = Path(__file__).resolve().parent.parent / "examples" / "paper-study.toml"
TARGET_S = 300.0


def bench(trials: int | None, iterations: int | None, workers: int | None, db_path: Path) -> dict:
    cfg = with_study_overrides(load_study_config(CONFIG), trials=trials, iterations=iterations, workers=workers)
    start = time.perf_counter()
    run = run_study(cfg, db_path, progress=False)
    wall = time.perf_counter() - start
    with StudyDB(db_path) as db:
        rows = db.trials(run.study_id, status="done")
        db_bytes = db_path.stat().st_size
    times = [r["wall_time_s"] for r in rows]
    per_alg = {}
    for r in rows:
        per_alg.setdefault(r["algorithm"], []).append(r["wall_time_s"])
    return {
        "trials": len(rows), "iterations": cfg.study.iterations, "workers": run.workers, "wall_s": wall,
        "median_trial_s": statistics.median(times), "p90_trial_s": statistics.quantiles(times, n=10)[-1] if len(times) > 1 else times[0],
        "serial_s": sum(times), "median_by_algorithm_s": {a: statistics.median(v) for a, v in sorted(per_alg.items())},
        "database_mb": db_bytes / 1e6, "outcome": run.outcome, "total": run.total,
    }


def verdict(r: dict) -> str:
    """The "met" column: a run that did not finish every trial does not meet the target,
    however fast it stopped (a run stopped at 257 of 400 trials is not a 400-trial study)."""
    if r["outcome"] != "complete" or r["trials"] < r["total"]:
        return f"NO (incomplete: {r['trials']}/{r['total']} trials, outcome {r['outcome']})"
    return "yes" if r["wall_s"] <= TARGET_S else "NO"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, help="trials per algorithm and R_inc (default: the config's 25)")
    parser.add_argument("--iterations", type=int, help="iterations per trial (default: the config's 1000)")
    parser.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    parser.add_argument("--db", help="keep the database here (default: a temporary file)")
    parser.add_argument("--json", action="store_true", help="print one JSON line only")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(args.db) if args.db else Path(tmp) / "bench.sqlite"
        if db.exists():
            raise SystemExit(f"{db} exists; the benchmark runs a study from scratch")
        r = bench(args.trials, args.iterations, args.workers, db)
    if args.json:
        print(json.dumps(r))
        return
    full = args.trials is None and args.iterations is None
    print(f"{'figure':34} {'measured':>10} {'reference (same run)':>26} {'target':>10}  met")
    print(f"{'study wall time, ' + str(r['trials']) + ' trials':34} {r['wall_s']:>9.1f}s "
          f"{r['serial_s']:>17.1f}s serial {('<= 300 s' if full else '-'):>10}  "
          f"{verdict(r) if full else '-'}")
    print(f"{'median wall time per trial':34} {r['median_trial_s']:>9.3f}s {r['p90_trial_s']:>20.3f}s p90 {'-':>10}  -")
    print(f"workers {r['workers']}, speed-up {r['serial_s'] / r['wall_s']:.2f}x over serial, "
          f"{r['iterations']} iterations per trial, database {r['database_mb']:.1f} MB, outcome {r['outcome']}")
    print("median per trial by algorithm: " + ", ".join(f"{a} {t:.3f} s" for a, t in r["median_by_algorithm_s"].items()))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    sys.exit(run(main))
