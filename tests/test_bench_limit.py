"""benchmarks/bench_budget.py's ideal search: hand-computed, and on the grid world's exact counts."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_budget", ROOT / "benchmarks" / "bench_budget.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_budget"] = module  # (its dataclasses look their module up)
    spec.loader.exec_module(module)
    return module


def test_the_ideal_search_takes_the_shortest_paths_first(bench):
    by_length = (0, 0, 2, 3)  # two paths of 3 steps, three of 4
    assert bench.ideal_paths(by_length, 30, 3) == 2  # 2 x 3 x (1 + 3) = 24; a 4-step one costs 16 more
    assert bench.ideal_paths(by_length, 100, 3) == 5  # 24 + 3 x 16 = 72: all of them
    assert bench.ideal_paths(by_length, 10, 0) == 3  # 3 + 3, then one of 4
    assert bench.ideal_paths(by_length, 5, 3) == 0


def test_paths_by_length_add_up_to_the_count(bench):
    by_length = bench.paths_by_length("grid-fixed", 0)
    assert len(by_length) == 20 and sum(by_length) == 1702  # the exact count (services/failure_space.py)
    assert bench.ideal_paths(by_length, 10_000, 3) < 0.25 * 1702  # the 25% is out of reach with 3 re-runs
