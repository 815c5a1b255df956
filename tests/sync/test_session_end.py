"""The end of a session over the SyncManager (docs/protocol.md, ``session_done``): told once to
everybody with each user's figures, again to whoever connects afterwards, and kept over a restart;
two users sharing a token are refused; the hands' refresh ``state`` on the given clock."""

from __future__ import annotations

import datetime
import json

import numpy as np
import pytest

from pihr.protocol import SessionDoneMsg, StateMsg, parse_server
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.session.snapshot import restore, snapshot
from pihr.server.sync.manager import HANDS_REFRESH_HZ, SyncManager
from tests.support.play import play

EPOCH = 1_800_000_000.0  # a wall-clock time for session time 0


def manager(spec, **kw) -> SyncManager:
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(strategy="weighted",
                                                                                detect_from_pose=False))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, **kw)


def hello(user: str) -> str:
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": f"token-{user}"})


@pytest.fixture(scope="module")
def finished():
    spec = generate("two-user", 5, 3)
    m = manager(spec, participant="P07", epoch=EPOCH)
    heard, now = play(m, [u.id for u in spec.users])
    return spec, m, heard, now


def test_every_user_is_told_once_with_the_sessions_figures(finished):
    spec, m, heard, _ = finished
    assert m.session.done
    metrics = m.session.metrics()
    for u in spec.users:
        done = [x for x in heard[u.id] if isinstance(x, SessionDoneMsg)]
        assert len(done) == 1
        d = done[0]
        assert d.participant == "P07"
        assert set(d.users) == {v.id for v in spec.users}
        for uid, f in d.users.items():
            mine = metrics["users"][uid]
            assert (f.moves, f.resets, f.redirections) == (mine["moves"], mine["resets"], mine["redirections"])
            assert f.reset_rate == pytest.approx(mine["reset_rate"])
            assert f.hand_distance_m == pytest.approx(mine["hand_distance_m"])
        assert d.reset_rate == pytest.approx(metrics["reset_rate"])
        # the session's own time of its end, on the wall clock the manager was given
        ended = datetime.datetime.fromisoformat(d.ended_at)
        assert ended.timestamp() == pytest.approx(EPOCH + m.session.ended_t, abs=1.0)
        # it comes after the state of the last move, whose counters are its figures
        before = [x for x in heard[u.id][:heard[u.id].index(d)] if isinstance(x, StateMsg)][-1]
        assert {uid: s.resets for uid, s in before.users.items()} == {uid: f.resets for uid, f in d.users.items()}


def test_a_user_who_connects_after_the_end_is_told_again_and_nothing_starts(finished):
    spec, m, _, now = finished
    uid = spec.users[0].id
    cursor = m.session.cursor
    m.disconnect(f"conn-{uid}")
    frames = m.receive("conn-late", hello(uid), now + 1.0).frames
    kinds = [f.message.type for f in frames]
    assert kinds[0] == "welcome" and "session_done" in kinds
    assert not any(k in ("task", "plan") for k in kinds)
    assert m.session.cursor == cursor


def test_the_end_is_kept_over_a_restart(finished):
    spec, m, _, _ = finished
    again = manager(spec, participant="P07", epoch=EPOCH)
    restore(again.session, json.loads(json.dumps(snapshot(m.session))))
    assert again.session.done and again.session.ended_t == m.session.ended_t
    assert again.session_done() == m.session_done()


def test_two_users_with_one_token_are_refused():
    spec = generate("two-user", 0, 1)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig())
    with pytest.raises(ValueError, match="same token"):
        SyncManager(session, {u.id: "shared-token" for u in spec.users})


def pose(seq: int, xy) -> str:
    return json.dumps({"type": "pose", "seq": seq, "t": 0.0, "hand": [float(xy[0]), float(xy[1]), 0.0]})


def test_the_hands_are_refreshed_to_everybody_at_most_at_the_rate_on_the_given_clock():
    spec = generate("two-user", 2, 2)
    m = manager(spec)
    a, b = (u.id for u in spec.users)
    m.receive("ca", hello(a), 0.0)
    m.receive("cb", hello(b), 0.0)
    period = 1.0 / HANDS_REFRESH_HZ
    hand = np.asarray(m.session.users[a].hand_real, dtype=float)
    times = [1.0 + k * period / 4 for k in range(13)]  # four poses a period, three periods
    refreshes = []
    for seq, t in enumerate(times, 1):
        frames = m.receive("ca", pose(seq, hand + [0.001 * seq, 0.0]), t).frames
        assert frames[0].message.type == "offset"
        extra = [f for f in frames[1:]]
        assert all(f.refresh and f.conn is None and f.user is None for f in extra)  # to everybody
        if extra:
            refreshes.append(t)
            state = parse_server(extra[0].message.model_dump_json())
            assert state.users[a].hand_real[0] == pytest.approx(hand[0] + 0.001 * seq)
    assert refreshes, "no refresh in three periods"
    assert all(t2 - t1 >= period - 1e-9 for t1, t2 in zip(refreshes, refreshes[1:]))
    assert len(refreshes) == 3  # one a period, the first at once


def test_one_user_gets_no_refresh():
    spec = generate("U", 0, 1)
    m = manager(spec)
    uid = spec.users[0].id
    m.receive("c", hello(uid), 0.0)
    hand = np.asarray(m.session.users[uid].hand_real, dtype=float)
    for seq in range(1, 10):
        frames = m.receive("c", pose(seq, hand), 1.0 + seq).frames
        assert [f.message.type for f in frames] == ["offset"]


def test_state_says_which_object_a_user_holds_from_its_grab_to_its_placement(finished):
    spec, _, heard, _ = finished
    ids = {o.id for o in spec.objects}
    seen_holding = set()
    for uid in heard:
        for msg in heard[uid]:
            if not isinstance(msg, StateMsg):
                continue
            for who, u in msg.users.items():
                if u.phase in ("holding", "reset_place", "carrying"):
                    assert u.holding in ids
                    seen_holding.add(who)
                else:
                    assert u.holding is None
    assert seen_holding == {u.id for u in spec.users}
