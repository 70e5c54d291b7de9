#!/usr/bin/env python3
"""How long the test suite takes: the full suite and the quick subset (``-m "not slow"``).

    python benchmarks/suite_durations.py [--suite full|quick|both] [--out docs/results/test-durations.md]

Runs pytest on tests/ in this process (the whole suite, or the tests not marked ``slow``),
records every test's duration (setup + call + teardown) and outcome as it goes, and writes

* ``docs/results/test-durations.json``: per run, its command, wall time, counts, the machine's
  cores and load average before and after, and each test's duration and ``slow`` mark; a run
  of one suite keeps the other suite's last figures;
* ``docs/results/test-durations.md``: the table the docs include (never typed by hand).

The machine's load is part of the figure: on a shared 2-core machine the same suite takes
several times longer than on a quiet one, so the load averages are written beside it.
``--log PATH`` writes one JSON line per finished test while the run goes on.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "docs" / "results"
SUITES = {"full": [], "quick": ["-m", "not slow"]}
COMMANDS = {"full": "pytest -q", "quick": 'pytest -q -m "not slow"'}
QUICK_TARGET_S = 180.0  # the quick subset: under 3 minutes on a 2-core machine
SLOWEST = 25


class Recorder:
    """A pytest plug-in: each test's summed phase durations, outcome and ``slow`` mark."""

    def __init__(self, log: Path | None) -> None:
        self.tests: dict[str, dict[str, Any]] = {}
        self.log = log.open("w") if log else None

    def pytest_collection_modifyitems(self, items: list[pytest.Item]) -> None:
        for item in items:
            self.tests[item.nodeid] = {"seconds": 0.0, "outcome": "not run", "slow": item.get_closest_marker("slow")
                                       is not None}

    def pytest_deselected(self, items: list[pytest.Item]) -> None:  # -m "not slow": not part of this run
        for item in items:
            self.tests.pop(item.nodeid, None)

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        t = self.tests.setdefault(report.nodeid, {"seconds": 0.0, "outcome": "not run", "slow": False})
        t["seconds"] += report.duration
        if report.when == "call" or (report.when == "setup" and not report.passed):
            t["outcome"] = "skipped" if report.skipped else report.outcome
        if report.when == "teardown" and report.failed:
            t["outcome"] = "error"
        if report.when == "teardown" and self.log:
            self.log.write(json.dumps({"test": report.nodeid, **t}) + "\n")
            self.log.flush()


def machine() -> dict[str, Any]:
    return {"cores": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()],
            "python": platform.python_version(), "system": platform.platform()}


def run_suite(suite: str, log: Path | None) -> dict[str, Any]:
    recorder = Recorder(log)
    before = machine()
    start = time.monotonic()
    code = pytest.main(["-q", "-p", "no:cacheprovider", str(REPO / "tests"), *SUITES[suite]], plugins=[recorder])
    wall = time.monotonic() - start
    after = machine()
    if recorder.log:
        recorder.log.close()
    counts: dict[str, int] = {}
    for t in recorder.tests.values():
        counts[t["outcome"]] = counts.get(t["outcome"], 0) + 1
    return {"suite": suite, "command": COMMANDS[suite], "exit_code": int(code), "wall_s": round(wall, 1),
            "tests": len(recorder.tests), "counts": counts, "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "cores": before["cores"], "load_before": before["load_average"], "load_after": after["load_average"],
            "python": before["python"], "durations": {k: round(v["seconds"], 3) for k, v in recorder.tests.items()},
            "slow": sorted(k for k, v in recorder.tests.items() if v["slow"])}


def marked_slow() -> list[str]:
    """The tests marked ``slow`` now (a collection pass), so the table shows today's marks."""
    import subprocess

    p = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", "-m", "slow",
                        str(REPO / "tests")], capture_output=True, text=True, cwd=REPO, timeout=600)
    return sorted(line.strip() for line in p.stdout.splitlines() if "::" in line)


def markdown(runs: dict[str, dict[str, Any]]) -> str:
    lines = ["# How long the tests take", "",
             "Written by `benchmarks/suite_durations.py` (do not edit by hand): the wall time of each run, the",
             "machine's cores and its load average (1, 5, 15 min) before and after, which the figures depend",
             "on - the same suite takes several times longer on a loaded machine than on a quiet one.",
             "Tests marked `slow` (`@pytest.mark.slow`) are those whose runs took 2 s or more in all in a full",
             "run on such a machine; the quick subset leaves them out, CI (`.ci/run`) runs every test.", "",
             "| run | command | tests | passed | failed | skipped | wall time | cores | load before | load after | finished |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | --- |"]
    for name in ("full", "quick"):
        r = runs.get(name)
        if r is None:
            continue
        c = r["counts"]
        lines.append(f"| {name} | `{r['command']}` | {r['tests']} | {c.get('passed', 0)} | "
                     f"{c.get('failed', 0) + c.get('error', 0)} | {c.get('skipped', 0)} | "
                     f"{r['wall_s'] / 60:.1f} min ({r['wall_s']:.0f} s) | {r['cores']} | "
                     f"{' '.join(f'{x:g}' for x in r['load_before'])} | {' '.join(f'{x:g}' for x in r['load_after'])} | "
                     f"{r['finished']} |")
    quick = runs.get("quick")
    if quick is not None:
        met = quick["wall_s"] <= QUICK_TARGET_S and quick["exit_code"] == 0
        lines += ["", f"Quick subset target: under {QUICK_TARGET_S / 60:.0f} minutes on a 2-core machine: "
                      f"{'met' if met else 'NOT met'} ({quick['wall_s']:.0f} s, exit code {quick['exit_code']})."]
    full = runs.get("full")
    if full is not None:
        slow = set(full["slow"])
        lines += ["", f"## The {SLOWEST} slowest tests of the full run", "", "| test | seconds | marked slow |",
                  "| --- | ---: | --- |"]
        for test, s in sorted(full["durations"].items(), key=lambda kv: -kv[1])[:SLOWEST]:
            lines.append(f"| `{test}` | {s:.1f} | {'yes' if test in slow else 'no'} |")
        in_slow = sum(s for t, s in full["durations"].items() if t in slow)
        lines += ["", f"Of the full run's {sum(full['durations'].values()):.0f} s of test time, the {len(slow)} tests "
                      f"marked slow took {in_slow:.0f} s."]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", choices=["full", "quick", "both"], default="both")
    parser.add_argument("--out", default=str(RESULTS / "test-durations.md"), help="the markdown table to write")
    parser.add_argument("--log", help="one JSON line per finished test, while the run goes on")
    args = parser.parse_args()
    out = Path(args.out)
    data_path = out.with_suffix(".json")
    runs = json.loads(data_path.read_text()) if data_path.exists() else {}
    code = 0
    for suite in (["full", "quick"] if args.suite == "both" else [args.suite]):
        runs[suite] = run_suite(suite, Path(args.log) if args.log else None)
        code = code or runs[suite]["exit_code"]
        if "full" in runs:
            runs["full"]["slow"] = marked_slow()
        out.parent.mkdir(parents=True, exist_ok=True)
        data_path.write_text(json.dumps(runs, indent=1) + "\n")
        out.write_text(markdown(runs))
        print(f"{suite}: {runs[suite]['tests']} tests in {runs[suite]['wall_s']:.0f} s "
              f"(load {runs[suite]['load_before']} -> {runs[suite]['load_after']}); wrote {out}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
