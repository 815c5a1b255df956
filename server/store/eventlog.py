"""The session's durable log: SQLite (stdlib ``sqlite3``) in WAL mode.

Every event the server acknowledges (joins, leaves, plans, reset prompts, resets, grabs,
placements, errors) is one row, committed before the answer goes out, in the same transaction
as the session's resumable state (one row, replaced) and the new interactions: a server killed
at any instant restarts from a state that matches its log. Poses come too often for a commit
each, so they are batched: ``pose`` rows are written with the next event, or once ``POSE_BATCH``
of them are waiting or the oldest is ``POSE_FLUSH_S`` old, or on ``flush()``. A crash loses at
most those unwritten poses, never an event.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
from pathlib import Path

POSE_BATCH = 256
"""Poses buffered before they are written without waiting for the next event."""
POSE_FLUSH_S = 0.5
"""...or once the oldest buffered pose is this old (session seconds)."""
POSE_BUFFER_MAX = 500_000
"""Poses kept while they cannot be written (disk full, database locked); beyond, the oldest go."""
BUSY_TIMEOUT_MS = 100
"""How long a write waits for another writer's lock before it gives up (and the session goes on
in memory): the event loop must not stall for SQLite's default 5 s."""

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
CREATE TABLE IF NOT EXISTS prop_poses (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    t REAL NOT NULL,
    user TEXT NOT NULL,
    seq INTEGER NOT NULL,
    prop TEXT NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS events_kind ON events(kind);
CREATE TABLE IF NOT EXISTS state (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    event_id INTEGER,
    t REAL NOT NULL,
    data TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS interactions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    data TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
"""


class EventLog:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        _private(self.path)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None,
                                   timeout=BUSY_TIMEOUT_MS / 1000)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(SCHEMA)
        for side in ("-wal", "-shm"):  # SQLite gives them the main file's mode; made sure of here
            _private(self.path.with_name(self.path.name + side))
        self._poses: list[tuple] = []
        self._prop_poses: list[tuple] = []
        """(t, user, seq, prop, x, y, z) of the tracked props a pose reported, written with the poses."""
        self._oldest_pose_t = 0.0
        self._lock = threading.Lock()

    def record(self, t: float, user: str | None, kind: str, data: dict) -> int:
        """Write one event (and the poses waiting before it) in one transaction; returns its id."""
        return self.commit(t, [(user, kind, data)])

    def commit(self, t: float, events: list[tuple[str | None, str, dict]], state: dict | None = None,
               interactions: list[dict] = ()) -> int | None:
        """Write ``events`` (user, kind, data), the waiting poses, the new ``interactions`` and the
        session's ``state`` in one transaction; returns the last event's id."""
        last: list[int | None] = [None]

        def work(cur: sqlite3.Cursor) -> None:
            self._write_poses(cur)
            for user, kind, data in events:
                cur.execute("INSERT INTO events (t, user, kind, data) VALUES (?, ?, ?, ?)", (t, user, kind, _json(data)))
                last[0] = int(cur.lastrowid)
            cur.executemany("INSERT INTO interactions (data) VALUES (?)", [(_json(i),) for i in interactions])
            if state is not None:
                cur.execute("INSERT OR REPLACE INTO state (id, event_id, t, data) VALUES (1, ?, ?, ?)",
                            (last[0], t, _json(state)))

        with self._lock:
            self._transaction(work)
        return last[0]

    def pose(self, t: float, user: str, seq: int, hand, props: dict | None = None) -> None:
        """A hand pose, and the tracked props' positions it reported (``props``: id → [x, y, z])."""
        with self._lock:
            if not self._poses:
                self._oldest_pose_t = t
            self._poses.append((t, user, seq, float(hand[0]), float(hand[1]), float(hand[2])))
            if len(self._poses) > POSE_BUFFER_MAX:
                del self._poses[:len(self._poses) - POSE_BUFFER_MAX]
            if props:
                self._prop_poses.extend((t, user, seq, pid, float(p[0]), float(p[1]), float(p[2]))
                                        for pid, p in props.items())
                if len(self._prop_poses) > POSE_BUFFER_MAX:
                    del self._prop_poses[:len(self._prop_poses) - POSE_BUFFER_MAX]
            if len(self._poses) >= POSE_BATCH or t - self._oldest_pose_t >= POSE_FLUSH_S:
                self._oldest_pose_t = t  # (a failed write is tried again in POSE_FLUSH_S, not at once)
                self._transaction(self._write_poses)

    # --- resuming -----------------------------------------------------------------------------

    def state(self) -> tuple[dict, float] | None:
        """The last committed session state and its time, or None for a new log."""
        with self._lock:
            row = self._db.execute("SELECT data, t FROM state WHERE id = 1").fetchone()
        return None if row is None else (json.loads(row[0]), float(row[1]))

    def interactions(self) -> list[dict]:
        with self._lock:
            rows = self._db.execute("SELECT data FROM interactions ORDER BY id").fetchall()
        return [json.loads(r[0]) for r in rows]

    def last_time(self) -> float:
        """The latest time in the log (events or poses); 0 for a new log."""
        with self._lock:
            a = self._db.execute("SELECT MAX(t) FROM events").fetchone()[0]
            b = self._db.execute("SELECT MAX(t) FROM poses").fetchone()[0]
        return max([x for x in (a, b) if x is not None], default=0.0)

    def meta(self) -> dict[str, str]:
        with self._lock:
            return dict(self._db.execute("SELECT key, value FROM meta").fetchall())

    def delete_meta(self, keys: list[str]) -> None:
        with self._lock:
            self._db.executemany("DELETE FROM meta WHERE key = ?", [(k,) for k in keys])

    def set_meta(self, values: dict[str, str]) -> None:
        with self._lock:
            cur = self._db.cursor()
            cur.execute("BEGIN")
            cur.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", list(values.items()))
            cur.execute("COMMIT")

    def _write_poses(self, cur: sqlite3.Cursor) -> None:
        """Insert the waiting poses (the buffer is cleared by the caller once the commit is done)."""
        if self._poses:
            cur.executemany("INSERT INTO poses (t, user, seq, x, y, z) VALUES (?, ?, ?, ?, ?, ?)", self._poses)
        if self._prop_poses:
            cur.executemany("INSERT INTO prop_poses (t, user, seq, prop, x, y, z) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            self._prop_poses)

    def _transaction(self, work) -> None:
        """``work(cursor)`` in one transaction; the poses it wrote leave the buffer on commit."""
        cur = self._db.cursor()
        try:
            cur.execute("BEGIN")
            work(cur)
            cur.execute("COMMIT")
        except BaseException:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise
        self._poses.clear()
        self._prop_poses.clear()

    def flush(self) -> None:
        """Write the waiting poses now."""
        with self._lock:
            self._transaction(self._write_poses)

    def events(self, after: int = 0, limit: int = 100, kind: str | None = None) -> list[dict]:
        """Events with id > ``after``, oldest first (a page of at most ``limit``), as dicts."""
        return [{"id": i, "t": t, "user": u, "kind": k, "data": json.loads(d)}
                for i, t, u, k, d in self._page(after, limit, kind)]

    def events_json(self, after: int = 0, limit: int = 100, kind: str | None = None) -> str:
        """The same page as JSON text, ``{"events": [...], "logging": true}``, each event's data
        spliced in as stored (the server wrote it as JSON): no parsing and encoding again of up to
        a thousand events, which would hold the interpreter while poses wait."""
        rows = self._page(after, limit, kind)
        items = ",".join(f'{{"id":{i},"t":{json.dumps(t)},"user":{json.dumps(u)},"kind":{json.dumps(k)},"data":{d}}}'
                         for i, t, u, k, d in rows)
        return f'{{"events":[{items}],"logging":true}}'

    def _page(self, after: int, limit: int, kind: str | None) -> list[tuple]:
        """Read on a read-only connection of its own, opened for the call (WAL lets readers run
        beside the writer): a reader never holds ``_lock``, so the writes on the event loop never
        wait for it; call it from a thread (the app's ``/events`` runs in FastAPI's threadpool)."""
        limit = max(1, min(int(limit), 1000))
        after = max(0, min(int(after), 2**63 - 1))  # ids are SQLite's signed 64-bit integers
        sql = "SELECT id, t, user, kind, data FROM events WHERE id > ?"
        args: list = [after]
        if kind is not None:
            sql += " AND kind = ?"
            args.append(kind)
        sql += " ORDER BY id LIMIT ?"
        args.append(limit)
        reader = sqlite3.connect(self.path.resolve().as_uri() + "?mode=ro", uri=True, timeout=BUSY_TIMEOUT_MS / 1000)
        try:
            return reader.execute(sql, args).fetchall()
        finally:
            reader.close()

    def pose_count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM poses").fetchone()[0])

    def integrity(self) -> str:
        with self._lock:
            return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        try:
            self.flush()
        except sqlite3.Error:  # the disk is still full: what could not be written is lost now
            pass
        with self._lock:
            self._db.close()


def _private(path: Path) -> None:
    """``path`` readable and writable by its owner only (0600), created so if missing: the log
    holds the session's data and the tokens' hashes."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    os.close(fd)
    os.chmod(path, 0o600)


def _json(data) -> str:
    """Compact JSON; Python's reader takes back the inf a degenerate gain may hold."""
    return json.dumps(data, separators=(",", ":"))
