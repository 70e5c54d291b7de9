"""The documentation cannot rot silently: its commands run, and everything it names exists.

- The guide pages' shell blocks (```bash fences of GUIDE_PAGES) run in order, in one shell per
  page, in a fresh folder holding a copy of examples/, and must all exit 0. A block preceded
  by ``<!-- docs-test: skip REASON -->`` is not run (the reason is required).
- Every ``mfrl-sim``/``mfrl-learner`` command line in a code block of any page parses with the
  real command-line parser (subcommand and every flag exist); every repository path a page
  names exists; every config key the campaign page's tables name is a key of the config; every
  TOML block of a page that is a campaign config parses.
- Generated pages (docs/generated/) are what dev/gen_docs.py makes from the code now.
"""
from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import msgspec
import pytest

from mfrl.learner.campaign.cli import build_parser as learner_parser
from mfrl.learner.campaign.config import CampaignConfig, parse_config
from mfrl.learner.settings import LearnerSettings
from mfrl.services.cli import build_parser as sim_parser
from procs import REPO

DOCS = REPO / "docs"
GUIDE_PAGES = ["README.md", "docs/your-simulator.md", "docs/campaigns.md"]
PAGES = sorted([REPO / "README.md", *DOCS.glob("*.md"), *(REPO / "examples").glob("*/README.md")])
FENCE = re.compile(r"^(?P<marker><!-- docs-test: (?P<directive>[^>]*)-->\n)?```(?P<lang>[a-z0-9]*)\n(?P<body>.*?)^```",
                   re.S | re.M)
TOP_FOLDERS = ("examples", "learner", "services", "protocol", "tests", "benchmarks", "dev", "docker", "docs", ".ci")


def blocks(path: Path) -> list[tuple[str, str, str | None]]:
    """(language, body, docs-test directive) of every fenced block of a page, in order."""
    return [(m["lang"], m["body"], m["directive"]) for m in FENCE.finditer(path.read_text())]


def page_ids(paths):
    return [str(Path(p).relative_to(REPO)) if Path(p).is_absolute() else p for p in paths]


# -- the guide's shell blocks run ------------------------------------------------------------

def test_the_guide_pages_declare_their_shell_blocks() -> None:
    """A guide page's shell commands are in ```bash blocks (the ones the next test runs); the
    two quick start commands are the only bare blocks, and they are the README's exactly."""
    for name in GUIDE_PAGES:
        for lang, body, _ in blocks(REPO / name):
            if lang == "" and "mfrl-" in body:
                assert body.startswith("python3 -m venv .venv && .venv/bin/pip install -q "), (name, body)
    readme = (REPO / "README.md").read_text()
    quick = readme[readme.index("## Quick start"):readme.index("\n## ", readme.index("## Quick start") + 3)]
    commands = [body.strip() for lang, body, _ in FENCE_iter(quick) if lang == ""]
    assert commands == ["python3 -m venv .venv && .venv/bin/pip install -q . && .venv/bin/mfrl-learner demo",
                        "python3 -m venv .venv && .venv/bin/pip install -q '.[test,highway]' && "
                        ".venv/bin/python -m pytest -q"]
    assert commands[1] in (REPO / ".ci" / "run").read_text().splitlines()  # CI runs the README's test command


def FENCE_iter(text: str):
    return [(m["lang"], m["body"], m["directive"]) for m in FENCE.finditer(text)]


def shell_script(path: Path) -> str:
    # whatever happens, the services a page starts in the background are stopped at the end
    parts = ["set -euo pipefail", "trap 'jobs -p | xargs -r kill 2>/dev/null || true; wait' EXIT"]
    for lang, body, directive in blocks(path):
        if lang != "bash":
            continue
        if directive and directive.strip().startswith("skip"):
            assert directive.strip()[4:].strip(), f"{path.name}: a skipped block needs a reason"
            continue
        parts.append(body)
    return "\n".join(parts) + "\n"


@pytest.mark.slow
@pytest.mark.parametrize("name", GUIDE_PAGES)
def test_every_shell_block_of_a_guide_page_runs(name, tmp_path) -> None:
    script = shell_script(REPO / name)
    assert "mfrl-" in script
    shutil.copytree(REPO / "examples", tmp_path / "examples",
                    ignore=shutil.ignore_patterns("results", "__pycache__", "certs"))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "NO_COLOR": "1", "TQDM_DISABLE": "1"}  # no progress bars in what a failure shows
    env.pop("PYTHONPATH", None)
    (tmp_path / "page.sh").write_text(script)
    proc = subprocess.Popen(["bash", "-x", "page.sh"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=900)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # anything the page left behind
    assert proc.returncode == 0, f"{name}: exit {proc.returncode}\n--- stdout\n{stdout[-3000:]}\n--- stderr\n{stderr[-5000:]}"


# -- everything a page names exists -----------------------------------------------------------

def command_lines(path: Path) -> list[str]:
    found = []
    for lang, body, _ in blocks(path):
        if lang not in ("", "bash", "sh", "console"):
            continue
        for line in body.replace("\\\n", " ").splitlines():
            line = re.sub(r"^\s*(\$ )?", "", line)
            line = re.sub(r"^[A-Z_]+=\$\(", "", line)              # ID=$(mfrl-learner submit ...)
            line = re.sub(r"^(while|until|if) ", "", line)
            if re.match(r"(\.venv/bin/)?mfrl-(sim|learner) ", line):
                found.append(line)
    return found


def argv_of(line: str) -> tuple[str, list[str]]:
    """The command's words up to the shell's first operator (``;``, ``|``, ``&``, ``)``, ``>``)."""
    lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
    lexer.whitespace_split, lexer.commenters = True, "#"
    words = []
    for word in lexer:
        if set(word) <= set(";|&)(<>"):
            break
        words.append(word)
    return Path(words[0]).name, words[1:]


@pytest.mark.parametrize("path", PAGES, ids=page_ids(PAGES))
def test_every_command_a_page_prints_parses(path) -> None:
    parsers = {"mfrl-sim": sim_parser(), "mfrl-learner": learner_parser()}
    bad = []
    for line in command_lines(path):
        prog, argv = argv_of(line)
        if any("..." in w or w.isupper() and w.startswith("-") for w in argv):  # a pattern, not a command
            argv = [w for w in argv if "..." not in w]
        try:
            parsers[prog].parse_args(argv)
        except SystemExit as e:
            bad.append((line, e.code))
    assert not bad, f"{path.name}: commands that do not parse: {bad}"


def named_paths(text: str) -> set[str]:
    spans = re.findall(r"`([^`\n]+)`", text) + re.findall(r"\]\(([^)#\s]+)", text)
    found = set()
    for span in spans:
        for word in span.split():
            word = word.strip(",;:()'\"")
            if re.fullmatch(rf"(?:{'|'.join(map(re.escape, TOP_FOLDERS))})/[\w./-]*", word) \
                    and not re.search(r"[A-Z]{2,}|\*|\.\.\.|/ID/|STEM", word):
                found.add(word)
    return found


@pytest.mark.parametrize("path", PAGES, ids=page_ids(PAGES))
def test_every_repository_path_a_page_names_exists(path) -> None:
    text = path.read_text()
    base = path.parent
    missing = []
    for p in sorted(named_paths(text)):
        if (REPO / p).exists() or (base / p).exists():
            continue
        if subprocess.run(["git", "check-ignore", "-q", p], cwd=REPO).returncode == 0:
            continue  # an output (git ignores it): written by a command
        missing.append(p)
    assert not missing, f"{path.name} names paths that do not exist: {missing}"


def test_no_page_has_text_pasted_into_a_name() -> None:
    """The garbling a search-and-replace once made: a figure pasted inside a name
    (`458/473 = 96.8% (score 100%)Falsify`, `$...%)_IMAGE`)."""
    for path in PAGES:
        text = path.read_text()
        hits = re.findall(r".{0,20}(?:%\)[A-Za-z_]|\$\d+/\d+ =).{0,20}", text)
        assert not hits, f"{path.name}: {hits}"


def test_the_file_map_lists_each_file_once() -> None:
    text = (DOCS / "development.md").read_text()
    block = text[text.index("protocol/             the contract"):]
    block = block[:block.index("```")]
    names, folder = [], None
    for line in block.splitlines():
        if m := re.match(r"^(\S+/)\s", line):
            folder = m.group(1)
        elif (m := re.match(r"^  (\S+)\s", line)) and folder:
            names.append(folder + m.group(1))
    assert len(names) == len(set(names)), sorted({n for n in names if names.count(n) > 1})


def config_keys() -> tuple[set[str], set[str]]:
    top = {f.encode_name for f in msgspec.structs.fields(CampaignConfig)}
    learner = {f.encode_name for f in msgspec.structs.fields(LearnerSettings)}
    return top, learner


def test_the_config_keys_the_campaign_page_names_exist() -> None:
    top, learner = config_keys()
    text = (DOCS / "campaigns.md").read_text()
    rows = re.findall(r"^\| `([a-z_\[\]]+)` \|", text, re.M)
    assert len(rows) >= 15
    unknown = [k for k in rows if k.strip("[]") not in top | learner]
    assert not unknown, unknown
    # the [learner] row lists every learner key it names, and each exists
    listed = re.search(r"^\| `\[learner\]` \| (.*?) \|", text, re.M)[1]
    named = set(re.findall(r"`([a-z_]+)`", listed)) - {"replay", "end"}
    assert named and named <= learner, named - learner


@pytest.mark.parametrize("path", PAGES, ids=page_ids(PAGES))
def test_every_campaign_config_a_page_shows_parses(path) -> None:
    for lang, body, _ in blocks(path):
        if lang != "toml" or body.startswith("--8<--"):
            continue
        data = tomllib.loads(body)
        if "fidelities" in data and "study" not in data:
            parse_config(data, f"{path.name} block")


# -- generated pages --------------------------------------------------------------------------

def test_the_generated_pages_are_current() -> None:
    out = subprocess.run([sys.executable, str(REPO / "dev" / "gen_docs.py"), "--check"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_the_site_navigation_names_every_page_once() -> None:
    nav = re.findall(r":\s*([\w-]+\.md)\s*$", (REPO / "mkdocs.yml").read_text(), re.M)
    pages = {p.name for p in DOCS.glob("*.md")}
    assert sorted(nav) == sorted(pages), (set(pages) - set(nav), set(nav) - set(pages))


def test_the_guides_code_is_the_example_files() -> None:
    """The README and the 10-minute page show examples/guide/'s files verbatim (a reader of the
    raw page sees them; the files are what the commands run)."""
    guide = REPO / "examples" / "guide"
    shown = {name: [body for lang, body, _ in blocks(REPO / name)] for name in ("README.md", "docs/your-simulator.md")}
    assert (guide / "mysim.py").read_text() in shown["README.md"]
    assert (guide / "mysim.py").read_text() in shown["docs/your-simulator.md"]
    assert (guide / "mysim-mf.toml").read_text() in shown["docs/your-simulator.md"]
