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

from pydantic import BaseModel

from .eventlog import EventLog
from .session.machine import Interaction
from .session.snapshot import SnapshotMismatch, restore, snapshot
from .sync import Outgoing, SyncManager, public_scene

LOGGED_OUT = {"welcome": "join", "task": "task", "plan": "plan", "reset_prompt": "reset_prompt",
              "reset_clear": "reset_done", "error": "error"}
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
            "method": method, "strategy": strategy, "mode": mode}


def stored_tokens(log: EventLog) -> dict[str, str]:
    """The tokens the server made for this log's users the first time (users keep them)."""
    return json.loads(log.meta().get("tokens", "{}"))


def open_log(log: EventLog, sync: SyncManager, ident: dict[str, str]) -> bool:
    """Check that ``log`` is this session's (or new), remember the tokens, and resume ``sync``'s
    session from the log's last state. Returns True when a state was resumed."""
    meta = log.meta()
    clash = {k: (meta[k], v) for k, v in ident.items() if k in meta and meta[k] != v}
    if clash:
        what = ", ".join(f"{k} {a!r} in the log, {b!r} now" for k, (a, b) in clash.items())
        raise LogMismatch(f"{log.path} is the log of another session ({what}); use another --db")
    log.set_meta({**ident, "tokens": json.dumps(sync.tokens)})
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

    def __init__(self, log: EventLog, sync: SyncManager) -> None:
        self.log = log
        self.sync = sync
        self._logged_interactions = len(sync.session.interactions)

    def commit(self, now: float, user: str | None, msg: BaseModel | None, frames: list[Outgoing]) -> None:
        """Log one handled message (``msg`` None: a frame refused at the edge) and its answers."""
        if msg is not None and msg.type == "pose" and len(frames) == 1 and frames[0].message.type == "offset":
            self.log.pose(now, user, msg.seq, msg.hand)  # the common case, every pose: no event, no change
            return
        events: list[tuple[str | None, str, dict]] = []
        refused = any(f.message.type == "error" for f in frames)
        if msg is not None and user is not None and not refused:
            if msg.type == "pose":
                self.log.pose(now, user, msg.seq, msg.hand)
            elif msg.type in LOGGED_IN:
                events.append((user, msg.type, msg.model_dump(exclude_none=True)))
        for f in frames:
            kind = LOGGED_OUT.get(f.message.type)
            if kind is not None:
                events.append((f.user or self.sync.conn_user.get(f.conn or "") or user, kind, f.message.model_dump()))
        changed = any(f.message.type not in STATELESS_OUT for f in frames) or \
            (msg is not None and msg.type in LOGGED_IN - {"bye"} and not refused)
        session = self.sync.session
        fresh = session.interactions[self._logged_interactions:]
        if not events and not changed and not fresh:
            return
        self._logged_interactions = len(session.interactions)
        self.log.commit(now, events, snapshot(session) if changed or fresh else None,
                        [dataclasses.asdict(i) for i in fresh])

    def leave(self, now: float, user: str, conn: str) -> None:
        self.log.record(now, user, "leave", {"conn": conn})
