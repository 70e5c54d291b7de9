"""Why the cross-entropy baseline finds (or does not find) a failure: its generations, one by one.

    python benchmarks/ce_diagnosis.py                                   # highway cut-in, IDM SUT, seed 0
    python benchmarks/ce_diagnosis.py --scenario merge --seed 1 --hf-budget 2000
    python benchmarks/ce_diagnosis.py --config examples/gridworld-mf.toml --hf-budget 1000
    python benchmarks/ce_diagnosis.py --record                          # also writes docs/results/bench/ce_diagnosis.md

Runs the cross-entropy baseline of a campaign config (its highest fidelity, the config's
learner keys, the given seed and HF budget) and prints, per generation, the lowest and median
robustness of its trajectories (a failure is robustness <= 0), how many distinct action
sequences it drew, and the mean entropy of the distribution it was drawn from
(``CrossEntropy.generation_log``). A search whose entropy reaches 0 with its lowest robustness
still above 0 has collapsed onto a near miss: every later generation re-runs one sequence.
The reference is the uniform distribution's entropy, ln(number of actions), in the first row.
"""
from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import run  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="examples/highway/highway-mf.toml", help="campaign config")
    p.add_argument("--scenario", default=None, help="highway only: the scenario type of every fidelity")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hf-budget", type=int, default=10_000, help="high-fidelity samples (random search's budget)")
    args = p.parse_args()

    from mfrl.learner.campaign.build import build_simulators, initial_state, make_learner
    from mfrl.learner.campaign.config import parse_config

    path = Path(args.config) if Path(args.config).exists() else ROOT / args.config
    data = tomllib.loads(path.read_text())
    data.pop("output", None)
    data.update(algorithm="cross-entropy", seed=args.seed, hf_budget=args.hf_budget, iterations=0)
    if args.scenario is not None:
        data["fidelities"] = [{**f, "options": {**f.get("options", {}), "scenario": args.scenario}}
                              for f in data["fidelities"]]
    cfg = parse_config(data, str(path))
    sims = build_simulators(cfg)
    learner = make_learner(cfg, sims)
    started = time.perf_counter()
    result = learner.search(initial_state(cfg, sims), cfg.iteration_limit)
    wall = time.perf_counter() - started
    s = learner.settings
    first = result.first_failure_high_fidelity_samples
    print(f"{args.config}{f' (scenario {args.scenario})' if args.scenario else ''}, seed {args.seed}, HF budget "
          f"{args.hf_budget:,}: population {s.ce_population}, elite {learner.n_elite}, smoothing {s.ce_smoothing}; "
          f"{result.samples} samples, {len(result.failures)} confirmed failures"
          f"{f' (the first after {first:,} HF samples)' if first is not None else ''}, {wall:.0f} s\n")
    print("| generation | lowest robustness | median robustness | distinct sequences | entropy of P (nats) |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for k, g in enumerate(learner.generation_log):
        print(f"| {k} | {_fmt(g['lowest_robustness'])} | {_fmt(g['median_robustness'])} | "
              f"{g['distinct_sequences']} of {s.ce_population} | {g['entropy']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
