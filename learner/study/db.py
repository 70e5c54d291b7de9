"""The results database of a Monte Carlo study: SQLite, written by one process only.

Tables (``SCHEMA``): ``studies`` (effective config, versions, seed), ``runs`` (every
invocation of a study, for the record), ``trials`` (one row per trial: algorithm, R_inc,
trial index, initial state, seed, status and a summary), ``iterations`` and
``iteration_samples`` (the per-iteration log: cumulative samples per fidelity, failures,
distinct failure scenarios, distinct confirmed failures - one per highest-fidelity state
path - with their failure states and modes, fidelity in use), ``scenarios`` (every distinct
failure scenario the search found, with its steps and verdict) and ``failures`` (every
confirmed failure with its witness and reproduction counts). Schema 2 (issue 9) added the
diversity counts, ``stopped_on``, ``hf_budget`` and ``unchecked``; schema 3 (issue 16) the
confirmed failures apart from the scenarios. A database of another schema is refused with a
message saying so.

Consistency under a kill: a trial's row turns ``done`` in the same transaction that
inserts all its iterations and failures, so a trial is either complete or has no child
rows at all; ``reset_unfinished`` also deletes any child rows of unfinished trials before a
rerun, so a rerun never sees a half-written trial.

Journal: WAL with ``synchronous = FULL``. Only the study's main process writes, and WAL
lets readers (``studies``, ``report``, a test polling progress) read while a study runs
without blocking the writer; FULL makes every committed trial durable even across a power
loss, at one fsync per trial (negligible next to a trial). A killed process never leaves
a torn database in either journal mode; WAL was chosen for the concurrent readers.
"""
from __future__ import annotations

import csv
import json
import sqlite3
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Sequence

from mfrl.learner.results import (ConfirmedFailure, FailureScenario, IterationRecord, Reproduction, SearchResult, Step,
                                  Witness, failure_diversity, failure_state)
from mfrl.protocol.errors import MfrlError

SCHEMA_VERSION = 3

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS studies (
    study_id    INTEGER PRIMARY KEY,
    name        TEXT NOT NULL,
    config_hash TEXT NOT NULL UNIQUE,   -- sha256 of the config that determines results
    config      TEXT NOT NULL,          -- JSON: the effective study config
    versions    TEXT NOT NULL,          -- JSON: versions at creation
    seed        INTEGER NOT NULL,
    created_at  TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id      INTEGER PRIMARY KEY,
    study_id    INTEGER NOT NULL REFERENCES studies(study_id),
    started_at  TEXT NOT NULL,
    finished_at TEXT,                   -- NULL: still running, or the process was killed
    outcome     TEXT,                   -- complete | interrupted | incomplete
    workers     INTEGER NOT NULL,
    trials_done INTEGER NOT NULL DEFAULT 0,
    wall_time_s REAL,
    versions    TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS trials (
    trial_id      INTEGER PRIMARY KEY,
    study_id      INTEGER NOT NULL REFERENCES studies(study_id),
    trial_key     TEXT NOT NULL,        -- the trial's identity, e.g. 'mf/r_inc=5/3'
    algorithm     TEXT NOT NULL,
    r_inc         REAL,                 -- NULL: the algorithm has no marginal update (random)
    trial_index   INTEGER NOT NULL,
    initial_state TEXT NOT NULL,        -- JSON list
    seed          INTEGER NOT NULL,
    status        TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'done', 'failed')),
    run_id        INTEGER REFERENCES runs(run_id),  -- the run that finished (or failed) it
    fidelities    TEXT,                 -- JSON list, lowest first
    iterations    INTEGER,
    samples       TEXT,                 -- JSON {fidelity: search samples}
    plausibility_samples INTEGER,       -- highest-fidelity samples of the checks and reproduction re-runs
    reproduction_samples INTEGER,       -- of those, the re-runs
    high_fidelity_samples INTEGER,      -- search samples of the highest fidelity + plausibility samples
    distinct_failures INTEGER,          -- distinct failure scenarios found
    confirmed_failures INTEGER,         -- distinct failures the highest fidelity confirmed (its state paths)
    confirmed_failure_states INTEGER,   -- distinct failure states among them
    confirmed_modes INTEGER,            -- distinct named modes among them
    first_failure_high_fidelity_samples INTEGER,
    first_failure_iteration INTEGER,
    first_failure_wall_s REAL,
    wall_time_s   REAL,
    stopped_early INTEGER,
    stopped_on    TEXT,                 -- iterations | hf_budget | signal | error
    hf_budget     INTEGER,              -- NULL: no HF budget
    checked_by    TEXT,                 -- JSON: the check that confirmed failures, with its settings
    simulators    TEXT,                 -- JSON: every fidelity's info as served, and the instances used
    error         TEXT,
    finished_at   TEXT,
    UNIQUE (study_id, trial_key)
);
CREATE TABLE IF NOT EXISTS iterations (
    trial_id   INTEGER NOT NULL REFERENCES trials(trial_id) ON DELETE CASCADE,
    iteration  INTEGER NOT NULL,
    plausibility_samples INTEGER NOT NULL,
    failures   INTEGER NOT NULL,        -- iterations so far that ended in a failure
    distinct_failures  INTEGER NOT NULL,
    confirmed_failures INTEGER NOT NULL,
    confirmed_failure_states INTEGER NOT NULL,
    confirmed_modes INTEGER NOT NULL,
    fidelity   TEXT NOT NULL,           -- fidelity in use at the end of the iteration
    converged  INTEGER NOT NULL,
    failed     INTEGER NOT NULL,
    rechecked  INTEGER NOT NULL,        -- scenarios confirmed at this iteration by re-judging
    PRIMARY KEY (trial_id, iteration)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS iteration_samples (
    trial_id  INTEGER NOT NULL REFERENCES trials(trial_id) ON DELETE CASCADE,
    iteration INTEGER NOT NULL,
    fidelity  TEXT NOT NULL,
    samples   INTEGER NOT NULL,         -- cumulative search samples of this fidelity
    PRIMARY KEY (trial_id, iteration, fidelity)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS scenarios (
    trial_id  INTEGER NOT NULL REFERENCES trials(trial_id) ON DELETE CASCADE,
    scenario  INTEGER NOT NULL,         -- order of discovery, from 0
    first_found_at_iteration INTEGER NOT NULL,
    times_found INTEGER NOT NULL,
    confirmed INTEGER NOT NULL,
    failure_id INTEGER,                 -- the confirmed failure it became (failures.failure_id)
    confirmed_at INTEGER,               -- the iteration at which it was confirmed
    begin_seed INTEGER,                 -- episodic fidelities: the reset seed its episodes began with
    length    INTEGER NOT NULL,
    fidelities TEXT NOT NULL,           -- JSON list of the fidelities its steps came from
    unconfirmed_steps TEXT NOT NULL,    -- JSON list of step indices
    unchecked INTEGER NOT NULL,         -- the HF budget cut its check
    steps     TEXT NOT NULL,            -- JSON [[state], action, [next_state], reward, fidelity, failure, seed, info]
    PRIMARY KEY (trial_id, scenario)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS failures (
    trial_id  INTEGER NOT NULL REFERENCES trials(trial_id) ON DELETE CASCADE,
    failure_id INTEGER NOT NULL,        -- 1, 2, ... in the order confirmed
    confirmed_at_iteration INTEGER NOT NULL,
    high_fidelity_samples INTEGER NOT NULL,  -- when it was confirmed
    how       TEXT NOT NULL,            -- sampled | steps | closed-loop | open-loop
    times_found INTEGER NOT NULL,
    mode      TEXT,                     -- the simulator's name for it, if any
    tries     INTEGER NOT NULL,         -- reproduction re-runs
    failed_again INTEGER NOT NULL,      -- of them, the ones that failed
    failure_state TEXT NOT NULL,        -- JSON list
    witness   TEXT NOT NULL,            -- JSON, as in a campaign result
    PRIMARY KEY (trial_id, failure_id)
) WITHOUT ROWID;
"""

TABLES = ("studies", "runs", "trials", "iterations", "iteration_samples", "scenarios", "failures")
_CHILD_TABLES = ("iterations", "iteration_samples", "scenarios", "failures")


class DatabaseError(MfrlError):
    """The database is not a results database of this schema, or contradicts the config."""

    code = "database"


def _steps_json(steps: list[Step]) -> str:
    return json.dumps([[list(s.state), s.action, list(s.next_state), s.reward, s.fidelity, s.failure, s.seed, s.info]
                       for s in steps])


def _steps_of(text: str) -> list[Step]:
    return [Step(tuple(s), a, tuple(sn), r, fid, bool(fail), seed, info)
            for s, a, sn, r, fid, fail, seed, info in json.loads(text)]


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


@dataclass(frozen=True)
class StudyRow:
    study_id: int
    name: str
    config_hash: str
    config: dict[str, Any]
    versions: dict[str, str]
    seed: int
    created_at: str
    trials: int
    done: int
    failed: int


@dataclass(frozen=True)
class TrialRow:
    """A trial's identity (what ``trials`` holds before it has run)."""

    key: str
    algorithm: str
    r_inc: float | None
    index: int
    initial_state: tuple[int, ...]
    seed: int


class StudyDB:
    """A connection to a results database; the schema is created on first open."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: no implicit transactions; every write goes through transaction().
        self.conn = sqlite3.connect(str(self.path), isolation_level=None, timeout=30.0)
        self.conn.execute("PRAGMA journal_mode = WAL")
        self.conn.execute("PRAGMA synchronous = FULL")
        self.conn.execute("PRAGMA foreign_keys = ON")
        with self.transaction():
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    self.conn.execute(statement)
            row = self.conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
            if row is None:
                self.conn.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            elif int(row[0]) != SCHEMA_VERSION:
                raise DatabaseError(f"{self.path}: schema version {row[0]}, this program writes {SCHEMA_VERSION}")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "StudyDB":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE ... COMMIT, or ROLLBACK on any exception."""
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    # -- studies and runs ---------------------------------------------------------------

    def get_or_create_study(self, name: str, config: dict[str, Any], config_hash: str, seed: int,
                            versions: dict[str, str]) -> tuple[int, bool]:
        """The study with this config hash (created if new) and whether it was created."""
        with self.transaction() as c:
            row = c.execute("SELECT study_id FROM studies WHERE config_hash = ?", (config_hash,)).fetchone()
            if row is not None:
                return int(row[0]), False
            cur = c.execute(
                "INSERT INTO studies (name, config_hash, config, versions, seed, created_at) VALUES (?, ?, ?, ?, ?, ?)",
                (name, config_hash, json.dumps(config, sort_keys=True), json.dumps(versions, sort_keys=True), seed, now()))
            return int(cur.lastrowid), True

    def start_run(self, study_id: int, workers: int, versions: dict[str, str]) -> int:
        with self.transaction() as c:
            cur = c.execute("INSERT INTO runs (study_id, started_at, workers, versions) VALUES (?, ?, ?, ?)",
                            (study_id, now(), workers, json.dumps(versions, sort_keys=True)))
            return int(cur.lastrowid)

    def finish_run(self, run_id: int, outcome: str, trials_done: int, wall_time_s: float) -> None:
        with self.transaction() as c:
            c.execute("UPDATE runs SET finished_at = ?, outcome = ?, trials_done = ?, wall_time_s = ? WHERE run_id = ?",
                      (now(), outcome, trials_done, wall_time_s, run_id))

    def studies(self) -> list[StudyRow]:
        rows = self.conn.execute("""
            SELECT s.study_id, s.name, s.config_hash, s.config, s.versions, s.seed, s.created_at,
                   COUNT(t.trial_id), COALESCE(SUM(t.status = 'done'), 0), COALESCE(SUM(t.status = 'failed'), 0)
            FROM studies s LEFT JOIN trials t ON t.study_id = s.study_id
            GROUP BY s.study_id ORDER BY s.study_id""").fetchall()
        return [StudyRow(r[0], r[1], r[2], json.loads(r[3]), json.loads(r[4]), r[5], r[6], r[7], r[8], r[9])
                for r in rows]

    def study(self, study_id: int | None = None) -> StudyRow:
        """One study by id, or the latest one."""
        rows = self.studies()
        if not rows:
            raise DatabaseError(f"{self.path} holds no study")
        if study_id is None:
            return rows[-1]
        for r in rows:
            if r.study_id == study_id:
                return r
        raise DatabaseError(f"{self.path} has no study {study_id}; it has {[r.study_id for r in rows]}")

    def runs(self, study_id: int) -> list[dict[str, Any]]:
        return self._dicts("SELECT * FROM runs WHERE study_id = ? ORDER BY run_id", (study_id,))

    # -- trials ---------------------------------------------------------------------------

    def ensure_trials(self, study_id: int, trials: Sequence[TrialRow]) -> None:
        """Insert missing trials as pending; a stored trial must match its identity exactly."""
        with self.transaction() as c:
            stored = {r[0]: r[1:] for r in c.execute(
                "SELECT trial_key, algorithm, r_inc, trial_index, initial_state, seed FROM trials WHERE study_id = ?",
                (study_id,))}
            for t in trials:
                mine = (t.algorithm, t.r_inc, t.index, json.dumps(list(t.initial_state)), t.seed)
                if t.key in stored:
                    if tuple(stored[t.key]) != mine:
                        raise DatabaseError(f"trial {t.key} in {self.path} was stored as {stored[t.key]}, "
                                            f"this program derives {mine}: same config, different code?")
                    continue
                c.execute("INSERT INTO trials (study_id, trial_key, algorithm, r_inc, trial_index, initial_state, seed)"
                          " VALUES (?, ?, ?, ?, ?, ?, ?)", (study_id, t.key, *mine))

    def reset_unfinished(self, study_id: int) -> int:
        """Delete child rows of every trial not 'done' and mark it pending; return how many."""
        with self.transaction() as c:
            ids = [r[0] for r in c.execute("SELECT trial_id FROM trials WHERE study_id = ? AND status != 'done'",
                                           (study_id,))]
            for table in _CHILD_TABLES:
                c.executemany(f"DELETE FROM {table} WHERE trial_id = ?", [(i,) for i in ids])
            c.execute("UPDATE trials SET status = 'pending' WHERE study_id = ? AND status != 'done'", (study_id,))
            return len(ids)

    def trial_status(self, study_id: int) -> dict[str, str]:
        return dict(self.conn.execute("SELECT trial_key, status FROM trials WHERE study_id = ?", (study_id,)))

    def _trial_id(self, c: sqlite3.Connection, study_id: int, key: str) -> int:
        row = c.execute("SELECT trial_id FROM trials WHERE study_id = ? AND trial_key = ?", (study_id, key)).fetchone()
        if row is None:
            raise DatabaseError(f"study {study_id} has no trial {key!r}")
        return int(row[0])

    def write_trial(self, study_id: int, key: str, result: SearchResult, run_id: int | None = None) -> None:
        """Store a finished trial: its metrics, scenarios, failures and status 'done', in one transaction."""
        high = result.fidelities[-1]
        confirmed = failure_diversity(result.failures)
        with self.transaction() as c:
            tid = self._trial_id(c, study_id, key)
            for table in _CHILD_TABLES:  # nothing should be there; never count a trial twice
                c.execute(f"DELETE FROM {table} WHERE trial_id = ?", (tid,))
            c.executemany(
                "INSERT INTO iterations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(tid, r.iteration, r.plausibility_samples, r.failures, r.distinct_failures, r.confirmed,
                  r.confirmed_failure_states, r.confirmed_modes, r.fidelity, int(r.converged), int(r.failed),
                  r.rechecked)
                 for r in result.log])
            c.executemany(
                "INSERT INTO iteration_samples VALUES (?, ?, ?, ?)",
                [(tid, r.iteration, name, n) for r in result.log for name, n in r.samples.items()])
            c.executemany(
                "INSERT INTO scenarios VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(tid, i, f.first_found_at_iteration, f.times_found, int(f.confirmed), f.failure_id, f.confirmed_at,
                  f.begin_seed, len(f.steps),
                  json.dumps(sorted({s.fidelity for s in f.steps})), json.dumps(list(f.unconfirmed_steps)),
                  int(f.unchecked), _steps_json(f.steps))
                 for i, f in enumerate(result.scenarios)])
            c.executemany(
                "INSERT INTO failures VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(tid, f.id, f.confirmed_at_iteration, f.high_fidelity_samples, f.check, f.times_found, f.mode,
                  f.reproduction.tries, f.reproduction.failures, json.dumps(list(failure_state(f.witness.steps))),
                  json.dumps(f.witness.to_dict()))
                 for f in result.failures])
            c.execute("""
                UPDATE trials SET status = 'done', run_id = ?, fidelities = ?, iterations = ?, samples = ?,
                    plausibility_samples = ?, reproduction_samples = ?, high_fidelity_samples = ?,
                    distinct_failures = ?, confirmed_failures = ?, confirmed_failure_states = ?, confirmed_modes = ?,
                    first_failure_high_fidelity_samples = ?, first_failure_iteration = ?, first_failure_wall_s = ?,
                    wall_time_s = ?, stopped_early = ?, stopped_on = ?, hf_budget = ?, checked_by = ?, simulators = ?,
                    error = NULL, finished_at = ?
                WHERE trial_id = ?""",
                (run_id, json.dumps(result.fidelities), result.iterations, json.dumps(result.samples),
                 result.plausibility_samples, result.reproduction_samples,
                 result.samples[high] + result.plausibility_samples,
                 len(result.scenarios), confirmed["paths"], confirmed["failure_states"], confirmed["modes"],
                 result.first_failure_high_fidelity_samples,
                 result.first_failure_iteration, result.first_failure_wall_s, result.wall_time_s,
                 int(result.stopped_early), result.stopped_on, result.hf_budget, json.dumps(result.check),
                 json.dumps(result.simulators), now(), tid))

    def mark_failed(self, study_id: int, key: str, error: str, run_id: int | None = None) -> None:
        with self.transaction() as c:
            tid = self._trial_id(c, study_id, key)
            c.execute("UPDATE trials SET status = 'failed', error = ?, run_id = ?, finished_at = ? WHERE trial_id = ?",
                      (error, run_id, now(), tid))

    def read_trial(self, study_id: int, key: str) -> SearchResult:
        """A finished trial as the ``SearchResult`` it was written from (config, versions: the study's)."""
        c = self.conn
        row = c.execute("""
            SELECT trial_id, algorithm, iterations, seed, initial_state, fidelities, samples, plausibility_samples,
                   first_failure_high_fidelity_samples, first_failure_iteration, first_failure_wall_s,
                   wall_time_s, stopped_early, status, stopped_on, hf_budget, reproduction_samples, checked_by,
                   simulators
            FROM trials WHERE study_id = ? AND trial_key = ?""", (study_id, key)).fetchone()
        if row is None:
            raise DatabaseError(f"study {study_id} has no trial {key!r}")
        if row[13] != "done":
            raise DatabaseError(f"trial {key!r} of study {study_id} is {row[13]}, not done")
        tid = row[0]
        samples: dict[int, dict[str, int]] = {}
        for it, name, n in c.execute("SELECT iteration, fidelity, samples FROM iteration_samples WHERE trial_id = ? "
                                     "ORDER BY iteration", (tid,)):
            samples.setdefault(it, {})[name] = n
        fidelities = json.loads(row[5])
        log = [IterationRecord(iteration=r[0], samples={f: samples[r[0]][f] for f in fidelities if f in samples[r[0]]},
                               plausibility_samples=r[1], failures=r[2], distinct_failures=r[3], confirmed=r[4],
                               fidelity=r[5], converged=bool(r[6]), failed=bool(r[7]), confirmed_failure_states=r[8],
                               confirmed_modes=r[9], rechecked=r[10])
               for r in c.execute("SELECT iteration, plausibility_samples, failures, distinct_failures, "
                                  "confirmed_failures, fidelity, converged, failed, confirmed_failure_states, "
                                  "confirmed_modes, rechecked FROM iterations WHERE trial_id = ? "
                                  "ORDER BY iteration", (tid,))]
        scenarios = [FailureScenario(steps=_steps_of(steps), first_found_at_iteration=first, confirmed=bool(confirmed),
                                     times_found=times, unconfirmed_steps=json.loads(unconfirmed),
                                     unchecked=bool(unchecked), failure_id=failure_id, confirmed_at=at,
                                     begin_seed=z)
                     for first, times, confirmed, failure_id, at, z, unconfirmed, unchecked, steps in c.execute(
                         "SELECT first_found_at_iteration, times_found, confirmed, failure_id, confirmed_at, begin_seed, "
                         "unconfirmed_steps, unchecked, steps FROM scenarios WHERE trial_id = ? ORDER BY scenario",
                         (tid,))]
        failures = [ConfirmedFailure(id=fid, witness=Witness.from_dict(json.loads(witness)), confirmed_at_iteration=first,
                                     high_fidelity_samples=hf, check=how, times_found=times,
                                     reproduction=Reproduction(tries, again))
                    for fid, first, hf, how, times, tries, again, witness in c.execute(
                        "SELECT failure_id, confirmed_at_iteration, high_fidelity_samples, how, times_found, tries, "
                        "failed_again, witness FROM failures WHERE trial_id = ? ORDER BY failure_id", (tid,))]
        return SearchResult(
            algorithm=row[1], iterations=row[2], seed=row[3], initial_state=tuple(json.loads(row[4])),
            fidelities=fidelities, samples=json.loads(row[6]), plausibility_samples=row[7], scenarios=scenarios,
            failures=failures, first_failure_high_fidelity_samples=row[8], first_failure_iteration=row[9], log=log,
            first_failure_wall_s=row[10], wall_time_s=row[11], stopped_early=bool(row[12]), stopped_on=row[14],
            hf_budget=row[15], reproduction_samples=row[16] or 0, check=json.loads(row[17] or "{}"),
            simulators=json.loads(row[18] or "[]"))

    def trials(self, study_id: int, status: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT * FROM trials WHERE study_id = ?" + (" AND status = ?" if status else "") + " ORDER BY trial_id"
        return self._dicts(sql, (study_id, status) if status else (study_id,))

    # -- reading and export ---------------------------------------------------------------

    def _dicts(self, sql: str, params: tuple = ()) -> list[dict[str, Any]]:
        cur = self.conn.execute(sql, params)
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur.fetchall()]

    def table_rows(self, table: str, study_id: int | None = None) -> tuple[list[str], list[tuple]]:
        """Column names and rows of ``table`` (only ``study_id``'s rows if given), in a stable order."""
        if table not in TABLES:
            raise ValueError(f"unknown table {table!r}; tables are {TABLES}")
        order = {"studies": "study_id", "runs": "run_id", "trials": "trial_id",
                 "iterations": "trial_id, iteration", "iteration_samples": "trial_id, iteration, fidelity",
                 "scenarios": "trial_id, scenario", "failures": "trial_id, failure_id"}[table]
        if study_id is None:
            sql, params = f"SELECT * FROM {table} ORDER BY {order}", ()
        elif table in ("studies", "runs", "trials"):
            sql, params = f"SELECT * FROM {table} WHERE study_id = ? ORDER BY {order}", (study_id,)
        else:
            sql = (f"SELECT x.* FROM {table} x JOIN trials t ON t.trial_id = x.trial_id "
                   f"WHERE t.study_id = ? ORDER BY {', '.join('x.' + k.strip() for k in order.split(','))}")
            params = (study_id,)
        cur = self.conn.execute(sql, params)
        return [d[0] for d in cur.description], cur.fetchall()

    def export_csv(self, out_dir: str | Path, study_id: int | None = None) -> list[Path]:
        """One CSV per table (header row; NULL as an empty field); return the files written."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        with self.transaction():  # one snapshot for all tables
            for table in TABLES:
                names, rows = self.table_rows(table, study_id)
                path = out / f"{table}.csv"
                with path.open("w", newline="") as fh:
                    w = csv.writer(fh)
                    w.writerow(names)
                    w.writerows(["" if v is None else v for v in row] for row in rows)
                written.append(path)
        return written

    def integrity(self) -> list[str]:
        """Problems found: SQLite's integrity check, orphan rows, done trials with missing rows."""
        c = self.conn
        problems = [r[0] for r in c.execute("PRAGMA integrity_check") if r[0] != "ok"]
        problems += [f"foreign key violation in {r[0]}" for r in c.execute("PRAGMA foreign_key_check")]
        for table in _CHILD_TABLES:
            n = c.execute(f"SELECT COUNT(*) FROM {table} x JOIN trials t ON t.trial_id = x.trial_id "
                          f"WHERE t.status != 'done'").fetchone()[0]
            if n:
                problems.append(f"{n} {table} rows belong to unfinished trials")
        for key, iterations, logged in c.execute(
                "SELECT t.trial_key, t.iterations, (SELECT COUNT(*) FROM iterations i WHERE i.trial_id = t.trial_id) "
                "FROM trials t WHERE t.status = 'done'"):
            if iterations != logged:
                problems.append(f"trial {key}: {iterations} iterations, {logged} logged")
        return problems
