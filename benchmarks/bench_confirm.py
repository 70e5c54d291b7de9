#!/usr/bin/env python3
"""Are the reported failures evidence? Issue 16's targets, measured.

    python benchmarks/bench_confirm.py [--seeds 10] [--workers 2] [--parts all|labels,replay,frozenlake]
                                       [--out docs/results]

Three parts, each printed and written to ``OUT/confirm.md`` (and ``OUT/confirm.json``):

* ``labels``: a domain whose low fidelity labels more failures than the high one - the grid
  world with a low fidelity that calls the agents *adjacent* a failure (``failure_distance =
  1``), the high one only the same cell. MF (product defaults, 1,000 iterations) per seed, with
  the confirmation rule ``failure`` (the default) and, as the reference measured in the same
  run, the paper's literal rule ``transitions``. For every confirmed failure its witness is
  re-run in the high fidelity: how many are not failures of it. Target: zero with ``failure``.
* ``replay``: every confirmed failure of MF campaigns on the grid world, FrozenLake (both
  fidelities episodic), the three-fidelity crossing and highway-env (if installed) is replayed
  with ``mfrl-learner replay RESULT --failure ID --no-render`` (the command's own entry point,
  in-process): how many exit 0 (reproduced bit for bit). Target: all.
* ``frozenlake``: FrozenLake 8x8 with the three far holes as failures, low not slippery, high
  slippery and episodic (examples/frozenlake/frozenlake8x8-rare.toml), HF budget 10,000: the
  median HF samples to the first confirmed failure of MF (product defaults) against SF and
  random search, seeds 0 .. n-1. Target: MF's at most 1/5 of each.
* ``modes``: the episodic check's modes against each other (``episodic_check``), MF with the
  product defaults, on the selection seeds they were chosen on: FrozenLake as above (seeds
  1000-1002) and highway-env's example (seeds 1000-1001, HF budget 1,000). Written to
  ``OUT/confirm-modes.md``; learner/plausibility.py and the README cite it.

Seeds: the tables use 0 .. n-1; the episodic check's default was chosen on the ``modes``
part's seeds (1000-1002), never on these.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import multiprocessing as mp
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("labels", "replay", "frozenlake", "modes")
MODES = {"steps": ["steps"], "open-loop": ["open-loop"], "closed-loop": ["closed-loop"],
         "steps, open-loop (default)": ["steps", "open-loop"]}
MODE_DOMAINS = {  # (config, HF budget, selection seeds): where the episodic check's default was chosen
    "frozenlake": ("examples/frozenlake/frozenlake8x8-rare.toml", 10_000, (1000, 1001, 1002)),
    "highway": ("examples/highway/highway-mf.toml", 1_000, (1000, 1001)),
}


def labels_run(task: tuple[str, int]) -> dict[str, Any]:
    rule, seed = task
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.learner.reproduction import same_as_witness, witness_transitions
    from mfrl.learner.settings import profile_settings
    from mfrl.services.gridworld import GridWorld

    high = GridWorld("high")
    learner = MFRLFalsify([GridWorld("low", failure_distance=1), high], ["low", "high"],
                          profile_settings("product", confirmation=rule), seed=seed)
    r = learner.search((0, 0, 3, 0), 1000)
    not_high = sum(not same_as_witness(f.witness, witness_transitions(high, f.witness)) for f in r.failures)
    return {"rule": rule, "seed": seed, "failures": len(r.failures), "not_high": not_high,
            "scenarios": len(r.scenarios), "hf": r.samples["high"] + r.plausibility_samples}


def campaign_data(path: str, seed: int, **over: Any) -> dict[str, Any]:
    data = tomllib.loads((ROOT / path).read_text())
    data.pop("output", None)
    data["seed"] = seed
    data.update(over)
    return data


REPLAY_DOMAINS = {
    "grid world": ("examples/gridworld-mf.toml", {"iterations": 300, "learner": {"profile": "product"}}),
    "frozenlake (episodic)": ("examples/frozenlake/frozenlake8x8-rare.toml",
                              {"iterations": 0, "hf_budget": 3000, "learner": {"profile": "product"}}),
    "crossing": ("examples/crossing/crossing-mf.toml", {"iterations": 300, "learner": {"profile": "product"}}),
    "highway": ("examples/highway/highway-mf.toml", {"iterations": 0, "hf_budget": 1000}),
}


def replay_run(task: tuple[str, int]) -> dict[str, Any]:
    domain, seed = task
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.cli import main, write_json
    from mfrl.learner.campaign.config import parse_config

    path, over = REPLAY_DOMAINS[domain]
    data = campaign_data(path, seed, **{k: v for k, v in over.items() if k != "learner"})
    if "learner" in over:
        data["learner"] = {**data.get("learner", {}), **over["learner"]}
        if data["learner"].get("profile") == "product":  # the product defaults; the domain keeps its horizon
            data["learner"] = {"profile": "product", "t_max": data["learner"].get("t_max", 20)}
    cfg = parse_config(data, domain)
    result = run_campaign(cfg, build_simulators(cfg))
    codes = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        write_json(result, str(out))
        for f in result.failures:
            with contextlib.redirect_stdout(io.StringIO()):
                codes.append(main(["replay", str(out), "--failure", str(f.id), "--no-render"]))
    return {"domain": domain, "seed": seed, "failures": len(result.failures), "exit_0": sum(c == 0 for c in codes),
            "codes": sorted(set(codes)), "modes": sorted({f.mode or "-" for f in result.failures})[:6]}


def frozenlake_run(task: tuple[str, int]) -> dict[str, Any]:
    algorithm, seed = task
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.config import parse_config

    data = campaign_data("examples/frozenlake/frozenlake8x8-rare.toml", seed, iterations=0, hf_budget=10_000,
                         algorithm=algorithm)
    if algorithm == "mf":
        data["learner"] = {"profile": "product", "t_max": data["learner"].get("t_max", 20)}
    cfg = parse_config(data, f"frozenlake/{algorithm}")
    start = time.perf_counter()
    r = run_campaign(cfg, build_simulators(cfg))
    return {"algorithm": algorithm, "seed": seed, "first_hf": r.first_failure_high_fidelity_samples,
            "failures": len(r.failures), "check_samples": r.plausibility_samples, "wall_s": time.perf_counter() - start}


def modes_run(task: tuple[str, str, int]) -> dict[str, Any]:
    domain, mode, seed = task
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.config import parse_config

    path, budget, _ = MODE_DOMAINS[domain]
    data = campaign_data(path, seed, iterations=0, hf_budget=budget)
    if domain == "frozenlake":
        data["learner"] = {"profile": "product", "t_max": data["learner"].get("t_max", 20)}
    data["learner"] = {**data["learner"], "episodic_check": MODES[mode]}
    cfg = parse_config(data, f"{domain}/{mode}")
    start = time.perf_counter()
    r = run_campaign(cfg, build_simulators(cfg))
    return {"domain": domain, "mode": mode, "seed": seed, "first_hf": r.first_failure_high_fidelity_samples,
            "failures": len(r.failures), "check_samples": r.plausibility_samples, "wall_s": time.perf_counter() - start}


def run_all(fn, tasks: list, workers: int) -> list[dict[str, Any]]:
    if workers <= 1:
        return [fn(t) for t in tasks]
    with mp.get_context("spawn").Pool(workers) as pool:
        return pool.map(fn, tasks)


def median_first(rows: list[dict[str, Any]]) -> float:
    return statistics.median(math.inf if r["first_hf"] is None else r["first_hf"] for r in rows)


def fmt(x: float) -> str:
    return "none" if math.isinf(x) else f"{x:,.0f}" if x == int(x) else f"{x:,.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1 (default 10)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--parts", default="all", help=f"comma-separated parts of {PARTS} (default all)")
    ap.add_argument("--mode-domains", default=",".join(MODE_DOMAINS), help="domains of the modes part (default: all)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    args = ap.parse_args(argv)
    parts = PARTS if args.parts == "all" else tuple(args.parts.split(","))
    if any(p not in PARTS for p in parts):
        ap.error(f"--parts: unknown part in {args.parts!r}; the parts are {', '.join(PARTS)}")
    seeds = list(range(args.seeds))
    started = time.perf_counter()
    lines = ["# Are reported failures evidence? (issue 16)", "",
             f"Generated by `python benchmarks/bench_confirm.py --seeds {args.seeds}`: seeds {seeds[0]}..{seeds[-1]}.", ""]
    data: dict[str, Any] = {"seeds": seeds}
    ok = True
    if "labels" in parts:
        rows = run_all(labels_run, [(rule, s) for rule in ("failure", "transitions") for s in seeds], args.workers)
        data["labels"] = rows
        by = {rule: [r for r in rows if r["rule"] == rule] for rule in ("failure", "transitions")}
        lines += ["## A low fidelity that labels more failures than the high one", "",
                  "Grid world: low calls the agents within distance 1 a failure, high only the same cell. MF, product "
                  "defaults, 1,000 iterations per seed. A confirmed failure is *not a high-fidelity failure* when its "
                  "witness, re-run in the high fidelity, does not end in a high-fidelity failure.", "",
                  "| rule | confirmed failures (all seeds) | of them not a high-fidelity failure | per seed |",
                  "| --- | --- | --- | --- |"]
        for rule, rs in by.items():
            label = "failure (default)" if rule == "failure" else "transitions (the paper's literal check; reference)"
            lines.append(f"| {label} | {sum(r['failures'] for r in rs)} | {sum(r['not_high'] for r in rs)} | "
                         + ", ".join(f"{r['not_high']}/{r['failures']}" for r in rs) + " |")
        met = sum(r["not_high"] for r in by["failure"]) == 0
        ok &= met
        lines += ["", f"Target: zero confirmed failures the high fidelity does not report: **{'met' if met else 'MISSED'}**.", ""]
    if "replay" in parts:
        domains = [d for d in REPLAY_DOMAINS if d != "highway" or _has_highway()]
        rows = run_all(replay_run, [(d, s) for d in domains for s in seeds[:3]], args.workers)
        data["replay"] = rows
        lines += ["## Every confirmed failure replays from its witness", "",
                  "MF campaigns (product defaults; highway: the example's settings, HF budget 1,000), seeds "
                  f"{seeds[0]}..{seeds[min(2, len(seeds) - 1)]}; each confirmed failure replayed with `mfrl-learner replay "
                  "RESULT --failure ID --no-render` (exit 0: the re-run gives the witness's transitions bit for bit).", "",
                  "| domain | confirmed failures | replays with exit 0 | modes (first few) |", "| --- | --- | --- | --- |"]
        for d in domains:
            rs = [r for r in rows if r["domain"] == d]
            lines.append(f"| {d} | {sum(r['failures'] for r in rs)} | {sum(r['exit_0'] for r in rs)} | "
                         f"{', '.join(sorted({m for r in rs for m in r['modes']})[:6])} |")
        met = all(r["exit_0"] == r["failures"] for r in rows)
        ok &= met
        lines += ["", f"Target: every one exits 0: **{'met' if met else 'MISSED'}**"
                  + ("" if _has_highway() else " (highway-env not installed: highway not run)") + ".", ""]
    if "frozenlake" in parts:
        rows = run_all(frozenlake_run, [(a, s) for a in ("mf", "sf", "random") for s in seeds], args.workers)
        data["frozenlake"] = rows
        by = {a: [r for r in rows if r["algorithm"] == a] for a in ("mf", "sf", "random")}
        med = {a: median_first(rs) for a, rs in by.items()}
        lines += ["## FrozenLake 8x8, far holes, slippery episodic high fidelity", "",
                  "HF budget 10,000 per run; MF with the product defaults (its episodic check: `steps`), SF and random "
                  "search (the paper's profile). A run without a confirmed failure counts as none (infinite).", "",
                  "| algorithm | runs with a confirmed failure | median HF samples to the first | per seed |",
                  "| --- | --- | --- | --- |"]
        for a, rs in by.items():
            lines.append(f"| {a} | {sum(r['first_hf'] is not None for r in rs)}/{len(rs)} | {fmt(med[a])} | "
                         + ", ".join(fmt(math.inf if r["first_hf"] is None else r["first_hf"]) for r in rs) + " |")
        met = all(med["mf"] <= med[b] / 5 for b in ("sf", "random"))
        ok &= met
        ratios = ", ".join(f"{b} {med['mf'] / med[b]:.2f}" if not math.isinf(med[b]) else f"{b} 0 (none)"
                           for b in ("sf", "random"))
        lines += ["", f"Target: MF's median at most 1/5 of SF's and random's (ratios: {ratios}): "
                  f"**{'met' if met else 'MISSED'}**.", ""]
    if "modes" in parts:
        domains = [d for d in args.mode_domains.split(",") if d != "highway" or _has_highway()]
        tasks = [(d, m, s) for d in domains for m in MODES for s in MODE_DOMAINS[d][2]]
        rows = run_all(modes_run, tasks, args.workers)
        data["modes"] = rows
        mlines = ["# The episodic check's modes (issue 16)", "",
                  "Generated by `python benchmarks/bench_confirm.py --parts modes`: MF with the product defaults, "
                  "each `episodic_check`, on the selection seeds the default was chosen on. HF samples to the first "
                  "confirmed failure (none: not within the budget).", "",
                  "| domain (HF budget, seeds) | episodic_check | median | per seed | confirmed failures, median |",
                  "| --- | --- | --- | --- | --- |"]
        for d in domains:
            _, budget, dseeds = MODE_DOMAINS[d]
            for m in MODES:
                rs = [r for r in rows if r["domain"] == d and r["mode"] == m]
                mlines.append(f"| {d} ({budget:,}, {', '.join(map(str, dseeds))}) | {m} | {fmt(median_first(rs))} | "
                              + ", ".join(fmt(math.inf if r["first_hf"] is None else r["first_hf"]) for r in rs)
                              + f" | {statistics.median(r['failures'] for r in rs):g} |")
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "confirm-modes.md").write_text("\n".join(mlines) + "\n")
        print("\n".join(mlines))
        lines += ["The episodic check's modes compared: `confirm-modes.md` (written by `--parts modes`).", ""]
    lines.append(f"This invocation: {time.perf_counter() - started:.0f} s on {args.workers} worker(s).")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if set(parts) - {"modes"}:  # (the modes part alone writes only its own file)
        (out / "confirm.md").write_text(text)
        (out / "confirm.json").write_text(json.dumps(data, indent=1) + "\n")
    return 0 if ok else 1


def _has_highway() -> bool:
    try:
        import highway_env  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    sys.exit(main())
