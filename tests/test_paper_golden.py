"""The paper's profile is bit-identical to the code before issue 9 (golden runs recorded then)."""
from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest

from golden.record_paper_runs import RUNS, key, run

GOLDEN = json.loads((Path(__file__).parent / "golden" / "paper_runs.json").read_text())


def contains(new, old, where="$"):
    """Every key and value of ``old`` is in ``new`` (new fields may be added, nothing changed)."""
    if isinstance(old, dict):
        assert isinstance(new, dict), where
        for k, v in old.items():
            assert k in new, f"{where}.{k} missing"
            contains(new[k], v, f"{where}.{k}")
    elif isinstance(old, list):
        assert isinstance(new, list) and len(new) == len(old), f"{where}: length {len(new)} != {len(old)}"
        for i, (n, o) in enumerate(zip(new, old)):
            contains(n, o, f"{where}[{i}]")
    else:
        assert new == old, f"{where}: {new!r} != {old!r}"


def in_todays_terms(new: dict) -> dict:
    """Today's result under the names the golden runs were recorded with (issue 16 renamed them:
    the search's failure scenarios are ``scenarios``, their verdict ``confirmed``; the log counts
    confirmed failures by high-fidelity path, so its old count of plausible scenarios is
    derived from each scenario's confirmation iteration)."""
    at = sorted(sc["confirmed_at_iteration"] for sc in new["scenarios"] if sc["confirmed"])
    return {
        **new,
        "n_failures": new["n_scenarios"], "n_plausible_failures": new["n_confirmed_scenarios"],
        "failures": [{**sc, "plausible": sc["confirmed"], "implausible_steps": sc["unconfirmed_steps"]}
                     for sc in new["scenarios"]],
        "log": [{**r, "plausible_failures": sum(a <= r["iteration"] for a in at)} for r in new["log"]],
    }


@pytest.mark.slow
@pytest.mark.parametrize("spec", RUNS, ids=[key(*r) for r in RUNS])
def test_paper_profile_reproduces_the_recorded_runs(spec):
    from mfrl.services.gridworld import GridWorld

    grid = functools.partial(GridWorld, dead_end_terminal=False)
    contains(in_todays_terms(run(*spec, grid=grid)), GOLDEN[key(*spec)])
