#!/usr/bin/env python3
"""Learner speed: warm-started replans on 4x4 and 10x10 grids, and a 1000-iteration MF search.

    python benchmarks/bench_learner.py [--replans 200] [--seed 0]

Replan figures: every joint state of the grid is discovered and most pairs are known
(sampled m times in high fidelity); then, one at a time, an unknown pair is made known and
plan(d) replans warm-started from the previous Q - the work the learner does each time a
pair becomes known. The reference measured in the same run is the same replan started
cold (from the optimistic initial Q), so the warm-start gain is visible too.
Targets on a 2-core machine: 4x4 <= 2 ms, 10x10 <= 50 ms, 1000-iteration MF search <= 3 s.
"""
from __future__ import annotations

import sys
from pathlib import Path
import argparse
import itertools
import json
import statistics
import time

import numpy as np

from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.config import load_config, with_overrides
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.services.gridworld import GridWorld


def grid_learner(size: int, known_fraction: float, seed: int) -> tuple[MFRLFalsify, list[tuple]]:
    """A learner on a size x size grid whose every state is discovered; returns the unknown pairs."""
    rng = np.random.default_rng(seed)
    puddles = [(x, y) for x in range(1, size - 1) for y in range(1, size - 1) if (x + y) % 3 == 0]
    sim = GridWorld("high", size=size, goal=(size - 1, size - 1), puddles=puddles)
    learner = MFRLFalsify([sim], None, LearnerSettings(), seed=seed)
    K, m = learner.K, learner.m
    states = [s for s in itertools.product(range(size), repeat=4)]
    for s in states:
        K.index(s)
    unknown, z = [], 0
    for s in states:
        if sim.is_terminal(s):
            continue
        si = K.states.get(s)
        for a in range(learner.A):
            if rng.random() < known_fraction:
                for _ in range(m):
                    t = sim.sample(s, a, z)
                    z += 1
                    K.levels[0].update(si, a, K.index(t.next_state), t.reward, t.terminal)
            else:
                unknown.append((s, a))
    rng.shuffle(unknown)
    learner.Q[0] = learner.plan(0)
    return learner, unknown


def replan_times(size: int, n: int, seed: int) -> dict[str, float]:
    learner, unknown = grid_learner(size, known_fraction=0.9, seed=seed)
    sim, K = learner.sims[0], learner.K
    warm, cold = [], []
    z = 10**9
    for s, a in unknown[:n]:
        si = K.states.get(s)
        for _ in range(learner.m):
            t = sim.sample(s, a, z)
            z += 1
            K.levels[0].update(si, a, K.index(t.next_state), t.reward, t.terminal)
        t0 = time.perf_counter()
        learner.Q[0] = learner.plan(0)
        warm.append(time.perf_counter() - t0)
    for _ in range(max(5, n // 20)):
        saved = learner.Q[0]
        learner.Q[0] = np.full_like(saved, learner._unknown_fill(0))
        t0 = time.perf_counter()
        learner.plan(0)
        cold.append(time.perf_counter() - t0)
        learner.Q[0] = saved
    return {"states": len(K.states), "pairs_known": int(K.levels[0].known_mask(len(K.states)).sum()),
            "warm_median_ms": 1e3 * statistics.median(warm), "warm_p90_ms": 1e3 * float(np.percentile(warm, 90)),
            "cold_median_ms": 1e3 * statistics.median(cold)}


def mf_search_time(seed: int, repeats: int = 3) -> dict[str, float]:
    cfg = with_overrides(load_config("examples/gridworld-mf.toml"), seed=seed)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = run_campaign(cfg, build_simulators(cfg))
        walls.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(walls), "iterations": res.iterations,
            "samples": res.samples, "failures": len(res.failures)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replans", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON line only")
    args = parser.parse_args()
    small = replan_times(4, args.replans, args.seed)
    large = replan_times(10, args.replans, args.seed)
    search = mf_search_time(args.seed)
    if args.json:
        print(json.dumps({"replan_4x4": small, "replan_10x10": large, "mf_search": search}))
        return
    rows = [
        ("replan, 4x4 grid (warm)", f"{small['warm_median_ms']:.3f} ms", f"{small['cold_median_ms']:.3f} ms cold",
         "<= 2 ms", small["warm_median_ms"] <= 2),
        ("replan, 10x10 grid (warm)", f"{large['warm_median_ms']:.2f} ms", f"{large['cold_median_ms']:.2f} ms cold",
         "<= 50 ms", large["warm_median_ms"] <= 50),
        ("MF search, 1000 iterations", f"{search['median_s']:.3f} s", "-", "<= 3 s", search["median_s"] <= 3),
    ]
    print(f"{'figure':32} {'measured':>12} {'reference (same run)':>22} {'target':>10}  met")
    for name, value, ref, target, ok in rows:
        print(f"{name:32} {value:>12} {ref:>22} {target:>10}  {'yes' if ok else 'NO'}")
    print(f"4x4: {small['states']} states, {small['pairs_known']} pairs known; "
          f"10x10: {large['states']} states, {large['pairs_known']} pairs known; "
          f"p90 warm replan 4x4 {small['warm_p90_ms']:.3f} ms, 10x10 {large['warm_p90_ms']:.2f} ms")
    print(f"MF search: samples {search['samples']}, {search['failures']} confirmed failures")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    sys.exit(run(main))
