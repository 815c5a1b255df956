"""``pihr export RUN.db --out DIR``: a session log as CSV files that pandas or R read directly.

The log is opened read-only (a running server's log can be exported while it writes). Files, one
row per record, a header row, UTF-8, ``,``-separated, empty cells for missing values; their columns
are documented in ``docs/study.md``:

- ``events.csv``: every client event and every answer logged, in order (``data`` is the message as
  JSON; the most used fields are also columns of their own);
- ``interactions.csv``: every redirection, with its gains and whether it needed a reset;
- ``poses.csv``: every hand pose the server received;
- ``prop_poses.csv``: every tracked prop's position a pose reported (user, seq: the pose's);
- ``users.csv``: each user's figures at the end of the log (moves, redirections, resets, hand
  distance, first and last event times);
- ``meta.csv``: what wrote the log (scene, its hash, method, strategy, mode) — never the tokens.

A log is untrusted input (it may come from anyone; docs/reliability.md, "Untrusted files"): its
schema must be exactly the one ``EventLog`` creates (no view, trigger, generated column, extra or
altered table), every cell has the type and at most the size its column allows, and the CSV
written is bounded by the log's size; string cells a spreadsheet would run as a formula are
escaped. Anything else is an ``ExportError`` naming the file, table and row.
"""

from __future__ import annotations

import csv
import json
import math
import sqlite3
from collections.abc import Iterable, Iterator
from pathlib import Path

from pihr.server.session.figures import new_stats, stats_metrics, user_figures
from pihr.server.store.eventlog import SCHEMA

EVENT_COLUMNS = ("id", "t", "user", "kind", "seq", "phase", "object", "prop", "reset",
                 "physical_x", "physical_y", "virtual_x", "virtual_y", "data")
INTERACTION_COLUMNS = ("id", "user", "move", "phase", "object", "prop", "needs_reset", "theta_deg", "gain",
                       "theta_from_reset_deg", "gain_from_reset", "over_from_reset", "decision_ms", "cut")
POSE_COLUMNS = ("id", "t", "user", "seq", "x", "y", "z")
PROP_POSE_COLUMNS = ("id", "t", "user", "seq", "prop", "x", "y", "z")
OPTIONAL_TABLES = {"prop_poses"}
"""Tables a log written by an older pihr may lack (and not yet opened by a newer server): exported
empty."""
USER_COLUMNS = ("user", "moves", "redirections", "resets", "reset_rate", "hand_distance_m",
                "hand_distance_per_move_m", "post_reset_over_threshold", "post_reset_over_threshold_rate",
                "first_t", "last_t")
SECRET_META = {"tokens", "token_hashes", "viewer_token"}
"""Meta keys never exported: the tokens, their hashes (a weak token falls to a guess offline)."""

TEXT_MAX_BYTES = 1024
"""Longest user id, event kind or meta key accepted (UTF-8 bytes): the server's are a few bytes."""
DATA_MAX_BYTES = 256 * 1024
"""Longest JSON cell of ``events``/``interactions`` and meta value: 4× the largest frame the server
accepts (``max_frame_bytes``), so no message it logged is refused."""
STATE_MAX_BYTES = 16 * 1024 * 1024
"""Longest session state (one JSON row; a chess demo's is under 2 KiB)."""
OUTPUT_FACTOR = 8
OUTPUT_SLACK = 1024 * 1024
"""The CSV written may total at most ``OUTPUT_FACTOR`` × the log's size (its file and WAL) +
``OUTPUT_SLACK`` characters: a real log's CSV is about 1.3× its size, and no honest cell grows
more than ~3× in CSV (a float's digits, a doubled quote)."""
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
"""A string cell starting with one of these is read as a formula by spreadsheets (OWASP, CSV
injection): it is written with a ``'`` before it."""

COLUMN_TYPES: dict[str, dict[str, tuple[type, ...]]] = {
    "events": {"id": (int,), "t": (int, float), "user": (str, type(None)), "kind": (str,), "data": (str,)},
    "poses": {"id": (int,), "t": (int, float), "user": (str,), "seq": (int,), "x": (int, float),
              "y": (int, float), "z": (int, float)},
    "prop_poses": {"id": (int,), "t": (int, float), "user": (str,), "seq": (int,), "prop": (str,),
                   "x": (int, float), "y": (int, float), "z": (int, float)},
    "state": {"id": (int,), "event_id": (int, type(None)), "t": (int, float), "data": (str,)},
    "interactions": {"id": (int,), "data": (str,)},
    "meta": {"key": (str,), "value": (str,)},
}
"""The type each cell must have when read back (SQLite stores whatever it is given)."""
SIZE_LIMITS = {("events", "data"): DATA_MAX_BYTES, ("interactions", "data"): DATA_MAX_BYTES,
               ("meta", "value"): DATA_MAX_BYTES, ("state", "data"): STATE_MAX_BYTES}


class ExportError(RuntimeError):
    """A log that cannot be exported, with the file (and table and row) in the message."""


def _reference_schema() -> tuple[set[tuple], dict[str, list[tuple]]]:
    """``sqlite_master`` and every table's columns as ``EventLog`` creates them."""
    ref = sqlite3.connect(":memory:")
    ref.executescript(SCHEMA)
    master = set(ref.execute("SELECT type, name, tbl_name, sql FROM sqlite_master"))
    cols = {t: list(ref.execute(f"PRAGMA table_xinfo('{t}')"))
            for (t,) in ref.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    ref.close()
    return master, cols


def _check_schema(path: Path, db: sqlite3.Connection) -> None:
    """Refuse a file whose schema is not exactly ours: a view, trigger or generated column runs
    code or makes data on read; an extra, missing or altered table is someone else's file."""
    want, want_cols = _reference_schema()
    got = set(db.execute("SELECT type, name, tbl_name, sql FROM sqlite_master"))
    for kind in ("view", "trigger"):
        names = sorted(n for k, n, _, _ in got if k == kind)
        if names:
            raise ExportError(f"{path}: not a pihr session log ({kind} {', '.join(names)})")
    for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type='table'"):
        generated = [c[1] for c in db.execute("SELECT * FROM pragma_table_xinfo(?)", (name,)) if c[6] in (2, 3)]
        if generated:
            raise ExportError(f"{path}: not a pihr session log (table {name} has generated column "
                              f"{', '.join(generated)})")
    want_tables = {n for k, n, _, _ in want if k == "table"}
    got_tables = {n for k, n, _, _ in got if k == "table"}
    if got_tables - want_tables:
        raise ExportError(f"{path}: not a pihr session log (extra table {', '.join(sorted(got_tables - want_tables))})")
    missing_optional = (want_tables - got_tables) & OPTIONAL_TABLES
    want_tables -= missing_optional
    want = {row for row in want if row[2] not in missing_optional}
    if want_tables - got_tables:
        raise ExportError(f"{path}: not a pihr session log (missing table "
                          f"{', '.join(sorted(want_tables - got_tables))})")
    for name in sorted(want_tables):
        if list(db.execute("SELECT * FROM pragma_table_xinfo(?)", (name,))) != want_cols[name]:
            raise ExportError(f"{path}: not a pihr session log (table {name} has other columns than pihr's)")
    if got != want:
        odd = sorted(f"{k} {n}" for k, n, _, _ in got ^ want)
        raise ExportError(f"{path}: not a pihr session log (schema differs: {', '.join(odd)})")


def _has(db: sqlite3.Connection, table: str) -> bool:
    return db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?", (table,)).fetchone() is not None


def _connect(path: Path) -> sqlite3.Connection:
    """The log, read-only, with no function of its schema trusted, once its schema is ours."""
    if not path.is_file():
        raise ExportError(f"{path}: no such log")
    try:
        db = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)  # as_uri escapes # ? %
        db.execute("PRAGMA trusted_schema=OFF")
        db.execute("PRAGMA query_only=ON")
        _check_schema(path, db)
        _check_counts(path, db)
    except sqlite3.DatabaseError as e:
        raise ExportError(f"{path}: not a pihr session log ({e})") from None
    return db


def _input_size(path: Path) -> int:
    """The bytes a read sees: the file and its write-ahead log."""
    wal = path.with_name(path.name + "-wal")
    return path.stat().st_size + (wal.stat().st_size if wal.is_file() else 0)


def _check_counts(path: Path, db: sqlite3.Connection) -> None:
    """Every stored cell takes at least one byte of its row's header, so rows × columns can be at
    most the file's size: more means the file is lying (what the schema check already prevents)."""
    cells = sum(db.execute(f"SELECT count(*) FROM {t}").fetchone()[0] * len(cols) for t, cols in COLUMN_TYPES.items()
                if _has(db, t))
    if cells > _input_size(path):
        raise ExportError(f"{path}: not a pihr session log ({cells} cells cannot be stored in "
                          f"{_input_size(path)} bytes)")


def _rows(path: Path, db: sqlite3.Connection, table: str, where: str = "") -> Iterator[tuple]:
    """The table's rows in id order, each cell checked for its type and size."""
    types = COLUMN_TYPES[table]
    cols = list(types)
    order = "key" if table == "meta" else "id"
    try:
        for row in db.execute(f"SELECT {', '.join(cols)} FROM {table} {where} ORDER BY {order}"):
            for col, v in zip(cols, row):
                if not isinstance(v, types[col]):
                    raise ExportError(f"{path}: {table} row {row[0]!r:.40}: {col} is {type(v).__name__}, "
                                      f"not {' or '.join(t.__name__ for t in types[col])}")
                if isinstance(v, str):
                    limit = SIZE_LIMITS.get((table, col), TEXT_MAX_BYTES)
                    if len(v) > limit // 4 and len(v.encode("utf-8", "surrogatepass")) > limit:
                        raise ExportError(f"{path}: {table} row {row[0]!r:.40}: {col} is over {limit} bytes")
            yield row
    except sqlite3.DatabaseError as e:
        raise ExportError(f"{path}: table {table} cannot be read ({e})") from None


def _object(path: Path, table: str, rid, text: str) -> dict:
    """A JSON cell that must hold an object."""
    try:
        d = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise ExportError(f"{path}: {table} row {rid}: data is not JSON ({str(e)[:80]})") from None
    if not isinstance(d, dict):
        raise ExportError(f"{path}: {table} row {rid}: data is a JSON {type(d).__name__}, not an object")
    return d


def _scalar(v):
    """A JSON field as one cell: scalars as they are, anything else as its JSON."""
    return v if v is None or isinstance(v, (str, int, float)) else json.dumps(v, separators=(",", ":"))


def _xy(v, i):
    return "" if not isinstance(v, list) or len(v) <= i else _scalar(v[i])


def cell(v):
    """A value as a CSV cell: None empty, a string a spreadsheet would run as a formula with a
    ``'`` before it; numbers (negative ones too) stay numbers."""
    if v is None:
        return ""
    if isinstance(v, str) and v.startswith(FORMULA_START):
        return "'" + v
    return v


class _Budget:
    """A text sink that counts what goes through and stops at the export's bound."""

    def __init__(self, path: Path, limit: int) -> None:
        self.path, self.limit, self.used, self.f = path, limit, 0, None

    def write(self, s: str) -> None:
        self.used += len(s)
        if self.used > self.limit:
            raise ExportError(f"{self.path}: the CSV would exceed {self.limit} characters "
                              f"({OUTPUT_FACTOR}× the log's size + {OUTPUT_SLACK}): refused")
        self.f.write(s)


def _write(path: Path, columns, rows: Iterable, budget: _Budget | None = None) -> int:
    n = 0
    with path.open("w", newline="", encoding="utf-8", errors="surrogateescape") as f:
        sink = budget if budget is not None else f
        if budget is not None:
            budget.f = f
        w = csv.writer(sink)
        w.writerow(columns)
        for row in rows:
            w.writerow([cell(v) for v in row])
            n += 1
    return n


def export(db_path: str | Path, out: str | Path) -> dict[str, int]:
    """Write the CSV files; returns the rows written per file. On an error, the files this call
    wrote are removed (no half export is left to be mistaken for a whole one)."""
    db_path = Path(db_path)
    db = _connect(db_path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    budget = _Budget(db_path, OUTPUT_FACTOR * _input_size(db_path) + OUTPUT_SLACK)
    counts: dict[str, int] = {}

    def events():
        for eid, t, user, kind, data in _rows(db_path, db, "events"):
            d = _object(db_path, "events", eid, data)
            yield (eid, t, user, kind, *(_scalar(d.get(k)) for k in ("seq", "phase", "object", "prop", "reset")),
                   _xy(d.get("physical_target"), 0), _xy(d.get("physical_target"), 1),
                   _xy(d.get("virtual_target"), 0), _xy(d.get("virtual_target"), 1), data)

    def interactions():
        for iid, data in _rows(db_path, db, "interactions"):
            d = _object(db_path, "interactions", iid, data)
            yield (iid, *(_scalar(d.get(k)) for k in ("user", "move", "phase", "object", "prop", "needs_reset",
                                                       "theta", "gain", "theta_from_reset", "gain_from_reset",
                                                       "over_from_reset", "decision_ms", "cut")))

    files = (("events.csv", EVENT_COLUMNS, events), ("interactions.csv", INTERACTION_COLUMNS, interactions),
             ("poses.csv", POSE_COLUMNS, lambda: _rows(db_path, db, "poses")),
             ("prop_poses.csv", PROP_POSE_COLUMNS, lambda: _rows(db_path, db, "prop_poses") if _has(db, "prop_poses")
              else iter(())),
             ("users.csv", USER_COLUMNS, lambda: user_rows(db, db_path)),
             ("meta.csv", ("key", "value"),
              lambda: ((k, v) for k, v in _rows(db_path, db, "meta") if k not in SECRET_META)))
    started: list[str] = []
    try:
        for name, columns, rows in files:
            started.append(name)
            counts[name] = _write(out / name, columns, rows(), budget)
    except ExportError:
        for written in started:
            (out / written).unlink(missing_ok=True)
        raise
    finally:
        db.close()
    return counts


COUNTERS = {"moves": int, "redirections": int, "resets": int, "post_reset_over": int,
            "hand_distance": float, "first_t": float, "last_t": float}
"""A user's counters in the session state and the kind of number each must be."""


def _stats(db: sqlite3.Connection, path: Path | str = "log") -> dict[str, dict]:
    """Each user's counters in the log's last session state (none before the first state),
    each checked: a number of the right kind (the times may be null)."""
    path = Path(path)
    rows = list(_rows(path, db, "state", "WHERE id = 1"))
    if not rows:
        return {}
    state = _object(path, "state", 1, rows[0][3])
    users = state.get("users", {})
    if not isinstance(users, dict):
        raise ExportError(f"{path}: state row 1: users is a JSON {type(users).__name__}, not an object")
    out = {}
    for uid, u in users.items():
        where = f"{path}: state row 1: users.{uid[:40]}"
        if len(uid.encode("utf-8", "surrogatepass")) > TEXT_MAX_BYTES:
            raise ExportError(f"{where}: user id over {TEXT_MAX_BYTES} bytes")
        stats = u.get("stats", {}) if isinstance(u, dict) else None
        if not isinstance(stats, dict):
            raise ExportError(f"{where}: not an object with a stats object")
        s = {**new_stats(), **stats}
        for k, kind in COUNTERS.items():
            v = s[k]
            ok = (v is None and k in ("first_t", "last_t")) or (
                not isinstance(v, bool) and isinstance(v, int if kind is int else (int, float))
                and (kind is int or math.isfinite(v)))
            if not ok:
                raise ExportError(f"{where}.stats.{k} is {json.dumps(v)[:40]}, not {'an integer' if kind is int else 'a number'}")
        out[uid] = s
    return out


def user_rows(db: sqlite3.Connection, path: Path | str = "log") -> list[tuple]:
    """Each user's figures from the log's last session state (the session's own counters)."""
    out = []
    for uid, s in _stats(db, path).items():
        f = user_figures(s)
        out.append((uid, *(f[k] for k in USER_COLUMNS[1:-2]), s["first_t"], s["last_t"]))
    return out


def log_run(db_path: str | Path) -> dict:
    """A session log as one run record of the report (the shape ``pihr simulate`` writes): its
    condition from the meta (method, and strategy for PIHR other than equivalent), its subject
    the scene's name, its figures from the session's own counters."""
    path = Path(db_path)
    db = _connect(path)
    try:
        meta = dict(_rows(path, db, "meta"))
        stats = _stats(db, path)
    finally:
        db.close()
    if not stats:
        raise ExportError(f"{db_path}: the log holds no session state yet")
    method, strategy = meta.get("method", "?"), meta.get("strategy", "equivalent")
    condition = method if method != "pihr" or strategy == "equivalent" else f"{method}/{strategy}"
    return {"method": condition, "seed": meta.get("scene", str(db_path)), "source": str(db_path),
            "participant": meta.get("participant"),
            "translation_rule": meta.get("translation_rule"), **stats_metrics(stats)}
