"""The SyncManager without a socket: authentication, bad frames, and a whole scripted session
that makes the same decisions as the simulator."""

from __future__ import annotations

import json
from collections import deque

import numpy as np
import pytest

from pihr.clients.bot import ScriptedUser
from pihr.protocol import ErrorMsg, OffsetMsg, PlanMsg, StateMsg, Welcome, parse_server
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.sync.manager import MAX_FRAME_BYTES, SyncManager


def manager(spec, method="pihr", strategy="equivalent", **config):
    session = Session(spec, make_planner(method, spec.thresholds), SessionConfig(strategy=strategy, **config))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})


def hello(user, token=None, **extra):
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": token or f"token-{user}", **extra})


def codes(frames):
    return [f.message.code for f in frames if isinstance(f.message, ErrorMsg)]


def snapshot(m: SyncManager):
    s = m.session
    return (s.scene.props.copy(), s.scene.objects.copy(), {u: (v.phase, v.hand_real.copy()) for u, v in s.users.items()},
            len(s.interactions), s.cursor, s.started)


def same(a, b):
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[3:] == b[3:]
    assert a[2].keys() == b[2].keys()
    for k in a[2]:
        assert a[2][k][0] == b[2][k][0] and np.array_equal(a[2][k][1], b[2][k][1])


def test_bad_frames_and_bad_hellos_get_errors_and_change_nothing():
    m = manager(generate("two-user", 0, 2))
    before = snapshot(m)
    cases = {
        "hello_first": json.dumps({"type": "pose", "seq": 1, "t": 0, "hand": [0, 0, 0]}),
        "bad_message": "this is not json",
        "too_large": "x" * (MAX_FRAME_BYTES + 1),
        "auth": hello("u1", "wrong-token"),
        "protocol": json.dumps({"type": "hello", "protocol": "2.0", "user": "u1", "token": "token-u1"}),
        "unknown_session": hello("u1", session="other"),
    }
    for code, frame in cases.items():
        out = m.receive("c1", frame, 0.0).frames
        assert codes(out) == [code], (code, out)
        assert all(f.conn == "c1" for f in out)
    assert codes(m.receive("c1", hello("nobody"), 0.0).frames) == ["auth"]
    assert codes(m.receive("c1", hello("u1", "token-u2"), 0.0).frames) == ["auth"]  # another user's token
    same(before, snapshot(m))
    # a good hello, then a replayed one on the same connection
    out = m.receive("c1", hello("u1"), 0.0).frames
    assert isinstance(out[0].message, Welcome) and out[0].message.user == "u1"
    assert codes(m.receive("c1", hello("u1"), 0.0).frames) == ["already_joined"]
    assert not m.session.started  # the script waits for every user


def test_a_returning_user_takes_over_and_gets_the_state_and_its_plan():
    m = manager(generate("two-user", 0, 2))
    m.receive("a", hello("u1"), 0.0)
    out = m.receive("b", hello("u2"), 0.0).frames  # everybody is here: the first task goes out
    plans = [f for f in out if isinstance(f.message, PlanMsg)]
    assert len(plans) == 1 and plans[0].user == "u1"
    m.disconnect("a")
    back = m.receive("c", hello("u1"), 1.0).frames
    kinds = [type(f.message) for f in back]
    assert Welcome in kinds and StateMsg in kinds and PlanMsg in kinds
    again = next(f.message for f in back if isinstance(f.message, PlanMsg))
    assert again == plans[0].message


def _play(m: SyncManager, spec) -> None:
    """Two scripted bots (clients.bot, sans-I/O) over the SyncManager, every frame through JSON."""
    bots = {u.id: ScriptedUser(u.id, f"token-{u.id}", hand_z=0.05) for u in spec.users}
    conns = {u: f"conn-{u}" for u in bots}
    users_of = {c: u for u, c in conns.items()}
    pending = deque((u, bots[u].hello()) for u in bots)
    now = 0.0
    while pending:
        u, step = pending.popleft()
        now += 1.0
        out = m.receive(conns[u], step.message.model_dump_json(exclude_none=True), now).frames
        bots[u].sent(step)
        if step.message.type == "pose":  # one answer per pose, echoing its seq
            offsets = [f.message for f in out if isinstance(f.message, OffsetMsg)]
            assert len(offsets) == 1 and offsets[0].seq == step.message.seq
        for f in out:
            msg = parse_server(f.message.model_dump_json())  # every frame out is a valid server message
            assert not isinstance(msg, ErrorMsg), msg
            targets = [f.user] if f.user else [users_of[f.conn]] if f.conn else list(m.user_conn)
            for t in targets:
                pending.extend((t, s) for s in bots[t].receive(msg))


@pytest.mark.parametrize("strategy", ["equivalent", "weighted"])
def test_a_scripted_session_over_the_sync_manager_decides_as_the_simulator(strategy):
    spec = generate("two-user", 3, 4)
    m = manager(spec, "pihr", strategy, detect_from_pose=False)
    _play(m, spec)
    assert m.session.done
    sim = run_one(spec, RunConfig("pihr", strategy), 3)
    wire = [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in m.session.interactions]
    assert wire == sim["decisions"]
    assert m.session.metrics()["resets"] == sim["resets"]
    # every frame out is a valid server message on the wire
    state = m.state()
    assert isinstance(parse_server(state.model_dump_json()), StateMsg)


def test_one_users_garbage_does_not_touch_the_other():
    spec = generate("two-user", 0, 2)
    m = manager(spec)
    m.receive("a", hello("u1"), 0.0)
    m.receive("b", hello("u2"), 0.0)
    before = snapshot(m)
    for frame in ["{", json.dumps({"type": "pick", "object": "V1"}), json.dumps({"type": "place", "target": [9e9, 0, 0]}),
                  json.dumps({"type": "grabbed"}), json.dumps({"type": "pose", "seq": 1, "t": 0, "hand": [1, 1]})]:
        out = m.receive("b", frame, 1.0).frames
        assert all(isinstance(f.message, ErrorMsg) for f in out) and out, (frame, out)
        assert all(f.user in (None, "u2") and f.conn in (None, "b") for f in out)
    same(before, snapshot(m))
