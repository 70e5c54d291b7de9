#!/usr/bin/env python3
"""Learner speed: warm-started replans on 4x4 and 10x10 grids, incremental replans at 10^5 and 10^6 states, and a 1000-iteration MF search.

    python benchmarks/bench_learner.py [--replans 200] [--seed 0] [--large 104976,1048576] [--known 0.9]

Replan figures: every joint state of the grid is discovered and most pairs are known
(sampled m times in high fidelity); then, one at a time, an unknown pair is made known and
plan(d) replans warm-started from the previous Q - the work the learner does each time a
pair becomes known. The reference measured in the same run is the same replan started
cold (from the optimistic initial Q), so the warm-start gain is visible too. The 10x10 changes
are also replanned with ``planning = "incremental"`` (a line below the table).
Targets on a 2-core machine: 4x4 <= 2 ms, 10x10 <= 50 ms, 1000-iteration MF search <= 3 s.

Incremental figures (``planning = "incremental"``, learner/sweeping.py): a synthetic
deterministic MDP of 104,976 (324^2, as many as an 18^4 grid world) and 1,048,576 (1024^2, as
32^4) discovered states - a 2-D grid, the grid world's five moves clipped at the border,
reward -1 a step and +50 on entering the far corner (terminal) - of which 90% of the pairs
are known, each as if sampled m = 12 times with its one outcome. Sampling that many pairs
through the simulator in Python would take hours at 10^6 states, so the knowledge arrays are
filled directly (vectorised); the sampler's own lookup dicts are left empty, as planning
never reads them. Then, one at a time, an unknown pair gets its m samples through
``Knowledge.update`` (the learner's path) and plan(0) replans by sweeping. The reference
measured in the same run is full value iteration warm-started from the same previous Q on a
few of these changes; the table gives both medians, the largest |Q difference| and the
number of states whose greedy action differs. Targets: <= 2 ms at 10^5, <= 20 ms at 10^6.
With 10% of the pairs unknown (held at R_max / (1 - gamma)), most changes stop within a few
backups; ``--known 0.99`` or ``0.999`` gives changes that reach much further (fewer
optimistic pairs to stop them), a harder case than the targets were set for.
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
from mfrl.services.gridworld import MOVES, GridWorld


def grid_learner(size: int, known_fraction: float, seed: int, planning: str = "full"
                 ) -> tuple[MFRLFalsify, list[tuple]]:
    """A learner on a size x size grid whose every state is discovered; returns the unknown pairs."""
    rng = np.random.default_rng(seed)
    puddles = [(x, y) for x in range(1, size - 1) for y in range(1, size - 1) if (x + y) % 3 == 0]
    sim = GridWorld("high", size=size, goal=(size - 1, size - 1), puddles=puddles)
    learner = MFRLFalsify([sim], None, LearnerSettings(planning=planning), seed=seed)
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


def replan_times(size: int, n: int, seed: int, planning: str = "full") -> dict[str, float]:
    learner, unknown = grid_learner(size, known_fraction=0.9, seed=seed, planning=planning)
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
    for _ in range(max(5, n // 20) if planning == "full" else 0):  # (a sweep is no cold start)
        saved = learner.Q[0]
        learner.Q[0] = np.full_like(saved, learner._unknown_fill(0))
        t0 = time.perf_counter()
        learner.plan(0)
        cold.append(time.perf_counter() - t0)
        learner.Q[0] = saved
    return {"states": len(K.states), "pairs_known": int(K.levels[0].known_mask(len(K.states)).sum()),
            "warm_median_ms": 1e3 * statistics.median(warm), "warm_p90_ms": 1e3 * float(np.percentile(warm, 90)),
            "cold_median_ms": 1e3 * statistics.median(cold) if cold else None}


def synthetic_learner(n_states: int, known_fraction: float, seed: int
                      ) -> tuple[MFRLFalsify, list[int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A learner on the synthetic grid MDP above (side ceil(sqrt(n_states))), its knowledge filled
    vectorised, planned once in full; returns it, the unknown flat pairs in a random order, and
    the MDP as (next state, terminal, reward) per flat pair."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_states)))
    sim = GridWorld("high", size=4, goal=(3, 3))  # only its info (5 actions, R_max 50) is used
    learner = MFRLFalsify([sim], None, LearnerSettings(planning="incremental"), seed=seed)
    K, A, m = learner.K, learner.A, learner.m
    S = side * side
    K.states.states = [(i // side, i % side) for i in range(S)]
    K.states._index = {s: i for i, s in enumerate(K.states.states)}
    rows = 1 << int(np.ceil(np.log2(S)))  # the capacity K.index would have grown to
    K.shaping, K.failure_paths = np.zeros((rows, A)), np.zeros((rows, A), dtype=np.int64)
    K.levels[0].grow(rows)
    x, y = np.divmod(np.arange(S), side)
    moves = np.asarray(MOVES)
    nx = np.clip(x[:, None] + moves[None, :, 0], 0, side - 1)
    ny = np.clip(y[:, None] + moves[None, :, 1], 0, side - 1)
    nxt = (nx * side + ny).ravel()
    terminal = nxt == S - 1
    reward = np.where(terminal, 50.0, -1.0)
    known = rng.random(S * A) < known_fraction
    known[(S - 1) * A:] = False  # the goal's own pairs are never taken
    level = K.levels[0]
    pairs = np.flatnonzero(known)
    n = pairs.size
    cap = 1 << int(np.ceil(np.log2(n + 1024)))
    level.out_pair, level.out_next = np.zeros(cap, np.int64), np.zeros(cap, np.int64)
    level.out_terminal, level.out_count = np.zeros(cap, bool), np.zeros(cap, np.int64)
    level.out_pair[:n], level.out_next[:n], level.out_terminal[:n] = pairs, nxt[pairs], terminal[pairs]
    level.out_count[:n] = m
    level.n_outcomes = n
    level.count.ravel()[pairs] = m
    level.reward_sum.ravel()[pairs] = m * reward[pairs]
    level.first_reward.ravel()[pairs] = reward[pairs]
    learner.Q[0] = learner.plan(0)  # cold, full: the sweeping baseline
    unknown = np.flatnonzero(~known)
    unknown = unknown[unknown < (S - 1) * A]
    rng.shuffle(unknown)
    return learner, unknown.tolist(), (nxt, terminal, reward)


def incremental_times(n_states: int, n: int, n_reference: int, seed: int, known_fraction: float = 0.9
                      ) -> dict[str, float]:
    """Median incremental replan after one changed pair, against full warm value iteration from the same Q."""
    t0 = time.perf_counter()
    learner, unknown, (nxt, terminal, reward) = synthetic_learner(n_states, known_fraction, seed)
    setup_s = time.perf_counter() - t0
    K, A, m = learner.K, learner.A, learner.m
    rows = len(K.states)
    inc, full, diffs, flips, backups = [], [], [], 0, []
    every = max(1, n // max(1, n_reference))
    for i, p in enumerate(unknown[: n + 1]):
        s, a = divmod(p, A)
        for _ in range(m):
            K.levels[0].update(s, a, int(nxt[p]), float(reward[p]), bool(terminal[p]))
        reference = i > 0 and i % every == 0 and len(full) < n_reference
        q_prev = learner.Q[0].copy() if reference else None
        t0 = time.perf_counter()
        learner.Q[0] = learner.plan(0)
        if i > 0:  # the first sweep also builds the predecessor index
            inc.append(time.perf_counter() - t0)
            backups.append(learner.sweepers[0].backups)
        if reference:
            q_inc, sweepers = learner.Q[0], learner.sweepers
            learner.sweepers, learner.Q[0] = [], q_prev  # plain value iteration, nothing rebased
            t0 = time.perf_counter()
            q_full = learner.plan(0)
            full.append(time.perf_counter() - t0)
            learner.sweepers, learner.Q[0] = sweepers, q_inc
            diffs.append(float(np.max(np.abs(q_inc[:rows] - q_full[:rows]))))
            flips += int(np.count_nonzero(q_inc[:rows].argmax(axis=1) != q_full[:rows].argmax(axis=1)))
    return {"states": rows, "pairs_known": int(K.levels[0].known_mask(rows).sum()), "setup_s": setup_s,
            "incremental_median_ms": 1e3 * statistics.median(inc),
            "incremental_p90_ms": 1e3 * float(np.percentile(inc, 90)),
            "full_median_ms": 1e3 * statistics.median(full), "references": len(full),
            "max_q_difference": max(diffs), "greedy_differs": flips,
            "swept_fully": learner.incremental_plans, "replans": len(inc) + 1,
            "backups_median": statistics.median(backups)}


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
    parser.add_argument("--large", default="104976,1048576", help="state counts of the incremental cases")
    parser.add_argument("--known", type=float, default=0.9, help="share of known pairs in the incremental cases")
    parser.add_argument("--json", action="store_true", help="print one JSON line only")
    args = parser.parse_args()
    small = replan_times(4, args.replans, args.seed)
    large = replan_times(10, args.replans, args.seed)
    large_swept = replan_times(10, args.replans, args.seed, planning="incremental")
    sizes = [int(v) for v in args.large.split(",") if v]
    incremental = {n: incremental_times(n, args.replans if n < 500_000 else max(1, args.replans // 4),
                                        10 if n < 500_000 else 5, args.seed, args.known) for n in sizes}
    search = mf_search_time(args.seed)
    if args.json:
        print(json.dumps({"replan_4x4": small, "replan_10x10": large, "replan_10x10_incremental": large_swept,
                          "mf_search": search,
                          **{f"incremental_{n}": r for n, r in incremental.items()}}))
        return
    rows = [
        ("replan, 4x4 grid (warm)", f"{small['warm_median_ms']:.3f} ms", f"{small['cold_median_ms']:.3f} ms cold",
         "<= 2 ms", small["warm_median_ms"] <= 2),
        ("replan, 10x10 grid (warm)", f"{large['warm_median_ms']:.2f} ms", f"{large['cold_median_ms']:.2f} ms cold",
         "<= 50 ms", large["warm_median_ms"] <= 50),
        *[(f"incremental replan, {r['states']:,} st.", f"{r['incremental_median_ms']:.3f} ms",
           f"{r['full_median_ms']:.1f} ms full", f"<= {2 if n < 500_000 else 20} ms",
           r["incremental_median_ms"] <= (2 if n < 500_000 else 20)) for n, r in incremental.items()],
        ("MF search, 1000 iterations", f"{search['median_s']:.3f} s", "-", "<= 3 s", search["median_s"] <= 3),
    ]
    print(f"{'figure':32} {'measured':>12} {'reference (same run)':>22} {'target':>10}  met")
    for name, value, ref, target, ok in rows:
        print(f"{name:32} {value:>12} {ref:>22} {target:>10}  {'yes' if ok else 'NO'}")
    print(f"4x4: {small['states']} states, {small['pairs_known']} pairs known; "
          f"10x10: {large['states']} states, {large['pairs_known']} pairs known; "
          f"p90 warm replan 4x4 {small['warm_p90_ms']:.3f} ms, 10x10 {large['warm_p90_ms']:.2f} ms")
    print(f"10x10 with planning = \"incremental\": median replan {large_swept['warm_median_ms']:.3f} ms, "
          f"p90 {large_swept['warm_p90_ms']:.3f} ms (the same changes; value iteration above)")
    for n, r in incremental.items():
        print(f"{r['states']:,} states, {r['pairs_known']:,} pairs known (set up in {r['setup_s']:.1f} s): "
              f"p90 incremental {r['incremental_p90_ms']:.3f} ms, median {r['backups_median']:g} pairs backed up; "
              f"{r['swept_fully']} of {r['replans']} replans swept alone (the others fell back to value iteration); against {r['references']} full replans max |Q difference| "
              f"{r['max_q_difference']:.2g}, greedy action differs in {r['greedy_differs']} states")
    print(f"MF search: samples {search['samples']}, {search['failures']} confirmed failures")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    sys.exit(run(main))
