"""``pihr export RUN.db --out DIR``: a session log as CSV files that pandas or R read directly.

The log is opened read-only (a running server's log can be exported while it writes). Files, one
row per record, a header row, UTF-8, ``,``-separated, empty cells for missing values; their columns
are documented in ``docs/study.md``:

- ``events.csv``: every client event and every answer logged, in order (``data`` is the message as
  JSON; the most used fields are also columns of their own);
- ``interactions.csv``: every redirection, with its gains and whether it needed a reset;
- ``poses.csv``: every hand pose the server received;
- ``users.csv``: each user's figures at the end of the log (moves, redirections, resets, hand
  distance, first and last event times);
- ``meta.csv``: what wrote the log (scene, its hash, method, strategy, mode) — never the tokens.
"""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

from pihr.server.session.figures import new_stats, stats_metrics, user_figures

EVENT_COLUMNS = ("id", "t", "user", "kind", "seq", "phase", "object", "prop", "reset",
                 "physical_x", "physical_y", "virtual_x", "virtual_y", "data")
INTERACTION_COLUMNS = ("id", "user", "move", "phase", "object", "prop", "needs_reset", "theta_deg", "gain",
                       "theta_from_reset_deg", "gain_from_reset", "over_from_reset", "decision_ms")
POSE_COLUMNS = ("id", "t", "user", "seq", "x", "y", "z")
USER_COLUMNS = ("user", "moves", "redirections", "resets", "reset_rate", "hand_distance_m",
                "hand_distance_per_move_m", "post_reset_over_threshold", "post_reset_over_threshold_rate",
                "first_t", "last_t")
SECRET_META = {"tokens", "viewer_token"}


class ExportError(RuntimeError):
    pass


def _connect(path: Path) -> sqlite3.Connection:
    if not path.is_file():
        raise ExportError(f"{path}: no such log")
    try:
        db = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)  # as_uri escapes # ? %
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    except sqlite3.DatabaseError as e:
        raise ExportError(f"{path}: not a pihr session log ({e})") from None
    if not {"events", "poses", "interactions", "meta"} <= tables:
        raise ExportError(f"{path}: not a pihr session log (tables {sorted(tables)})")
    return db


def _xy(v, i):
    return "" if not isinstance(v, list) or len(v) <= i else v[i]


def _write(path: Path, columns, rows) -> int:
    n = 0
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for row in rows:
            w.writerow(["" if v is None else v for v in row])
            n += 1
    return n


def export(db_path: str | Path, out: str | Path) -> dict[str, int]:
    """Write the CSV files; returns the rows written per file."""
    db = _connect(Path(db_path))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    counts = {}

    def events():
        for eid, t, user, kind, data in db.execute("SELECT id, t, user, kind, data FROM events ORDER BY id"):
            try:
                d = json.loads(data)
            except ValueError:
                d = {}
            yield (eid, t, user, kind, d.get("seq"), d.get("phase"), d.get("object"), d.get("prop"),
                   d.get("reset"), _xy(d.get("physical_target"), 0), _xy(d.get("physical_target"), 1),
                   _xy(d.get("virtual_target"), 0), _xy(d.get("virtual_target"), 1), data)

    counts["events.csv"] = _write(out / "events.csv", EVENT_COLUMNS, events())

    def interactions():
        for iid, data in db.execute("SELECT id, data FROM interactions ORDER BY id"):
            d = json.loads(data)
            yield (iid, d.get("user"), d.get("move"), d.get("phase"), d.get("object"), d.get("prop"),
                   d.get("needs_reset"), d.get("theta"), d.get("gain"), d.get("theta_from_reset"),
                   d.get("gain_from_reset"), d.get("over_from_reset"), d.get("decision_ms"))

    counts["interactions.csv"] = _write(out / "interactions.csv", INTERACTION_COLUMNS, interactions())
    counts["poses.csv"] = _write(out / "poses.csv", POSE_COLUMNS,
                                 db.execute("SELECT id, t, user, seq, x, y, z FROM poses ORDER BY id"))
    counts["users.csv"] = _write(out / "users.csv", USER_COLUMNS, user_rows(db))
    meta = [(k, v) for k, v in db.execute("SELECT key, value FROM meta ORDER BY key") if k not in SECRET_META]
    counts["meta.csv"] = _write(out / "meta.csv", ("key", "value"), meta)
    db.close()
    return counts


def _stats(db: sqlite3.Connection) -> dict[str, dict]:
    """Each user's counters in the log's last session state (none before the first state)."""
    row = db.execute("SELECT data FROM state WHERE id = 1").fetchone() if _has(db, "state") else None
    if row is None:
        return {}
    return {uid: {**new_stats(), **u.get("stats", {})} for uid, u in json.loads(row[0]).get("users", {}).items()}


def user_rows(db: sqlite3.Connection):
    """Each user's figures from the log's last session state (the session's own counters)."""
    out = []
    for uid, s in _stats(db).items():
        f = user_figures(s)
        out.append((uid, *(f[k] for k in USER_COLUMNS[1:-2]), s["first_t"], s["last_t"]))
    return out


def _has(db: sqlite3.Connection, table: str) -> bool:
    return db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (table,)).fetchone() is not None


def log_run(db_path: str | Path) -> dict:
    """A session log as one run record of the report (the shape ``pihr simulate`` writes): its
    condition from the meta (method, and strategy for PIHR other than equivalent), its subject
    the scene's name, its figures from the session's own counters."""
    db = _connect(Path(db_path))
    meta = dict(db.execute("SELECT key, value FROM meta"))
    stats = _stats(db)
    db.close()
    if not stats:
        raise ExportError(f"{db_path}: the log holds no session state yet")
    method, strategy = meta.get("method", "?"), meta.get("strategy", "equivalent")
    condition = method if method != "pihr" or strategy == "equivalent" else f"{method}/{strategy}"
    return {"method": condition, "seed": meta.get("scene", str(db_path)), "source": str(db_path),
            "translation_rule": meta.get("translation_rule"), **stats_metrics(stats)}
