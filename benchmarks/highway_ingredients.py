"""Which part of the high fidelity makes each recorded highway failure: its witness re-run with one part added to the low fidelity or taken from the high one.

    python benchmarks/highway_ingredients.py              # the failures recorded in docs/results/highway/results
    python benchmarks/highway_ingredients.py --tries 20
    python benchmarks/highway_ingredients.py --record     # also writes docs/results/bench/highway_ingredients.md

Every confirmed failure of the highway benchmark's results (its witness: the scene's begin seed,
the adversary's actions, the step seeds) is re-run with the same actions in variants of the two
fidelities: the low one with one part of the high one added (its dynamic bicycle with actuator
lags, its 20 Hz rate, both), the high one with one part taken away (its physics made kinematic,
its perception noise, its traffic and driver noise, all noise; its rate lowered to 10 and 5 Hz). A variant with noise runs
``--tries`` times, the first with the witness's own step seeds and each next one with them moved
by 7919; a fidelity its info declares deterministic (the low one) runs once. A cell says in how many runs
the SUT was responsible for a collision (a failure), in how many runs there was a collision at
all (in brackets; RSS may hold the other car responsible), and the median of the runs' minimum
distance to the car it came closest to, and in how many runs the SUT broke RSS at all (a
breach of its proper response towards any car, whether or not anything hit). The reference is the high fidelity as it is, in the
last column. A second table gives each variant's CPU time per decision against the low one's.

This answers why multi-fidelity search gets no help from the low fidelity on highway: the same
actions that make the high fidelity's failure are a near miss there, and the table names the
part of the high fidelity the failure needs.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import run  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
NO_NOISE = {"driver_variation": 0.0, "traffic_speed_noise": 0.0, "start_jitter": 0.0}
VARIANTS: list[tuple[str, dict]] = [
    ("low", {"fidelity": "low"}),
    ("low + dynamic", {"fidelity": "low", "physics": "dynamic"}),
    ("low + 20 Hz", {"fidelity": "low", "simulation_hz": 20}),
    ("low + dynamic + 20 Hz", {"fidelity": "low", "physics": "dynamic", "simulation_hz": 20}),
    ("high - dynamic", {"fidelity": "high", "physics": "kinematic"}),
    ("high - perception noise", {"fidelity": "high", "perception_noise": 0.0}),
    ("high - traffic noise", {"fidelity": "high", **NO_NOISE}),
    ("high - all noise", {"fidelity": "high", **NO_NOISE, "perception_noise": 0.0}),
    ("high at 10 Hz", {"fidelity": "high", "simulation_hz": 10}),
    ("high at 5 Hz", {"fidelity": "high", "simulation_hz": 5}),
    ("high", {"fidelity": "high"}),
]


def replay(witness: dict, scenario: str, sut: str, options: dict, tries: int,
           cpu: list[float] | None = None) -> list[tuple[bool, bool, float, bool]]:
    """(failure, contact, minimum distance, the SUT broke RSS) of each run of the witness's actions in
    one variant; the CPU seconds of each decision it simulated are appended to ``cpu``."""
    from mfrl.services.highway import HighwayScenario

    sim = HighwayScenario(scenario=scenario, sut=sut, **options)
    out = []
    for k in range(1 if sim.info().deterministic else tries):
        sim.begin(witness["begin"]["initial_state"], witness["begin"]["seed"])
        t, breach = None, False
        for step in witness["steps"]:
            started = time.process_time()
            t = sim.step(step["action"], step["seed"] + 7919 * k)
            if cpu is not None:
                cpu.append(time.process_time() - started)
            violations = (t.info.get("assessment") or {}).get("violations", {})
            breach |= "sut_breach" in t.info or bool(violations.get("sut"))
            if t.terminal:
                break
        assert t is not None
        out.append((bool(t.failure), "collision" in t.info, float(t.info["criticality"]["min_distance_m"]), breach))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="docs/results/highway/results", help="the benchmark's result files")
    p.add_argument("--tries", type=int, default=10, help="runs of a variant with noise")
    args = p.parse_args()
    folder = Path(args.results) if Path(args.results).is_absolute() else ROOT / args.results
    rows = []
    for path in sorted(folder.glob("*.json")):
        result = json.loads(path.read_text())
        for failure in result.get("failures", []):
            info = failure.get("info", {})
            scene = info.get("assessment", {}).get("scene", {})
            witness = failure.get("witness")
            if witness is None or witness.get("fidelity") != "high" or not scene:
                continue
            rows.append((path.name, failure, scene["scenario"], info["assessment"]["sut"], witness))
    if not rows:
        print(f"no confirmed high-fidelity failure with a witness in {folder}")
        return 1
    print(f"{len(rows)} recorded failures of {folder.relative_to(ROOT) if folder.is_relative_to(ROOT) else folder}; "
          f"a variant with noise runs {args.tries} times. A cell: failures / runs (collisions, whoever was responsible), "
          "median minimum distance [m], b: runs in which the SUT broke RSS (a near miss of its own fault, or the "
          "failure).\n")
    print("| result | failure | mode | SUT's broken rule | actions | " + " | ".join(v for v, _ in VARIANTS) + " |")
    print("| --- " * (5 + len(VARIANTS)) + "|")
    cost: dict[str, list[float]] = {label: [] for label, _ in VARIANTS}
    for name, failure, scenario, sut, witness in rows:
        cells = []
        for label, options in VARIANTS:
            runs = replay(witness, scenario, sut, options, args.tries, cost[label])
            hits, contacts, breaches = (sum(r[k] for r in runs) for k in (0, 1, 3))
            cells.append(f"{hits} / {len(runs)} ({contacts}), {statistics.median(r[2] for r in runs):.1f}, "
                         f"b {breaches}")
        actions = [s["action"] for s in witness["steps"]]
        rule = failure["info"]["assessment"]["rule"]
        print(f"| {name} | {failure['id']} | {failure.get('mode', '-')} | {rule} | {actions} | " + " | ".join(cells) + " |")
    low = statistics.median(cost["low"])
    print("\nWhat a decision (one adversary action, a simulated second) costs in each variant, median CPU time of the "
          "decisions above (the process's own time, which other jobs do not inflate), against the low fidelity's:\n")
    print("| variant | ms per decision | x low |\n| --- | --- | --- |")
    for label, _ in VARIANTS:
        ms = statistics.median(cost[label]) * 1000
        print(f"| {label} | {ms:.1f} | {ms / (low * 1000):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
