"""docs/defaults.md cannot rot: its commands run, its figures are included from files that exist,
and the new domains' example configs pass ``mfrl-sim check`` and resolve to the product profile."""
from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mfrl.learner.campaign.config import parse_config
from mfrl.services.failure_space import failure_space
from mfrl.services.gridworld import GridWorld
from mfrl.services.lock import Lock
from procs import REPO, marked_env, mfrl_sim_command

DOC = REPO / "docs" / "defaults.md"


def commands() -> list[str]:
    text = DOC.read_text()
    blocks = re.findall(r"```sh\n(.*?)```", text, flags=re.S)
    return [line for block in blocks for line in block.splitlines() if line.strip()]


def executable(name: str) -> list[str]:
    if name == "mfrl-sim":
        return mfrl_sim_command()
    script = shutil.which(name, path=str(Path(sys.executable).parent))
    return [script] if script else [sys.executable, "-m", "mfrl.learner"]


def test_the_docs_commands_run(tmp_path):
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    cmds = commands()
    assert any(c.startswith("mfrl-learner run") for c in cmds) and any(c.startswith("mfrl-sim check") for c in cmds)
    for line in cmds:
        argv = shlex.split(line)
        out = subprocess.run([*executable(argv[0]), *argv[1:]], capture_output=True, text=True, timeout=300,
                             cwd=tmp_path, env=marked_env())
        assert out.returncode == 0, f"{line}\n{out.stdout}\n{out.stderr}"
    result = json.loads((tmp_path / "results" / "lock-mf.json").read_text())
    assert result["config"]["learner"]["profile"] == "product" and result["config"]["learner"]["learn_determinism"]
    assert result["stopped_on"] in ("iterations", "lf_budget", "time_budget")


def test_the_docs_figures_are_included_from_files_that_exist():
    included = re.findall(r'--8<-- "([^"]+)"', DOC.read_text())
    assert included, "defaults.md includes no benchmark file"
    for path in included:
        assert (REPO / path).is_file(), path


@pytest.mark.parametrize("config", ["examples/pursuit/pursuit-mf.toml", "examples/lock/lock-mf.toml",
                                    "examples/crossing/crossing-undeclared.toml"])
def test_the_new_examples_show_the_product_profile_and_pass_the_check(config):
    import tomllib

    data = tomllib.loads((REPO / config).read_text())
    cfg = parse_config(data, config)
    assert cfg.learner.profile == "product" and cfg.learner.reward_units == "relative"
    top = data["fidelities"][-1]
    out = subprocess.run([*mfrl_sim_command(), "check", "--plugin", top["simulator"], "--plugin-args",
                          json.dumps(top["options"])], capture_output=True, text=True, timeout=300, env=marked_env())
    assert out.returncode == 0 and " 0 problems" in out.stdout, out.stdout + out.stderr


def test_undeclared_crossing_declares_nothing():
    import tomllib

    from mfrl.services.loader import load_simulator

    for fid in tomllib.loads((REPO / "examples/crossing/crossing-undeclared.toml").read_text())["fidelities"]:
        assert not load_simulator(fid["simulator"], fid["options"]).info().deterministic


def test_failure_space_counts():
    # the grid world from the examples' start: 1,702 distinct failure state paths within 20 steps (issue 17)
    assert failure_space(GridWorld("high"), (0, 0, 3, 0), 20).paths == 1702
    # the lock needs ten right digits in a row: no failure within 9 steps, one path in 10
    lock = Lock("high")
    assert failure_space(lock, (0,), 9).paths == 0 and failure_space(lock, (0,), 10).paths == 1
    assert failure_space(lock, (0,), 14).paths == brute_force_paths(lock, (0,), 14)
    grid = GridWorld("high")
    assert failure_space(grid, (0, 0, 3, 0), 7).paths == brute_force_paths(grid, (0, 0, 3, 0), 7)


def brute_force_paths(sim, start, horizon) -> int:
    """Every state path by enumeration (small horizons only)."""
    found: set[tuple] = set()

    def walk(path: tuple, k: int) -> None:
        if k == 0:
            return
        steps = {(t.next_state, t.failure, t.terminal) for a in range(sim.info().n_actions)
                 for t in sim.possible_steps(path[-1], a)}  # paths are told apart by their states alone
        for nxt, failure, terminal in steps:
            if failure:
                found.add(path + (nxt,))
            elif not terminal:
                walk(path + (nxt,), k - 1)

    walk((tuple(start),), horizon)
    return len(found)
