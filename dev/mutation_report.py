"""The kill rates the documentation shows, written from the mutation runs' records (never retyped).

    python dev/mutation_report.py                      # every record in dev/mutation-records/
    python dev/mutation_report.py dev/mutation-records/pool.jsonl --out -   # one record, to stdout

``dev/mutate.py --record FILE`` appends one JSON line per mutant as its outcome is known. This
script reads those lines and writes ``docs/results/mutation.md`` (which docs/development.md
includes): per module, the mutants the module makes *now*, how many of them have an outcome in
the record, killed / survived, the rate (killed / mutants with an outcome) and the score (the
survivors documented as equivalent in dev/equivalent-mutants.md left out), and whether the
outcomes were recorded on the sources as they are now or on older ones (a module edited since its
run: the figure is the older code's). A run that was stopped shows as partial; the record's
latest outcome of a mutant wins. It runs no test.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "dev" / "mutation-records"
OUT = ROOT / "docs" / "results" / "mutation.md"


def _mutate():
    """dev/mutate.py as a module (dev/ is not a package)."""
    if "mutate" in sys.modules:
        return sys.modules["mutate"]
    spec = importlib.util.spec_from_file_location("mutate", ROOT / "dev" / "mutate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["mutate"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@dataclass
class Row:
    """One module's figures from one record."""
    module: str
    record: str
    made: int  # mutants the module makes now
    outcomes: Counter  # status -> count, over the mutants made now that have an outcome
    documented: int  # survivors named as equivalent
    current: int  # outcomes recorded on the sources as they are now (the rest: on older ones)
    gone: int  # recorded mutants the module no longer makes (it changed since)
    module_current: int = 0  # of the rest, those recorded on this module as it is now (other code older)

    @property
    def run(self) -> int:
        return sum(n for s, n in self.outcomes.items() if s != "invalid")

    @property
    def killed(self) -> int:
        return self.outcomes["killed"] + self.outcomes["timeout"]

    @property
    def survived(self) -> int:
        return self.outcomes["survived"]


def latest(path: Path) -> dict[str, dict]:
    """id -> the last record line for it (lines that are not records are named and skipped)."""
    out: dict[str, dict] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rec = json.loads(line)
            out[rec["id"]] = {"status": rec["status"], "sources": rec["sources"], "module": rec.get("module")}
        except (ValueError, KeyError, TypeError):
            print(f"{path}:{n}: not a record line, skipped", file=sys.stderr)
    return out


def rows(path: Path) -> list[Row]:
    """The figures of every module the record at ``path`` holds outcomes for."""
    mutate = _mutate()
    recs = latest(path)
    sources_now = mutate.source_digest()
    known = mutate.documented()
    modules = sorted({rid.split(":", 1)[0] for rid in recs})
    out = []
    for module in modules:
        if not (ROOT / module).exists():
            print(f"{path}: {module} no longer exists, skipped", file=sys.stderr)
            continue
        made = {m.id for m in mutate.mutants(module)}
        module_now = mutate.module_digest(module)
        mine = {rid: r for rid, r in recs.items() if rid.split(":", 1)[0] == module}
        have = {rid: r for rid, r in mine.items() if rid in made}
        out.append(Row(module=module, record=str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
                       made=len(made), outcomes=Counter(r["status"] for r in have.values()),
                       documented=sum(r["status"] == "survived" and rid in known for rid, r in have.items()),
                       current=sum(r["sources"] == sources_now for r in have.values()),
                       module_current=sum(r["sources"] != sources_now and r["module"] == module_now
                                          for r in have.values()),
                       gone=len(mine) - len(have)))
    return out


def _pct(a: int, b: int) -> str:
    return f"{a}/{b} = {a / b:.1%}" if b else "-"


def _sources(r: Row) -> str:
    """Which sources the row's outcomes were recorded on: all the packages as now, this module as
    now (other modules older), or older."""
    n = sum(r.outcomes.values())
    parts = [(r.current, "as now"), (r.module_current, "module as now"), (n - r.current - r.module_current, "older")]
    present = [(k, name) for k, name in parts if k]
    if len(present) <= 1:
        return present[0][1] if present else "-"
    return ", ".join(f"{k} {name}" for k, name in present)


def markdown(all_rows: list[Row]) -> str:
    lines = ["# Mutation testing: kill rates from the recorded runs", "",
             "Generated by `python dev/mutation_report.py` from the records `dev/mutate.py --record` wrote "
             "(one line per mutant's outcome). *Run* is how many of the mutants the module makes now have "
             "an outcome in the record (fewer than *mutants*: the run was stopped, or the module grew since); "
             "*rate* = killed / run; *score* leaves out the survivors documented as equivalent in "
             "`dev/equivalent-mutants.md`. *Sources*: whether the outcomes were recorded on the packages "
             "as they were when this file was written (*as now*), on this module as it was then but other "
             "modules older (*module as now*: kills reused by `--reuse-killed`), or on older code.", "",
             "| module | mutants | run | killed | survived (documented) | rate | score | sources | record |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in all_rows:
        partial = "" if r.run >= r.made else " (partial)"
        score = _pct(r.killed, r.run - r.documented)
        lines.append(f"| {r.module} | {r.made} | {r.run}{partial} | {r.killed} | {r.survived} ({r.documented}) | "
                     f"{_pct(r.killed, r.run)} | {score} | {_sources(r)} | `{r.record}` |")
    if not all_rows:
        lines.append("| (no record) | | | | | | | | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("records", nargs="*", type=Path, help="record files (default: dev/mutation-records/*.jsonl)")
    p.add_argument("--out", default=str(OUT), help="where to write the table ('-': stdout)")
    args = p.parse_args(argv)
    paths = args.records or sorted(RECORDS.glob("*.jsonl"))
    missing = [str(x) for x in paths if not x.is_file()]
    if missing:
        p.error(f"no such record: {', '.join(missing)}")
    text = markdown([row for path in paths for row in rows(path.resolve())])
    if args.out == "-":
        sys.stdout.write(text)
    else:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
