"""The durable session log on its own: commits, batching, paging, reopening, integrity."""

from __future__ import annotations

import sqlite3

from pihr.server.store.eventlog import POSE_BATCH, EventLog


def test_events_are_committed_and_survive_reopening(tmp_path):
    path = tmp_path / "s.db"
    log = EventLog(path)
    ids = [log.record(float(i), "u1", "plan" if i % 2 else "grabbed", {"i": i}) for i in range(10)]
    assert ids == sorted(ids) and len(set(ids)) == 10
    # another connection sees them at once: committed, not buffered
    other = sqlite3.connect(path)
    assert other.execute("SELECT COUNT(*) FROM events").fetchone()[0] == 10
    other.close()
    log.close()
    again = EventLog(path)
    evs = again.events(limit=100)
    assert [e["data"]["i"] for e in evs] == list(range(10)) and again.integrity() == "ok"
    assert [e["data"]["i"] for e in again.events(kind="plan")] == [1, 3, 5, 7, 9]
    page = again.events(after=evs[3]["id"], limit=2)
    assert [e["data"]["i"] for e in page] == [4, 5]
    again.close()


def test_poses_are_batched_and_written_with_the_next_event(tmp_path):
    log = EventLog(tmp_path / "p.db")
    for i in range(10):
        log.pose(i * 0.01, "u1", i, (0.1 * i, 0.2, 0.0))
    assert log.pose_count() == 0  # waiting for the next event
    log.record(1.0, "u1", "grabbed", {})
    assert log.pose_count() == 10
    for i in range(POSE_BATCH):
        log.pose(2.0, "u2", i, (0, 0, 0))
    assert log.pose_count() == 10 + POSE_BATCH  # a full batch goes on its own
    log.pose(3.0, "u2", 999, (0, 0, 0))
    log.close()  # close flushes
    assert EventLog(tmp_path / "p.db").pose_count() == 11 + POSE_BATCH


def test_the_rest_pages_json_text_is_the_events_as_read(tmp_path):
    """``/events`` sends ``events_json`` as it is: the same page as ``events``, every filter."""
    import json

    log = EventLog(tmp_path / "s.db")
    log.commit(0.5, [(None, "error", {"code": "x", "message": 'quote " and ü'}), ("u1", "plan", {"v": [1.5, 2]})])
    log.commit(1.25, [("u2", "join", {"n": None})])
    for after, limit, kind in ((0, 10, None), (1, 1, None), (0, 10, "join"), (3, 10, None)):
        assert json.loads(log.events_json(after, limit, kind)) == {"events": log.events(after, limit, kind),
                                                                   "logging": True}
    assert len(log.events(0, 10)) == 3
    log.close()
