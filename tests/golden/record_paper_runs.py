"""Record the paper profile's runs, as the code before issue 9 gave them (tests/golden/paper_runs.json).

Run once at commit d2919f6 (before the issue-9 learner changes):
    python tests/golden/record_paper_runs.py tests/golden/paper_runs.json
tests/test_paper_golden.py replays the same runs with today's code and the paper's
profile (greedy choice, unbounded marginal update, m = 12 everywhere, optimism "values",
the grid world without its dead-end terminal) and asks for the very same results.
"""
import json
import sys

from mfrl.learner.baselines import RandomSearch, UnidirectionalMF
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.services.gridworld import GridWorld

S0 = (0, 0, 3, 0)
RUNS = [("mf", 5.0, 0, 1000), ("mf", 0.0, 3, 800), ("sf", 5.0, 1, 300), ("sf", 0.0, 2, 300),
        ("unidirectional", 1.0, 4, 300), ("random", 0.0, 5, 300)]


def run(name: str, r_inc: float, seed: int, n: int, settings=None, grid=GridWorld) -> dict:
    s = settings or LearnerSettings(r_inc=r_inc)
    if name == "mf":
        learner = MFRLFalsify([grid("low"), grid("high")], ["low", "high"], s, seed=seed)
    elif name == "sf":
        learner = MFRLFalsify([grid("high")], ["high"], s, seed=seed, algorithm="sf")
    elif name == "unidirectional":
        learner = UnidirectionalMF([grid("low"), grid("high")], ["low", "high"], s, seed=seed)
    else:
        learner = RandomSearch(grid("high"), "high", s, seed=seed)
    d = learner.search(S0, n).comparable()
    d.pop("versions")
    d.pop("config")
    return d


def key(name: str, r_inc: float, seed: int, n: int) -> str:
    return f"{name}/r_inc={r_inc}/seed={seed}/n={n}"


if __name__ == "__main__":
    out = {key(*r): run(*r) for r in RUNS}
    with open(sys.argv[1], "w") as fh:
        json.dump(out, fh, separators=(",", ":"))
