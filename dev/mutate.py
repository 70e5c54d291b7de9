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

Exit status 0 when every module reaches ``--target`` (default 0.9) and every survivor is
documented, 1 otherwise.
"""
from __future__ import annotations

import argparse
import ast
import copy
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

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"protocol": "mfrl/protocol", "services": "mfrl/services", "learner": "mfrl/learner"}

LEARNER_TESTS = ["tests/test_mf_scenarios.py", "tests/test_switching.py", "tests/test_fidelity_check.py",
                 "tests/test_planner.py", "tests/test_knowledge.py", "tests/test_marginal_update.py",
                 "tests/test_plausibility.py", "tests/test_headline.py", "tests/test_baselines.py",
                 "tests/test_settings.py", "tests/test_search_errors.py"]
# module -> the fast tests that exercise it (no processes), most telling first
MODULES: dict[str, list[str]] = {
    "learner/knowledge.py": LEARNER_TESTS,
    "learner/planner.py": LEARNER_TESTS,
    "learner/mfrl.py": LEARNER_TESTS,
    "learner/plausibility.py": LEARNER_TESTS,
    "learner/results.py": ["tests/test_headline.py", *LEARNER_TESTS],
    "learner/seeding.py": ["tests/test_seeding.py", *LEARNER_TESTS],
    "learner/settings.py": ["tests/test_settings.py", *LEARNER_TESTS],
    "learner/baselines.py": ["tests/test_baselines.py", *LEARNER_TESTS],
    "services/gridworld.py": ["tests/test_gridworld.py", "tests/test_baselines.py"],
    "protocol/messages.py": ["tests/test_protocol.py"],
}
# modules that may appear later (run when present)
OPTIONAL_MODULES: dict[str, list[str]] = {}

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


def _sites(tree: ast.Module):
    """Every (parent, field, index, node) that may be mutated, in a fixed order."""
    out = []

    def visit(node: ast.AST, in_class_body: bool = False) -> None:
        for field, value in ast.iter_fields(node):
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
                visit(child)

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
    """A private copy of the repository laid out as the package ``mfrl`` (plus tests/)."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="mfrl-mutate-"))
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
        (self.dir / "mfrl").mkdir()
        (self.dir / "mfrl" / "__init__.py").write_text("")
        for src, dst in PACKAGES.items():
            shutil.copytree(ROOT / src, self.dir / dst, ignore=ignore)
        shutil.copytree(ROOT / "tests", self.dir / "tests", ignore=ignore)
        shutil.copy(ROOT / "pyproject.toml", self.dir / "pyproject.toml")

    def path(self, module: str) -> Path:
        top, rest = module.split("/", 1)
        return self.dir / PACKAGES[top] / rest

    def run(self, tests: list[str], timeout: float) -> tuple[str, float]:
        """'killed' / 'survived' / 'timeout' for the tests against this copy."""
        env = dict(os.environ, PYTHONPATH=str(self.dir), PYTHONDONTWRITEBYTECODE="1", PYTHONHASHSEED="0")
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--no-header",
               "-o", "addopts=", *[t for t in tests if (self.dir / t).exists()]]
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=self.dir, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return "timeout", time.perf_counter() - start
        return ("survived" if rc == 0 else "killed"), time.perf_counter() - start

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def documented() -> set[str]:
    """Mutant ids listed (in backticks) in dev/equivalent-mutants.md."""
    path = ROOT / "dev" / "equivalent-mutants.md"
    if not path.exists():
        return set()
    return set(re.findall(r"`([^`]+\.py:\d+:[^`]+)`", path.read_text()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("modules", nargs="*", help="modules to mutate (default: every core module)")
    p.add_argument("-j", "--jobs", type=int, default=2, help="parallel workers (default 2)")
    p.add_argument("--target", type=float, default=0.9, help="kill rate each module must reach")
    p.add_argument("--timeout", type=float, default=0.0, help="seconds per mutant (default: 10x the clean run + 20)")
    p.add_argument("--list", action="store_true", help="list the mutants and stop")
    args = p.parse_args(argv)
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

    spaces = [Workspace() for _ in range(max(1, args.jobs))]
    free = list(spaces)
    lock = threading.Lock()
    results: dict[Mutant, str] = {}
    started = time.perf_counter()
    try:
        # every module's tests must pass unmutated, and give the time budget per mutant
        clean = 0.0
        for module in chosen:
            status, seconds = spaces[0].run(all_modules[module], timeout=600)
            if status != "survived":
                print(f"the tests of {module} fail without any mutant: fix them first", file=sys.stderr)
                return 2
            clean = max(clean, seconds)
        timeout = args.timeout or 10 * clean + 20
        print(f"{len(todo)} mutants in {len(chosen)} modules; clean run {clean:.1f} s, timeout {timeout:.0f} s, "
              f"{len(spaces)} workers", flush=True)
        sources = {module: (ROOT / module).read_text() for module in chosen}

        def work(m: Mutant) -> None:
            text = mutated_source(m, sources[m.module])
            if text is None:
                results[m] = "invalid"
                return
            with lock:
                ws = free.pop()
            target = ws.path(m.module)
            try:
                target.write_text(text)
                status, _ = ws.run(all_modules[m.module], timeout)
            finally:
                target.write_text(sources[m.module])
                with lock:
                    free.append(ws)
            results[m] = status
            with lock:
                done = len(results)
                if done % 25 == 0 or done == len(todo):
                    print(f"  {done}/{len(todo)} ({time.perf_counter() - started:.0f} s)", flush=True)

        with ThreadPoolExecutor(len(spaces)) as pool:
            list(pool.map(work, todo))
    finally:
        for ws in spaces:
            ws.close()

    known = documented()
    ok = True
    print(f"\n{'module':28} {'mutants':>7} {'killed':>7} {'rate':>6}  survivors (undocumented)")
    survivors: list[Mutant] = []
    for module in chosen:
        ms = [m for m in todo if m.module == module and results[m] != "invalid"]
        killed = sum(results[m] in ("killed", "timeout") for m in ms)
        alive = [m for m in ms if results[m] == "survived"]
        survivors += alive
        undocumented = [m for m in alive if m.id not in known]
        rate = killed / len(ms) if ms else 1.0
        ok &= rate >= args.target and not undocumented
        print(f"{module:28} {len(ms):7} {killed:7} {rate:6.1%}  {len(alive)} ({len(undocumented)})")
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
