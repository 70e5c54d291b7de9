"""How hard each domain of the budgeted benchmark is: uniformly random trajectories per fidelity.

    python benchmarks/domain_rates.py                    # every domain, 20,000 trajectories per fidelity
    python benchmarks/domain_rates.py crossing --trajectories 2000
    python benchmarks/domain_rates.py --record           # also writes docs/results/bench/domain_rates.md

Per domain and fidelity: the share of random trajectories (actions uniform, the horizon of the
domain's config, from the start a run with seed 0 has) that end in a failure, with its Wilson 95%
interval, and how many distinct failure states they reached. A domain whose random trajectories
never fail is a search problem; one where they fail every time is not a test of a falsifier.
docs/budgeted-benchmark.md includes the recorded table (its figures are never retyped).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_budget import ALGORITHMS, DOMAINS, campaign_data  # noqa: E402
from record import run  # noqa: E402

from mfrl.learner.results import wilson  # noqa: E402  (the interval the results report)

# pursuit-x10 is pursuit with its rewards scaled: the same trajectories
SKIP = ("pursuit-x10",)


def rates(domain: str, trajectories: int, seed: int = 0) -> list[tuple[str, int, int, int]]:
    """Per fidelity (lowest first): (name, trajectories, failing ones, distinct failure states)."""
    from mfrl.learner.campaign.build import build_simulators, initial_state
    from mfrl.learner.campaign.config import parse_config
    from mfrl.protocol.simulator import is_episodic

    cfg = parse_config(campaign_data(domain, ALGORITHMS["MF paper"], seed), domain)
    sims = build_simulators(cfg)
    start = tuple(initial_state(cfg, sims))
    horizon = cfg.learner.t_max
    out = []
    for fid, sim in zip(cfg.fidelities, sims):
        rng = np.random.default_rng([seed, len(out)])
        n_actions, episodic = sim.info().n_actions, is_episodic(sim)
        failed, states = 0, set()
        for _ in range(trajectories):
            seeds = rng.integers(0, 2**63 - 1, size=horizon + 1)
            actions = rng.integers(0, n_actions, size=horizon)
            state = sim.begin(start, int(seeds[-1])) if episodic else start
            for t in range(horizon):
                tr = (sim.step(int(actions[t]), int(seeds[t])) if episodic
                      else sim.sample(state, int(actions[t]), int(seeds[t])))
                state = tuple(tr.next_state)
                if tr.failure:
                    failed += 1
                    states.add(state)
                if tr.terminal or tr.failure:
                    break
        out.append((fid.name, trajectories, failed, len(states)))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("domains", nargs="*", help=f"domains (default: all of {', '.join(d for d in DOMAINS if d not in SKIP)})")
    p.add_argument("--trajectories", type=int, default=20_000, help="random trajectories per fidelity")
    args = p.parse_args()
    domains = args.domains or [d for d in DOMAINS if d not in SKIP]
    unknown = [d for d in domains if d not in DOMAINS]
    if unknown:
        p.error(f"unknown domain {', '.join(unknown)} (choose from {', '.join(DOMAINS)})")
    print(f"uniformly random trajectories, {args.trajectories:,} per fidelity, each domain's horizon, "
          "from the start of its seed-0 run; failure share with its Wilson 95% interval\n")
    print("| domain | fidelity | failing trajectories | share [95% interval] | distinct failure states |")
    print("| --- | --- | --- | --- | --- |")
    for domain in domains:
        for name, n, k, states in rates(domain, args.trajectories):
            lo, hi = wilson(k, n)
            print(f"| {domain} | {name} | {k:,} of {n:,} | {k / n:.2%} [{lo:.2%}, {hi:.2%}] | {states} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
