"""Refused frames cost little: counted per connection, one ``refused`` row per connection per
interval (and at its close), never more than 200 bytes of the client's input quoted."""

from __future__ import annotations

import json

from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import Journal
from pihr.server.sync.limits import MAX_ECHO_BYTES
from tests.security.test_admission import hello, make


def test_a_flood_of_refused_frames_is_one_row_per_address_per_second_with_counts(tmp_path):
    m = make()
    log = EventLog(tmp_path / "log.db")
    journal = Journal(log, m)
    m.connect("steady", "10.0.0.9", 0.0)  # one connection of the address stays open throughout
    for i in range(300):  # 3 s of 100 bad frames a second, on the injected clock, over 30 more connections
        now = i / 100
        conn = f"x{i // 10}"
        if i % 10 == 0:
            m.connect(conn, "10.0.0.9", now)
        received = m.receive(conn, "{}" if i % 2 else "not json", now)
        assert [f.message.code for f in received.frames] == ["bad_message"]  # the client still hears
        journal.commit(received.record)
        if i % 10 == 9:
            journal.closed(now, conn)
            m.disconnect(conn)
    rows = log.events(kind="refused", limit=1000)
    assert 3 <= len(rows) <= 4 and all(r["data"]["address"] == "10.0.0.9" for r in rows)  # not one a connection
    journal.closed(3.0, "steady")  # the address's last connection: what is left goes out
    rows = log.events(kind="refused", limit=1000)
    assert sum(r["data"]["connections"] for r in rows) >= 30  # every connection counted (one across a row twice)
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
