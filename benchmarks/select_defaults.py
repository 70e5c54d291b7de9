#!/usr/bin/env python3
"""Choose the product defaults of MF on the selection seeds of the budgeted benchmark (never the table's).

    python benchmarks/select_defaults.py [--stage 1|2|3|4] [--n-seeds 5] [--workers 2] [--base JSON] [--out DIR]

Runs MF candidates - a small grid of learner settings over the product profile - on every
domain of ``bench_budget.py`` with the selection seeds (1000 ..), and prints, per candidate
and domain, the median HF samples to the first plausible failure and the median distinct
failure state paths at each budget, then a score: per domain and budget, the candidate's
median paths divided by the best candidate's, averaged over budgets and domains. The
chosen candidate is the best-scoring one whose median HF samples to the first failure is
within twice the best candidate's on every domain (finding the first failure early is what
MF is for; diversity must not buy it back) and that gives every fidelity search samples within
the first 1,000 iterations (``bb.EARLY``) in every seed (issue 17's target: a fidelity never
searched is a fidelity the user pays to run for nothing, and the highest fidelity never
searched leaves every failure to the checks of lower-fidelity ones).

Stage 1 varies the action choice (``temperature``) and the knowledge threshold of a
deterministic fidelity (``trust_deterministic``), with R_inc = 0 and ``optimism = "values"``;
stage 2 takes the stage-1 choice (``--base``) and varies the marginal update (R_inc, its
bound ``r_inc_max``) and the optimism mode. Stage 3 (issue 17) checks the scale-free product
profile on every domain of the benchmark but ``pursuit-x10`` (the same search as ``pursuit``
under ``reward_units = "relative"``, tests/test_scale_free.py): learned determinism on or off,
and the temperature (in units of the largest |reward|: 0 greedy, 0.1 the earlier product's 5
on the home domains, 0.3), and writes its figures to ``OUT/defaults-selection.md``. Stage 4
(issue 17's missed targets) checks the two mechanisms added since: moving up from a noisy
fidelity (``move_up = "settled"`` against the paper's "run") and the repeat penalty (the
product's 0.01 against off, 0.02 and 0.05; an earlier run of this stage, with 0.02 the product's
and 0.01 a candidate, chose 0.01), and writes ``OUT/defaults-selection-4.md`` with, for every domain of three
or more fidelities, the iteration of each seed's first search sample of the highest fidelity.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_budget as bb  # noqa: E402


def stage1() -> list[dict[str, Any]]:
    return [{"temperature": t, "trust_deterministic": d, "r_inc": 0.0, "optimism": "values"}
            for d, t in itertools.product((True, False), (0.0, 2.0, 5.0, 10.0, 20.0))]


def stage2(base: dict[str, Any]) -> list[dict[str, Any]]:
    marginal = ({"r_inc": 0.0, "r_inc_max": 0.0}, {"r_inc": 5.0, "r_inc_max": 0.0}, {"r_inc": 5.0, "r_inc_max": 25.0})
    return [{**base, **m, "optimism": o} for m in marginal for o in ("values", "model")]


def stage3() -> list[dict[str, Any]]:
    rel = {"reward_units": "relative"}  # (a key set without it would be taken in reward units)
    return [{}, {"learn_determinism": False}, {**rel, "temperature": 0.0}, {**rel, "temperature": 0.3}]


def stage4() -> list[dict[str, Any]]:
    rel = {"reward_units": "relative"}
    return [{}, {"move_up": "run"}, {"repeat_penalty": 0.0}, {**rel, "repeat_penalty": 0.02},
            {**rel, "repeat_penalty": 0.05}]


def label(c: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in c.items()) or "product profile"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stage", type=int, choices=(1, 2, 3, 4), default=1)
    ap.add_argument("--base", type=json.loads, default={}, help="stage 2: the stage-1 choice, as JSON")
    ap.add_argument("--n-seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--domains", default=",".join(d for d in bb.DOMAINS if d != "pursuit-x10"))
    ap.add_argument("--out", default=None, help="stages 3, 4: write defaults-selection.md (-4.md) here (e.g. docs/results)")
    ap.add_argument("--max-iterations", type=int, default=30_000)
    ap.add_argument("--max-wall", type=float, default=120.0)
    ap.add_argument("--json", help="write the per-candidate figures here")
    args = ap.parse_args(argv)
    cands = {1: stage1, 2: lambda: stage2(args.base), 3: stage3, 4: stage4}[args.stage]()
    algorithms = {label(c): {"algorithm": "mf", "profile": "default", "learner": c} for c in cands}
    domains = [d for d in args.domains.split(",") if d]
    seeds = list(range(bb.SEED_SETS["selection"], bb.SEED_SETS["selection"] + args.n_seeds))
    start = time.perf_counter()
    runs = bb.run_all(domains, algorithms, seeds, args.workers, args.max_iterations, args.max_wall)
    g = bb.group(runs)
    first = {(d, a): statistics.median(r.first_hf for r in g[(d, a)]) for d in domains for a in algorithms}
    paths = {(d, a, b): statistics.median(r.paths[b] for r in g[(d, a)]) for d in domains for a in algorithms for b in bb.BUDGETS}
    score = {}
    for a in algorithms:
        parts = []
        for d in domains:
            for b in bb.BUDGETS:
                best = max(paths[(d, x, b)] for x in algorithms)
                parts.append(paths[(d, a, b)] / best if best else 1.0)
        score[a] = sum(parts) / len(parts)
    ok = {a: all(first[(d, a)] <= 2 * min(first[(d, x)] for x in algorithms) for d in domains) for a in algorithms}
    uses_all = {a: all(all(r.early_samples.get(f, 0) > 0 for f in r.early_samples) for d in domains for r in g[(d, a)])
                for a in algorithms}
    wall = time.perf_counter() - start
    print(f"\nselection seeds {seeds[0]}..{seeds[-1]}, {wall:.0f} s")
    for a in sorted(algorithms, key=lambda x: -score[x]):
        cells = "; ".join(f"{d}: first {bb.fmt(first[(d, a)])}, paths "
                          + "/".join(bb.fmt(paths[(d, a, b)]) for b in bb.BUDGETS) for d in domains)
        why = ('' if ok[a] else ' (first failure > 2x best)') + ('' if uses_all[a] else ' (a fidelity unsearched)')
        print(f"score {score[a]:.3f}{why}  {a}\n    {cells}")
    chosen = max((a for a in algorithms if ok[a] and uses_all[a]), key=lambda x: score[x], default=None)
    print(f"\nchosen: {chosen}")
    if args.out:
        bs = " / ".join(f"{b / 1000:g}k" for b in bb.BUDGETS)
        lines = [f"# Choosing the product defaults (stage {args.stage}, selection seeds)", "",
                 f"Generated by `python benchmarks/select_defaults.py --stage {args.stage} --n-seeds {args.n_seeds} "
                 f"--max-wall {args.max_wall:g}"
                 + (f" --domains {','.join(domains)}" if args.domains != ap.get_default("domains") else "")
                 + f" --out docs/results`: selection seeds {seeds[0]}..{seeds[-1]} (never the table's), MF with the "
                 f"product profile and one change per candidate, the budgeted benchmark's domains "
                 f"({', '.join(domains)}), every algorithm with the same re-run policy {bb.COMMON}. Score: per domain "
                 f"and budget, the candidate's median distinct confirmed failures over the best candidate's, averaged. "
                 f"A candidate whose median HF samples to the first failure is over twice the best on some domain, "
                 f"or that leaves a fidelity without search samples in the first {bb.EARLY:,} iterations of some "
                 f"seed, cannot be chosen. This run: {wall:.0f} s.", "",
                 f"| candidate | score | first failure within 2x the best | every fidelity searched | "
                 + " | ".join(f"{d}: HF to 1st failure; paths {bs}" for d in domains) + " |",
                 "| --- | --- | --- | --- | " + " | ".join("---" for _ in domains) + " |"]
        for a in sorted(algorithms, key=lambda x: -score[x]):
            cells = " | ".join(f"{bb.fmt(first[(d, a)])}; " + " / ".join(bb.fmt(paths[(d, a, b)]) for b in bb.BUDGETS)
                               for d in domains)
            lines.append(f"| {a} | {score[a]:.3f} | {'yes' if ok[a] else 'no'} | {'yes' if uses_all[a] else 'no'} | {cells} |")
        deep = [d for d in domains if len(g[(d, next(iter(algorithms)))][0].first_sampled) > 2]
        if deep:
            lines += ["", "Iteration of the highest fidelity's first search sample, per seed (none: never in the run):", ""]
            lines += [f"- {a}: " + "; ".join(
                f"{d} {[next(reversed(list(r.first_sampled.values()))) or 'none' for r in g[(d, a)]]}" for d in deep)
                for a in sorted(algorithms, key=lambda x: -score[x])]
        lines += ["", f"Chosen: **{chosen}**.", ""]
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        name = "defaults-selection.md" if args.stage < 4 else f"defaults-selection-{args.stage}.md"
        (out / name).write_text("\n".join(lines))
        print(f"written: {out / name}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "seeds": seeds, "chosen": chosen,
            "candidates": {a: {"settings": algorithms[a]["learner"], "score": score[a], "first_ok": ok[a],
                               "first": {d: first[(d, a)] if not math.isinf(first[(d, a)]) else None for d in domains},
                               "paths": {d: [paths[(d, a, b)] for b in bb.BUDGETS] for d in domains}}
                           for a in algorithms}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
