"""A benchmark's "met" column says NO for a run that did not finish (issue 19: bench_study)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_study.py"


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_study", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_an_incomplete_study_does_not_meet_the_target():
    bench = load_bench()
    run = {"trials": 257, "total": 400, "outcome": "incomplete", "wall_s": 257.0}
    assert bench.verdict(run).startswith("NO (incomplete: 257/400")
    assert bench.verdict({**run, "trials": 400, "outcome": "interrupted"}).startswith("NO (incomplete")
    assert bench.verdict({**run, "trials": 400, "outcome": "complete"}) == "yes"
    assert bench.verdict({**run, "trials": 400, "outcome": "complete", "wall_s": 301.0}) == "NO"
