"""dev/mutate.py's record: which recorded outcomes a run may take, and the digests they are keyed by.

A run of the mutation script can take an hour per module on the shared machine; ``--record``
lets a stopped run go on, and ``--reuse-killed`` lets a re-run after added tests cost only the
survivors. Taking an outcome that does not hold for the tree at hand would report a figure
the code never earned, so these rules are pinned here.
"""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from procs import REPO

spec = importlib.util.spec_from_file_location("mutate", REPO / "dev" / "mutate.py")
mutate = importlib.util.module_from_spec(spec)
sys.modules["mutate"] = mutate  # dataclasses look their module up
spec.loader.exec_module(mutate)


def write(path: Path, *records: dict | str) -> Path:
    path.write_text("".join((r if isinstance(r, str) else json.dumps(r)) + "\n" for r in records))
    return path


def rec(id: str, status: str, tree: str = "T", sources: str = "S") -> dict:
    return {"id": id, "status": status, "tree": tree, "sources": sources}


def test_only_outcomes_of_the_same_tree_are_taken(tmp_path):
    path = write(tmp_path / "r.jsonl", rec("a", "killed"), rec("b", "survived"), rec("c", "killed", tree="old"),
                 rec("d", "survived", tree="old"), rec("e", "killed", tree="old", sources="other"))
    assert mutate.recorded(path, "T", "S", reuse_killed=False) == {"a": ("killed", "same tree"),
                                                                   "b": ("survived", "same tree")}


def test_reuse_killed_takes_kills_of_the_same_sources_never_survivors_or_other_sources(tmp_path):
    path = write(tmp_path / "r.jsonl", rec("c", "killed", tree="old"), rec("t", "timeout", tree="old"),
                 rec("d", "survived", tree="old"), rec("e", "killed", tree="old", sources="other"),
                 rec("i", "invalid", tree="old"))
    assert mutate.recorded(path, "T", "S", reuse_killed=True) == {"c": ("killed", "killed, same sources"),
                                                                  "t": ("timeout", "killed, same sources")}


def test_reuse_killed_takes_kills_of_the_same_module_whatever_else_changed(tmp_path):
    """A kill recorded for the same mutated module (the very same mutant) is reused across commits
    of other modules; a survivor never is, nor a kill of another version of the module, nor one
    whose record does not say which module version it was (older records)."""
    m = {"pkg/a.py": "A1", "pkg/b.py": "B1"}
    path = write(tmp_path / "r.jsonl",
                 {**rec("pkg/a.py:1:x", "killed", tree="old", sources="old"), "module": "A1"},
                 {**rec("pkg/a.py:2:x", "survived", tree="old", sources="old"), "module": "A1"},
                 {**rec("pkg/a.py:3:x", "timeout", tree="old", sources="old"), "module": "A0"},
                 rec("pkg/a.py:4:x", "killed", tree="old", sources="old"),
                 {**rec("pkg/b.py:1:x", "killed", tree="old", sources="old"), "module": "A1"})
    assert mutate.recorded(path, "T", "S", reuse_killed=True, modules=m) == {"pkg/a.py:1:x": ("killed", "killed, same module")}
    assert mutate.recorded(path, "T", "S", reuse_killed=False, modules=m) == {}
    # a later survival on the same code is the mutant's outcome: the older kill is not reused
    path = write(tmp_path / "s.jsonl", {**rec("pkg/a.py:1:x", "killed", tree="old", sources="old"), "module": "A1"},
                 {**rec("pkg/a.py:1:x", "survived", tree="older", sources="old2"), "module": "A1"},
                 rec("pkg/a.py:2:x", "killed", tree="old"), rec("pkg/a.py:2:x", "survived", tree="old2"))
    assert mutate.recorded(path, "T", "S", reuse_killed=True, modules=m) == {}


def test_the_module_digest_follows_the_module_and_how_mutants_are_made_only(tmp_path, monkeypatch):
    (tmp_path / "dev").mkdir()
    script = (REPO / "dev" / "mutate.py").read_text()
    (tmp_path / "dev" / "mutate.py").write_text(script)
    (tmp_path / "learner").mkdir()
    (tmp_path / "learner" / "a.py").write_text("x = 1\n")
    (tmp_path / "learner" / "b.py").write_text("y = 1\n")
    monkeypatch.setattr(mutate, "ROOT", tmp_path)
    first = mutate.module_digest("learner/a.py")
    assert len(first) == 64 and first != mutate.module_digest("learner/b.py")
    (tmp_path / "learner" / "b.py").write_text("y = 2\n")
    assert mutate.module_digest("learner/a.py") == first  # another module
    (tmp_path / "dev" / "mutate.py").write_text(script.replace("FIRST = 6", "FIRST = 7"))
    assert mutate.module_digest("learner/a.py") == first  # how tests are chosen
    (tmp_path / "dev" / "mutate.py").write_text(script.replace('"min": "max"', '"min": "sum"'))
    assert mutate.module_digest("learner/a.py") != first  # an operator
    (tmp_path / "dev" / "mutate.py").write_text(script)
    (tmp_path / "learner" / "a.py").write_text("x = 2\n")
    assert mutate.module_digest("learner/a.py") != first  # the module


def test_an_outcome_of_this_tree_wins_over_an_older_kill(tmp_path):
    path = write(tmp_path / "r.jsonl", rec("a", "killed", tree="old"), rec("a", "survived"))
    assert mutate.recorded(path, "T", "S", reuse_killed=True) == {"a": ("survived", "same tree")}
    path = write(tmp_path / "r.jsonl", rec("a", "survived"), rec("a", "killed", tree="old"))
    assert mutate.recorded(path, "T", "S", reuse_killed=True) == {"a": ("survived", "same tree")}


def test_a_line_that_is_not_a_record_is_named_and_skipped(tmp_path, capsys):
    path = write(tmp_path / "r.jsonl", "{not json", json.dumps({"id": "x"}), rec("a", "killed"))
    assert mutate.recorded(path, "T", "S", reuse_killed=False) == {"a": ("killed", "same tree")}
    err = capsys.readouterr().err
    assert "r.jsonl:1: not a record line" in err and "r.jsonl:2: not a record line" in err
    assert mutate.recorded(tmp_path / "missing.jsonl", "T", "S", reuse_killed=True) == {}


def test_the_digest_follows_content_and_names_and_ignores_caches(tmp_path, monkeypatch):
    monkeypatch.setattr(mutate, "ROOT", tmp_path)
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "top.toml").write_text("[a]\n")
    first = mutate.tree_digest(["pkg", "top.toml"])
    assert mutate.tree_digest(["top.toml", "pkg"]) == first  # the order parts are named in does not count
    (tmp_path / "pkg" / "__pycache__").mkdir()
    (tmp_path / "pkg" / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0")
    (tmp_path / "pkg" / "b.pyc").write_bytes(b"\0")
    assert mutate.tree_digest(["pkg", "top.toml"]) == first
    (tmp_path / "pkg" / "a.py").write_text("x = 2\n")
    changed = mutate.tree_digest(["pkg", "top.toml"])
    assert changed != first
    (tmp_path / "pkg" / "a.py").rename(tmp_path / "pkg" / "c.py")  # same bytes, another name
    assert mutate.tree_digest(["pkg", "top.toml"]) not in (first, changed)
    assert mutate.tree_digest(["pkg"]) != mutate.tree_digest(["pkg", "top.toml"])


def test_reuse_killed_needs_a_record(capsys):
    with pytest.raises(SystemExit) as e:
        mutate.main(["protocol/pool.py", "--reuse-killed"])
    assert e.value.code == 2 and "--reuse-killed needs --record FILE" in capsys.readouterr().err


def test_the_sources_digest_follows_how_mutants_are_made_not_how_tests_are_chosen(tmp_path, monkeypatch):
    """A kill stays a kill when only the choosing or running of tests changes (``--reuse-killed``
    takes it); a change of the packages or of an operator makes other mutants (it does not)."""
    (tmp_path / "dev").mkdir()
    script = (REPO / "dev" / "mutate.py").read_text()
    (tmp_path / "dev" / "mutate.py").write_text(script)
    for folder in mutate.PACKAGES:
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "m.py").write_text("x = 1\n")
    monkeypatch.setattr(mutate, "ROOT", tmp_path)
    first = mutate.source_digest()
    assert len(first) == 64 and mutate.source_digest() == first
    (tmp_path / "dev" / "mutate.py").write_text(script.replace("FIRST = 6", "FIRST = 7"))
    assert mutate.source_digest() == first  # how many tests run first: not how a mutant is made
    (tmp_path / "dev" / "mutate.py").write_text(script.replace('"min": "max"', '"min": "sum"'))
    assert mutate.source_digest() != first  # an operator
    (tmp_path / "dev" / "mutate.py").write_text(script)
    (tmp_path / "protocol" / "m.py").write_text("x = 2\n")
    assert mutate.source_digest() != first  # a package
    (tmp_path / "protocol" / "m.py").write_text("x = 1\n")
    (tmp_path / "dev" / "mutate.py").write_text(script.replace("def mutated_source(", "def mutated_text("))
    with pytest.raises(RuntimeError, match=r"MAKER names \['mutated_source'\]"):
        mutate.source_digest()



def test_only_survivors_documented_as_equivalent_leave_the_score(tmp_path, monkeypatch):
    (tmp_path / "dev").mkdir()
    (tmp_path / "dev" / "equivalent-mutants.md").write_text(
        "## Equivalent\n\n- `a/b.py:3:< -> <=`: why.\n\n## Not shown equivalent (a test could kill them)\n\n"
        "- `a/b.py:9:drop statement`: a timing test would.\n")
    monkeypatch.setattr(mutate, "ROOT", tmp_path)
    assert mutate.documented() == {"a/b.py:3:< -> <="}
    assert {"learner/checkpoint.py:110:drop statement", "protocol/pool.py:61:0.0 -> 1.0"} <= (
        monkeypatch.undo() or mutate.documented())
    assert "protocol/pool.py:157:0 -> 1" not in mutate.documented()  # named, but not shown equivalent


def _report():
    spec = importlib.util.spec_from_file_location("mutation_report", REPO / "dev" / "mutation_report.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["mutation_report"] = module
    spec.loader.exec_module(module)
    return module


def test_the_report_tables_the_latest_outcome_of_the_mutants_a_module_makes_now(tmp_path, capsys):
    report = _report()
    made = [m.id for m in mutate.mutants("learner/seeding.py")]
    documented = sorted(mutate.documented())
    sources = mutate.source_digest()
    lines = [rec(made[0], "survived", sources=sources), rec(made[0], "killed", sources=sources),  # the later wins
             rec(made[1], "timeout", sources=sources), rec(made[2], "survived", sources=sources),
             rec(made[3], "invalid", sources=sources), rec("learner/seeding.py:99999:gone", "killed", sources=sources),
             "{not json"]
    row, = report.rows(write(tmp_path / "r.jsonl", *lines))
    assert (row.module, row.made, row.run, row.killed, row.survived, row.documented, row.gone, row.current) == \
        ("learner/seeding.py", len(made), 3, 2, 1, int(made[2] in documented), 1, 4)
    assert "r.jsonl:7: not a record line" in capsys.readouterr().err
    text = report.markdown([row])
    assert f"| learner/seeding.py | {len(made)} | 3 (partial) | 2 | 1 (0) | 2/3 = 66.7% | 2/3 = 66.7% | as now |" in text
    # outcomes recorded on other sources are marked older; a documented survivor leaves the score
    doc = next(d for d in documented if d.startswith("learner/")
               and d in {m.id for m in mutate.mutants(d.split(":", 1)[0])})
    module = doc.split(":", 1)[0]
    row, = report.rows(write(tmp_path / "o.jsonl", rec(doc, "survived", sources="older"),
                             *[rec(m.id, "killed", sources="older") for m in mutate.mutants(module) if m.id != doc]))
    assert row.current == 0 and row.run == row.made and row.documented == 1
    assert f"| {row.made - 1} | 1 (1) | " in report.markdown([row]) and "| 100.0% | older |" not in report.markdown([row])
    assert f"{row.made - 1}/{row.made - 1} = 100.0% | older |" in report.markdown([row])
    # outcomes of both: counted apart
    row, = report.rows(write(tmp_path / "m.jsonl", rec(made[0], "killed", sources="older"),
                             rec(made[1], "killed", sources=sources)))
    assert row.current == 1 and "| 1 as now, 1 older |" in report.markdown([row])
    # a kill recorded on this module as it is, other modules older: apart from both
    here = mutate.module_digest("learner/seeding.py")
    row, = report.rows(write(tmp_path / "k.jsonl", {**rec(made[0], "killed", sources="older"), "module": here},
                             {**rec(made[1], "killed", sources="older"), "module": "other"},
                             {**rec(made[2], "killed", sources=sources), "module": here}))
    assert (row.current, row.module_current) == (1, 1)
    assert "| 1 as now, 1 module as now, 1 older |" in report.markdown([row])
    row, = report.rows(write(tmp_path / "j.jsonl", {**rec(made[0], "killed", sources="older"), "module": here}))
    assert "| module as now |" in report.markdown([row])
