#!/usr/bin/env python3
"""highway-env falsification per scenario type and system under test: MF, SF, random, cross-entropy on an HF budget.

    python benchmarks/bench_highway.py [--scenarios cut-in lead-braking merge] [--suts idm careful]
        [--algorithms mf sf random cross-entropy] [--budget 2000] [--random-budget 10000]
        [--seeds 0 1 2 3 4] [--workers 2] [--out DIR]
    python benchmarks/bench_highway.py --report DIR      # the tables of the runs in DIR (docs/results/highway/)

Each trial runs ``examples/highway/highway-mf.toml`` with one scenario type, one system under
test, one algorithm and one seed, with ``hf_budget`` high-fidelity samples (search, replays
at switches and plausibility replays together; random search gets ``--random-budget``). The
seed draws the trial's scene (the learner begins every episode from the run's reset seed), so
the held-out seeds 0-4 are five new scenes per scenario type; settings were chosen on other
seeds (the example's, on 1000-1003). A failure is a collision the SUT is responsible for under
RSS (services/highway.py), so every confirmed failure is one; each is replayed afterwards in
the high fidelity with ``--assess`` fresh seeds (outside the budget, counted apart) to record
its mode, its assessment and how often it recurs.

Per trial: HF samples and wall time to the first confirmed failure, distinct confirmed
failures, their modes, samples per fidelity. The reference measured in the same run: the cost
of one low- and one high-fidelity step (median over a few hundred steps of a random adversary,
begin excluded). Each finished trial is appended to ``DIR/trials.jsonl`` as it finishes;
``--report`` writes ``DIR/report.md`` (the tables docs/highway.md includes).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import random
import statistics
import time
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "highway" / "highway-mf.toml"
OUT = ROOT / "docs" / "results" / "highway"
ALGORITHMS = ("mf", "sf", "random", "cross-entropy")
DEFAULT_VERDICT = "counterfactual"


def trial(args: tuple[str, str, str, int, int, int, str, str, str]) -> dict[str, Any]:
    """One (scenario, sut, algorithm, seed) trial, stopped once the HF budget is spent; its result is written
    to ``RESULTS/scenario-sut-algorithm-seed.json`` and each confirmed failure re-run from it with
    ``mfrl-learner replay RESULT --failure ID`` (issue 16: exit 0 is a failure reproduced from its witness)."""
    scenario, sut, algorithm, seed, budget, assess, config_path, results_dir, verdict = args
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.cli import write_json
    from mfrl.learner.campaign.config import load_config, with_overrides

    cfg = with_overrides(load_config(Path(config_path)), seed=seed, iterations=0, hf_budget=budget,
                         algorithm=algorithm)
    for fid in cfg.fidelities:
        fid.options.update(scenario=scenario, sut=sut)
        if verdict != DEFAULT_VERDICT:  # the ablation (services/rss.py responsibility)
            fid.options["verdict"] = verdict
    start = time.perf_counter()
    result = run_campaign(cfg, build_simulators(cfg))
    wall = time.perf_counter() - start
    confirmed = result.failures
    tag = "" if verdict == DEFAULT_VERDICT else f"-{verdict}"
    path = Path(results_dir) / f"{scenario}-{sut}-{algorithm}{tag}-{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(result, str(path), with_log=False)
    replays = [replay_exit(path, f.id) for f in confirmed]
    assessed = [assess_failure(f, scenario, sut, seed, assess) for f in confirmed]
    return {
        "scenario": scenario, "sut": sut, "algorithm": algorithm, "seed": seed, "budget": budget, "verdict": verdict,
        "iterations": result.iterations,
        "hf_samples": result.samples[result.fidelities[-1]] + result.plausibility_samples, "samples": result.samples,
        "plausibility_samples": result.plausibility_samples,
        "first_failure_hf": result.first_failure_high_fidelity_samples,
        "first_failure_wall_s": result.first_failure_wall_s,
        "confirmed_failures": len(confirmed), "failures": len(result.scenarios), "assessed": assessed,
        "wall_s": wall, "error": result.error, "result": path.name,
        "replays": len(replays), "replays_exit_0": sum(code == 0 for code in replays),
    }


def replay_exit(path: Path, failure_id: int) -> int:
    """The exit code of ``mfrl-learner replay PATH --failure ID --no-render`` (run in this process: the
    command's own entry point, its printout discarded)."""
    import contextlib
    import io

    from mfrl.learner.campaign.cli import main as learner

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return learner(["replay", str(path), "--failure", str(failure_id), "--no-render"])


def assess_failure(failure: Any, scenario: str, sut: str, seed: int, tries: int) -> dict[str, Any]:
    """A confirmed failure's mode and assessment (the high fidelity's own, from its witness) and how often
    its actions fail again: the campaign's reproduction re-runs plus ``tries`` more with fresh seeds."""
    import dataclasses

    from mfrl.learner.reproduction import reproduce
    from mfrl.services.highway import HighwayScenario

    rep = dataclasses.replace(failure.reproduction)
    if tries:
        reproduce(HighwayScenario("high", scenario=scenario, sut=sut), failure.witness, tries, seed,
                  first_try=rep.tries, into=rep)
    return {"actions": failure.witness.actions, "tries": rep.tries, "failures": rep.failures, "mode": failure.mode,
            "assessment": failure.info.get("assessment")}


def near_misses(args: tuple[str, str, str, int]) -> dict[str, Any]:
    """A random adversary for ``episodes`` episodes (15 decisions at most) in a scenario, SUT and fidelity, one
    scene per episode (begin seeds 10,000 on, none of the held-out ones): how many episodes have the SUT
    break RSS (a near miss unless it collides), and its collisions by who is responsible."""
    scenario, sut, fidelity, episodes = args
    from mfrl.services.highway import HighwayScenario

    sim, rng = HighwayScenario(fidelity, scenario=scenario, sut=sut), random.Random(0)
    counts: Counter = Counter()
    for ep in range(episodes):
        sim.begin(None, 10_000 + ep)
        breach = False
        for _ in range(15):
            t = sim.step(rng.randrange(5), rng.getrandbits(63))
            breach |= "sut_breach" in t.info
            if t.terminal:
                break
        sim.end()
        counts["sut breached RSS"] += breach
        if "assessment" in t.info:
            a = t.info["assessment"]
            counts[f"collision, {a['responsible']} responsible"] += 1
            if a["responsible"] != "sut" and a["violations"]["sut"]:  # RSS makes both responsible; the verdict not
                counts["collision, sut broke RSS too"] += 1
        counts["failures"] += t.failure
    return {"scenario": scenario, "sut": sut, "fidelity": fidelity, "episodes": episodes, **counts}


def step_cost(fidelity: str, steps: int = 300, clock: Any = time.perf_counter) -> float:
    """Median seconds of one step of the scenario in ``fidelity`` (random adversary), on ``clock``
    (``time.process_time``: this process's CPU time, which other jobs on a shared machine do not inflate)."""
    from mfrl.services.highway import HighwayScenario

    sim, rng, times = HighwayScenario(fidelity), random.Random(0), []
    episode = 0
    while len(times) < steps:
        sim.begin(None, episode)
        episode += 1
        for _ in range(15):
            t0 = clock()
            t = sim.step(rng.randrange(5), rng.getrandbits(63))
            times.append(clock() - t0)
            if t.terminal:
                break
        sim.end()
    return statistics.median(times)


def median_or_none(values: list[float | None]) -> float | None:
    """The median over all trials, one that found no failure counting as worse than any (None if that
    is the median: more than the budget)."""
    if not values:
        return None
    m = statistics.median_low([math.inf if v is None else v for v in values])
    return None if math.isinf(m) else m


def label(row: dict[str, Any]) -> str:
    """A trial's algorithm, and the verdict when it is the ablation's (those rows count for no target)."""
    verdict = row.get("verdict", DEFAULT_VERDICT)
    return row["algorithm"] if verdict == DEFAULT_VERDICT else f"{row['algorithm']}, {verdict} verdict"


def other_breaches(assessed: dict[str, Any]) -> list[dict[str, Any]]:
    """The breaches of RSS of the car the SUT collided with, in an assessed failure's verdict."""
    a = assessed.get("assessment") or {}
    return [v for party, vs in (a.get("violations") or {}).items() if party != "sut" for v in vs or []]


def other_caused(assessed: dict[str, Any]) -> bool:
    """The other car cut in, swerved from alongside or braked beyond brake_max (the issue's "adversary-caused")."""
    return any(v.get("kind") in ("sideways", "front") for v in other_breaches(assessed))


def fmt(v: float | None, unit: str = "") -> str:
    return "-" if v is None else (f"{v:.1f}{unit}" if isinstance(v, float) else f"{v:,}{unit}")


def report(rows: list[dict[str, Any]], costs: list[dict[str, float]]) -> str:
    """The markdown tables of these trials (per scenario and SUT) and the target checks."""
    out = ["# highway benchmark (written by benchmarks/bench_highway.py --report; do not edit)", ""]
    if costs:
        lo, hi = statistics.median(c["low"] for c in costs), statistics.median(c["high"] for c in costs)
        ratios = ", ".join(f"{c['high'] / c['low']:.1f}" for c in costs)
        out += [f"One step, median over the runs' reference measurements ({len(costs)}): low {lo * 1e3:.1f} ms, "
                f"high {hi * 1e3:.1f} ms (high / low {hi / lo:.1f}x; each run's ratio {ratios}x; wall clock)."]
        cpu = [c for c in costs if "high_cpu" in c]
        if cpu:
            lo, hi = statistics.median(c["low_cpu"] for c in cpu), statistics.median(c["high_cpu"] for c in cpu)
            out += [f"In CPU time (the process's own, which other jobs on a shared machine do not inflate; "
                    f"{len(cpu)} runs): low {lo * 1e3:.1f} ms, high {hi * 1e3:.1f} ms (high / low {hi / lo:.1f}x)."]
        out += [""]
    keys = sorted({(r["scenario"], r["sut"]) for r in rows})
    out += ["| scenario | SUT | algorithm | budget | scenes with a confirmed failure | HF samples to it, median "
            "[per seed] | wall time to it, median | confirmed failures, median | modes | low-fidelity samples, median |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    checks = []
    for scenario, sut in keys:
        summary = {}
        for a in [*ALGORITHMS, *(f"{x}, literal verdict" for x in ALGORITHMS)]:
            rs = sorted((r for r in rows if (r["scenario"], r["sut"], label(r)) == (scenario, sut, a)),
                        key=lambda r: r["seed"])
            if not rs:
                continue
            hf = [r["first_failure_hf"] for r in rs]
            wall = [r["first_failure_wall_s"] for r in rs]
            assessed = [x for r in rs for x in r["assessed"]]
            modes = Counter(x["mode"] or "not recurring" for x in assessed)
            summary[a] = {"found": sum(h is not None for h in hf), "n": len(rs), "median_hf": median_or_none(hf),
                          "median_wall": median_or_none(wall), "budget": rs[0]["budget"],
                          "adversary_fault": sum(map(other_caused, assessed)),
                          "both": sum(1 for x in assessed if other_breaches(x) and not other_caused(x)),
                          "failures": len(assessed),
                          "avoidable": sum(1 for x in assessed if any(v.get("avoidable") for v in other_breaches(x))),
                          "replays": sum(r.get("replays", 0) for r in rs),
                          "replays_ok": sum(r.get("replays_exit_0", 0) for r in rs)}
            per_seed = ", ".join("-" if h is None else f"{h:,}" for h in hf)
            out.append(f"| {scenario} | {sut} | {a} | {rs[0]['budget']:,} | {summary[a]['found']} / {len(rs)} | "
                       f"{fmt(summary[a]['median_hf'])} [{per_seed}] | {fmt(summary[a]['median_wall'], ' s')} | "
                       f"{statistics.median(r['confirmed_failures'] for r in rs):g} | "
                       f"{', '.join(f'{m} {n}' for m, n in modes.most_common()) or '-'} | "
                       f"{statistics.median(r['samples'].get('low', 0) for r in rs):,.0f} |")
        mf, rnd = summary.get("mf"), summary.get("random")
        targets = [summary[k] for k in ALGORITHMS if k in summary]  # the ablation's rows count for no target
        if mf:
            line = f"- {scenario} / {sut}: MF found a confirmed failure in {mf['found']} / {mf['n']} scenes (target >= 4 / 5)"
            if rnd:
                if rnd["median_hf"] is not None and mf["median_hf"] is not None:
                    line += (f"; MF / random median HF samples {mf['median_hf'] / rnd['median_hf']:.2f} "
                             f"(target <= 0.2)")
                elif mf["median_hf"] is not None:
                    line += (f"; random's median is censored (more than {rnd['budget']:,}): MF / random < "
                             f"{mf['median_hf'] / rnd['budget']:.2f}")
                line += (f"; wall time to it MF {fmt(mf['median_wall'], ' s')} vs random "
                         f"{fmt(rnd['median_wall'], ' s')}")
            sf = summary.get("sf")
            if sf:
                line += f", SF {fmt(sf['median_wall'], ' s')}"
            line += (f"; confirmed failures in which the other car cut in, swerved or braked beyond brake_max: "
                     f"{sum(s['adversary_fault'] for s in targets)} (target 0), in which it also failed "
                     f"to brake as the rear car: {sum(s['both'] for s in targets)}; "
                     f"`mfrl-learner replay RESULT --failure ID` exit 0: "
                     f"{sum(s['replays_ok'] for s in targets)} / {sum(s['replays'] for s in targets)}")
            checks.append(line)
        for a, sm in summary.items():
            if a not in ALGORITHMS:
                checks.append(f"- {scenario} / {sut}, {a} (an ablation): {sm['failures']} confirmed failures, in "
                              f"{sm['avoidable']} of which the other car, as the rear car, could still have avoided the "
                              f"contact by braking with brake_min (the counterfactual verdict gives those to it)")
    out += ["", "Targets:", "", *checks, ""]
    return "\n".join(out)


def near_miss_table(rows: list[dict[str, Any]]) -> str:
    """The random-adversary episodes per scenario, SUT and fidelity (``--near-misses``)."""
    if not rows:
        return ""
    out = ["", "Random adversary, one new scene per episode (begin seeds 10,000 on), at most 15 decisions:", "",
           "| scenario | SUT | fidelity | episodes | SUT broke RSS | collisions: SUT responsible (failures) | "
           "adversary responsible | other | not the SUT's, though it broke RSS too |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(rows, key=lambda r: (r["scenario"], r["sut"], r["fidelity"])):
        out.append(f"| {r['scenario']} | {r['sut']} | {r['fidelity']} | {r['episodes']} | {r.get('sut breached RSS', 0)} | "
                   f"{r.get('collision, sut responsible', 0)} | {r.get('collision, adversary responsible', 0)} | "
                   f"{r.get('collision, other responsible', 0)} | {r.get('collision, sut broke RSS too', 0)} |")
    return "\n".join(out) + "\n"


def parser() -> argparse.ArgumentParser:
    """The command line (tests/test_highway.py parses docs/highway.md's benchmark commands with it)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=["cut-in", "lead-braking", "merge"])
    p.add_argument("--suts", nargs="+", default=["idm", "careful"])
    p.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--random-budget", type=int, default=10_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--assess", type=int, default=10, help="fresh-seed HF replays of each confirmed failure")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--config", default=str(CONFIG))
    p.add_argument("--verdict", default=DEFAULT_VERDICT, choices=["counterfactual", "literal"],
                   help="the highway option verdict of every trial (literal: the ablation without the rear car's "
                        "counterfactual; its rows count for no target)")
    p.add_argument("--out", default=str(OUT), help="directory for trials.jsonl, costs.jsonl and report.md")
    p.add_argument("--report", metavar="DIR", help="only write DIR/report.md from the trials there")
    p.add_argument("--near-misses", type=int, metavar="N", default=0,
                   help="instead of trials: N random-adversary episodes per scenario, SUT and fidelity (near-misses.jsonl)")
    p.add_argument("--fidelities", nargs="+", default=["low", "high"], help="the fidelities of --near-misses")
    p.add_argument("--step-costs", action="store_true", help="instead of trials: only the reference (one step of each "
                   "fidelity, wall clock and CPU time), appended to costs.jsonl")
    return p


def record_step_costs(costs_file: Path, shown: str = "", unit: str = "") -> dict[str, float]:
    """Both fidelities' step cost, wall clock and CPU, printed (``shown``: "" wall, "_cpu" CPU)
    and appended with the versions to ``costs_file`` (the report's reference)."""
    from mfrl.learner.results import versions

    cost = {f: step_cost(f) for f in ("low", "high")}
    cost.update({f"{f}_cpu": step_cost(f, clock=time.process_time) for f in ("low", "high")})
    low, high = cost["low" + shown], cost["high" + shown]
    print(f"one step: low {low * 1e3:.1f} ms, high {high * 1e3:.1f} ms{unit} (high/low {high / low:.1f}x)", flush=True)
    with costs_file.open("a") as fh:
        fh.write(json.dumps({**cost, "versions": versions()}) + "\n")
    return cost


def main() -> int:
    args = parser().parse_args()
    out = Path(args.report or args.out)
    out.mkdir(parents=True, exist_ok=True)
    trials, costs_file = out / "trials.jsonl", out / "costs.jsonl"
    if args.near_misses:
        jobs = [(sc, sut, f, args.near_misses) for sc in args.scenarios for sut in args.suts for f in args.fidelities]
        with mp.get_context("spawn").Pool(args.workers) as pool:
            for row in pool.imap_unordered(near_misses, jobs):
                with (out / "near-misses.jsonl").open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                print(f"  {row}", flush=True)
    elif args.step_costs:
        record_step_costs(costs_file, shown="_cpu", unit=" CPU")
    elif not args.report:
        record_step_costs(costs_file)
        jobs = [(sc, sut, a, s, args.random_budget if a == "random" else args.budget, args.assess, args.config,
                 str(out / "results"), args.verdict)
                for s in args.seeds for sut in args.suts for a in args.algorithms for sc in args.scenarios]
        # seed-major: a run stopped early has covered every scenario, SUT and algorithm on the first seeds
        with mp.get_context("spawn").Pool(args.workers) as pool:
            for row in pool.imap_unordered(trial, jobs):
                with trials.open("a") as fh:  # every finished trial, as it finishes
                    fh.write(json.dumps(row) + "\n")
                print(f"  {row['scenario']:>12} {row['sut']:>7} {row['algorithm']:>13} seed {row['seed']}: first "
                      f"confirmed failure after {row['first_failure_hf']} HF samples "
                      f"({row['first_failure_wall_s'] or float('nan'):.1f} s), {row['confirmed_failures']} confirmed, "
                      f"samples {row['samples']}, {row['wall_s']:.0f} s", flush=True)
    rows = [json.loads(line) for line in trials.read_text().splitlines() if line.strip()] if trials.exists() else []
    costs = [json.loads(line) for line in costs_file.read_text().splitlines() if line.strip()] if costs_file.exists() else []
    nm_file = out / "near-misses.jsonl"
    nm = [json.loads(line) for line in nm_file.read_text().splitlines() if line.strip()] if nm_file.exists() else []
    text = report(rows, costs) + near_miss_table(nm)
    (out / "report.md").write_text(text + "\n")
    example_strip(out / "example-strip.png")
    print(text)
    return 0


def example_strip(path: Path) -> None:
    """The picture at the top of docs/highway.md: the scripted unsafe lane change of tests/test_highway.py
    (the ego cuts in front of the adversary, which closes in once the manoeuvre is over), low fidelity."""
    import os

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    from mfrl.services.highway import HighwayScenario

    actions = [1, 1] + [3] * 13  # idle, idle, then faster
    HighwayScenario("low").render_scenario((2, 1, 2, 0, 3, 0), [(a, 7 + k) for k, a in enumerate(actions)], 3,
                                           str(path))


if __name__ == "__main__":
    raise SystemExit(main())
