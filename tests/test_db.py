"""The results database: schema, round trip, transactional writes, CSV export."""
import csv
import json
import sqlite3

import pytest

from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.config import parse_config
from mfrl.learner.study.db import SCHEMA_VERSION, TABLES, DatabaseError, StudyDB, TrialRow

FIDS = [{"name": "low", "simulator": "gridworld", "options": {"fidelity": "low"}},
        {"name": "high", "simulator": "gridworld", "options": {"fidelity": "high"}}]


def search(algorithm="mf", iterations=120, seed=2):
    cfg = parse_config({"algorithm": algorithm, "iterations": iterations, "seed": seed,
                        "initial_state": [0, 0, 3, 0], "learner": {"r_inc": 1.0}, "fidelities": FIDS})
    return run_campaign(cfg, build_simulators(cfg))


def timeless(result):
    d = result.comparable()
    d.pop("config"), d.pop("versions")
    return d


def new_study(db, name="s", trials=(("mf/r_inc=1/0", "mf", 1.0, 0), ("sf/r_inc=1/0", "sf", 1.0, 0))):
    sid, created = db.get_or_create_study(name, {"study": {"name": name}}, f"hash-{name}", 7, {"numpy": "x"})
    db.ensure_trials(sid, [TrialRow(k, a, r, i, (0, 0, 3, 0), 2) for k, a, r, i in trials])
    return sid, created


def test_schema_is_created_once_with_its_version_and_tables(tmp_path):
    path = tmp_path / "r.sqlite"
    StudyDB(path).close()
    with StudyDB(path) as db:  # reopening an existing database is fine
        names = {r[0] for r in db.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        assert set(TABLES) | {"meta"} <= names
        assert db.conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0] == str(SCHEMA_VERSION)
        assert db.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        trial_cols = {r[1] for r in db.conn.execute("PRAGMA table_info(trials)")}
        assert {"algorithm", "r_inc", "initial_state", "seed", "status"} <= trial_cols
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    with pytest.raises(DatabaseError, match="schema version 99"):
        StudyDB(path)


def test_study_identity_by_config_hash(tmp_path):
    with StudyDB(tmp_path / "r.sqlite") as db:
        a, created_a = new_study(db, "a")
        again, created_again = new_study(db, "a")
        b, _ = new_study(db, "b")
        assert created_a and not created_again and a == again != b
        assert [s.name for s in db.studies()] == ["a", "b"] and db.study().name == "b"
        assert db.study(a).trials == 2 and db.study(a).done == 0
        with pytest.raises(DatabaseError, match="no study 42"):
            db.study(42)
        with pytest.raises(DatabaseError, match="this program derives"):  # same key, other initial state
            db.ensure_trials(a, [TrialRow("mf/r_inc=1/0", "mf", 1.0, 0, (1, 1, 3, 0), 2)])


def test_a_search_result_round_trips_through_the_database(tmp_path):
    result = search()
    assert result.scenarios and result.plausibility_samples > 0  # failures with steps from both fidelities
    with StudyDB(tmp_path / "r.sqlite") as db:
        sid, _ = new_study(db)
        db.write_trial(sid, "mf/r_inc=1/0", result)
        back = db.read_trial(sid, "mf/r_inc=1/0")
        assert timeless(back) == timeless(result)
        assert back.wall_time_s == result.wall_time_s
        assert back.log == result.log and back.scenarios == result.scenarios
        assert [f.witness for f in back.failures] == [f.witness for f in result.failures]
        row = db.trials(sid, "done")[0]
        assert row["high_fidelity_samples"] == result.samples["high"] + result.plausibility_samples
        assert row["confirmed_failures"] == len(result.failures)
        assert json.loads(row["initial_state"]) == [0, 0, 3, 0]
        with pytest.raises(DatabaseError, match="not done"):
            db.read_trial(sid, "sf/r_inc=1/0")


def test_writing_a_trial_twice_stores_it_once(tmp_path):
    result = search(iterations=40)
    with StudyDB(tmp_path / "r.sqlite") as db:
        sid, _ = new_study(db)
        db.write_trial(sid, "mf/r_inc=1/0", result)
        db.write_trial(sid, "mf/r_inc=1/0", result)
        n = db.conn.execute("SELECT COUNT(*) FROM iterations").fetchone()[0]
        assert n == 40 and db.integrity() == []


def test_a_write_that_fails_midway_leaves_nothing_behind(tmp_path):
    result = search(iterations=60)
    assert result.scenarios
    # something json cannot encode, reached only after the iteration rows are inserted
    result.scenarios[-1].unconfirmed_steps = [object()]
    with StudyDB(tmp_path / "r.sqlite") as db:
        sid, _ = new_study(db)
        with pytest.raises(TypeError):
            db.write_trial(sid, "mf/r_inc=1/0", result)
        assert db.trial_status(sid)["mf/r_inc=1/0"] == "pending"
        for table in ("iterations", "iteration_samples", "failures"):
            assert db.conn.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0] == 0
        assert db.integrity() == []


def test_reset_unfinished_deletes_partial_rows_of_unfinished_trials_only(tmp_path):
    with StudyDB(tmp_path / "r.sqlite") as db:
        sid, _ = new_study(db)
        db.write_trial(sid, "sf/r_inc=1/0", search("sf", iterations=30))
        db.mark_failed(sid, "mf/r_inc=1/0", "boom")
        # rows a non-transactional writer could have left behind for the failed trial
        tid = db.conn.execute("SELECT trial_id FROM trials WHERE trial_key = 'mf/r_inc=1/0'").fetchone()[0]
        db.conn.execute("INSERT INTO iterations VALUES (?, 1, 0, 0, 0, 0, 0, 0, 'low', 0, 0, 0)", (tid,))
        assert db.integrity() == ["1 iterations rows belong to unfinished trials"]
        assert db.reset_unfinished(sid) == 1
        assert db.trial_status(sid) == {"sf/r_inc=1/0": "done", "mf/r_inc=1/0": "pending"}
        assert db.integrity() == []
        assert db.conn.execute("SELECT COUNT(*) FROM iterations").fetchone()[0] == 30


def _typed(value: str, like):
    if value == "":
        return None
    if isinstance(like, int):
        return int(value)
    if isinstance(like, float):
        return float(value)
    return value


def test_csv_export_matches_the_database(tmp_path):
    with StudyDB(tmp_path / "r.sqlite") as db:
        a, _ = new_study(db, "a")
        b, _ = new_study(db, "b")
        db.write_trial(a, "mf/r_inc=1/0", search("mf", iterations=50))
        db.write_trial(b, "sf/r_inc=1/0", search("sf", iterations=20))
        db.mark_failed(b, "mf/r_inc=1/0", "an error, with a comma\nand a newline")
        for study in (None, a, b):
            out = tmp_path / f"csv-{study}"
            files = db.export_csv(out, study)
            assert [f.name for f in files] == [f"{t}.csv" for t in TABLES]
            for table in TABLES:
                names, rows = db.table_rows(table, study)
                with (out / f"{table}.csv").open(newline="") as fh:
                    got = list(csv.reader(fh))
                assert got[0] == names
                assert len(got) - 1 == len(rows)
                for line, row in zip(got[1:], rows):
                    assert tuple(_typed(v, like) for v, like in zip(line, row)) == row
        _, rows_a = db.table_rows("iterations", a)
        _, rows_all = db.table_rows("iterations")
        assert len(rows_a) == 50 and len(rows_all) == 70
