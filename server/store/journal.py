"""What of the traffic goes to the session log, and how a restarted server resumes from it.

The app hands every handled message and its answers here before anything is sent; one SQLite
transaction then holds the events (the accepted client event, the logged answers), the new
interactions and, when the session changed, its resumable state. So a server killed at any
instant and started again on the same log resumes exactly where its last acknowledged answer
left it. Poses go to the pose table in batches (see ``eventlog``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sqlite3

from pydantic import BaseModel

from pihr.protocol import ErrorMsg
from pihr.server.session.machine import Interaction
from pihr.server.session.snapshot import SnapshotMismatch, restore, snapshot
from pihr.server.store.eventlog import EventLog
from pihr.server.sync.manager import Outgoing, Record, SyncManager, _echo, public_scene, token_hash

LOGGED_OUT = {"welcome": "join", "task": "task", "plan": "plan", "reset_prompt": "reset_prompt",
              "reset_clear": "reset_done", "error": "error", "session_done": "session_done"}
"""Frames the server sends that go to the log, and the event kind they are logged as."""
LOGGED_IN = {"grabbed", "placed", "reset_done", "pick", "place", "bye"}
"""Client frames logged as events (poses go to the pose table)."""
STATELESS_OUT = {"offset", "error"}
"""Answers that never come with a change of the session's state."""


class LogMismatch(RuntimeError):
    """The log belongs to another session (scene, method, strategy or mode)."""


def identity(sync: SyncManager, method: str, strategy: str, mode: str) -> dict[str, str]:
    """What a log must have been written by to be resumed: the scene (hashed) and the settings."""
    scene = json.dumps(public_scene(sync.session.spec), sort_keys=True, default=str)
    return {"scene": sync.session.spec.name, "scene_sha256": hashlib.sha256(scene.encode()).hexdigest(),
            "method": method, "strategy": strategy, "mode": mode,
            "translation_rule": sync.session.spec.thresholds.translation_rule,
            "reset_aware": str(sync.session.planner.settings.reset_aware).lower()}


def stored_token_hashes(log: EventLog) -> dict[str, str]:
    """The hashes of the tokens this log's users had the first time (users keep their tokens;
    the log keeps only ``token_hash``es). An old log's plain tokens are hashed on read."""
    meta = log.meta()
    hashes = {u: token_hash(t) for u, t in json.loads(meta.get("tokens", "{}")).items()}
    return {**hashes, **json.loads(meta.get("token_hashes", "{}"))}


def open_log(log: EventLog, sync: SyncManager, ident: dict[str, str]) -> bool:
    """Check that ``log`` is this session's (or new), remember the tokens, and resume ``sync``'s
    session from the log's last state. Returns True when a state was resumed."""
    meta = log.meta()
    clash = {k: (meta[k], v) for k, v in ident.items() if k in meta and meta[k] != v}
    if clash:
        what = ", ".join(f"{k} {a!r} in the log, {b!r} now" for k, (a, b) in clash.items())
        raise LogMismatch(f"{log.path} is the log of another session ({what}); use another --db")
    log.set_meta({**ident, "token_hashes": json.dumps(sync.token_hashes, sort_keys=True)})
    log.delete_meta(["tokens"])  # an old log's plain tokens: hashed now, gone from the file
    saved = log.state()
    if saved is None:
        return False
    try:
        restore(sync.session, saved[0])
    except SnapshotMismatch as e:
        raise LogMismatch(f"{log.path}: {e}") from None
    sync.session.interactions = [Interaction(**i) for i in log.interactions()]
    return True


class Journal:
    """Logs each handled message with its answers (one transaction), before they are sent."""

    RETRY_S = 1.0
    """While the log cannot be written, try again at most this often (each try may wait for the
    database's busy timeout)."""
    BACKLOG_MAX = 200_000
    """Events kept in memory while the log cannot be written; beyond, the oldest are dropped
    (and counted)."""

    def __init__(self, log: EventLog, sync: SyncManager) -> None:
        self.log = log
        self.sync = sync
        self._logged_interactions = len(sync.session.interactions)
        self.status = "ok"
        """``ok``, or why the log cannot be written now (the session goes on in memory)."""
        self._backlog: list[tuple[float, list, list]] = []
        """(time, events, interactions) not written yet, oldest first, each with its own time."""
        self._state: dict | None = None
        """The newest state not written yet."""
        self._next_try = 0.0
        self.dropped = 0
        self.notices: list[tuple[str, str]] = []
        """(code, message) for every user, when the log fails or comes back; the app sends them."""
        self._refused: dict[str, dict] = {}
        """Bucket (a joined user's connection, or an address for connections not joined) → its
        refused frames not written yet: counts by code, the last message, the connections, who,
        and when its last ``refused`` row was written."""

    def commit(self, record: Record) -> list[Outgoing]:
        """Log one frame's record (``SyncManager.receive``): the message, if it parsed, and its
        answers. Returns what everybody must be told besides: that the log failed, or is back."""
        if record.refused:
            self._refuse(record)
        else:
            self._commit(record.now, record.user, record.message, record.frames)
        notices = [Outgoing(ErrorMsg(code=c, message=m)) for c, m in self.notices]
        self.notices.clear()
        return notices

    def _commit(self, now: float, user: str | None, msg: BaseModel | None, frames: list[Outgoing]) -> None:
        if msg is not None and msg.type == "pose" and frames and frames[0].message.type == "offset" \
                and all(f.refresh for f in frames[1:]):
            self._pose(now, user, msg)  # the common case, every pose: no event, no change (a hands' refresh at most)
            return
        events: list[tuple[str | None, str, dict]] = []
        refused = any(f.message.type == "error" for f in frames)
        if msg is not None and user is not None and not refused:
            if msg.type == "pose":
                self._pose(now, user, msg)
            elif msg.type in LOGGED_IN:
                events.append((user, msg.type, msg.model_dump(exclude_none=True)))
        for f in frames:
            kind = LOGGED_OUT.get(f.message.type)
            if kind is not None:
                events.append((f.user or self.sync.conn_user.get(f.conn or "") or user, kind, f.message.model_dump()))
        changed = any(f.message.type not in STATELESS_OUT and not f.refresh for f in frames) or \
            (msg is not None and msg.type in LOGGED_IN - {"bye"} and not refused)
        session = self.sync.session
        fresh = session.interactions[self._logged_interactions:]
        if not events and not changed and not fresh:
            return
        self._logged_interactions = len(session.interactions)
        self._write(now, events, snapshot(session) if changed or fresh else None,
                    [dataclasses.asdict(i) for i in fresh])

    # --- writing, and going on without the disk ---------------------------------------------------

    def _pose(self, now: float, user: str, msg) -> None:
        try:
            self.log.pose(now, user, msg.seq, msg.hand, msg.props)
        except sqlite3.Error as e:
            self._failed(now, e)

    def _write(self, now: float, events: list, state: dict | None, interactions: list) -> None:
        """Write through the backlog: normally it holds just this message's events, written in one
        transaction with the newest state. When the database refuses (disk full, locked, gone),
        everything stays in memory, each batch with its own time; users are told once, and it is
        all written, oldest first, when the database takes writes again."""
        if state is not None:
            self._state = state
        self._backlog.append((now, events, interactions))
        if self.status != "ok":
            self._trim()
            if now < self._next_try:
                return
        try:
            while self._backlog:
                t, evs, its = self._backlog[0]
                last = len(self._backlog) == 1
                self.log.commit(t, evs, self._state if last else None, its)
                self._backlog.pop(0)
                if last:
                    self._state = None
        except sqlite3.Error as e:
            self._failed(now, e)
            return
        if self.status != "ok":
            self.status = "ok"
            self.notices.append(("log_restored", f"the session log {self.log.path} is written again; "
                                                 f"{self.dropped} events were lost while it was not"))

    def _trim(self) -> None:
        n = sum(len(evs) for _, evs, _ in self._backlog)
        while n > self.BACKLOG_MAX and len(self._backlog) > 1:
            n -= len(self._backlog[0][1])
            self.dropped += len(self._backlog.pop(0)[1])

    def _failed(self, now: float, error: Exception) -> None:
        self._next_try = now + self.RETRY_S
        if self.status == "ok":
            self.status = f"not written: {error}"
            self.notices.append(("log_unavailable", f"the session log {self.log.path} cannot be written ({error}); "
                                                    f"the session goes on in memory and is written when it can be"))

    # --- refused frames: counted, one row per interval per user, or per address ---------------

    def _refuse(self, record: Record) -> None:
        """A frame refused at the edge: counted, and a ``refused`` row written when the last one of
        its bucket is ``refused_log_interval_s`` old (so the first at once), else later. A joined
        user's refusals are its own bucket; those of connections not joined are their address's,
        however many connections it opens and closes (a flood of short-lived guessing connections
        costs one row a second, not one a connection)."""
        conn = record.conn or "?"
        key = self._bucket(conn, record.user)
        r = self._refused.setdefault(key, {"counts": {}, "written": float("-inf"), "user": record.user,
                                           "conns": set()})
        r["conns"].add(conn)
        for f in record.frames:
            if f.message.type == "error":
                r["counts"][f.message.code] = r["counts"].get(f.message.code, 0) + 1
                r["message"] = _echo(f.message.message)
        if record.now - r["written"] >= self.sync.limits.refused_log_interval_s:
            self._write_refused(record.now, key)

    def _bucket(self, conn: str, user: str | None) -> str:
        if user is not None:
            return f"user {user} on {conn}"
        return f"address {self.sync.admission.addresses.get(conn)}"

    def _write_refused(self, now: float, key: str) -> None:
        r = self._refused[key]
        if not r["counts"]:
            return
        r["written"] = now
        where = {"conn": next(iter(r["conns"]))} if r["user"] is not None else \
            {"address": key.removeprefix("address "), "connections": len(r["conns"])}
        data = {**where, "counts": r["counts"], "last": r.get("message", "")}
        r["counts"], r["conns"] = {}, set()
        self._write(now, [(r["user"], "refused", data)], None, [])

    def closed(self, now: float, conn: str) -> None:
        """``conn`` closed: its user's refusals not written yet go in one last row; its address's
        too when no other connection of the address is waiting, else with the address's next row
        (``flush_due``): a flood of overlapping connections costs a row a second, not one each."""
        user = self.sync.conn_user.get(conn)
        if user is not None:
            key = self._bucket(conn, user)
            if key in self._refused:
                self._write_refused(now, key)
                del self._refused[key]
        key = self._bucket(conn, None)
        address = self.sync.admission.addresses.get(conn)
        if key in self._refused and not any(a == address for c, (a, _) in self.sync.admission.pending.items()
                                            if c != conn):
            self._write_refused(now, key)
            del self._refused[key]
        self.flush_due(now)

    def flush_due(self, now: float, everything: bool = False) -> None:
        """Write the buckets whose last row is an interval old (all of them: ``everything``, as the
        server stops); an address's bucket is dropped once written with none of its connections
        left waiting, so the buckets stay as few as the addresses that are refused now."""
        waiting = {a for a, _ in self.sync.admission.pending.values()}
        for key in list(self._refused):
            r = self._refused[key]
            if everything or now - r["written"] >= self.sync.limits.refused_log_interval_s:
                self._write_refused(now, key)
                if r["user"] is None and key.removeprefix("address ") not in {str(a) for a in waiting}:
                    del self._refused[key]

    def leave(self, now: float, user: str, conn: str, why: str = "closed") -> None:
        self._write(now, [(user, "leave", {"conn": conn, "why": why})], None, [])
