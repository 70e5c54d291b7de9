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


def test_the_durations_table_says_whether_the_quick_subset_met_its_target():
    spec = importlib.util.spec_from_file_location("suite_durations", BENCH.parent / "suite_durations.py")
    durations = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(durations)
    run = {"command": 'pytest -q -m "not slow"', "tests": 800, "counts": {"passed": 800}, "wall_s": 170.0,
           "cores": 2, "load_before": [9.0, 8.0, 7.0], "load_after": [10.0, 9.0, 8.0], "finished": "now", "exit_code": 0}
    assert "target: under 3 minutes on a 2-core machine: met (170 s" in durations.markdown({"quick": run})
    assert "NOT met (200 s" in durations.markdown({"quick": {**run, "wall_s": 200.0}})
    assert "NOT met" in durations.markdown({"quick": {**run, "exit_code": 1}})  # a failing subset is not met
    full = {**run, "command": "pytest -q", "durations": {"t::a": 5.0, "t::b": 1.0}, "slow": ["t::a"]}
    text = durations.markdown({"full": full})
    assert "| `t::a` | 5.0 | yes |" in text and "| `t::b` | 1.0 | no |" in text
    assert "the 1 tests marked slow took 5 s" in text
