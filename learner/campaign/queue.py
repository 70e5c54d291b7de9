"""The campaign daemon's queue: campaigns, their state and their results, in SQLite.

One row per campaign: the whole validated config (JSON, every key), its state (queued -> running -> done, failed
or cancelled), how many times it was started, and when finished the result JSON exactly as
``mfrl-learner run --json`` writes it. The daemon serialises its calls with a lock; every
change is one transaction (WAL, synchronous FULL), so a daemon killed at any moment finds a consistent
queue when it starts again: ``requeue_running`` puts the campaigns that were running back at
the head of the queue, in their order of submission.
"""
from __future__ import annotations

import json
import sqlite3
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mfrl.protocol.messages import CampaignInfo

SCHEMA = """
CREATE TABLE IF NOT EXISTS campaigns (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT UNIQUE NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed', 'cancelled')),
    config TEXT NOT NULL,
    submitted TEXT NOT NULL,
    started TEXT,
    finished TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    result TEXT,
    error TEXT
);
"""


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class CampaignQueue:
    """The daemon's SQLite file (created if missing)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        self.db.execute("PRAGMA journal_mode = WAL")
        self.db.execute("PRAGMA synchronous = FULL")
        self.db.executescript(SCHEMA)

    def close(self) -> None:
        self.db.close()

    def _write(self, sql: str, params: tuple = ()) -> int:
        with self.db:  # one transaction
            return self.db.execute(sql, params).rowcount

    def submit(self, config: dict[str, Any]) -> str:
        cid = uuid.uuid4().hex[:12]
        self._write("INSERT INTO campaigns (id, state, config, submitted) VALUES (?, 'queued', ?, ?)",
                    (cid, json.dumps(config, sort_keys=True), _now()))
        return cid

    def requeue_running(self) -> list[str]:
        """After a restart: every campaign left 'running' is queued again (it runs from scratch)."""
        ids = [r[0] for r in self.db.execute("SELECT id FROM campaigns WHERE state = 'running' ORDER BY seq")]
        self._write("UPDATE campaigns SET state = 'queued' WHERE state = 'running'")
        return ids

    def next_queued(self) -> tuple[str, dict[str, Any]] | None:
        row = self.db.execute("SELECT id, config FROM campaigns WHERE state = 'queued' ORDER BY seq LIMIT 1").fetchone()
        return None if row is None else (row[0], json.loads(row[1]))

    def mark_running(self, cid: str) -> None:
        self._write("UPDATE campaigns SET state = 'running', started = ?, attempts = attempts + 1 WHERE id = ?",
                    (_now(), cid))

    def finish(self, cid: str, state: str, result: str | None = None, error: str | None = None) -> None:
        self._write("UPDATE campaigns SET state = ?, finished = ?, result = ?, error = ? WHERE id = ?",
                    (state, _now(), result, error, cid))

    def request_cancel(self, cid: str) -> str | None:
        """Cancel a queued campaign now, a running one once it stops; its state after, or None if unknown."""
        state = self.state(cid)
        if state == "queued":
            self._write("UPDATE campaigns SET state = 'cancelled', finished = ? WHERE id = ?", (_now(), cid))
            return "cancelled"
        if state == "running":
            self._write("UPDATE campaigns SET cancel_requested = 1 WHERE id = ?", (cid,))
        return state

    def cancel_requested(self, cid: str) -> bool:
        row = self.db.execute("SELECT cancel_requested FROM campaigns WHERE id = ?", (cid,)).fetchone()
        return bool(row and row[0])

    def state(self, cid: str) -> str | None:
        row = self.db.execute("SELECT state FROM campaigns WHERE id = ?", (cid,)).fetchone()
        return None if row is None else row[0]

    def result(self, cid: str) -> str | None:
        row = self.db.execute("SELECT result FROM campaigns WHERE id = ?", (cid,)).fetchone()
        return None if row is None else row[0]

    def info(self, cid: str | None = None) -> list[CampaignInfo]:
        sql = "SELECT id, state, config, submitted, attempts, error FROM campaigns"
        rows = self.db.execute(sql + (" WHERE id = ?" if cid else "") + " ORDER BY seq", (cid,) if cid else ())
        out = []
        for cid_, state, config, submitted, attempts, error in rows:
            cfg = json.loads(config)
            out.append(CampaignInfo(id=cid_, state=state, algorithm=cfg["algorithm"],
                                    iterations=cfg["iterations"], seed=cfg["seed"],
                                    submitted=submitted, attempts=attempts, error=error))
        return out
