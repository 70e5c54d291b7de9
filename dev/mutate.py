"""Mutation testing of the core modules: how many one-line bugs do the fast tests catch?

Each mutant is one small semantic change to one module (an operator swapped, a constant
moved by one, a `not` removed, a statement or a return value dropped, a slice or range
bound moved by one, min/max or any/all swapped). It is applied to a private copy of the
repository - laid out as the installed package ``mfrl`` and put first on ``PYTHONPATH``,
so the editable install's mapping of protocol/, services/ and learner/ is bypassed and the
working tree is never touched - and the fast tests of that module run against it with
``-x``. A mutant is *killed* when a test fails (or the run times out), *survived* when all
pass. Survivors named in ``dev/equivalent-mutants.md`` (by the id printed here) are
reported as documented; the kill rate counts them as survivors all the same.

    python dev/mutate.py                       # every core module, 2 workers
    python dev/mutate.py learner/mfrl.py -j 1  # one module
    python dev/mutate.py --list learner/planner.py   # list the mutants, run nothing
    python dev/mutate.py protocol/pool.py -j 1 --record dev/pool.jsonl   # stopped? the same again goes on

Per module it prints the rate (killed / mutants) and the score (killed / mutants that are not
documented as equivalent). Exit status 0 when every module's score reaches ``--target``
(default 0.9) and every survivor is documented, 1 otherwise.

``--record FILE`` appends each mutant's outcome to FILE as it is known (one JSON line: id,
outcome, the digest of the tree it ran on, of the packages, and of the mutated module) and
takes the outcomes FILE already holds for the same tree (the packages, tests, examples and
this script, byte for byte): a run that was stopped goes on where it was, and the same command
on the same tree re-runs nothing. With ``--reuse-killed`` it also takes the *killed* outcomes
(where a kill is the mutant's latest outcome there) recorded for the same mutated module (its text and the definitions of this script that make
the mutants, ``MAKER``: the very same mutant) whatever the tests and the other modules were
then: after tests were added, or other modules changed, a re-run costs the survivors and the
mutants not yet run only, so a run that takes hours can go on across commits. A kill taken so
was earned on older code; ``dev/mutation_report.py`` says which outcomes were recorded on the
packages as they are. The summary says how many outcomes were taken, and from what. A run
stopped by SIGINT or SIGTERM prints the summary of what it ran, marked partial.
"""
from __future__ import annotations

import argparse
import ast
import copy
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"protocol": "mfrl/protocol", "services": "mfrl/services", "learner": "mfrl/learner"}

LEARNER_TESTS = ["tests/test_mf_scenarios.py", "tests/test_switching.py", "tests/test_fidelity_check.py",
                 "tests/test_planner.py", "tests/test_knowledge.py", "tests/test_marginal_update.py",
                 "tests/test_plausibility.py", "tests/test_headline.py", "tests/test_settings.py",
                 "tests/test_seeding.py", "tests/test_exploration.py", "tests/test_optimism.py",
                 "tests/test_hf_budget.py", "tests/test_cross_entropy.py", "tests/test_diversity.py",
                 "tests/test_baselines.py", "tests/test_search_errors.py", "tests/test_episodic.py",
                 "tests/test_episodic_trace.py", "tests/test_search_loop.py", "tests/test_paper_golden.py"]
# module -> the fast tests that exercise it (no processes), most telling first
MODULES: dict[str, list[str]] = {
    "learner/knowledge.py": LEARNER_TESTS,
    "learner/planner.py": LEARNER_TESTS,
    "learner/mfrl.py": LEARNER_TESTS,
    "learner/plausibility.py": LEARNER_TESTS,
    "learner/results.py": LEARNER_TESTS,
    "learner/seeding.py": LEARNER_TESTS,
    "learner/settings.py": LEARNER_TESTS,
    "learner/baselines.py": LEARNER_TESTS,
    "learner/episodes.py": LEARNER_TESTS,
    "services/gridworld.py": ["tests/test_gridworld.py", "tests/test_dead_end.py", "tests/test_deterministic.py",
                              "tests/test_baselines.py", "tests/test_paper_golden.py"],
    "protocol/messages.py": ["tests/test_messages.py", "tests/test_protocol.py", "tests/test_deterministic.py"],
    # (issue 20) services of these tests run in this process, on loopback sessions of their own
    "protocol/pool.py": ["tests/test_pool_choice.py", "tests/test_pool_balance.py", "tests/test_bounded.py"],
    "protocol/validation.py": ["tests/test_reply_validation.py", "tests/test_conformance.py"],
    "learner/checkpoint.py": ["tests/test_checkpoint_plain.py", "tests/test_output.py", "tests/test_checkpoint.py"],
    "learner/output.py": ["tests/test_output.py", "tests/test_checkpoint.py"],
    "services/conformance.py": ["tests/test_conformance.py", "tests/test_deterministic.py", "tests/test_gridworld.py",
                                "tests/test_episodic.py", "tests/test_reply_validation.py", "tests/test_crossing.py"],
}
# modules run when present (added after this script was written)
OPTIONAL_MODULES: dict[str, list[str]] = {"learner/exploration.py": LEARNER_TESTS}
# tests left out of every run: they start processes (slow, and not what a mutant of these modules needs)
DESELECT = "not across_the_wire"
FIRST = 6  # a mutant first runs its 6 fastest tests, then (if it survives them) all its tests

BINOP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Mult,
         ast.Mod: ast.FloorDiv, ast.Pow: ast.Mult, ast.LShift: ast.RShift, ast.RShift: ast.LShift,
         ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd, ast.BitXor: ast.BitOr, ast.MatMult: ast.Mult}
CMPOP = {ast.Lt: (ast.LtE, ast.GtE), ast.LtE: (ast.Lt, ast.Gt), ast.Gt: (ast.GtE, ast.LtE),
         ast.GtE: (ast.Gt, ast.Lt), ast.Eq: (ast.NotEq,), ast.NotEq: (ast.Eq,), ast.In: (ast.NotIn,),
         ast.NotIn: (ast.In,), ast.Is: (ast.IsNot,), ast.IsNot: (ast.Is,)}
SWAP_CALLS = {"min": "max", "max": "min", "any": "all", "all": "any"}
SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.FloorDiv: "//", ast.Mod: "%",
          ast.Pow: "**", ast.LShift: "<<", ast.RShift: ">>", ast.BitAnd: "&", ast.BitOr: "|", ast.BitXor: "^",
          ast.MatMult: "@", ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==",
          ast.NotEq: "!=", ast.In: "in", ast.NotIn: "not in", ast.Is: "is", ast.IsNot: "is not",
          ast.And: "and", ast.Or: "or"}


@dataclass(frozen=True)
class Mutant:
    module: str
    site: int  # index of the node in the walk order of ``_sites``
    variant: int  # which of that node's variants
    line: int
    what: str  # e.g. "< -> <="

    @property
    def id(self) -> str:
        return f"{self.module}:{self.line}:{self.what}"


def _is_docstring(node: ast.AST, parent: ast.AST | None) -> bool:
    return (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
            and isinstance(parent, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)))


def _struct_classes(tree: ast.Module) -> set[str]:
    """Classes of the module that derive from msgspec.Struct (their annotations are checked)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and any(
                ast.unparse(b).endswith("Struct") or ast.unparse(b) in names for b in node.bases):
            names.add(node.name)
    return names


def _sites(tree: ast.Module):
    """Every (parent, field, index, node) that may be mutated, in a fixed order."""
    out = []
    structs = _struct_classes(tree)

    def visit(node: ast.AST, struct_body: bool = False) -> None:
        for field, value in ast.iter_fields(node):
            if isinstance(node, ast.AnnAssign) and field == "annotation" and not struct_body:
                continue  # never evaluated (postponed annotations), except by msgspec
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and field in (
                    "returns", "decorator_list"):
                continue  # annotations of signatures and decorators (dataclass flags) are left alone
            if isinstance(node, ast.keyword) and node.arg == "gc":
                continue  # msgspec's gc flag changes memory tracking only
            if _negative_number(node):
                continue  # -1 is one constant: mutated as a whole
            if isinstance(node, ast.arg) and field == "annotation":
                continue
            children = value if isinstance(value, list) else [value]
            for i, child in enumerate(children):
                if not isinstance(child, ast.AST):
                    continue
                if _is_docstring(child, node) or isinstance(child, (ast.Import, ast.ImportFrom, ast.JoinedStr)):
                    continue
                out.append((node, field, i if isinstance(value, list) else None, child))
                visit(child, isinstance(node, ast.ClassDef) and node.name in structs and field == "body")

    visit(tree)
    return out


def _negative_number(node: ast.AST) -> bool:
    return (isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant)
            and type(node.operand.value) in (int, float))


def _number(v: int | float) -> ast.expr:
    return ast.UnaryOp(op=ast.USub(), operand=ast.Constant(value=-v)) if v < 0 else ast.Constant(value=v)


def _const(value) -> ast.Constant:
    return ast.Constant(value=value)


def _variants(node: ast.AST, parent: ast.AST, field: str) -> list[tuple[str, ast.AST | None]]:
    """The mutants of one node: (description, replacement); None replaces a statement with pass."""
    out: list[tuple[str, ast.AST | None]] = []
    if isinstance(node, ast.BinOp) and type(node.op) in BINOP:
        new = copy.copy(node)
        new.op = BINOP[type(node.op)]()
        out.append((f"{SYMBOL[type(node.op)]} -> {SYMBOL[type(new.op)]}", new))
    elif isinstance(node, ast.AugAssign) and type(node.op) in BINOP:
        new = copy.copy(node)
        new.op = BINOP[type(node.op)]()
        out.append((f"{SYMBOL[type(node.op)]}= -> {SYMBOL[type(new.op)]}=", new))
    elif isinstance(node, ast.Compare):
        for k, op in enumerate(node.ops):
            for alt in CMPOP.get(type(op), ()):
                new = copy.copy(node)
                new.ops = list(node.ops)
                new.ops[k] = alt()
                out.append((f"{SYMBOL[type(op)]} -> {SYMBOL[alt]}", new))
    elif isinstance(node, ast.BoolOp):
        new = copy.copy(node)
        new.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        out.append((f"{SYMBOL[type(node.op)]} -> {SYMBOL[type(new.op)]}", new))
    elif _negative_number(node):
        v = -node.operand.value
        for alt in (v + 1, v - 1):
            alt = round(alt, 12)
            out.append((f"{v!r} -> {alt!r}", _number(alt)))
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
        out.append(("drop not" if isinstance(node.op, ast.Not) else "drop unary -", node.operand))
    elif isinstance(node, ast.Constant) and not isinstance(parent, ast.Slice):
        v = node.value
        if isinstance(v, bool):
            out.append((f"{v} -> {not v}", _const(not v)))
        elif isinstance(v, int):
            for alt in ((1,) if v == 0 else (0, 2) if v == 1 else (v + 1, v - 1)):
                out.append((f"{v} -> {alt}", _const(alt)))
        elif isinstance(v, float):
            for alt in ((1.0,) if v == 0.0 else (0.0, 2.0) if v == 1.0 else (round(v + 1.0, 12), round(v - 1.0, 12))):
                out.append((f"{v!r} -> {alt!r}", _number(alt)))
    elif isinstance(node, ast.Slice):
        for name in ("lower", "upper"):
            bound = getattr(node, name)
            if bound is None:
                continue
            for op, sign in ((ast.Add, "+"), (ast.Sub, "-")):
                new = copy.copy(node)
                setattr(new, name, ast.BinOp(left=bound, op=op(), right=_const(1)))
                out.append((f"slice {name} {sign} 1", new))
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        name = node.func.id
        if name in SWAP_CALLS:
            new = copy.copy(node)
            new.func = ast.Name(id=SWAP_CALLS[name], ctx=ast.Load())
            out.append((f"{name} -> {SWAP_CALLS[name]}", new))
        elif name == "range" and node.args:
            stop = -1 if len(node.args) > 1 else 0
            for op, sign in ((ast.Add, "+"), (ast.Sub, "-")):
                new = copy.copy(node)
                new.args = list(node.args)
                new.args[stop] = ast.BinOp(left=node.args[stop], op=op(), right=_const(1))
                out.append((f"range stop {sign} 1", new))
    if isinstance(node, ast.Break):
        out.append(("break -> continue", ast.Continue()))
    elif isinstance(node, ast.Continue):
        out.append(("continue -> break", ast.Break()))
    elif isinstance(node, ast.Return) and node.value is not None and not (
            isinstance(node.value, ast.Constant) and node.value.value is None):
        out.append(("return None", ast.Return(value=None)))
    elif isinstance(node, (ast.Expr, ast.Assign, ast.AugAssign, ast.Raise)) and field in ("body", "orelse", "finalbody"):
        if not isinstance(parent, (ast.Module, ast.ClassDef)):
            out.append(("drop statement", None))
    elif isinstance(node, ast.AnnAssign) and field == "body" and not isinstance(parent, (ast.Module, ast.ClassDef)):
        out.append(("drop statement", None))
    return out


def mutants(module: str) -> list[Mutant]:
    tree = ast.parse((ROOT / module).read_text())
    found, seen = [], {}
    for site, (parent, field, _, node) in enumerate(_sites(tree)):
        for variant, (what, _) in enumerate(_variants(node, parent, field)):
            line = getattr(node, "lineno", getattr(parent, "lineno", 0))
            n = seen[line, what] = seen.get((line, what), 0) + 1
            found.append(Mutant(module, site, variant, line, what if n == 1 else f"{what} #{n}"))
    return found


def mutated_source(m: Mutant, source: str) -> str | None:
    """The module's text with mutant ``m`` applied (None if it does not compile)."""
    tree = ast.parse(source)
    parent, field, index, node = _sites(tree)[m.site]
    _, new = _variants(node, parent, field)[m.variant]
    if new is None:
        new = ast.Pass()
    ast.copy_location(new, node)
    if index is None:
        setattr(parent, field, new)
    else:
        getattr(parent, field)[index] = new
    ast.fix_missing_locations(tree)
    text = ast.unparse(tree)
    try:
        compile(text, m.module, "exec")
    except SyntaxError:
        return None
    return text


class Workspace:
    """A private copy of the repository laid out as the package ``mfrl`` (plus tests/), and a
    worker process serving it: it has imported pytest and numpy once, and forks a child per
    test run, so a mutant costs a fork and its tests, not an interpreter start."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="mfrl-mutate-"))
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
        (self.dir / "mfrl").mkdir()
        (self.dir / "mfrl" / "__init__.py").write_text("")
        for src, dst in PACKAGES.items():
            shutil.copytree(ROOT / src, self.dir / dst, ignore=ignore)
        shutil.copytree(ROOT / "tests", self.dir / "tests", ignore=ignore)
        shutil.copytree(ROOT / "examples", self.dir / "examples", ignore=ignore)  # campaign configs tests run
        shutil.copy(ROOT / "pyproject.toml", self.dir / "pyproject.toml")
        env = dict(os.environ, PYTHONPATH=str(self.dir), PYTHONDONTWRITEBYTECODE="1", PYTHONHASHSEED="0",
                   OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker"], cwd=self.dir,
                                     env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     start_new_session=True)

    def path(self, module: str) -> Path:
        top, rest = module.split("/", 1)
        return self.dir / PACKAGES[top] / rest

    def run(self, args: list[str], timeout: float, trace: str = "") -> tuple[str, float]:
        """'killed' / 'survived' / 'timeout' for pytest ``args`` against this copy."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps({"args": args, "timeout": timeout, "trace": trace}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the mutation worker died")
        reply = json.loads(line)
        return reply["status"], reply["seconds"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()  # the worker kills the child running a mutant's tests (its own session)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                pass
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        shutil.rmtree(self.dir, ignore_errors=True)


class _LineTrace:
    """A pytest plugin recording, per test, the lines of the core modules it executes."""

    def __init__(self, files: dict[str, str]) -> None:
        self.files = files  # absolute path in the copy -> module name
        self.lines: dict[str, set[tuple[str, int]]] = {"<collect>": set()}
        self.current = self.lines["<collect>"]
        self.seconds: dict[str, float] = {}

    def _global(self, frame, event, arg):
        module = self.files.get(frame.f_code.co_filename)
        if module is None:
            return None
        self.current.add((module, frame.f_lineno))

        def local(frame, event, arg):
            self.current.add((module, frame.f_lineno))
            return local
        return local

    def start(self) -> None:
        sys.settrace(self._global)  # this thread only: tracing every thread slows the services the
        # timing tests start enough to fail them; what runs on other threads only is caught below

    def pytest_runtest_setup(self, item) -> None:
        self.current = self.lines.setdefault(item.nodeid, set())

    def pytest_runtest_teardown(self, item) -> None:
        self.current = self.lines["<collect>"]

    def pytest_runtest_logreport(self, report) -> None:
        self.seconds[report.nodeid] = self.seconds.get(report.nodeid, 0.0) + report.duration


def _worker() -> int:
    """Serve test runs: one JSON request per line on stdin, one JSON reply per line on stdout."""
    import msgpack  # noqa: F401  (imported once, shared by every forked run; nothing of mfrl is)
    import msgspec  # noqa: F401
    import numpy  # noqa: F401
    import pytest
    import zenoh  # noqa: F401  (no session is opened here: forking stays safe)
    sys.path.insert(0, os.getcwd())
    running: list[int] = []  # the child running a test run, if any

    def stop(*_: object) -> None:  # the child is in a session of its own: the worker's group misses it
        for child in running:
            try:
                os.killpg(child, signal.SIGKILL)
            except ProcessLookupError:
                pass
        os._exit(143)
    signal.signal(signal.SIGTERM, stop)
    for line in sys.stdin:
        req = json.loads(line)
        start = time.perf_counter()
        pid = os.fork()
        if pid == 0:  # the child: run pytest, exit with its code
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.setsid()
            signal.alarm(max(1, int(req["timeout"])))
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            plugins = []
            if req["trace"]:
                files = {str(Path(os.getcwd()) / PACKAGES[m.split("/", 1)[0]] / m.split("/", 1)[1]): m
                         for m in (*MODULES, *OPTIONAL_MODULES)}
                tracer = _LineTrace(files)
                plugins.append(tracer)
                tracer.start()
            code = pytest.main(["-x", "-q", "-p", "no:cacheprovider", "--no-header", "-o", "addopts=", "-k", DESELECT,
                                *req["args"]], plugins=plugins)
            if req["trace"]:
                sys.settrace(None)
                Path(req["trace"]).write_text(json.dumps({"lines": {k: sorted(v) for k, v in tracer.lines.items()},
                                                          "seconds": tracer.seconds}))
            os._exit(int(code))
        running.append(pid)
        _, status = os.waitpid(pid, 0)
        running.clear()
        seconds = time.perf_counter() - start
        if os.WIFSIGNALED(status):
            result = "timeout" if os.WTERMSIG(status) == signal.SIGALRM else "killed"
        else:
            result = "survived" if os.WEXITSTATUS(status) == 0 else "killed"
        print(json.dumps({"status": result, "seconds": seconds}), flush=True)
    return 0


def tree_digest(parts: list[str]) -> str:
    """SHA-256 of the files a mutant's outcome depends on: every file under ``parts`` (folders
    or files of the repository, caches left out), by relative path and content."""
    h = hashlib.sha256()
    for part in sorted(parts):
        top = ROOT / part
        files = [top] if top.is_file() else sorted(f for f in top.rglob("*") if f.is_file()
                                                   and "__pycache__" not in f.parts and f.suffix != ".pyc")
        for f in files:
            h.update(str(f.relative_to(ROOT)).encode() + b"\0" + hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


SOURCES = [*PACKAGES, "dev/mutate.py"]
TREE = [*SOURCES, "tests", "examples", "pyproject.toml"]  # what a mutant's outcome depends on
# the definitions of this script that make the mutants (which changes, applied how): with the
# packages, what a mutant is made from; the rest of the script (which tests run, how) leaves a
# kill a kill
MAKER = ("BINOP", "CMPOP", "SWAP_CALLS", "Mutant", "_is_docstring", "_struct_classes", "_sites", "_negative_number",
         "_number", "_const", "_variants", "mutants", "mutated_source")


def _maker_segments() -> dict[str, str]:
    """The text of each of this script's ``MAKER`` definitions."""
    script = (ROOT / "dev" / "mutate.py").read_text()
    found: dict[str, str] = {}
    for node in ast.parse(script).body:
        names = ([t.id for t in node.targets if isinstance(t, ast.Name)] if isinstance(node, ast.Assign)
                 else [node.name] if isinstance(node, (ast.FunctionDef, ast.ClassDef)) else [])
        for name in names:
            if name in MAKER:
                found[name] = ast.get_source_segment(script, node) or ""
    missing = sorted(set(MAKER) - set(found))
    if missing:
        raise RuntimeError(f"dev/mutate.py: MAKER names {missing}, which it does not define")
    return found


def _with_maker(h: Any) -> str:
    """The hex digest of ``h`` (a SHA-256 under way) after the ``MAKER`` definitions."""
    found = _maker_segments()
    for name in MAKER:
        h.update(name.encode() + b"\0" + found[name].encode() + b"\0")
    return h.hexdigest()


def source_digest() -> str:
    """SHA-256 of the packages and this script's ``MAKER`` definitions (by text): outcomes
    recorded with it were earned on the code as it is (the report's "as now")."""
    return _with_maker(hashlib.sha256(tree_digest(list(PACKAGES)).encode()))


def module_digest(module: str) -> str:
    """SHA-256 of what one module's mutants are made from: its path and text and this script's
    ``MAKER`` definitions - the same digest means the very same mutants, so a kill recorded with
    it is usable with ``--reuse-killed`` whatever else changed."""
    h = hashlib.sha256(module.encode() + b"\0" + hashlib.sha256((ROOT / module).read_bytes()).digest())
    return _with_maker(h)


def recorded(path: Path, tree: str, sources: str, reuse_killed: bool,
             modules: dict[str, str] | None = None) -> dict[str, tuple[str, str]]:
    """Outcomes in the record at ``path`` that hold for this tree: id -> (outcome, why taken).
    ``modules``: module -> its ``module_digest`` now (a kill of the same module is reused)."""
    out: dict[str, tuple[str, str]] = {}
    reusable: dict[str, tuple[str, str]] = {}  # id -> its latest outcome of the same sources or module
    if not path.exists():
        return out
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rec = json.loads(line)
            rid, status, rtree, rsources = rec["id"], rec["status"], rec["tree"], rec["sources"]
        except (ValueError, KeyError, TypeError):
            print(f"{path}:{n}: not a record line, ignored", file=sys.stderr)
            continue
        module_then = rec.get("module")  # older records have none
        same_module = module_then is not None and (modules or {}).get(rid.split(":", 1)[0]) == module_then
        if rtree == tree:
            out[rid] = (status, "same tree")
        elif reuse_killed and (rsources == sources or same_module):
            reusable[rid] = (status, "killed, same sources" if rsources == sources else "killed, same module")
    # a kill is reused only if it is the mutant's latest outcome on that code: a later survival
    # (a test since removed, or one that caught it by timing) is run again, not outvoted
    for rid, (status, why) in reusable.items():
        if rid not in out and status in ("killed", "timeout"):
            out[rid] = (status, why)
    return out


def documented() -> set[str]:
    """Mutant ids listed (in backticks) in dev/equivalent-mutants.md as equivalent: those named
    under its "Not shown equivalent" heading are known survivors, never left out of a score."""
    path = ROOT / "dev" / "equivalent-mutants.md"
    if not path.exists():
        return set()
    text = re.split(r"^## Not shown equivalent", path.read_text(), maxsplit=1, flags=re.M)[0]
    return set(re.findall(r"`([^`]+\.py:\d+:[^`]+)`", text))


def _statement_lines(module: str) -> dict[int, tuple[int, int]]:
    """For each line, the line span of the innermost statement starting or containing it."""
    tree = ast.parse((ROOT / module).read_text())
    spans: dict[int, tuple[int, int]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.stmt) and not isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.If, ast.For,
                                                                 ast.While, ast.Try, ast.With)):
            for line in range(node.lineno, (node.end_lineno or node.lineno) + 1):
                old = spans.get(line)
                if old is None or old[1] - old[0] > (node.end_lineno or node.lineno) - node.lineno:
                    spans[line] = (node.lineno, node.end_lineno or node.lineno)
    return spans


class _Nothing(Exception):
    """Nothing is left to run."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("modules", nargs="*", help="modules to mutate (default: every core module)")
    p.add_argument("-j", "--jobs", type=int, default=2, help="parallel workers (default 2)")
    p.add_argument("--target", type=float, default=0.9, help="kill rate each module must reach")
    p.add_argument("--timeout", type=float, default=0.0, help="seconds per mutant (default: 3x its tests' traced time + 15)")
    p.add_argument("--list", action="store_true", help="list the mutants and stop")
    p.add_argument("--record", type=Path, metavar="FILE",
                   help="append each outcome to FILE (JSON lines); take those it holds for the same tree")
    p.add_argument("--reuse-killed", action="store_true",
                   help="with --record: also take killed outcomes recorded for the same sources (tests since added)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return _worker()
    all_modules = dict(MODULES, **{k: v for k, v in OPTIONAL_MODULES.items() if (ROOT / k).exists()})
    chosen = args.modules or list(all_modules)
    unknown = [m for m in chosen if m not in all_modules]
    if unknown:
        p.error(f"not a core module: {', '.join(unknown)} (choose from {', '.join(all_modules)})")

    todo = [m for module in chosen for m in mutants(module)]
    if args.list:
        for m in todo:
            print(m.id)
        print(f"{len(todo)} mutants")
        return 0
    if args.reuse_killed and not args.record:
        p.error("--reuse-killed needs --record FILE")
    tree, sources_made_from = tree_digest(TREE), source_digest()
    module_sources = {module: module_digest(module) for module in chosen}
    taken = recorded(args.record, tree, sources_made_from, args.reuse_killed, module_sources) if args.record else {}
    record_file = args.record.open("a") if args.record else None

    results: dict[Mutant, str] = {m: taken[m.id][0] for m in todo if m.id in taken}
    if results:
        why: dict[str, int] = {}
        for m in results:
            why[taken[m.id][1]] = why.get(taken[m.id][1], 0) + 1
        print(f"outcomes taken from {args.record}: " + ", ".join(f"{n} ({w})" for w, n in sorted(why.items())),
              flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # clean up the copies when stopped
    stopped: BaseException | None = None
    started = time.perf_counter()
    spaces = [Workspace() for _ in range(max(1, args.jobs))] if len(results) < len(todo) else []
    free = list(spaces)
    lock = threading.Lock()
    try:
        if not spaces:
            raise _Nothing  # every outcome is taken from the record
        # every module's tests must pass unmutated; the same run records which lines each test runs
        tests = sorted({t for module in chosen for t in all_modules[module] if (ROOT / t).exists()})
        trace = spaces[0].dir / "lines.json"
        status, clean = spaces[0].run(tests, timeout=1800, trace=str(trace))
        if status != "survived":
            print("the tests fail without any mutant: fix them first", file=sys.stderr)
            return 2
        traced = json.loads(trace.read_text())
        lines = {k: {(m, n) for m, n in v} for k, v in traced["lines"].items()}
        at_import = lines.pop("<collect>")
        seconds = traced["seconds"]  # per test, traced (slower than a plain run)
        print(f"{len(todo)} mutants in {len(chosen)} modules; clean traced run {clean:.1f} s, {len(spaces)} workers",
              flush=True)

        def budget(tests: list[str]) -> float:
            """Seconds a mutant's run may take: 3x what its tests took traced, plus start-up (or --timeout)."""
            if args.timeout:
                return args.timeout
            return 3 * sum(t for k, t in seconds.items() if any(k == x or k.startswith(x + "::") for x in tests)) + 15
        sources = {module: (ROOT / module).read_text() for module in chosen}
        spans = {module: _statement_lines(module) for module in chosen}

        def selected(m: Mutant) -> list[str]:
            """The tests that run the mutated statement, fastest first (-x stops early); all of the
            module's when it runs at import, or when no test's trace shows it: the tracer follows the
            test's own thread only (Zenoh's callbacks, the services and executors tests start run
            on others), so a line no trace shows is never taken for one no test runs."""
            lo, hi = spans[m.module].get(m.line, (m.line, m.line))
            where = {(m.module, n) for n in range(lo, hi + 1)}
            files = [t for t in all_modules[m.module] if (ROOT / t).exists()]
            if where & at_import:
                return files
            order = {f: i for i, f in enumerate(files)}
            ids = [t for t, ls in lines.items() if where & ls and t.split("::")[0] in order]
            return sorted(ids, key=lambda t: seconds.get(t, 0.0)) or files

        def note(m: Mutant, status: str) -> None:
            with lock:
                results[m] = status
                if record_file is not None:
                    record_file.write(json.dumps({"id": m.id, "status": status, "tree": tree,
                                                  "sources": sources_made_from,
                                                  "module": module_sources[m.module]}) + "\n")
                    record_file.flush()
                done = len(results)
                if done % 100 == 0:
                    print(f"  {done}/{len(todo)} ({time.perf_counter() - started:.0f} s)", flush=True)

        def work(m: Mutant) -> None:
            text = mutated_source(m, sources[m.module])
            if text is None:
                note(m, "invalid")
                return
            chosen_tests = selected(m)
            with lock:
                ws = free.pop()
            target = ws.path(m.module)
            try:
                target.write_text(text)
                # the few fastest tests first (collecting fewer files); all of them only if it survives
                status, _ = ws.run(chosen_tests[:FIRST], budget(chosen_tests[:FIRST]))
                if status == "survived" and len(chosen_tests) > FIRST:
                    status, _ = ws.run(chosen_tests, budget(chosen_tests))
            finally:
                target.write_text(sources[m.module])
                with lock:
                    free.append(ws)
            note(m, status)

        pool = ThreadPoolExecutor(len(spaces))
        try:
            list(pool.map(work, [m for m in todo if m not in results]))
        finally:
            pool.shutdown(wait=False, cancel_futures=True)  # stopped: the queued mutants are not run
    except _Nothing:
        pass
    except (KeyboardInterrupt, SystemExit) as stop:
        stopped = stop
    finally:
        for ws in spaces:
            ws.close()
        if record_file is not None:
            record_file.close()

    if stopped is not None and not results:
        raise stopped
    todo = [m for m in todo if m in results]
    if stopped is not None:
        print(f"\nstopped: the summary is partial ({len(todo)} mutants had an outcome)")
    known = documented()
    ok = stopped is None
    # rate: killed / mutants; score: killed / (mutants - survivors documented as equivalent)
    print(f"\n{'module':28} {'mutants':>7} {'killed':>7} {'rate':>6} {'score':>6}  survivors (undocumented)")
    survivors: list[Mutant] = []
    for module in chosen:
        ms = [m for m in todo if m.module == module and results[m] != "invalid"]
        killed = sum(results[m] in ("killed", "timeout") for m in ms)
        alive = [m for m in ms if results[m] == "survived"]
        survivors += alive
        undocumented = [m for m in alive if m.id not in known]
        rate = killed / len(ms) if ms else 1.0
        score = killed / max(1, len(ms) - (len(alive) - len(undocumented)))
        ok &= score >= args.target and not undocumented
        print(f"{module:28} {len(ms):7} {killed:7} {rate:6.1%} {score:6.1%}  {len(alive)} ({len(undocumented)})")
    total = [m for m in todo if results[m] != "invalid"]
    killed = sum(results[m] in ("killed", "timeout") for m in total)
    print(f"{'total':28} {len(total):7} {killed:7} {killed / max(1, len(total)):6.1%}")
    print(f"{time.perf_counter() - started:.0f} s with {len(spaces)} workers")
    if survivors:
        print("\nsurvivors (* = not in dev/equivalent-mutants.md):")
        for m in survivors:
            print(f"  {'*' if m.id not in known else ' '} {m.id}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
