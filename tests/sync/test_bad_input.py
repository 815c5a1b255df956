"""Every bad frame, sans-I/O: through ``SyncManager.receive``, the one way in, with the clock
given. Each gets one ``error`` with its code, addressed to the connection that sent it; its record
for the log holds that error and no message (or the message, refused by the session); nothing in
the session changes, the connection can go on, and the other user hears nothing. The flood rule
(burst, refill, one ``rate_limited`` a second) is checked on the injected clock."""

from __future__ import annotations

import itertools
import json

import pytest

from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.session.snapshot import snapshot
from pihr.server.sync.limits import Limits
from pihr.server.sync.manager import MAX_FRAME_BYTES, SyncManager
from pihr.server.sync.limits import CLOSE_AUTH
from tests.support.bad_input import FRESH, JOINED, SCRIPT, hello, is_hello, pose


def make(mode: str = "free", limits: Limits | None = None) -> SyncManager:
    spec = generate("two-user", 3, 3)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(mode=mode))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, limits=limits)


def joined(mode: str = "free", limits: Limits | None = None) -> SyncManager:
    """Both users joined (u1 on ``a``, u2 on ``b``), the session started."""
    m = make(mode, limits)
    m.receive("a", hello(), 0.0)
    m.receive("b", hello(user="u2", token="token-u2"), 0.0)
    assert m.session.started
    return m


def answered(m: SyncManager, conn: str, seq: int, now: float) -> bool:
    """A good pose on ``conn`` gets its offset, with its seq, and nothing else (but, at times, the
    ``state`` that refreshes every user's hands: no change of the session)."""
    hand = m.session.users[m.conn_user[conn]].hand_real
    frames = m.receive(conn, json.dumps({"type": "pose", "seq": seq, "t": now, "hand": [*map(float, hand[:2]), 0.0]}),
                       now).frames
    return [(f.message.type, f.message.seq) for f in frames if not f.refresh] == [("offset", seq)]


CASES = ([pytest.param("free", True, f, c, id=i) for i, f, c in JOINED]
         + [pytest.param("free", False, f, c, id=i) for i, f, c in FRESH]
         + [pytest.param("script", True, f, c, id=i) for i, f, c in SCRIPT])


@pytest.mark.parametrize("mode, is_joined, frame, code", CASES)
def test_a_bad_frame_gets_its_error_a_record_and_changes_nothing(mode, is_joined, frame, code):
    m = joined(mode) if is_joined else make(mode)
    conn = "a" if is_joined else "stranger"
    before = (snapshot(m.session), m.state().model_dump(), dict(m.conn_user))
    received = m.receive(conn, frame, 1.0)
    errors = [f for f in received.frames if f.message.type == "error"]
    assert [f.message.code for f in received.frames] == [code], received.frames
    assert errors[0].conn == conn or errors[0].user == m.conn_user.get(conn)
    assert errors[0].message.message
    # the record the journal commits: the error, and who sent it
    assert received.record is not None and received.record.frames == received.frames
    assert received.record.user == ("u1" if is_joined else None)
    if code in ("bad_message", "too_large"):
        assert received.record.message is None  # refused before it parsed
    assert (snapshot(m.session), m.state().model_dump(), dict(m.conn_user)) == before
    failed_hello = not is_joined and is_hello(frame)
    assert (received.close is not None and received.close[0]) == (failed_hello and CLOSE_AUTH)
    if failed_hello:  # one guess per connection: closed; a new connection can join
        conn = "newcomer"
    # the connection goes on: a stranger can still join, a user is answered
    if not is_joined:
        assert m.receive(conn, hello(), 2.0).frames[0].message.type == "welcome"
    assert answered(m, conn, 100, 3.0)


def test_a_binary_frame_and_one_over_the_limit_are_refused_before_parsing():
    m = joined()
    for frame, code in ((pose().encode(), "bad_message"), (pose() + " " * MAX_FRAME_BYTES, "too_large")):
        received = m.receive("a", frame, 1.0)
        assert [f.message.code for f in received.frames] == [code]
        assert received.record.message is None and received.record.user == "u1"
    assert answered(m, "a", 8, 2.0)


def test_garbage_from_one_user_reaches_neither_the_other_user_nor_the_scene():
    m = joined()
    before = snapshot(m.session)
    now = 1.0
    for _, frame, code in JOINED:
        now += 0.1
        frames = m.receive("a", frame, now).frames
        assert all(f.conn == "a" or f.user == "u1" for f in frames), frames  # only u1 hears of it
        assert [f.message.code for f in frames] == [code]
        assert answered(m, "b", int(now * 10), now)  # u2 is answered between any two bad frames
    assert snapshot(m.session)["users"]["u1"] == before["users"]["u1"]
    assert (snapshot(m.session)["props"], snapshot(m.session)["objects"]) == (before["props"], before["objects"])


SEQ = itertools.count(1)


def flood(m: SyncManager, conn: str, n: int, now: float) -> list[str]:
    """``n`` poses at one instant: per frame ``offset``, ``error`` (its code) or ``dropped`` (no
    answer, and no record to log)."""
    seen = []
    for _ in range(n):
        received = m.receive(conn, pose(seq=next(SEQ)), now)
        kinds = [f.message.type for f in received.frames if not f.refresh]
        if not kinds:
            assert received.record is None
            seen.append("dropped")
        elif kinds == ["error"]:
            assert received.record.message is None and received.record.frames == received.frames
            seen.append(received.frames[0].message.code)
        else:
            assert kinds == ["offset"], kinds
            seen.append("offset")
    return seen


def test_a_flood_is_dropped_past_the_burst_with_one_error_a_second_on_the_given_clock():
    lim = Limits(messages_per_second=100.0, burst=40.0)
    m = joined(limits=lim)
    # t = 0: the burst, less the hello; then one error, and the rest dropped without a word
    assert flood(m, "a", 60, 0.0) == ["offset"] * 39 + ["rate_limited"] + ["dropped"] * 20
    # t = 0.25: 25 tokens back; no new error within the second
    assert flood(m, "a", 30, 0.25) == ["offset"] * 25 + ["dropped"] * 5
    # t = 1.0: 75 more, and a second's gone since the error: one error again
    assert flood(m, "a", 80, 1.0) == ["offset"] * 40 + ["rate_limited"] + ["dropped"] * 39
    # the other user was never throttled, and nothing moved
    assert answered(m, "b", 1, 1.0)
    assert all(u.phase == "idle" for u in m.session.users.values())
