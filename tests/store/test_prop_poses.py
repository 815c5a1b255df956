"""The tracked props' positions a pose reports are logged with the poses (``prop_poses``) and
exported (``prop_poses.csv``); a log written before that table existed still exports."""

from __future__ import annotations

import csv
import json
import sqlite3

from pihr.protocol import OffsetMsg, PoseMsg
from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import Journal
from pihr.server.study.export import export
from pihr.server.sync.manager import Outgoing, Record


def rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_a_poses_props_are_logged_with_it_and_exported(tmp_path):
    db = tmp_path / "s.db"
    log = EventLog(db)
    log.pose(1.0, "u1", 7, (0.1, 0.2, 0.05), {"p1": (0.5, 0.6, 0.0), "p2": (0.7, 0.8, 0.01)})
    log.pose(1.1, "u1", 8, (0.1, 0.2, 0.05))
    log.close()
    counts = export(db, tmp_path / "csv")
    assert counts["poses.csv"] == 2 and counts["prop_poses.csv"] == 2
    got = {(r["user"], r["seq"], r["prop"]): (float(r["x"]), float(r["y"]), float(r["z"]))
           for r in rows(tmp_path / "csv" / "prop_poses.csv")}
    assert got == {("u1", "7", "p1"): (0.5, 0.6, 0.0), ("u1", "7", "p2"): (0.7, 0.8, 0.01)}


class _Sync:  # what the journal reads of a SyncManager on the pose path
    class session:
        interactions: list = []
    conn_user: dict = {}


def test_the_journal_logs_the_props_of_a_pose(tmp_path):
    db = tmp_path / "s.db"
    log = EventLog(db)
    journal = Journal(log, _Sync())
    msg = PoseMsg(seq=3, t=0.0, hand=(0.1, 0.1, 0.0), props={"p1": (0.4, 0.4, 0.0)})
    offset = Outgoing(OffsetMsg(seq=3, offset=(0.0, 0.0, 0.0), virtual_hand=(0.1, 0.1, 0.0)), user="u1")
    journal.commit(Record(2.0, "u1", msg, [offset], "c1"))
    log.close()
    con = sqlite3.connect(db)
    assert con.execute("SELECT t, user, seq, prop, x, y FROM prop_poses").fetchall() == [(2.0, "u1", 3, "p1", 0.4, 0.4)]


def test_a_log_from_before_prop_poses_still_exports(tmp_path):
    db = tmp_path / "old.db"
    log = EventLog(db)
    log.record(0.5, "u1", "join", {"type": "welcome"})
    log.pose(1.0, "u1", 1, (0.1, 0.2, 0.0))
    log.close()
    con = sqlite3.connect(db)
    con.execute("DROP TABLE prop_poses")
    con.commit()
    con.close()
    counts = export(db, tmp_path / "csv")
    assert counts["poses.csv"] == 1 and counts["prop_poses.csv"] == 0
    assert json.loads(rows(tmp_path / "csv" / "events.csv")[0]["data"]) == {"type": "welcome"}
