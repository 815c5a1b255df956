"""Refused frames cost little: counted per connection, one ``refused`` row per connection per
interval (and at its close), never more than 200 bytes of the client's input quoted."""

from __future__ import annotations

import json

from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import Journal
from pihr.server.sync.limits import MAX_ECHO_BYTES
from tests.security.test_admission import hello, make


def test_a_flood_of_refused_frames_is_one_row_per_connection_per_second_with_counts(tmp_path):
    m = make()
    log = EventLog(tmp_path / "log.db")
    journal = Journal(log, m)
    for i in range(300):  # 3 s of 100 bad frames a second, on the injected clock
        now = i / 100
        received = m.receive("x", "{}" if i % 2 else "not json", now)
        assert [f.message.code for f in received.frames] == ["bad_message"]  # the client still hears
        journal.commit(received.record)
    rows = log.events(kind="refused", limit=1000)
    assert 3 <= len(rows) <= 4 and all(r["data"]["conn"] == "x" for r in rows)
    journal.closed(3.0, "x")
    rows = log.events(kind="refused", limit=1000)
    assert sum(r["data"]["counts"]["bad_message"] for r in rows) == 300  # nothing lost
    assert log.events(kind="error") == []
    log.close()


def test_a_huge_bad_tag_is_quoted_at_most_200_bytes_in_the_error_and_the_log(tmp_path):
    m = make()
    log = EventLog(tmp_path / "log.db")
    journal = Journal(log, m)
    frame = json.dumps({"type": "X" * 60_000})
    received = m.receive("x", frame, 0.0)
    message = received.frames[0].message.message
    assert len(message.encode()) < MAX_ECHO_BYTES + 40 and "XXXX" in message
    journal.commit(received.record)
    journal.closed(1.0, "x")
    assert len(json.dumps(log.events(kind="refused"))) < 1000
    m.receive("y", hello(), 0.0)
    huge_protocol = json.dumps({"type": "hello", "protocol": "9." + "9" * 1000, "user": "u2", "token": "t" * 200})
    assert len(m.receive("z", huge_protocol, 0.0).frames[0].message.message) < MAX_ECHO_BYTES + 100
    log.close()
