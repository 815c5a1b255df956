"""The session's durable log: SQLite (stdlib ``sqlite3``) in WAL mode.

Every event the server acknowledges (joins, leaves, plans, reset prompts, resets, grabs,
placements, errors) is one row, committed before the answer goes out. Poses come too often for a
commit each, so they are batched: ``pose`` rows are written with the next event, or once
``POSE_BATCH`` of them are waiting, or on ``flush()``.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from pathlib import Path

POSE_BATCH = 256
"""Poses buffered before they are written without waiting for the next event."""

SCHEMA = """
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    t REAL NOT NULL,
    user TEXT,
    kind TEXT NOT NULL,
    data TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS poses (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    t REAL NOT NULL,
    user TEXT NOT NULL,
    seq INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS events_kind ON events(kind);
"""


class EventLog:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(SCHEMA)
        self._poses: list[tuple] = []
        self._lock = threading.Lock()

    def record(self, t: float, user: str | None, kind: str, data: dict) -> int:
        """Write one event (and the poses waiting before it) in one transaction; returns its id."""
        with self._lock:
            cur = self._db.cursor()
            cur.execute("BEGIN")
            self._write_poses(cur)
            cur.execute("INSERT INTO events (t, user, kind, data) VALUES (?, ?, ?, ?)",
                        (t, user, kind, json.dumps(data, separators=(",", ":"))))
            cur.execute("COMMIT")
            return int(cur.lastrowid)

    def pose(self, t: float, user: str, seq: int, hand) -> None:
        with self._lock:
            self._poses.append((t, user, seq, float(hand[0]), float(hand[1]), float(hand[2])))
            if len(self._poses) >= POSE_BATCH:
                cur = self._db.cursor()
                cur.execute("BEGIN")
                self._write_poses(cur)
                cur.execute("COMMIT")

    def _write_poses(self, cur: sqlite3.Cursor) -> None:
        if self._poses:
            cur.executemany("INSERT INTO poses (t, user, seq, x, y, z) VALUES (?, ?, ?, ?, ?, ?)", self._poses)
            self._poses.clear()

    def flush(self) -> None:
        with self._lock:
            cur = self._db.cursor()
            cur.execute("BEGIN")
            self._write_poses(cur)
            cur.execute("COMMIT")

    def events(self, after: int = 0, limit: int = 100, kind: str | None = None) -> list[dict]:
        """Events with id > ``after``, oldest first (a page of at most ``limit``)."""
        limit = max(1, min(int(limit), 1000))
        sql = "SELECT id, t, user, kind, data FROM events WHERE id > ?"
        args: list = [int(after)]
        if kind is not None:
            sql += " AND kind = ?"
            args.append(kind)
        sql += " ORDER BY id LIMIT ?"
        args.append(limit)
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [{"id": r[0], "t": r[1], "user": r[2], "kind": r[3], "data": json.loads(r[4])} for r in rows]

    def pose_count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM poses").fetchone()[0])

    def integrity(self) -> str:
        with self._lock:
            return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        self.flush()
        with self._lock:
            self._db.close()
