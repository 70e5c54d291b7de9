"""A gallery page of a highway campaign: one picture per failure mode, with its assessment and likelihood.

    python -m mfrl.learner.campaign.gallery RESULT.json --out DIR [--tries 20]

Every confirmed failure of the result is replayed in the high fidelity with ``tries`` fresh
seeds (how often it recurs: its likelihood, with a Wilson 95% interval) and grouped by the
failure mode of its first failing replay; each mode gets the strip of its most likely failure
(services/highway_pictures.py) and ``DIR/index.md`` its assessment.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

from mfrl.services.highway_pictures import render_strip


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of k successes in n tries (95% by default)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(centre - half, 0.0), min(centre + half, 1.0)


def gallery(result_path: str, out: str, tries: int = 20) -> str:
    """One strip per failure mode of a campaign result (its most likely confirmed failure) and an index page."""
    from mfrl.learner.seeding import derived_seed
    from mfrl.services.highway import HighwayScenario

    result = json.loads(Path(result_path).read_text())
    fid = result["config"]["fidelities"][-1]
    options = {k: v for k, v in (fid.get("options") or {}).items() if k != "fidelity"}
    if fid.get("simulator") not in (None, "highway") and fid.get("remote") is None:
        raise ValueError(f"{result_path}: not a highway campaign")
    sim = HighwayScenario("high", **options)
    seed = int(result["seed"])
    reset = derived_seed(seed, "reset")
    start = result.get("initial_state") if result["config"].get("initial_state") is not None else None
    by_mode: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for n, f in enumerate(result["failures"], 1):
        if not f.get("plausible"):
            continue
        actions = [s["action"] for s in f["steps"]]
        hits, witness, info = 0, None, None
        for k in range(tries):
            sim.begin(start, reset)
            seeds = [derived_seed(seed, "gallery", *actions, k, i) for i in range(len(actions))]
            for a, z in zip(actions, seeds):
                t = sim.step(a, z)
                if t.terminal:
                    break
            sim.end()
            if t.failure:
                hits += 1
                witness, info = witness or seeds, info or t.info
        by_mode[info["mode"] if info else "not recurring"].append(
            {"failure": n, "actions": actions, "hits": hits, "tries": tries, "seeds": witness, "info": info})
    Path(out).mkdir(parents=True, exist_ok=True)
    lines = [f"# Failure gallery: {Path(result_path).name}", "",
             f"{sum(len(v) for v in by_mode.values())} confirmed failures of {result['algorithm']} (seed {seed}, "
             f"scenario {sim.scenario}, SUT {sim.sut}), each replayed {tries} times in the high fidelity with fresh "
             "seeds; one picture per failure mode, its most likely failure.", ""]
    for mode, items in sorted(by_mode.items()):
        best = max(items, key=lambda x: x["hits"])
        lo, hi = wilson(best["hits"], best["tries"])
        lines += [f"## {mode} ({len(items)} failures)", "",
                  f"Failure {best['failure']}: recurs in {best['hits']} of {best['tries']} replays "
                  f"(likelihood {best['hits'] / best['tries']:.2f}, 95% interval {lo:.2f}-{hi:.2f}).", ""]
        if best["info"] is not None:
            png = f"{mode}.png"
            render_strip(sim, start, list(zip(best["actions"], best["seeds"])), reset, str(Path(out) / png))
            a = best["info"]["assessment"]
            lines += [f"![{mode}]({png})", "", "| assessment | |", "| --- | --- |"]
            for key in ("responsible", "rule", "blame_time_s", "rule_broken_at_s", "time_s", "min_distance_m",
                        "min_ttc_s", "required_deceleration_mps2", "impact_speed_mps"):
                lines.append(f"| {key} | {a[key]} |")
            lines.append(f"| scene | {a['scene']} |")
            lines.append("")
    text = "\n".join(lines) + "\n"
    (Path(out) / "index.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="a gallery page of a highway campaign's failures, one picture per mode")
    p.add_argument("result", help="a campaign result (JSON)")
    p.add_argument("--out", required=True, help="directory for index.md and the pictures")
    p.add_argument("--tries", type=int, default=20, help="high-fidelity replays of each failure (its likelihood)")
    args = p.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    print(gallery(args.result, args.out, args.tries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
