"""The session's state as plain JSON data, and back: what a restarted server resumes from.

Everything that a decision or an offset depends on is here (props, objects, captures, the script
cursor, each user's phase, plan, warp and carried offset, the counters), with every float as it
was, so that a restored session answers the next pose exactly as the one that was killed would
have. A decision being made apart (``Session.deferred``) is kept as what it was for, and made
again after the restart (``Session.to_resume``). The plan is kept without its candidates (the "why" data is in the log, not needed to go
on). The interactions are not part of it: the log keeps them one row each. A game the session follows is kept
as its moves (``ChessGame.to_dict``) and made again from them; a snapshot without ``game`` (written before
games, or of a session without one) restores a session without one.
"""

from __future__ import annotations

import numpy as np

from pihr.protocol import Phase
from pihr.server.engine import Decision, Redirection
from pihr.server.session.figures import new_stats
from pihr.server.session.game import ChessGame, GameError
from pihr.server.session.machine import Session

SNAPSHOT_VERSION = 1


def _arr(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _np(a) -> np.ndarray | None:
    return None if a is None else np.asarray(a, dtype=float)


_PLAN_ARRAYS = ("location", "virtual_target", "origin_real", "origin_virtual")
_PLAN_SCALARS = ("method", "kind", "prop", "obj", "theta", "gain", "needs_reset", "fallback")
_REDIRECTION = ("origin", "origin_offset", "real_target", "virtual_target")
_USER_ARRAYS = ("hand_real", "hand_virtual", "target", "idle_offset")
_USER_SCALARS = ("phase", "obj", "prop", "move", "move_start_t", "move_distance", "move_resets", "plan_ms",
                 "late_event_ok", "last_pose_t")


def _plan(d: Decision | None) -> dict | None:
    if d is None:
        return None
    out = {k: _arr(getattr(d, k)) for k in _PLAN_ARRAYS}
    out.update({k: getattr(d, k) for k in _PLAN_SCALARS})
    out["needs_reset"] = bool(out["needs_reset"])
    out["theta"], out["gain"] = float(out["theta"]), float(out["gain"])
    return out


def _unplan(data: dict | None) -> Decision | None:
    if data is None:
        return None
    return Decision(**{k: _np(data[k]) for k in _PLAN_ARRAYS}, **{k: data[k] for k in _PLAN_SCALARS})


def snapshot(session: Session) -> dict:
    """The session's resumable state (JSON-ready)."""
    users = {}
    for uid, u in session.users.items():
        entry = {k: _arr(getattr(u, k)) for k in _USER_ARRAYS}
        entry.update({k: getattr(u, k) for k in _USER_SCALARS})
        entry["phase"] = u.phase.value  # the wire string: plain JSON data, read back by ``restore``
        entry["redirection"] = None if u.redirection is None else \
            {k: _arr(getattr(u.redirection, k)) for k in _REDIRECTION}
        entry["plan"] = _plan(u.plan)
        entry["stats"] = dict(u.stats)
        entry["pending"] = None if u.pending is None else u.pending.spec()
        users[uid] = entry
    return {"version": SNAPSHOT_VERSION, "props": _arr(session.scene.props), "objects": _arr(session.scene.objects),
            "held": {str(k): v for k, v in session.held.items()}, "removed": sorted(session.removed),
            "cursor": session.cursor, "started": session.started, "done": session.done,
            "ended_t": session.ended_t, "users": users,
            "game": None if session.game is None else session.game.to_dict()}


class SnapshotMismatch(ValueError):
    """The snapshot was taken of another scene (other users, props or objects)."""


def restore(session: Session, data: dict) -> Session:
    """Put ``data`` (from :func:`snapshot`) into ``session``, a fresh session on the same scene."""
    if data.get("version") != SNAPSHOT_VERSION:
        raise SnapshotMismatch(f"snapshot version {data.get('version')!r}; this server reads {SNAPSHOT_VERSION}")
    props, objects = np.asarray(data["props"], dtype=float), np.asarray(data["objects"], dtype=float)
    if props.shape != session.scene.props.shape or objects.shape != session.scene.objects.shape \
            or set(data["users"]) != set(session.users):
        raise SnapshotMismatch("the log was written for another scene (users, props or objects differ)")
    stored = data.get("game")  # absent in snapshots written before games
    if (stored is None) != (session.game is None):
        raise SnapshotMismatch("the log was written for another scene (one follows a game, the other not)")
    game = None
    if stored is not None:
        try:
            game = ChessGame.from_dict(session.spec.game, session.spec.objects, stored)
        except (GameError, ValueError, KeyError, TypeError) as e:
            raise SnapshotMismatch(f"the log's game does not replay on this scene: {e}") from None
    scene = session.scene
    for i, p in enumerate(props):
        scene = scene.with_prop(i, p)
    for i, o in enumerate(objects):
        scene = scene.with_object(i, o)
    session.scene = scene
    session.held = {int(k): v for k, v in data["held"].items()}
    session.removed = set(int(i) for i in data["removed"])
    session.cursor, session.started, session.done = int(data["cursor"]), bool(data["started"]), bool(data["done"])
    session.ended_t = None if data.get("ended_t") is None else float(data["ended_t"])  # None in older logs
    if game is not None:
        session.game = game
    for uid, entry in data["users"].items():
        u = session.users[uid]
        for k in _USER_ARRAYS:
            setattr(u, k, _np(entry[k]))
        for k in _USER_SCALARS:
            setattr(u, k, entry[k])
        u.phase = Phase(entry["phase"])  # stored as its wire string
        r = entry["redirection"]
        u.redirection = None if r is None else Redirection(*(_np(r[k]) for k in _REDIRECTION))
        u.plan = _unplan(entry["plan"])
        u.stats = {**new_stats(), **entry["stats"]}  # a counter added since the snapshot starts at 0
        u.pending = None
    # Decisions under way when the state was written are made again (``Session.resume_pending``).
    session.to_resume = {uid: e["pending"] for uid, e in data["users"].items() if e.get("pending")}
    return session
