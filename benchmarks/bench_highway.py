#!/usr/bin/env python3
"""highway-env falsification: MF, SF, random (and cross-entropy if present) on a high-fidelity budget.

    python benchmarks/bench_highway.py [--budget 2000] [--seeds 0 1 2 3 4] [--workers 2] [--config TOML] [--out FILE]

Each trial runs ``examples/highway/highway-mf.toml`` with one algorithm and one seed with
``hf_budget = --budget`` (high-fidelity samples: search, replays at switches and
plausibility replays together; the learner stops within it).
Per trial: high-fidelity samples and wall time to the first plausible failure, distinct
plausible failures, samples per fidelity. The reference measured in the same run is the
cost of one low- and one high-fidelity step (median over a few hundred steps of a random
adversary, begin excluded). Target: MF finds a plausible failure in every seed, its
median high-fidelity samples to it at most 1/5 of random search's.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import random
import statistics
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "highway" / "highway-mf.toml"


def algorithms() -> list[str]:
    from typing import get_args

    from mfrl.learner.campaign import config

    return [a for a in ("mf", "sf", "random", "cross-entropy") if a in get_args(config.Algorithm)]


def trial(args: tuple[str, int, int, str]) -> dict[str, Any]:
    """One (algorithm, seed) trial, stopped once the high-fidelity budget is spent."""
    algorithm, seed, budget, config_path = args
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.config import load_config, with_overrides

    cfg = with_overrides(load_config(Path(config_path)), seed=seed, iterations=0, hf_budget=budget,
                         algorithm=algorithm)
    start = time.perf_counter()
    result = run_campaign(cfg, build_simulators(cfg))
    return {
        "algorithm": algorithm, "seed": seed, "iterations": result.iterations,
        "hf_samples": result.samples[result.fidelities[-1]] + result.plausibility_samples, "samples": result.samples,
        "plausibility_samples": result.plausibility_samples,
        "first_failure_hf": result.first_failure_high_fidelity_samples,
        "first_failure_wall_s": result.first_failure_wall_s,
        "plausible_failures": len(result.failures), "failures": len(result.scenarios),
        "wall_s": time.perf_counter() - start,
    }


def step_cost(fidelity: str, steps: int = 300) -> float:
    """Median seconds of one step of the scenario in ``fidelity`` (random adversary)."""
    from mfrl.services.highway import HighwayScenario

    sim, rng, times = HighwayScenario(fidelity), random.Random(0), []
    while len(times) < steps:
        sim.begin(None, len(times))
        for _ in range(15):
            t0 = time.perf_counter()
            t = sim.step(rng.randrange(5), rng.getrandbits(63))
            times.append(time.perf_counter() - t0)
            if t.terminal:
                break
        sim.end()
    return statistics.median(times)


def median_or_none(values: list[float | None]) -> float | None:
    """The median over all trials, one that found no failure counting as worse than any (None
    if that is the median: more than the budget)."""
    if not values:
        return None
    m = statistics.median_low([math.inf if v is None else v for v in values])
    return None if math.isinf(m) else m


def table(rows: list[dict[str, Any]], algos: list[str], seeds: list[int]) -> dict[str, Any]:
    """Print the README table (and the target check) for these trials; returns the summary."""
    rows.sort(key=lambda r: (algos.index(r["algorithm"]), r["seed"]))
    print()
    print(f"| algorithm | seeds with a plausible failure | HF samples to it, median [per seed] | wall time to it, median "
          f"| distinct plausible failures, median | low-fidelity samples, median |")
    print("| --- | --- | --- | --- | --- | --- |")
    summary = {}
    for a in algos:
        rs = [r for r in rows if r["algorithm"] == a]
        hf = [r["first_failure_hf"] for r in rs]
        wall = [r["first_failure_wall_s"] for r in rs]
        mh, mw = median_or_none(hf), median_or_none(wall)
        summary[a] = {"found": sum(h is not None for h in hf), "median_hf": mh, "median_wall_s": mw}
        lows = [r["samples"].get("low", 0) for r in rs]
        print(f"| {a} | {summary[a]['found']} / {len(rs)} | {mh if mh is not None else '-'} "
              f"[{', '.join(str(h) if h is not None else '-' for h in hf)}] "
              f"| {'-' if mw is None else f'{mw:.1f} s'} | {statistics.median(r['plausible_failures'] for r in rs):g} "
              f"| {statistics.median(lows):g} |")
    mf, rnd = summary.get("mf"), summary.get("random")
    if mf and rnd:
        if rnd["median_hf"] and mf["median_hf"] is not None:
            print(f"\nMF / random, median HF samples to the first plausible failure: "
                  f"{mf['median_hf'] / rnd['median_hf']:.2f} (target <= 0.2); "
                  f"wall time: MF {mf['median_wall_s']:.1f} s vs random {rnd['median_wall_s']:.1f} s")
        elif rnd["median_hf"] is None and mf["median_hf"] is not None:
            # random's median is censored: more than the budget it ran with, so the ratio is a bound
            budget = max(r["hf_samples"] for r in rows if r["algorithm"] == "random")
            print(f"\nrandom's median HF samples to a plausible failure is more than {budget} (censored), so "
                  f"MF / random < {mf['median_hf'] / budget:.2f} (target <= 0.2: "
                  f"{'met' if mf['median_hf'] <= 0.2 * budget else 'not shown'} as a bound); "
                  f"wall time: MF {mf['median_wall_s']:.1f} s vs random more than its whole trials "
                  f"(median {statistics.median(r['wall_s'] for r in rows if r['algorithm'] == 'random'):.0f} s)")
        print(f"MF found a plausible failure in {mf['found']} / {len(seeds)} seeds (target: all)")
    return summary


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--algorithms", nargs="+", default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--config", default=str(CONFIG), help="campaign config (default: examples/highway/highway-mf.toml)")
    p.add_argument("--out", default=str(ROOT / "docs" / "results" / "highway" / "bench.json"))
    p.add_argument("--merge", nargs="+", metavar="JSON", help="print one table from the results of earlier runs")
    args = p.parse_args()
    if args.merge:
        runs = [json.loads(Path(f).read_text()) for f in args.merge]
        rows = [r for run in runs for r in run["trials"]]
        algos = [a for a in ("mf", "sf", "random", "cross-entropy") if any(r["algorithm"] == a for r in rows)]
        print(f"one step: low {runs[0]['step_cost_s']['low'] * 1e3:.1f} ms, high {runs[0]['step_cost_s']['high'] * 1e3:.1f} ms")
        table(rows, algos, sorted({r["seed"] for r in rows}))
        return 0
    algos = args.algorithms or algorithms()
    if "cross-entropy" not in algorithms():
        print("cross-entropy: not available on this branch (the search issue has not landed); random only")
    cost = {f: step_cost(f) for f in ("low", "high")}
    print(f"one step: low {cost['low'] * 1e3:.1f} ms, high {cost['high'] * 1e3:.1f} ms "
          f"(high/low {cost['high'] / cost['low']:.1f}x)")
    jobs = [(a, s, args.budget, args.config) for a in algos for s in args.seeds]
    with mp.get_context("spawn").Pool(args.workers) as pool:
        rows = []
        partial = Path(args.out).with_suffix(".partial.jsonl")
        partial.parent.mkdir(parents=True, exist_ok=True)
        partial.write_text("")
        for row in pool.imap_unordered(trial, jobs):
            rows.append(row)
            with partial.open("a") as fh:  # every finished trial, as it finishes
                fh.write(json.dumps(row) + "\n")
            print(f"  {row['algorithm']:>13} seed {row['seed']}: first plausible failure after "
                  f"{row['first_failure_hf']} HF samples ({row['first_failure_wall_s'] or float('nan'):.1f} s), "
                  f"{row['plausible_failures']} plausible failures, samples {row['samples']}, "
                  f"{row['wall_s']:.0f} s", flush=True)
    summary = table(rows, algos, args.seeds)
    from mfrl.learner.results import versions

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"budget": args.budget, "seeds": args.seeds, "config": args.config, "step_cost_s": cost, "trials": rows,
                               "summary": summary, "versions": versions()}, indent=1) + "\n")
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
