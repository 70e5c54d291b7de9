"""A gallery page of a highway campaign: one picture per failure mode, with its assessment and likelihood.

    python -m mfrl.learner.campaign.gallery RESULT.json --out DIR [--tries N]

The result's confirmed failures (each a witness the high fidelity produced, with its
reproduction re-runs) are grouped by their failure mode; each mode gets the strip of its most
likely failure - its witness re-run and drawn (services/highway_pictures.py) - and
``DIR/index.md`` its assessment and likelihood (Wilson 95% interval). ``--tries N`` adds N
fresh re-runs of every failure to the campaign's own (learner/reproduction.py), for a
tighter interval.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mfrl.learner.reproduction import reproduce
from mfrl.learner.results import Reproduction, Witness, wilson


def gallery(result_path: str, out: str, tries: int = 0) -> str:
    """One strip per failure mode of a campaign result (its most likely confirmed failure) and an index page."""
    from mfrl.services.highway import HighwayScenario

    result = json.loads(Path(result_path).read_text())
    fid = result["config"]["fidelities"][-1]
    options = {k: v for k, v in (fid.get("options") or {}).items() if k != "fidelity"}
    if fid.get("simulator") not in (None, "highway") and fid.get("remote") is None:
        raise ValueError(f"{result_path}: not a highway campaign")
    sim = HighwayScenario("high", **options)
    seed = int(result["seed"])
    by_mode: dict[str, list[dict[str, Any]]] = {}
    for f in result["failures"]:
        w = Witness.from_dict(f["witness"])
        rep = Reproduction(f["reproduction"]["tries"], f["reproduction"]["failures"])
        if tries:
            reproduce(sim, w, tries, seed, first_try=rep.tries, into=rep)
        by_mode.setdefault(f.get("mode") or "unnamed", []).append({"failure": f, "witness": w, "rep": rep})
    Path(out).mkdir(parents=True, exist_ok=True)
    n = sum(len(v) for v in by_mode.values())
    lines = [f"# Failure gallery: {Path(result_path).name}", "",
             f"{n} confirmed failures of {result['algorithm']} (seed {seed}, scenario {sim.scenario}, SUT {sim.sut}); "
             "one picture per failure mode, its most likely failure (fresh high-fidelity re-runs: the campaign's "
             f"reproduction_tries{f' and {tries} more' if tries else ''}).", ""]
    for mode, items in sorted(by_mode.items()):
        best = max(items, key=lambda x: (wilson(x["rep"].failures, x["rep"].tries)[0], -x["failure"]["id"]))
        rep, f, w = best["rep"], best["failure"], best["witness"]
        lo, hi = wilson(rep.failures, rep.tries)
        likely = (f"recurs in {rep.failures} of {rep.tries} fresh re-runs (95% interval {lo:.2f}-{hi:.2f})"
                  if rep.tries else "its likelihood was not measured (no re-runs)")
        lines += [f"## {mode} ({len(items)} failures)", "", f"Failure {f['id']}: {likely}.", ""]
        png = f"{mode}.png"
        sim.render_scenario(w.begin_state, [(s.action, s.seed) for s in w.steps], w.begin_seed or 0, str(Path(out) / png))
        lines += [f"![{mode}]({png})", ""]
        a = (f.get("info") or {}).get("assessment")
        if a:
            lines += ["| assessment | |", "| --- | --- |"]
            lines += [f"| {key} | {a[key]} |" for key in ("responsible", "rule", "blame_time_s", "rule_broken_at_s",
                                                           "time_s", "min_distance_m", "min_ttc_s",
                                                           "required_deceleration_mps2", "impact_speed_mps", "scene")
                      if key in a]
            lines.append("")
    text = "\n".join(lines) + "\n"
    (Path(out) / "index.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="a gallery page of a highway campaign's failures, one picture per mode")
    p.add_argument("result", help="a campaign result (JSON)")
    p.add_argument("--out", required=True, help="directory for index.md and the pictures")
    p.add_argument("--tries", type=int, default=0, help="fresh high-fidelity re-runs of each failure to add to the "
                   "campaign's own (default 0)")
    args = p.parse_args(argv)
    print(gallery(args.result, args.out, args.tries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
