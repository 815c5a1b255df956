"""Faults: the disk full and the database locked (the server stays up, the session goes on in
memory and says so, and the log is written when it can be), a client that vanishes, a client
that stops reading, and 20 SIGKILLs of ``pihr serve`` mid-move."""

from __future__ import annotations

import asyncio
import json
import socket
import sqlite3
import time

import websockets

from pihr.clients.bot import ScriptedUser
from pihr.clients.netbot import NetBot
from pihr.protocol import PlanMsg
from pihr.server.engine import EngineSettings, make_planner
from pihr.server.net.app import Outbox
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import dump_scene
from pihr.server.session import Session, SessionConfig
from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import Journal, identity, open_log
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.sync.limits import Limits
from pihr.server.sync.manager import SyncManager
from tests.support.clock import until, wait_until
from tests.support.crashes import ACKNOWLEDGED, Server, check_log_after_kills, get, play_through_crashes
from tests.support.servers import api, served_in_thread

NOTICES = frozenset({"log_unavailable", "log_restored"})
HANG_S = 30.0
"""Real seconds a wait may take: a bound on a hang, not a timing the test asserts."""


def _sync(spec, limits=None, **config):
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(**config))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, limits=limits)


def _get(port, path):
    return api(port, path)


def _decisions(session):
    return [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in session.interactions]


async def _play(port, spec, sync, during=None, timeout=60.0):
    """Two bots until the session is done; ``during()`` is awaited once it is under way. Returns
    the error codes each bot heard."""
    bots = [ScriptedUser(u.id, f"token-{u.id}", movement_time=lambda d: 0.004) for u in spec.users]
    nets = [NetBot(f"ws://127.0.0.1:{port}/ws", b, tolerate=NOTICES) for b in bots]
    stop = asyncio.Event()
    tasks = [asyncio.create_task(n.run(stop)) for n in nets]
    deadline = time.monotonic() + timeout
    try:
        if during is not None:
            while sync.session.cursor < 1:
                await asyncio.sleep(0.01)
            await during()
        while not sync.session.done:
            assert time.monotonic() < deadline, "the session did not finish"
            for t in tasks:
                if t.done():
                    t.result()
            await asyncio.sleep(0.02)
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    return [[e.code for e in n.errors] for n in nets]


def _rejoin_and_hear(port, user="u1"):
    """A fresh connection of ``user`` (a commit happens: its join), and what it hears for its
    hello: everything before the answer to a marker sent right behind it (a ``hello`` of a
    protocol nobody speaks, which a joined connection gets a ``protocol`` error for), so no
    window of silence decides what counts."""
    async def go():
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws", open_timeout=HANG_S) as ws:
            await ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": f"token-{user}"}))
            await ws.send(json.dumps({"type": "hello", "protocol": "~marker~", "user": user, "token": "x"}))
            heard = []
            while True:
                m = json.loads(await asyncio.wait_for(ws.recv(), HANG_S))
                if m["type"] == "error" and m["code"] == "protocol" and m["message"].endswith("not ~marker~"):
                    return heard
                heard.append(m)
    return asyncio.run(go())


def test_a_full_disk_keeps_the_session_going_in_memory_and_the_log_catches_up(tmp_path):
    spec = generate("two-user", 3, 3)
    sync = _sync(spec, detect_from_pose=False)
    log = EventLog(tmp_path / "full.db")
    open_log(log, sync, identity(sync, "pihr", "equivalent", "script"))
    pages = log._db.execute("PRAGMA page_count").fetchone()[0]
    log._db.execute(f"PRAGMA max_page_count = {pages + 1}")  # the disk fills up right away
    with served_in_thread(sync, log) as port:
        heard = asyncio.run(_play(port, spec, sync))
        health = _get(port, "/health")
        assert health["status"] == "ok" and health["log"].startswith("not written: database or disk is full")
        assert all("log_unavailable" in codes for codes in heard)  # every user was told, once
        assert all(codes.count("log_unavailable") == 1 for codes in heard)
        assert sync.session.done and _decisions(sync.session) == run_one(spec, RunConfig("pihr"), 3)["decisions"]
        wait_until(lambda: not sync.user_conn, HANG_S, "the bots' frames and leaves to be handled")
        log._db.execute("PRAGMA max_page_count = 1000000")  # space again
        time.sleep(Journal.RETRY_S + 0.1)  # on the server's clock too: its next commit tries the disk again
        heard = _rejoin_and_hear(port)
        assert any(m["type"] == "error" and m["code"] == "log_restored" for m in heard)
        assert _get(port, "/health")["log"] == "ok"
    plans = log.events(kind="plan", limit=1000)
    assert len(plans) == 2 * len(spec.script)  # nothing acknowledged was lost, only written late
    times = [e["t"] for e in plans]
    assert times == sorted(times) and len(set(times)) == len(times)  # each with the time it happened
    assert len(log.interactions()) == 2 * len(spec.script) and log.integrity() == "ok"
    log.close()


def test_a_locked_database_is_waited_out_and_nothing_is_lost(tmp_path):
    spec = generate("two-user", 5, 3)
    sync = _sync(spec, detect_from_pose=False)
    db = tmp_path / "locked.db"
    log = EventLog(db)
    open_log(log, sync, identity(sync, "pihr", "equivalent", "script"))
    other = sqlite3.connect(db, isolation_level=None)

    async def lock_for_a_while():
        other.execute("BEGIN EXCLUSIVE")  # another program holds the database...
        try:  # ...until the server has met it (the session goes on meanwhile: it commits)
            deadline = time.monotonic() + HANG_S
            while (await asyncio.to_thread(_get, port, "/health"))["log"] == "ok":
                assert time.monotonic() < deadline, "the server never met the lock"
                await asyncio.sleep(0.02)
        finally:
            other.execute("COMMIT")

    with served_in_thread(sync, log) as port:
        heard = asyncio.run(_play(port, spec, sync, during=lock_for_a_while))
        assert any("log_unavailable" in codes for codes in heard)
        time.sleep(Journal.RETRY_S + 0.1)  # (the last failure was before the lock went)
        _rejoin_and_hear(port)
        assert _get(port, "/health")["log"] == "ok"
    other.close()
    assert len(log.events(kind="plan", limit=1000)) == 2 * len(spec.script)
    assert log.integrity() == "ok"
    log.close()


def test_a_client_that_vanishes_leaves_the_others_going_and_its_state_kept():
    spec = generate("two-user", 3, 3)
    sync = _sync(spec, detect_from_pose=False)
    u1, u2 = (ScriptedUser(u.id, f"token-{u.id}", movement_time=lambda d: 0.004) for u in spec.users)
    with served_in_thread(sync) as port:
        url = f"ws://127.0.0.1:{port}/ws"

        async def main():
            stop = asyncio.Event()
            n2 = NetBot(url, u2)
            t2 = asyncio.create_task(n2.run(stop))
            gone = await NetBot(url, u1).run(stop, drop_after=lambda m: isinstance(m, PlanMsg) and m.phase == "place")
            assert gone is False
            await until(lambda: "u1" not in sync.user_conn, HANG_S, "u1 to be gone")
            kept = sync.session.users["u1"].phase
            assert kept in ("carrying", "reset_place")  # mid-move, kept for its return
            seen = len(n2.offsets)
            for _ in range(10):
                n2._steps.put_nowait(u2.pose(u2.hand))
            await until(lambda: len(n2.offsets) >= seen + 10, HANG_S, "u2's poses to be answered")
            t1 = asyncio.create_task(NetBot(url, u1).run(stop))
            await until(lambda: sync.session.done, 60, "the session to finish")
            stop.set()
            await asyncio.gather(t1, t2)

        asyncio.run(main())
    assert _decisions(sync.session) == run_one(spec, RunConfig("pihr"), 3)["decisions"]


class _StuckSocket:
    """A peer that never takes what it is sent."""

    def __init__(self):
        self.sent = 0

    async def send_text(self, text):
        self.sent += 1
        await asyncio.Event().wait()


def test_a_slow_reader_gets_its_stale_frames_coalesced_and_is_dropped_past_the_hard_limit():
    async def main():
        limits = Limits(queue_soft=8, queue_hard=32)
        told = []

        async def given_up():
            told.append(True)

        box = Outbox(_StuckSocket(), limits, given_up)
        sender = asyncio.create_task(box.run())
        stuck = asyncio.create_task(box.reply("offset", "first"))  # taken by the socket, which then hangs
        await asyncio.sleep(0)
        for i in range(2000):
            box.put("offset", f'{{"type":"offset","seq":{i}}}')
            box.put("state", f'{{"type":"state","n":{i}}}')
        await asyncio.sleep(0)
        assert len(box.queue) <= limits.queue_soft + 2  # memory stays bounded
        assert box.coalesced >= 3900 and not box.too_slow
        kinds = [k for k, _ in box.queue]
        assert kinds.count("offset") <= 1 and kinds.count("state") <= 1
        assert box.queue[-1][1].endswith('"n":1999}')  # the newest state is the one kept
        for i in range(40):  # frames that must never be dropped pile up: the client is given up
            box.put("plan", f"plan {i}")
        assert box.too_slow and not box.queue  # nothing more is kept for it
        await asyncio.sleep(0.01)
        assert told == [True]  # the app is told at once: it closes the connection (1013)
        box.put("plan", "one more")
        assert not box.queue and told == [True]  # told once; nothing kept
        stuck.cancel()
        sender.cancel()
        return box

    asyncio.run(main())


def test_a_connection_that_stops_reading_does_not_hold_up_the_others():
    """Over sockets: u1 joins with a tiny receive buffer and never reads; u2 moves props (every
    move a state broadcast to both) and is answered pose by pose throughout: were it held up by
    the reader that never reads, it would wait for ever (the wait is bounded only against a
    hang: how promptly is no rule a loaded machine can hold)."""
    spec = generate("two-user", 0, 1, n_objects=40)  # a state is ~5 kB: the kernel's buffers fill soon
    sync = _sync(spec, limits=Limits(queue_soft=16, queue_hard=100_000, messages_per_second=10_000, burst=10_000),
                 mode="free")
    with served_in_thread(sync) as port:
        async def main():
            raw = socket.socket()
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            raw.connect(("127.0.0.1", port))
            slow = await websockets.connect(f"ws://127.0.0.1:{port}/ws", sock=raw, max_queue=1)
            await slow.send(json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "token-u1"}))
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws") as fast:
                await fast.send(json.dumps({"type": "hello", "protocol": "1.0", "user": "u2", "token": "token-u2"}))
                for seq in range(1, 3001):
                    x = 0.3 + 0.2 * (seq % 2)  # R1 moves 20 cm every pose: a state to everybody
                    await fast.send(json.dumps({"type": "pose", "seq": seq, "t": 0.0, "hand": [1.0, 1.0, 0.0],
                                                "props": {"R1": [x, 0.5, 0.0]}}))
                    while True:
                        m = json.loads(await asyncio.wait_for(fast.recv(), HANG_S))
                        if m["type"] == "offset" and m["seq"] == seq:
                            break
            health = _get(port, "/health")
            slow.transport.abort()
            return health

        health = asyncio.run(main())
    assert health["coalesced_frames"] > 500  # the slow one's stale states were dropped, not kept


def test_twenty_sigkills_mid_move_each_resumed_from_the_log(tmp_path, report_figures):
    """pihr serve killed with SIGKILL 20 times mid-session and started again on the same --db."""
    spec = generate("two-user", 3, 12)
    text = dump_scene(spec).replace('id = "u1"\n', 'id = "u1"\ntoken = "token-u1-0123456789"\n', 1) \
        .replace('id = "u2"\n', 'id = "u2"\ntoken = "token-u2-0123456789"\n', 1)
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    db = tmp_path / "session.db"
    server = Server(scene, db)
    server.start()
    bots = [ScriptedUser(u, f"token-{u}-0123456789", movement_time=lambda d: 0.02) for u in ("u1", "u2")]
    kills = list(range(1, 21))
    try:
        heard = asyncio.run(play_through_crashes(server, bots, kills, len(spec.script)))
        assert get(server.port, "/session")["done"]
    finally:
        server.kill()
    log, decisions = check_log_after_kills(db, heard)
    received = [f for life in heard for f in life if f["type"] in ACKNOWLEDGED]
    # `pihr serve` runs reset-aware PIHR unless told otherwise
    assert decisions == run_one(spec, RunConfig("pihr", "weighted", settings=EngineSettings(reset_aware=True)),
                                3)["decisions"]
    lives = log.execute("SELECT COUNT(*) FROM events WHERE kind = 'join'").fetchone()[0]
    assert lives >= 2 * 21
    report_figures("faults", [f"20 SIGKILLs mid-move, {lives} joins over 21 lives: {len(received)} acknowledged "
                              f"plans/tasks/prompts, all in the log; integrity ok; decisions as the simulator's"])
