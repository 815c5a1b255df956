"""The app over real sockets on loopback: uvicorn started by the test, websockets clients."""

from __future__ import annotations

import asyncio
import json
import time
import urllib.request

import numpy as np
import pytest
import websockets

from pihr.clients.bot import ScriptedUser
from pihr.clients.netbot import NetBot, play
from pihr.protocol import PlanMsg
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.store.eventlog import EventLog
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.sync.manager import MAX_FRAME_BYTES, SyncManager
from tests.support.servers import ADMIN, api, serve_in_thread


def _serve(sync, log=None):
    return serve_in_thread(sync, log)


@pytest.fixture
def served(tmp_path):
    spec = generate("two-user", 3, 3)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(detect_from_pose=False))
    sync = SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})
    log = EventLog(tmp_path / "session.db")
    server, thread, port = _serve(sync, log)
    yield spec, sync, port, log
    server.should_exit = True
    thread.join(10)
    log.close()


def test_two_bots_over_websockets_decide_as_the_simulator(served):
    spec, sync, port, log = served
    url = f"ws://127.0.0.1:{port}/ws"
    bots = [ScriptedUser(u.id, f"token-{u.id}", rate_hz=240.0, movement_time=lambda d: 0.01) for u in spec.users]
    heard: dict[str, int] = {}
    count = lambda bot, m: heard.__setitem__(m.type, heard.get(m.type, 0) + 1)  # noqa: E731
    nets = asyncio.run(play(url, bots, lambda: sync.session.done, timeout=60, on_message=count))
    assert all(n.offsets and n.offsets_in_order for n in nets)  # every pose answered once, in order
    sim = run_one(spec, RunConfig("pihr"), 3)
    assert [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in sync.session.interactions] == sim["decisions"]
    assert sim["resets"] > 0 and heard["reset_prompt"] == heard["reset_clear"] == sim["resets"]
    assert heard["plan"] == 2 * len(spec.script) and heard["task"] == len(spec.script)
    health = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5).read())
    assert health["status"] == "ok"
    metrics = api(port, "/metrics")
    assert metrics["redirections"] == 2 * len(spec.script) and metrics["resets"] == sim["resets"]
    # the log: every plan, reset, grab and placement, committed; poses batched; pages by id
    log.flush()
    plans = log.events(kind="plan", limit=1000)
    assert len(plans) == 2 * len(spec.script)
    assert len(log.events(kind="reset_prompt", limit=1000)) == sim["resets"]
    assert len(log.events(kind="grabbed", limit=1000)) == len(spec.script)
    assert len(log.events(kind="placed", limit=1000)) == len(spec.script)
    assert len(log.events(kind="join", limit=1000)) == 2 and log.pose_count() > 0
    assert log.integrity() == "ok"
    page1 = api(port, "/events?limit=5")["events"]
    page2 = api(port, f"/events?limit=5&after={page1[-1]['id']}")["events"]
    assert len(page1) == 5 and page2[0]["id"] > page1[-1]["id"]
    again = EventLog(log.path)  # a second reader sees every committed event
    assert [e["id"] for e in again.events(limit=1000)] == [e["id"] for e in log.events(limit=1000)]
    again.close()


def test_a_frame_over_the_limit_is_closed_with_1009_and_the_server_stays_up(served):
    spec, sync, port, log = served
    url = f"ws://127.0.0.1:{port}/ws"

    async def main():
        async with websockets.connect(url, max_size=None) as ws:
            await ws.send("x" * (MAX_FRAME_BYTES + 10))
            with pytest.raises(websockets.ConnectionClosed) as closed:
                await asyncio.wait_for(ws.recv(), 5)
            return closed.value.rcvd.code if closed.value.rcvd else None

        
    code = asyncio.run(main())
    assert code == 1009
    health = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5).read())
    assert health["status"] == "ok"


def test_serve_takes_tokens_from_the_scene_file_or_makes_new_ones(tmp_path):
    from pihr.server.scenes.scene_file import dump_scene, load_scene
    from pihr.server.sync.build import build_sync

    spec = generate("two-user", 0, 1)
    text = dump_scene(spec).replace('id = "u1"\n', 'id = "u1"\ntoken = "u1-secret-token-0123"\n', 1)
    path = tmp_path / "scene.toml"
    path.write_text(text)
    made = iter(["fresh-token-1", "fresh-token-2"])
    sync, tokens = build_sync(load_scene(path), "pihr", "weighted", "script", lambda: next(made))
    assert tokens == {"u1": "u1-secret-token-0123", "u2": "fresh-token-1"}
    ok = sync.receive("c", json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "u1-secret-token-0123"}), 0.0).frames
    assert ok[0].message.type == "welcome"


def _session_json(port):
    return api(port, "/session")


async def _wait(pred, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.01)


def test_a_user_who_vanishes_mid_move_gets_the_state_back_and_the_other_goes_on(served):
    """Script mode: u1 drops without a close right after its pick plan of move 3; while it is away
    u2 keeps being answered; u1 comes back, gets its task and plan again, and the session ends
    with the simulator's decisions."""
    spec, sync, port, log = served
    url = f"ws://127.0.0.1:{port}/ws"
    u1, u2 = (ScriptedUser(u.id, f"token-{u.id}", movement_time=lambda d: 0.005) for u in spec.users)

    async def main():
        stop = asyncio.Event()
        n2 = NetBot(url, u2)
        t2 = asyncio.create_task(n2.run(stop))
        n1 = NetBot(url, u1)
        dropped = await n1.run(stop, drop_after=lambda m: isinstance(m, PlanMsg) and m.phase == "pick"
                               and sync.session.cursor >= 2)
        assert dropped is False
        await _wait(lambda: "u1" not in sync.user_conn)
        state = _session_json(port)
        assert state["users"]["u1"]["connected"] is False and state["users"]["u1"]["phase"] in ("reaching", "reset_pick")
        before = len(n2.offsets)
        for _ in range(20):  # u2, not on turn, is still answered pose by pose
            n2._steps.put_nowait(u2.pose(u2.hand))
        await _wait(lambda: len(n2.offsets) >= before + 20)
        assert n2.offsets_in_order
        back = NetBot(url, u1, on_message=lambda b, m: heard.append(m))
        heard: list = []
        t1 = asyncio.create_task(back.run(stop))
        await _wait(lambda: sync.session.done, 60)
        stop.set()
        await asyncio.gather(t1, t2)
        kinds = [m.type for m in heard]
        # its hello's answers: welcome, state, its task and its plan again (other users' state
        # broadcasts, a refresh of the hands say, may come in between at any time)
        assert kinds[:2] == ["welcome", "state"]
        assert [k for k in kinds if k != "state"][:3] == ["welcome", "task", "plan"]

    asyncio.run(main())
    sim = run_one(spec, RunConfig("pihr"), 3)
    assert [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in sync.session.interactions] == sim["decisions"]
    leaves = log.events(kind="leave", limit=100)
    assert any(e["user"] == "u1" for e in leaves)


def test_free_mode_two_users_at_once_with_one_dropping_out(tmp_path):
    """Free mode: u1 vanishes mid-move; u2 then makes all its moves while u1 is away (its session goes
    on, u1's state kept); u1 comes back and finishes; every piece ends where its user put it. (u2
    starts once u1 is gone, so that "meanwhile" does not depend on how fast either bot runs.)"""
    spec = generate("two-user", 4, 1)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(strategy="weighted", mode="free"))
    sync = SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})
    server, thread, port = _serve(sync, EventLog(tmp_path / "free.db"))
    rng = np.random.default_rng(4)
    moves = {}
    for u in spec.users:
        mine = [o.id for o in spec.objects if o.owner == u.id]
        targets = [tuple(t) for t in rng.uniform(0.5, 1.5, (4, 2))]
        moves[u.id] = list(zip([mine[i % len(mine)] for i in range(4)], targets))
    bots = {u: ScriptedUser(u, f"token-{u}", movement_time=lambda d: 0.005, free_moves=moves[u]) for u in moves}
    url = f"ws://127.0.0.1:{port}/ws"

    async def main():
        stop = asyncio.Event()
        n1 = NetBot(url, bots["u1"])
        assert await n1.run(stop, drop_after=lambda m: isinstance(m, PlanMsg) and m.phase == "place"
                            and bots["u1"].free_next == 1) is False
        await _wait(lambda: "u1" not in sync.user_conn)
        away = sync.session.users["u2"].stats["moves"]
        t2 = asyncio.create_task(NetBot(url, bots["u2"]).run(stop))
        await _wait(lambda: sync.session.users["u2"].stats["moves"] == 4)  # u2 goes on alone
        assert "u1" not in sync.user_conn and sync.session.users["u1"].phase != "idle"
        t1 = asyncio.create_task(NetBot(url, bots["u1"]).run(stop))
        await _wait(lambda: sync.session.users["u1"].stats["moves"] == 4, 30)
        stop.set()
        await asyncio.gather(t1, t2)
        return away

    try:
        away = asyncio.run(main())
    finally:
        server.should_exit = True
        thread.join(10)
    assert away == 0
    s = sync.session
    for u, ms in moves.items():
        last = {}
        for obj, target in ms:
            last[obj] = target
        for obj, target in last.items():
            assert np.allclose(s.scene.objects[s.object_index[obj]], target)
    assert s.metrics()["moves"] == 8 and not s.held


def test_the_round_trip_benchmark_runs_and_every_pose_is_answered(tmp_path):
    """bench/server_rtt.py end to end, briefly (its figures are for the closing note, not asserted:
    how many poses a second of streaming gets through depends on how busy the machine is, so only
    that some did, and every one was answered)."""
    import subprocess
    import sys

    out = tmp_path / "rtt.json"
    subprocess.run([sys.executable, "-m", "pihr.bench.server_rtt", "--users", "3", "--duration", "1",
                    "--block", "0.5", "--rate", "60", "--json", str(out)], check=True, timeout=120, cwd=tmp_path,
                   capture_output=True)
    doc = json.loads(out.read_text())
    r = doc["results"][0]
    assert r["users"] == 3 and r["redirecting_users"] == 3
    assert r["unanswered"] == {"pihr": 0, "echo": 0}
    assert r["pihr"]["n"] > 0 and r["echo"]["n"] > 0
    assert r["p50_ratio"] == r["pihr"]["p50_ms"] / r["echo"]["p50_ms"]


def test_openapi_lists_the_rest_api_and_docs_are_served(served):
    spec, sync, port, log = served
    doc = api(port, "/openapi.json")
    assert {"/health", "/session", "/metrics", "/events"} <= set(doc["paths"])
    assert {p["name"] for p in doc["paths"]["/events"]["get"]["parameters"]} == {"after", "limit", "kind"}
    page = urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{port}/docs", headers=ADMIN), timeout=5)
    assert page.status == 200 and b"swagger" in page.read().lower()
    state = api(port, "/session")
    assert state["started"] is False and state["cursor"] == 0 and set(state["users"]) == {"u1", "u2"}
