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
