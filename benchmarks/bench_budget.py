#!/usr/bin/env python3
"""Distinct failures per high-fidelity (HF) budget: MF (paper's profile and product defaults), SF, random, cross-entropy.

    python benchmarks/bench_budget.py [--seeds table|selection] [--n-seeds 10] [--workers 2]
                                      [--domains grid-fixed,...] [--algorithms ...] [--out docs/results]

Domains (all in-process simulators):

* ``grid-fixed``: the paper's grid world from the examples' initial state (examples/gridworld-mf.toml);
* ``grid-random``: the same, each seed from its own random start (``reset`` of the high fidelity);
* ``frozenlake8x8-rare``: FrozenLake 8x8, low not slippery, high slippery, only three far
  holes are failures (examples/frozenlake/frozenlake8x8-rare.toml);
* ``crossing``: the three-fidelity pedestrian crossing (examples/crossing/crossing-mf.toml),
  where only the high fidelity has the occlusion that creates some failures;
* ``crossing-undeclared``: a larger crossing (three lanes, a pedestrian that can run, a 40-cell
  road) whose three fidelities do not declare ``deterministic``
  (examples/crossing/crossing-undeclared.toml);
* ``pursuit``: the learner's pursuer with a scripted chaser and patroller against an evading
  robot, high-fidelity sensor and hesitation noise (examples/pursuit/pursuit-mf.toml);
* ``pursuit-x10``: the same with every reward x10 (the scale-free check);
* ``lock``: a combination lock of 10 precise digits whose low fidelity is wrong at one
  position (examples/lock/lock-mf.toml).

Every algorithm gets the same re-run policy (``COMMON``: the product's reproduction re-runs).
Where the highest fidelity can list its transitions (``possible_steps``) the benchmark also
counts the limit - every distinct failure state path within the horizon from the run's start
(services/failure_space.py) - and each algorithm's share of it.

Each (domain, algorithm, seed) is one run up to the largest budget (10,000 HF samples:
search, checks and reproduction re-runs together); the figures at the smaller budgets are
read off that run's per-iteration log (the last iteration whose cumulative HF count is
within the budget, and the failures confirmed by then). A run also stops at
``--max-iterations`` or after ``--max-wall`` seconds; such runs are flagged. Figures: HF
samples to the first confirmed failure (median and quartiles over seeds; a run without one
counts as infinite), distinct confirmed failures (each a state path the high fidelity
produced), distinct failure states (where the failure happened) and distinct named failure
modes at each budget (medians over seeds), and the median wall time of a run. Then the issue's targets, checked for MF with the product defaults against every
baseline (SF, random, cross-entropy), each printed PASS or FAIL with the margin.

Seeds: ``table`` (the default) uses seeds 0 .. n-1, the figures the table reports;
``selection`` uses seeds 1000 .. 1000+n-1, the seeds the product defaults were chosen on.
The table is printed and written to ``OUT/budget.md`` (``budget-selection.md`` for the
selection seeds). Runs go to ``--workers`` spawned worker processes.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import statistics
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

State = tuple[int, ...]

ROOT = Path(__file__).resolve().parent.parent
BUDGETS = (1_000, 2_500, 10_000)
EARLY = 1_000  # iterations: the undeclared three-fidelity target reads search samples here
SEED_SETS = {"table": 0, "selection": 1000}

DOMAINS: dict[str, dict[str, Any]] = {
    "grid-fixed": {"config": "examples/gridworld-mf.toml", "override": {}},
    "grid-random": {"config": "examples/gridworld-mf.toml", "override": {"initial_state": None}},
    "frozenlake8x8-rare": {"config": "examples/frozenlake/frozenlake8x8-rare.toml", "override": {}},
    "crossing": {"config": "examples/crossing/crossing-mf.toml", "override": {}},
    "crossing-undeclared": {"config": "examples/crossing/crossing-undeclared.toml", "override": {}},
    "pursuit": {"config": "examples/pursuit/pursuit-mf.toml", "override": {}},
    "pursuit-x10": {"config": "examples/pursuit/pursuit-mf.toml", "override": {}, "options": {"reward_scale": 10.0}},
    "lock": {"config": "examples/lock/lock-mf.toml", "override": {}},
}
# Keys of a domain's [learner] table that describe the domain (its horizon), kept by every
# profile; the paper's profile keeps the whole example table (every domain's rewards are on the
# grid world's scale, so the paper's beta and R_inc mean the same in each).
DOMAIN_KEYS = ("t_max",)

ALGORITHMS: dict[str, dict[str, Any]] = {
    "MF paper": {"algorithm": "mf", "profile": "paper"},
    "MF default": {"algorithm": "mf", "profile": "default"},
    "SF": {"algorithm": "sf", "profile": "paper"},
    "random": {"algorithm": "random", "profile": "paper"},
    "cross-entropy": {"algorithm": "cross-entropy", "profile": "paper"},
}
BASELINES = ("SF", "random", "cross-entropy")
# Every algorithm gets the same re-run policy: the product's reproduction_tries fresh re-runs in
# the highest fidelity per new confirmed failure, counted in the HF budget. A baseline run with
# the paper's 0 would get those samples for search that MF (product) pays for evidence; the fair
# comparison spends them alike (docs/defaults.md).
COMMON: dict[str, Any] = {"reproduction_tries": 3}


def campaign_data(domain: str, alg: dict[str, Any], seed: int) -> dict[str, Any]:
    """The campaign config (as TOML data) of one run of algorithm spec ``alg`` (see ALGORITHMS)."""
    spec = DOMAINS[domain]
    data = tomllib.loads((ROOT / spec["config"]).read_text())
    data.update(spec["override"])
    if spec.get("options"):  # options every fidelity's simulator gets (pursuit-x10: rewards x10)
        data["fidelities"] = [{**f, "options": {**f.get("options", {}), **spec["options"]}} for f in data["fidelities"]]
    data = {k: v for k, v in data.items() if v is not None and k != "output"}
    learner = dict(data.get("learner", {}))
    if alg["profile"] == "paper":
        learner = {**learner, "profile": "paper"}
    else:  # the product defaults: whatever a config gets when it says nothing
        learner = {k: v for k, v in learner.items() if k in DOMAIN_KEYS}
    learner.update(COMMON)
    learner.update(alg.get("learner", {}))
    data.update(algorithm=alg["algorithm"], seed=seed, learner=learner, hf_budget=max(BUDGETS))
    return data


@dataclass
class RunSummary:
    domain: str
    algorithm: str
    seed: int
    first_hf: float  # HF samples to the first confirmed failure (inf: none)
    paths: dict[int, int]  # budget -> distinct confirmed failures (high-fidelity state paths)
    states: dict[int, int]  # budget -> distinct failure states among them
    modes: dict[int, int]  # budget -> distinct named failure modes among them
    search_samples: dict[str, int]  # per fidelity, at the largest budget
    early_samples: dict[str, int]  # per fidelity, after the first EARLY iterations (or the run, if shorter)
    first_sampled: dict[str, int | None]  # per fidelity, the iteration of its first search sample (None: never)
    hf_total: int
    iterations: int
    wall_s: float
    capped: str = ""  # why the run ended before the largest budget, if it did
    extra: dict[str, Any] = field(default_factory=dict)


def run_one(task: tuple[str, str, dict[str, Any], int, int, float]) -> RunSummary:
    """One run, in a worker process: search until the HF budget, then read off every budget."""
    domain, algorithm, spec, seed, max_iterations, max_wall = task
    from mfrl.learner.campaign.build import build_simulators, initial_state, make_learner
    from mfrl.learner.campaign.config import parse_config
    from mfrl.learner.results import failure_diversity

    data = campaign_data(domain, spec, seed)
    data["iterations"] = max_iterations
    cfg = parse_config(data, f"{domain}/{algorithm}")
    sims = build_simulators(cfg)
    s0 = initial_state(cfg, sims)
    learner = make_learner(cfg, sims)
    start = time.perf_counter()
    result = learner.search(s0, cfg.iterations, should_stop=lambda: time.perf_counter() - start > max_wall)
    wall = time.perf_counter() - start
    high = result.fidelities[-1]
    hf = [r.samples[high] + r.plausibility_samples for r in result.log]
    paths, states, modes = {}, {}, {}
    for b in BUDGETS:
        last = sum(1 for h in hf if h <= b)  # iterations within budget b (hf is non-decreasing)
        found = [f for f in result.failures if f.confirmed_at_iteration <= last]  # confirmed by then
        d = failure_diversity(found)
        paths[b], states[b], modes[b] = d["paths"], d["failure_states"], d["modes"]
    first = result.first_failure_high_fidelity_samples
    early = dict(result.log[min(EARLY, len(result.log)) - 1].samples) if result.log else dict(result.samples)
    first_sampled = {f: next((i + 1 for i, rec in enumerate(result.log) if rec.samples[f] > 0), None)
                     for f in result.samples}
    capped = "" if result.stopped_on == "hf_budget" else "wall" if result.stopped_on == "signal" else result.stopped_on
    return RunSummary(domain, algorithm, seed, math.inf if first is None else float(first), paths, states, modes,
                      dict(result.samples), early, first_sampled, learner.high_fidelity_samples, result.iterations, wall, capped)


def run_start(domain: str, seed: int) -> tuple[State, int, str, dict[str, Any]]:
    """Where a run of ``domain`` with ``seed`` starts, its horizon, and its highest fidelity (spec, options)."""
    from mfrl.learner.campaign.build import build_simulators, initial_state
    from mfrl.learner.campaign.config import parse_config

    cfg = parse_config(campaign_data(domain, ALGORITHMS["MF paper"], seed), domain)
    top = cfg.fidelities[-1]
    return tuple(initial_state(cfg, build_simulators(cfg))), cfg.learner.t_max, top.simulator, dict(top.options)


def count_space(task: tuple[str, State, int, str, dict[str, Any]]) -> tuple[str, State, Any]:
    """In a worker: the failure space of one (domain, start) - every distinct failure state path of
    at most the horizon in the highest fidelity (services/failure_space.py) - or None where the
    simulator cannot list its transitions."""
    from mfrl.services.failure_space import countable, failure_space
    from mfrl.services.loader import load_simulator

    domain, start, horizon, spec, options = task
    sim = load_simulator(spec, options)
    return domain, start, failure_space(sim, start, horizon) if countable(sim) else None


def failure_spaces(domains: list[str], seeds: list[int], workers: int, quiet: bool = False,
                   cache: Path | None = None) -> dict[tuple[str, int], Any]:
    """(domain, seed) -> the FailureSpace its run searches (None: not countable), each distinct start
    counted once (and kept in ``cache``, a JSON file, for the next invocation)."""
    from mfrl.services.failure_space import FailureSpace

    starts = {(d, s): run_start(d, s) for d in domains for s in seeds}
    tasks = list({(d, st[0]): (d, *st) for (d, _s), st in starts.items()}.values())
    key = lambda t: json.dumps([t[0], list(t[1]), *t[2:]], sort_keys=True)  # noqa: E731
    stored = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    todo = [t for t in tasks if key(t) not in stored]
    start = time.perf_counter()
    if todo:
        with mp.get_context("spawn").Pool(workers) as pool:
            for t, (_d, _st, fs) in zip(todo, pool.imap(count_space, todo)):
                stored[key(t)] = None if fs is None else {**asdict(fs), "start": list(fs.start), "modes": sorted(fs.modes)}
        if cache is not None:
            cache.write_text(json.dumps(stored))
    if not quiet:
        print(f"failure spaces of {len(tasks)} (domain, start)s: {len(todo)} counted in "
              f"{time.perf_counter() - start:.0f} s", flush=True)
    counted = {}
    for t in tasks:
        v = stored[key(t)]
        counted[(t[0], t[1])] = None if v is None else FailureSpace(
            start=tuple(v["start"]), horizon=v["horizon"], paths=v["paths"], modes=frozenset(v["modes"]),
            failure_states=v["failure_states"], states=v["states"])
    return {(d, s): counted[(d, st[0])] for (d, s), st in starts.items()}


IDEAL_MAX_PATHS = 100_000  # the ideal search is estimated where this few failure paths exist (cheap to count)


def paths_by_length(domain: str, seed: int) -> tuple[int, ...]:
    """How many distinct failure state paths of exactly 1, 2, .. horizon steps exist from the run's start
    (services/failure_space.py at every horizon)."""
    from mfrl.services.failure_space import failure_space
    from mfrl.services.loader import load_simulator

    start, horizon, spec, options = run_start(domain, seed)
    sim = load_simulator(spec, options)
    upto = [failure_space(sim, start, k).paths for k in range(1, horizon + 1)]
    return tuple(n - m for n, m in zip(upto, [0, *upto[:-1]]))


def ideal_paths(by_length: tuple[int, ...], budget: int, tries: int) -> int:
    """The distinct failure paths an ideal search confirms within ``budget`` HF samples: every trajectory
    it runs in the highest fidelity is a new failure path, the shortest first, and each costs its
    length there plus its length again for each of the ``tries`` reproduction re-runs (what the
    benchmark's re-run policy spends; a re-run stops early only if it fails or ends sooner). An
    estimate of what any search can reach under that policy, not a proof: a failure confirmed from
    transitions the highest fidelity gave on other trajectories costs less search."""
    left, found = budget, 0
    for length, n in enumerate(by_length, start=1):
        cost = length * (1 + tries)
        take = min(n, left // cost)
        found, left = found + take, left - take * cost
        if take < n:
            break
    return found


def ideal_limits(spaces: dict[tuple[str, int], Any]) -> dict[tuple[str, int], tuple[int, ...]]:
    """(domain, seed) -> failure paths by length, where at most IDEAL_MAX_PATHS exist (each start once)."""
    out: dict[tuple[str, int], tuple[int, ...]] = {}
    done: dict[tuple[str, State], tuple[int, ...]] = {}
    for (domain, seed), fs in spaces.items():
        if fs is not None and fs.paths <= IDEAL_MAX_PATHS:
            key = (domain, tuple(fs.start))
            if key not in done:
                done[key] = paths_by_length(domain, seed)
            out[(domain, seed)] = done[key]
    return out


def quartiles(values: list[float]) -> tuple[float, float, float]:
    """(q1, median, q3), inclusive method; a quartile that falls between an infinite value (a run
    without a failure) and another is infinite (statistics.quantiles would give inf - inf = nan)."""
    xs = sorted(values)
    if len(xs) == 1:
        return xs[0], xs[0], xs[0]

    def at(p: float) -> float:
        pos = p * (len(xs) - 1)
        lo, frac = int(pos), pos - int(pos)
        if frac == 0:
            return xs[lo]
        return math.inf if math.isinf(xs[lo + 1]) else xs[lo] + frac * (xs[lo + 1] - xs[lo])

    return at(0.25), statistics.median(xs), at(0.75)


def fmt(x: float) -> str:
    if math.isinf(x):
        return "none"
    return f"{x:,.0f}" if x >= 100 or x == int(x) else f"{x:.1f}"


def run_all(domains: list[str], algorithms: dict[str, dict[str, Any]], seeds: list[int], workers: int,
            max_iterations: int, max_wall: float, quiet: bool = False, cache: Path | None = None) -> list[RunSummary]:
    """Every (domain, algorithm, seed) run on ``workers`` spawned processes, with progress.

    ``algorithms`` maps a label to its spec: ``algorithm``, ``profile`` and optional ``learner`` keys."""
    tasks = [(d, a, spec, s, max_iterations, max_wall) for d in domains for a, spec in algorithms.items() for s in seeds]
    order = list(algorithms)
    stored = load_cache(cache)
    out = [stored[cache_key(t)] for t in tasks if cache_key(t) in stored]
    todo = [t for t in tasks if cache_key(t) not in stored]
    if out and not quiet:
        print(f"{len(out)} runs from the cache {cache}, {len(todo)} to run", flush=True)
    start = time.perf_counter()
    with mp.get_context("spawn").Pool(workers) as pool:
        for i, r in enumerate(pool.imap_unordered(run_one, todo), 1):
            out.append(r)
            if cache is not None:
                stored[cache_key((r.domain, r.algorithm, algorithms[r.algorithm], r.seed, max_iterations, max_wall))] = r
                save_cache(cache, stored)
            if not quiet:
                print(f"[{i}/{len(todo)} {time.perf_counter() - start:5.0f} s] {r.domain} {r.algorithm} seed {r.seed}: "
                      f"{r.iterations} it, {r.hf_total} HF, first {fmt(r.first_hf)}, paths {r.paths[max(BUDGETS)]}, "
                      f"{r.wall_s:.1f} s{' (' + r.capped + ' cap)' if r.capped else ''}", flush=True)
    return sorted(out, key=lambda r: (domains.index(r.domain), order.index(r.algorithm), r.seed))


def cache_key(task: tuple) -> str:
    """A run's identity: domain, label, spec (with the product defaults it resolves to), seed, caps."""
    from mfrl.learner.settings import PRODUCT

    domain, label, spec, seed, max_iterations, _wall = task
    resolved = {**spec, "product": PRODUCT} if spec.get("profile") == "default" else spec
    return json.dumps([domain, label, resolved, COMMON, DOMAINS[domain], seed, max_iterations], sort_keys=True)


def load_cache(path: Path | None) -> dict[str, RunSummary]:
    if path is None or not path.exists():
        return {}
    out = {}
    for key, d in json.loads(path.read_text()).items():
        d["first_hf"] = math.inf if d["first_hf"] is None else d["first_hf"]
        for k in ("paths", "states", "modes"):
            d[k] = {int(b): v for b, v in d[k].items()}
        out[key] = RunSummary(**d)
    return out


def save_cache(path: Path, runs: dict[str, RunSummary]) -> None:
    data = {}
    for key, r in runs.items():
        d = asdict(r)
        d["first_hf"] = None if math.isinf(r.first_hf) else r.first_hf
        data[key] = d
    path.write_text(json.dumps(data))


def group(runs: list[RunSummary]) -> dict[tuple[str, str], list[RunSummary]]:
    g: dict[tuple[str, str], list[RunSummary]] = {}
    for r in runs:
        g.setdefault((r.domain, r.algorithm), []).append(r)
    return g


def table(runs: list[RunSummary]) -> list[str]:
    """The one table: a row per (domain, algorithm), medians over seeds."""
    bs = " / ".join(f"{b // 1000 if b % 1000 == 0 else b / 1000:g}k" for b in BUDGETS)
    lines = [f"| domain | algorithm | HF to 1st failure: median [q1, q3] | found | confirmed failures (state paths) {bs} "
             f"| failure states {bs} | failure modes {bs} | wall time per run |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (domain, alg), rs in group(runs).items():
        q1, med, q3 = quartiles([r.first_hf for r in rs])
        found = sum(not math.isinf(r.first_hf) for r in rs)
        med_of = lambda key: " / ".join(fmt(statistics.median(getattr(r, key)[b] for r in rs)) for b in BUDGETS)  # noqa: E731
        capped = sum(bool(r.capped) for r in rs)
        note = f" ({capped} capped)" if capped else ""
        lines.append(f"| {domain} | {alg} | {fmt(med)} [{fmt(q1)}, {fmt(q3)}] | {found}/{len(rs)} | {med_of('paths')} "
                     f"| {med_of('states')} | {med_of('modes')} | {statistics.median(r.wall_s for r in rs):.1f} s{note} |")
    return lines


def limit_table(runs: list[RunSummary], spaces: dict[tuple[str, int], Any],
                ideal: dict[tuple[str, int], tuple[int, ...]] | None = None) -> list[str]:
    """Where the failures can be counted: how many distinct failure state paths and modes exist
    within the horizon from each run's start, each algorithm's share at every budget (median
    over seeds of found / existing), and - where few enough exist - an ideal search's share."""
    bs = " / ".join(f"{b // 1000 if b % 1000 == 0 else b / 1000:g}k" for b in BUDGETS)
    lines = [f"| domain | start | horizon | failure paths that exist | modes that exist | algorithm "
             f"| share of the paths found {bs} | modes found at {max(BUDGETS) // 1000}k | an ideal search's share {bs} |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    ideal = ideal or {}
    tries = COMMON["reproduction_tries"]
    for (domain, alg), rs in group(runs).items():
        fs = [spaces.get((domain, r.seed)) for r in rs]
        if any(f is None for f in fs):
            continue
        starts = {f.start for f in fs}
        where = str(list(next(iter(starts)))) if len(starts) == 1 else f"{len(starts)} (one per seed)"
        exist = [f.paths for f in fs]
        ex = fmt(exist[0]) if len(set(exist)) == 1 else f"median {fmt(statistics.median(exist))}"
        shares = " / ".join(f"{100 * statistics.median(r.paths[b] / f.paths for r, f in zip(rs, fs)):.3g}%"
                            for b in BUDGETS)
        modes = statistics.median(r.modes[max(BUDGETS)] for r in rs)
        best = "-"
        if all((domain, r.seed) in ideal for r in rs):
            best = " / ".join(f"{100 * statistics.median(ideal_paths(ideal[(domain, r.seed)], b, tries) / f.paths for r, f in zip(rs, fs)):.3g}%"
                              for b in BUDGETS)
        lines.append(f"| {domain} | {where} | {fs[0].horizon} | {ex} | {statistics.median(len(f.modes) for f in fs):g} "
                     f"| {alg} | {shares} | {fmt(modes)} | {best} |")
        over = [r.seed for r, f in zip(rs, fs) if r.paths[max(BUDGETS)] > f.paths]
        if over:  # cannot happen if both counts are right: say so loudly
            lines.append(f"| {domain} | | | | | {alg} | COUNTING ERROR: seeds {over} found more than exist | |")
    return lines


def targets(runs: list[RunSummary], mf: str = "MF default", spaces: dict[tuple[str, int], Any] | None = None,
            ideal: dict[tuple[str, int], tuple[int, ...]] | None = None) -> list[tuple[bool, str]]:
    """The issue's targets, for ``mf`` against every baseline present, per domain."""
    g = group(runs)
    out: list[tuple[bool, str]] = []
    if spaces and ("grid-fixed", mf) in g:
        rs = g[("grid-fixed", mf)]
        exist = spaces[("grid-fixed", rs[0].seed)].paths
        share = statistics.median(r.paths[max(BUDGETS)] / spaces[("grid-fixed", r.seed)].paths for r in rs)
        by_length = (ideal or {}).get(("grid-fixed", rs[0].seed))
        note = "" if by_length is None else (
            f"; an ideal search confirms about {ideal_paths(by_length, max(BUDGETS), COMMON['reproduction_tries']):,} "
            f"({100 * ideal_paths(by_length, max(BUDGETS), COMMON['reproduction_tries']) / exist:.1f}%) with "
            f"{COMMON['reproduction_tries']} re-runs per failure, {ideal_paths(by_length, max(BUDGETS), 0):,} with none")
        out.append((share >= 0.25, f"grid-fixed: {mf} finds {100 * share:.1f}% of the {exist:,} failure state paths "
                                   f"that exist at {max(BUDGETS):,} HF (median; target >= 25%{note})"))
    for domain in dict.fromkeys(r.domain for r in runs):
        if (domain, mf) not in g:
            continue
        mine = g[(domain, mf)]
        bases = [b for b in BASELINES if (domain, b) in g]
        med = statistics.median(r.first_hf for r in mine)
        for b in bases:
            other = statistics.median(r.first_hf for r in g[(domain, b)])
            ok = med <= other / 5
            ratio = "inf" if math.isinf(other) and not math.isinf(med) else f"{med / other:.2f}" if other else "-"
            out.append((ok, f"{domain}: {mf} median HF to first failure {fmt(med)} <= 1/5 of {b}'s {fmt(other)} "
                            f"(ratio {ratio}, target <= 0.20)"))
        if bases:
            best_first, best_b = min((statistics.median(r.first_hf for r in g[(domain, b)]), b) for b in bases)
            out.append((med <= best_first, f"{domain}: {mf} first to the first failure: median HF {fmt(med)} <= "
                                           f"the best baseline's ({best_b}) {fmt(best_first)}"))
        for budget in BUDGETS if bases else ():
            mp_ = statistics.median(r.paths[budget] for r in mine)
            best, best_alg = max((statistics.median(r.paths[budget] for r in g[(domain, b)]), b) for b in bases)
            out.append((mp_ >= best, f"{domain}: {mf} confirmed failures at {budget:,} HF {fmt(mp_)} >= best "
                                     f"baseline's ({best_alg}) {fmt(best)} (difference {mp_ - best:+g})"))
        fids = list(mine[0].search_samples)
        if len(fids) > 2:
            idle = {f: sum(r.early_samples.get(f, 0) == 0 for r in mine) for f in fids}
            ok = not any(idle.values())
            med_s = ", ".join(f"{f} {statistics.median(r.early_samples.get(f, 0) for r in mine):,.0f}" for f in fids)
            firsts = ", ".join(f"{f} {[r.first_sampled.get(f) for r in mine]}" for f in fids)
            out.append((ok, f"{domain}: every fidelity takes search samples within {EARLY:,} iterations in every "
                            f"seed (median {med_s}; seeds with none: {idle}; iteration of each fidelity's first "
                            f"search sample, per seed: {firsts})"))
    return out


def report(runs: list[RunSummary], seeds: list[int], seed_set: str, wall: float, reused: int = 0,
           spaces: dict[tuple[str, int], Any] | None = None,
           ideal: dict[tuple[str, int], tuple[int, ...]] | None = None, workers: int = 2) -> str:
    lines = [f"# Budgeted benchmark: distinct failures per high-fidelity budget ({seed_set} seeds)", "",
             f"Generated by `python benchmarks/bench_budget.py --seeds {seed_set}`: seeds {seeds[0]}..{seeds[-1]} "
             f"({len(seeds)} per cell), HF budgets {', '.join(f'{b:,}' for b in BUDGETS)} (HF = high-fidelity "
             f"samples: search, checks and reproduction re-runs together), one run per seed up to {max(BUDGETS):,} "
             f"read off at each budget; medians over seeds. Failures are confirmed by the high fidelity and counted "
             f"once per high-fidelity state path. 'HF to 1st failure' counts a run without a confirmed failure as "
             f"'none' (infinite). Wall time per run is the median over seeds, measured on a shared 2-core machine "
             f"(other work running), so it is only indicative; the runs took {sum(r.wall_s for r in runs):.0f} s in all "
             f"(on {workers} worker{'s' if workers > 1 else ''}). This invocation: {wall:.0f} s"
             + (f" ({reused} of {len(runs)} runs reused from the --cache file, run earlier by the same code)" if reused else "")
             + ".", "", *table(runs), ""]
    if spaces:
        lines += ["The limit: every distinct failure state path of at most the horizon from each run's start that "
                  "the highest fidelity can produce, counted exactly from its `possible_steps` "
                  "(services/failure_space.py; a domain whose simulator cannot list its transitions is left out), "
                  "and the share each algorithm found (median over seeds). Where at most "
                  f"{IDEAL_MAX_PATHS:,} exist, the last column estimates an ideal search under the same re-run "
                  "policy: every trajectory it runs in the highest fidelity is a new failure path, the shortest "
                  f"first, each costing its length there and again in each of the {COMMON['reproduction_tries']} "
                  "reproduction re-runs (`ideal_paths`):", "", *limit_table(runs, spaces, ideal), ""]
        by_start = {(d, spaces[(d, s)].start): bl for (d, s), bl in (ideal or {}).items()}
        if by_start:
            lines += ["Failure paths that exist, by length (steps 1, 2, ..): " + "; ".join(
                f"{d} from {list(start)}: {', '.join(str(n) for n in bl)}" for (d, start), bl in by_start.items()), ""]
    lines += ["Targets (MF with the product defaults against every baseline, every domain):", ""]
    lines += [f"- **{'PASS' if ok else 'FAIL'}** {text}" for ok, text in targets(runs, spaces=spaces, ideal=ideal)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", choices=sorted(SEED_SETS), default="table")
    ap.add_argument("--n-seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--domains", default=",".join(DOMAINS))
    ap.add_argument("--algorithms", default=",".join(ALGORITHMS))
    ap.add_argument("--max-iterations", type=int, default=30_000)
    ap.add_argument("--max-wall", type=float, default=240.0, help="seconds per run")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    ap.add_argument("--cache", type=Path, default=None,
                    help="a JSON file of finished runs: reused when domain, algorithm spec, seed and caps match")
    args = ap.parse_args(argv)
    domains = [d for d in args.domains.split(",") if d]
    algorithms = [a for a in args.algorithms.split(",") if a]
    for name, known in (("domain", DOMAINS), ("algorithm", ALGORITHMS)):
        bad = [x for x in (domains if name == "domain" else algorithms) if x not in known]
        if bad:
            ap.error(f"unknown {name} {bad}; use {sorted(known)}")
    seeds = list(range(SEED_SETS[args.seeds], SEED_SETS[args.seeds] + args.n_seeds))
    start = time.perf_counter()
    reused = len(load_cache(args.cache))
    spaces = failure_spaces(domains, seeds, args.workers,
                            cache=None if args.cache is None else args.cache.with_suffix(".spaces.json"))
    runs = run_all(domains, {a: ALGORITHMS[a] for a in algorithms}, seeds, args.workers, args.max_iterations,
                   args.max_wall, cache=args.cache)
    ideal = ideal_limits(spaces)
    text = report(runs, seeds, args.seeds, time.perf_counter() - start, min(reused, len(runs)), spaces, ideal,
                  args.workers)
    print("\n" + text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / ("budget.md" if args.seeds == "table" else f"budget-{args.seeds}.md")
    path.write_text(text)
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
