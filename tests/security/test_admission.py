"""Admission, sans-I/O on the injected clock: the not-joined pools and their eviction, the hello
deadline from the opening, one guess per connection, and the per-address back-off."""

from __future__ import annotations

import json

from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.admission import Admission
from pihr.server.sync.limits import CLOSE_AUTH, CLOSE_FULL, Limits
from pihr.server.sync.manager import SyncManager


def make(limits: Limits | None = None) -> SyncManager:
    spec = generate("two-user", 3, 3)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(mode="free"))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, limits=limits)


def hello(user: str = "u1", token: str | None = None) -> str:
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": token or f"token-{user}"})


def test_strangers_from_the_same_address_cannot_keep_a_valid_user_out():
    m = make(Limits(max_unjoined=16, max_unjoined_per_address=4))
    evicted: list[str] = []
    for i in range(64):  # 64 tokenless sockets from the user's own address (NAT, loopback)
        admit = m.connect(f"x{i}", "10.0.0.1", float(i))
        assert admit.close is None
        evicted += admit.evict
        m.receive(f"x{i}", "{}", float(i))
    assert len(m.admission.pending) == 4 and len(evicted) == 60  # the oldest went, one per newcomer
    admit = m.connect("user", "10.0.0.1", 100.0)
    assert admit.close is None and len(admit.evict) == 1  # room made, the newcomer kept
    assert m.receive("user", hello(), 100.0).frames[0].message.type == "welcome"
    assert "user" not in m.admission.pending


def test_the_not_joined_pool_is_capped_across_addresses_and_joined_users_count_apart():
    a = Admission(Limits(max_unjoined=3, max_unjoined_per_address=2, max_connections=1))
    assert [a.open(f"c{i}", f"10.0.0.{i}", 0.0, joined=0).evict for i in range(4)] == [[], [], [], ["c0"]]
    assert a.open("late", "10.0.0.9", 0.0, joined=1).close[0] == CLOSE_FULL  # joined users: max_connections


def test_the_hello_deadline_counts_from_the_opening_whatever_is_sent():
    m = make(Limits(hello_timeout_s=10.0))
    m.connect("x", "10.0.0.1", 5.0)
    for t in range(6, 15):
        m.receive("x", "{}", float(t))
    assert m.hello_deadline("x") == 15.0
    m.receive("x", hello(), 14.0)
    assert m.hello_deadline("x") is None  # joined: the idle timeout applies instead


def test_a_failed_hello_closes_its_connection_and_repeated_failures_back_off_the_address():
    lim = Limits(auth_failures=3, auth_window_s=10.0)
    m = make(lim)
    for i in range(3):
        m.connect(f"g{i}", "10.0.0.66", float(i))
        received = m.receive(f"g{i}", hello(token="guess-guess-guess"), float(i))
        assert [f.message.code for f in received.frames] == ["auth"] and received.close[0] == CLOSE_AUTH
        m.disconnect(f"g{i}")
    # in back-off: a wrong token is answered late, a right one from the same address at once
    assert m.connect("g3", "10.0.0.66", 3.0).close is None
    late = m.receive("g3", hello(token="guess-guess-guess"), 3.0)
    assert late.close[0] == CLOSE_AUTH and late.delay_s == lim.backoff_delay_s
    m.disconnect("g3")
    m.connect("user", "10.0.0.66", 3.5)
    welcome = m.receive("user", hello(), 3.5)
    assert [f.message.type for f in welcome.frames][:1] == ["welcome"] and welcome.delay_s == 0.0
    assert welcome.close is None
    m.disconnect("user")
    m.connect("other", "10.0.0.7", 3.0)  # another address is not in back-off
    assert m.receive("other", hello(token="guess-guess-guess"), 3.0).delay_s == 0.0
    m.disconnect("other")
    m.connect("g4", "10.0.0.66", 13.5)  # the window passed
    assert m.receive("g4", hello(token="guess-guess-guess"), 13.5).delay_s == 0.0
    m.disconnect("g4")
    for frame in (json.dumps({"type": "hello", "protocol": "1.0", "user": "u1"}),  # a bad hello
                  json.dumps({"type": "hello", "protocol": "9.0", "user": "u1", "token": "token-u1"})):
        m.connect("h", "10.0.0.8", 20.0)
        assert m.receive("h", frame, 20.0).close[0] == CLOSE_AUTH
        m.disconnect("h")


def test_other_frames_before_hello_do_not_close_and_a_joined_users_replayed_hello_neither():
    m = make()
    m.connect("x", "10.0.0.1", 0.0)
    assert m.receive("x", "{}", 0.0).close is None
    assert m.receive("x", json.dumps({"type": "bye"}), 0.0).close is None
    m.receive("x", hello(), 0.0)
    received = m.receive("x", hello(token="wrong-wrong-wrong"), 1.0)
    assert [f.message.code for f in received.frames] == ["already_joined"] and received.close is None
