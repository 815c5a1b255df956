"""The app over real sockets on loopback: uvicorn started by the test, websockets clients."""

from __future__ import annotations

import asyncio
import json
import threading
import time
import urllib.request

import numpy as np
import pytest
import uvicorn
import websockets

from server.app import UVICORN_WS_SETTINGS, create_app
from server.eventlog import EventLog
from server.retargeting import make_planner
from server.scenario import generate
from server.session import Session, SessionConfig
from server.simulator import RunConfig, run_one
from server.sync import MAX_FRAME_BYTES, SyncManager


@pytest.fixture
def served(tmp_path):
    spec = generate("two-user", 3, 3)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(detect_from_pose=False))
    sync = SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})
    log = EventLog(tmp_path / "session.db")
    config = uvicorn.Config(create_app(sync, log), host="127.0.0.1", port=0, log_level="warning", **UVICORN_WS_SETTINGS)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield spec, sync, port, log
    server.should_exit = True
    thread.join(10)
    log.close()


async def _bot(url, user, spec, rest, done: asyncio.Event):
    async with websockets.connect(url) as ws:
        await ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": f"token-{user}"}))
        seq = 0

        async def pose(p):
            nonlocal seq
            seq += 1
            await ws.send(json.dumps({"type": "pose", "seq": seq, "t": 0.0, "hand": [float(p[0]), float(p[1]), 0.0]}))

        while not done.is_set():
            try:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
            except asyncio.TimeoutError:
                continue
            assert msg["type"] != "error", msg
            if msg["type"] != "plan":
                continue
            if msg["reset"]:
                await pose(msg["reset_point"])
                await ws.send(json.dumps({"type": "reset_done"}))
            await pose(msg["physical_target"])
            if msg["phase"] == "pick":
                await ws.send(json.dumps({"type": "grabbed"}))
            else:
                await ws.send(json.dumps({"type": "placed"}))
                off = np.subtract(msg["virtual_target"][:2], msg["physical_target"][:2])
                await pose(np.asarray(rest) - off)


def test_two_bots_over_websockets_decide_as_the_simulator(served):
    spec, sync, port, log = served
    url = f"ws://127.0.0.1:{port}/ws"

    async def main():
        done = asyncio.Event()
        bots = [asyncio.create_task(_bot(url, u.id, spec, u.rest_point, done)) for u in spec.users]
        deadline = time.monotonic() + 60
        while not sync.session.done:
            assert time.monotonic() < deadline, "the session did not finish"
            for b in bots:
                if b.done() and b.exception():
                    raise b.exception()
            await asyncio.sleep(0.05)
        done.set()
        await asyncio.gather(*bots)

    asyncio.run(main())
    sim = run_one(spec, RunConfig("pihr"), 3)
    assert [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in sync.session.interactions] == sim["decisions"]
    health = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5).read())
    assert health["status"] == "ok"
    metrics = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read())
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
    page1 = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/events?limit=5", timeout=5).read())["events"]
    page2 = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/events?limit=5&after={page1[-1]['id']}",
                                              timeout=5).read())["events"]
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
    from server.cli import build_sync
    from server.scene_file import dump_scene, load_scene

    spec = generate("two-user", 0, 1)
    text = dump_scene(spec).replace('id = "u1"\n', 'id = "u1"\ntoken = "u1-secret-token"\n', 1)
    path = tmp_path / "scene.toml"
    path.write_text(text)
    made = iter(["fresh-token-1", "fresh-token-2"])
    sync, tokens = build_sync(load_scene(path), "pihr", "weighted", "script", lambda: next(made))
    assert tokens == {"u1": "u1-secret-token", "u2": "fresh-token-1"}
    ok = sync.receive("c", json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "u1-secret-token"}), 0.0)
    assert ok[0].message.type == "welcome"
