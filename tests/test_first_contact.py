"""What a newcomer meets first: plug-ins from the current folder, help pages, exit codes, pipes, outputs."""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mfrl.learner.campaign.build import load_rho
from mfrl.learner.campaign.cli import build_parser as learner_parser
from mfrl.learner.campaign.cli import main as learner_main
from mfrl.protocol.client import discover
from mfrl.protocol.commands import EXIT_BROKEN_PIPE, EXIT_CONFIG, EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.zenoh_config import ZenohOptions, open_session, zenoh_config
from mfrl.services.cli import build_parser as sim_parser
from procs import REPO, endpoint, free_port, marked_env, mfrl_sim_command, spawn
from test_study import write_config

PLUGIN = REPO / "examples" / "plugin"


def learner_command() -> list[str]:
    script = shutil.which("mfrl-learner", path=str(Path(sys.executable).parent))
    return [script] if script else [sys.executable, "-m", "mfrl.learner"]


def plain_env() -> dict[str, str]:
    """This run's environment without PYTHONPATH: only the current folder can make a plug-in importable."""
    env = marked_env()
    env.pop("PYTHONPATH", None)
    return env


def run(command: list[str], cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=plain_env(), cwd=cwd)


# -- plug-ins from the current folder ------------------------------------------------------

@pytest.fixture
def plugin_folder(tmp_path) -> Path:
    """A copy of examples/plugin/ (the commands below write results/ where they run)."""
    return Path(shutil.copytree(PLUGIN, tmp_path / "plugin"))


def test_the_example_plugin_checks_and_runs_from_its_folder(plugin_folder) -> None:
    # the plug-in page runs these very commands, from examples/plugin
    readme = (REPO / "docs" / "plugin.md").read_text()
    assert "cd examples/plugin\nmfrl-sim check --plugin crossing:Crossing --plugin-args '{\"lanes\": 3}'\n" in readme
    assert "\nmfrl-learner run crossing-mf.toml " in readme
    out = run([*mfrl_sim_command(), "check", "--plugin", "crossing:Crossing", "--plugin-args", '{"lanes": 3}'],
              cwd=plugin_folder)
    assert out.returncode == EXIT_OK, out.stderr
    assert "crossing/high" in out.stdout and "0 problems" in out.stdout
    # the campaign names both the simulator and rho as module:attr of the current folder
    out = run([*learner_command(), "run", "crossing-mf.toml", "--quiet"], cwd=plugin_folder)
    assert out.returncode == EXIT_OK, out.stderr
    result = json.loads((plugin_folder / "results" / "crossing-mf.json").read_text())
    assert result["config"]["rho"] == "crossing:rho"
    assert result["samples"]["low"] > 0 and result["samples"]["high"] > 0
    assert result["failures"] and any(f["confirmed"] for f in result["scenarios"])
    # the summary says which samples the search took and which the checks and re-runs took
    line = next(l for l in out.stdout.splitlines() if "samples:" in l)
    assert line.startswith("search samples: low ") and "; checks and re-runs in high: " in line


def test_a_plugin_elsewhere_is_not_found_and_the_error_says_where_it_looked(plugin_folder, tmp_path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = run([*mfrl_sim_command(), "check", "--plugin", "crossing:Crossing"], cwd=elsewhere)
    assert out.returncode == EXIT_CONFIG
    assert "cannot import module 'crossing'" in out.stderr and f"current folder {elsewhere}" in out.stderr


def test_rho_is_imported_from_the_current_folder(tmp_path, monkeypatch) -> None:
    (tmp_path / "my_rho_here.py").write_text("def coarse(d, state):\n    return tuple(x // 2 for x in state)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert load_rho("my_rho_here:coarse")(1, (5, 4)) == (2, 2)
    with pytest.raises(ConfigError, match="must be 'package.module:name'"):
        load_rho("my_rho_here")


# -- help pages ----------------------------------------------------------------------------

def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("parser", [sim_parser, learner_parser], ids=["mfrl-sim", "mfrl-learner"])
def test_every_subcommand_help_starts_with_a_description(parser) -> None:
    subs = subcommands(parser())
    assert len(subs) >= 4
    for name, sub in subs.items():
        assert sub.description and sub.description.endswith("."), name
        assert sub.description in " ".join(sub.format_help().split()), name


def test_every_simulator_option_has_help() -> None:
    for name in ("serve", "check"):
        sub = subcommands(sim_parser())[name]
        undocumented = [a.option_strings for a in sub._actions if a.help is None]
        assert not undocumented, f"mfrl-sim {name}: {undocumented}"
    check = subcommands(sim_parser())["check"]
    seed = next(a for a in check._actions if "--seed" in a.option_strings)
    assert "seed" in seed.help and "default 0" in seed.help
    fidelity = next(a for a in check._actions if "--fidelity" in a.option_strings)
    assert "gridworld: required" in fidelity.help


def test_demo_help_speaks_of_the_demo_not_a_config() -> None:
    text = " ".join(subcommands(learner_parser())["demo"].format_help().split())
    assert "config" not in text.replace("--zenoh-config", "").replace("config file", "")
    assert "seed (default 0)" in text and "(default 1000" in text  # the embedded campaign's own values


@pytest.mark.parametrize("parser, argv", [
    (sim_parser, ["list", "--verbose"]), (sim_parser, ["-v", "list"]),
    (learner_parser, ["status", "-v"]), (learner_parser, ["--verbose", "studies", "x.sqlite"]),
    (learner_parser, ["studies", "x.sqlite", "--verbose"]),
])
def test_verbose_works_before_and_after_the_subcommand(parser, argv) -> None:
    assert parser().parse_args(argv).verbose is True
    assert parser().parse_args([a for a in argv if a not in ("-v", "--verbose")]).verbose is False


def test_the_router_offers_no_mode() -> None:
    with pytest.raises(SystemExit) as e:
        sim_parser().parse_args(["router", "--mode", "peer"])
    assert e.value.code == EXIT_CONFIG
    assert "--mode" not in subcommands(sim_parser())["router"].format_help()


# -- exit codes ----------------------------------------------------------------------------

def test_finding_nothing_live_exits_unreachable_for_both_commands() -> None:
    out = run([*mfrl_sim_command(), "list", "--timeout", "0.5"])
    assert out.returncode == EXIT_UNREACHABLE and "no live instances found" in out.stderr, out
    out = run([*learner_command(), "status", "--timeout", "0.5"])
    assert out.returncode == EXIT_UNREACHABLE and "no learner answered" in out.stderr, out


def test_list_waits_up_to_its_timeout_for_a_service_that_is_still_starting() -> None:
    port = free_port()
    # list starts first, while nothing listens on the port yet
    lister = subprocess.Popen([*mfrl_sim_command(), "list", "--connect", endpoint(port), "--timeout", "60"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=plain_env())
    try:
        service = spawn([*mfrl_sim_command(), "serve", "gridworld", "--fidelity", "low", "--instance", "late-riser",
                         "--listen", endpoint(port)], port)
        try:
            out, err = lister.communicate(timeout=90)
        finally:
            service.cleanup()
    finally:
        if lister.poll() is None:
            lister.kill()
            lister.wait()
    assert lister.returncode == EXIT_OK, err
    assert ["simulator", "gridworld", "low", "late-riser", "0", "0.00"] in [line.split() for line in out.splitlines()]


@pytest.mark.slow
def test_check_remote_with_nothing_live_exits_unreachable_after_its_timeout() -> None:
    out = run([*mfrl_sim_command(), "check", "--remote", "gridworld/high/nobody-here", "--timeout", "1"])
    assert out.returncode == EXIT_UNREACHABLE, out
    out = run([*mfrl_sim_command(), "check", "--remote", "nobody-by-this-name/high", "--timeout", "1"])
    assert out.returncode == EXIT_UNREACHABLE, out
    assert "no live instance" in out.stderr and "after 1 s" in out.stderr and "Traceback" not in out.stderr


def test_report_without_matplotlib_exits_with_the_config_code(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now raises ImportError
    assert learner_main(["report", str(tmp_path / "r.sqlite")]) == EXIT_CONFIG
    assert "pip install 'mfrl-falsify[report]'" in capsys.readouterr().err


def test_a_failed_conformance_check_exits_failed(tmp_path) -> None:
    (tmp_path / "liar.py").write_text(
        "from mfrl.services.gridworld import GridWorld\n"
        "class Liar(GridWorld):\n"
        "    def reset(self, seed):\n"
        "        return (9, 9, 9, 9)  # not a state of the grid\n")
    out = run([*mfrl_sim_command(), "check", "--plugin", "liar:Liar", "--starts", "2"], cwd=tmp_path)
    assert out.returncode == EXIT_FAILED and "0 problems" not in out.stdout, out


# -- a closed pipe -------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [
    [*learner_command(), "studies", "--json", "{db}"],
    [*mfrl_sim_command(), "check", "gridworld", "--fidelity", "low", "--starts", "2"],
], ids=["mfrl-learner studies", "mfrl-sim check"])
def test_a_closed_pipe_ends_the_command_quietly(tmp_path, argv) -> None:
    argv = [a.format(db=tmp_path / "r.sqlite") for a in argv]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=plain_env(), cwd=tmp_path)
    proc.stdout.close()  # the reader is gone before the command prints (as with `| head` that has read enough)
    err = proc.stderr.read().decode()
    assert proc.wait(60) == EXIT_BROKEN_PIPE, err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


# -- study outputs -------------------------------------------------------------------------

@pytest.mark.slow
def test_study_outputs_go_under_results_by_default(tmp_path, monkeypatch, capsys) -> None:
    cfg = write_config(tmp_path, trials=1, iterations=10)
    monkeypatch.chdir(tmp_path)
    assert learner_main(["experiment", str(cfg), "--db", "results/tiny.sqlite", "--quiet", "--workers", "1"]) == 0
    assert learner_main(["report", "results/tiny.sqlite"]) == 0
    assert (tmp_path / "results" / "tiny" / "report.md").is_file()
    assert learner_main(["export", "results/tiny.sqlite"]) == 0
    assert (tmp_path / "results" / "tiny" / "csv" / "trials.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results", "t.toml"]  # nothing written elsewhere
    capsys.readouterr()


def readme_commands() -> list[tuple[Path, str]]:
    """Every command line in a code block of the README, the docs pages and the examples' READMEs."""
    found = []
    for path in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "examples").glob("*/README.md"))]:
        for block in re.findall(r"```[a-z]*\n(.*?)```", path.read_text(), flags=re.S):
            found += [(path, line) for line in block.replace("\\\n", " ").splitlines() if "mfrl-" in line]
    return found


def test_no_readme_command_writes_into_docs() -> None:
    commands = readme_commands()
    assert any("mfrl-learner report" in c for _, c in commands)
    offending = [(p.name, c) for p, c in commands if "docs/" in c]
    assert not offending, offending
    script = (REPO / "docs" / "regenerate-results.sh").read_text()  # the one way to rewrite docs/results
    assert re.search(r"--out docs/results$", script, re.M) and re.search(r"--out docs/results/costly$", script, re.M)


# -- multicast scouting without --listen -----------------------------------------------------

def test_scouting_elsewhere_without_listen_is_warned_about(caplog) -> None:
    zenoh_config(ZenohOptions(multicast_scouting="auto"))  # built, never opened: no multicast here
    assert "listens nowhere" in caplog.text
    caplog.clear()
    zenoh_config(ZenohOptions(multicast_scouting="auto", listen=("tcp/127.0.0.1:0",)))
    assert "listens nowhere" not in caplog.text


def test_a_service_scouting_on_lo_without_listen_is_reachable(start_service) -> None:
    start_service("gridworld", "--fidelity", "low", "--instance", f"scout-lo-{os.getpid()}",
                  "--multicast-scouting", "lo", listen=False)
    # this session listens nowhere itself, so it reaches the service only if the service listens
    with open_session(ZenohOptions(multicast_scouting="lo", extra={"listen/endpoints": []})) as session:
        found, deadline = [], time.monotonic() + 30  # scouting takes a moment: a bound, not a timing test
        while not found and time.monotonic() < deadline:
            found = [s for s in discover(session, "gridworld", "low", timeout=1.0)
                     if s.instance == f"scout-lo-{os.getpid()}"]
            time.sleep(0.2)
    assert found


# -- the file map (docs/development.md) -----------------------------------------------------------------

def test_the_file_map_is_the_tree() -> None:
    text = (REPO / "docs" / "development.md").read_text()
    block = text[text.index("protocol/             the contract"):]
    block = block[:block.index("```")]
    listed, folder = set(), None
    for line in block.splitlines():
        if m := re.match(r"^(\S+/)\s", line):
            folder = m.group(1)
        elif (m := re.match(r"^  (\S+)\s", line)) and folder:
            listed.add(folder + m.group(1))
    tree = {str(p.relative_to(REPO)) for folder in ("protocol", "services", "learner")
            for p in (REPO / folder).rglob("*") if p.suffix in (".py", ".md", ".toml") and p.name != "__init__.py"}
    assert tree == listed, f"in the tree only: {sorted(tree - listed)}; in the map only: {sorted(listed - tree)}"


def test_a_campaign_that_cannot_start_says_so_instead_of_printing_an_empty_summary(tmp_path, monkeypatch, capsys):
    """A misspelt plug-in class: exit 2, the error named, no summary that looks like a run, the
    result (with its error) still written."""
    guide = REPO / "examples" / "guide"
    shutil.copy(guide / "mysim.py", tmp_path)
    (tmp_path / "typo.toml").write_text((guide / "mysim-mf.toml").read_text().replace("mysim:Shuttle", "mysim:Shutle"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert learner_main(["run", "typo.toml", "--quiet"]) == EXIT_CONFIG
    out, err = capsys.readouterr()
    assert "module 'mysim' has no attribute 'Shutle'" in err
    assert "MF search" not in out and "replay" not in out and "no search ran" in out
    assert json.loads((tmp_path / "results" / "mysim-mf.json").read_text())["error_code"] == "config"


def test_serving_a_class_under_another_fidelity_s_name_is_warned_about(tmp_path) -> None:
    """`serve --plugin mysim:Shuttle --fidelity low` without the class's own fidelity option:
    the high-fidelity class would answer as "low"; the service says so (and still serves)."""
    shutil.copy(REPO / "examples" / "guide" / "mysim.py", tmp_path)
    proc = subprocess.Popen([*mfrl_sim_command(), "serve", "--plugin", "mysim:Shuttle", "--fidelity", "low",
                             "--listen", endpoint(free_port())], cwd=tmp_path, env=plain_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        served = proc.stdout.readline() + proc.stderr.readline()  # the warning comes before it serves
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    text = served + err
    assert "fidelity 'high' under --fidelity 'low'" in text and '--plugin-args \'{"fidelity": "low"}\'' in text, text
