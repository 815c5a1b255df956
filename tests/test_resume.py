"""A server that dies and is started again on the same log goes on with the same session.

In process first (the journal and the snapshot, crash points anywhere), then for real: ``pihr
serve`` in a subprocess killed with SIGKILL mid-session, started again on the same ``--db``,
bots reconnecting over WebSockets.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from clients.bot import ScriptedUser
from clients.netbot import NetBot
from protocol import ErrorMsg, PlanMsg, ResetPromptMsg, TaskMsg, parse_server
from server.eventlog import EventLog
from server.journal import Journal, LogMismatch, identity, open_log
from server.retargeting import EngineSettings, make_planner
from server.scenario import generate
from server.scene_file import dump_scene
from server.session import Session, SessionConfig
from server.session.snapshot import restore, snapshot
from server.simulator import RunConfig, run_one
from server.sync import SyncManager

REPO = Path(__file__).resolve().parent.parent


def make_sync(spec, strategy="equivalent", detect=False) -> SyncManager:
    session = Session(spec, make_planner("pihr", spec.thresholds),
                      SessionConfig(strategy=strategy, detect_from_pose=detect))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})


class Wire:
    """Scripted bots on a SyncManager with its journal, message by message; ``crash()`` drops the
    server (and whatever was in flight), ``restart()`` builds a new one from the log."""

    def __init__(self, spec, db: Path, strategy: str, detect: bool) -> None:
        self.spec, self.db, self.strategy, self.detect = spec, db, strategy, detect
        self.bots = {u.id: ScriptedUser(u.id, f"token-{u.id}") for u in spec.users}
        self.sent = 0
        self.acknowledged: list[dict] = []
        self.restart()

    def restart(self) -> None:
        self.sync = make_sync(self.spec, self.strategy, self.detect)
        self.log = EventLog(self.db)
        self.resumed = open_log(self.log, self.sync, identity(self.sync, "pihr", self.strategy, "script"))
        self.journal = Journal(self.log, self.sync)
        self.conns = {u: f"{u}-{self.sent}" for u in self.bots}
        self.pending = deque((u, b.hello()) for u, b in self.bots.items())

    def crash(self) -> None:
        self.log._db.close()  # no flush: the waiting poses die with the process
        self.pending.clear()
        for b in self.bots.values():
            b.connection_lost()

    def step(self) -> bool:
        if not self.pending:
            return False
        u, step = self.pending.popleft()
        self.sent += 1
        now = float(self.sent)
        sync = self.sync
        msg = sync.parse(self.conns[u], step.message.model_dump_json(exclude_none=True))
        user = sync.conn_user.get(self.conns[u])
        out = sync.handle(self.conns[u], msg, now)
        self.journal.commit(now, user, msg, out)
        self.bots[u].sent(step)
        users_of = {c: x for x, c in self.conns.items()}
        for f in out:
            m = parse_server(f.message.model_dump_json())
            assert not isinstance(m, ErrorMsg), m
            if isinstance(m, (PlanMsg, TaskMsg, ResetPromptMsg)):
                self.acknowledged.append(f.message.model_dump(mode="json"))
            for t in [f.user] if f.user else [users_of[f.conn]] if f.conn else list(sync.user_conn):
                self.pending.extend((t, s) for s in self.bots[t].receive(m))
        return True


@pytest.mark.parametrize("strategy,detect", [("equivalent", False), ("weighted", False), ("weighted", True)])
def test_crashes_anywhere_leave_the_decisions_of_the_uninterrupted_session(tmp_path, strategy, detect):
    spec = generate("two-user", 3, 5)
    wire = Wire(spec, tmp_path / "s.db", strategy, detect)
    rng = np.random.default_rng(0)
    crashes = 0
    while not wire.sync.session.done:
        assert wire.step() or wire.sync.session.done, "the bots stopped before the session's end"
        if rng.random() < 0.1:  # a crash after ~10 messages on average: at every kind of point
            wire.crash()
            wire.restart()
            assert wire.resumed
            crashes += 1
    assert crashes >= 5
    sim = run_one(spec, RunConfig("pihr", strategy), 3)
    decisions = [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in wire.sync.session.interactions]
    assert decisions == sim["decisions"]
    assert wire.sync.session.metrics()["resets"] == sim["resets"]
    logged = [e["data"] for e in wire.log.events(limit=1000) if e["kind"] in ("plan", "task", "reset_prompt")]
    for frame in wire.acknowledged:  # every answer that went out is in the log
        assert frame in logged


def test_the_snapshot_is_exact_and_answers_poses_as_the_original(tmp_path):
    spec = generate("two-user", 1, 4)
    wire = Wire(spec, tmp_path / "s.db", "weighted", False)
    for _ in range(23):  # mid-session
        wire.step()
    s = wire.sync.session
    data = json.loads(json.dumps(snapshot(s)))
    fresh = make_sync(spec, "weighted").session
    restore(fresh, data)
    assert snapshot(fresh) == snapshot(s)
    busy = [u for u, st in s.users.items() if st.redirection is not None]
    assert busy, "the cut should fall mid-redirection"
    for u in busy:
        for hand in np.random.default_rng(1).uniform(0, 2, (20, 2)):
            a = s.users[u].redirection.offset(hand)
            b = fresh.users[u].redirection.offset(hand)
            assert np.array_equal(a, b)


def test_a_log_of_another_session_is_refused(tmp_path):
    db = tmp_path / "s.db"
    a = make_sync(generate("two-user", 1, 4))
    open_log(EventLog(db), a, identity(a, "pihr", "equivalent", "script"))
    b = make_sync(generate("two-user", 2, 4))
    with pytest.raises(LogMismatch, match="another session"):
        open_log(EventLog(db), b, identity(b, "pihr", "equivalent", "script"))
    with pytest.raises(LogMismatch, match="method"):
        open_log(EventLog(db), a, identity(a, "cc1", "equivalent", "script"))


# --- for real: SIGKILL ----------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(port: int, path: str):
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5).read())


class Server:
    def __init__(self, scene: Path, db: Path) -> None:
        self.scene, self.db, self.port = scene, db, _free_port()

    def start(self) -> dict[str, str]:
        self.proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--scene", str(self.scene),
                                      "--port", str(self.port), "--db", str(self.db), "--strategy", "weighted"],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        tokens, lines = {}, []
        deadline = time.monotonic() + 30
        while True:
            assert time.monotonic() < deadline, f"pihr serve did not start: {lines}"
            try:
                if _get(self.port, "/health")["status"] == "ok":
                    break
            except OSError:
                time.sleep(0.05)
        os.set_blocking(self.proc.stdout.fileno(), False)
        for line in self.proc.stdout:
            lines.append(line)
            m = re.match(r"pihr: user (\S+) token (\S+)", line)
            if m:
                tokens[m[1]] = m[2]
        self.lines = lines
        return tokens

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)


async def _play_through_crashes(server: Server, bots: list[ScriptedUser], kill_at: list[int], moves: int) -> list:
    """Bots play; the server is SIGKILLed once the script reaches each cursor in ``kill_at``, then
    started again; bots reconnect. Returns what each bot heard, per server life."""
    heard: list[list[dict]] = []
    for life in range(len(kill_at) + 1):
        frames: list[dict] = []
        heard.append(frames)
        stop = asyncio.Event()
        nets = [NetBot(f"ws://127.0.0.1:{server.port}/ws", b, speed=1.0,
                       on_message=lambda bot, m: frames.append(m.model_dump(mode="json"))) for b in bots]
        tasks = [asyncio.create_task(n.run(stop)) for n in nets]
        target = kill_at[life] if life < len(kill_at) else None
        deadline = time.monotonic() + 60
        while True:
            assert time.monotonic() < deadline, "stuck"
            state = await asyncio.to_thread(_get, server.port, "/session")
            if target is not None and state["cursor"] >= target:
                server.kill()
                break
            if state["done"]:
                break
            for t in tasks:
                if t.done():
                    t.result()
            await asyncio.sleep(0.01)
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        if target is not None:
            server.start()
    return heard


ACKNOWLEDGED = ("plan", "task", "reset_prompt")


def check_log_after_kills(db: Path, heard: list[list[dict]]) -> tuple[sqlite3.Connection, list]:
    """The log is sound, holds every plan, task and prompt a bot received (each was committed
    before it was sent), and gives back the decisions made; returns (connection, decisions)."""
    log = sqlite3.connect(db)
    assert log.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    events = [json.loads(d) for k, d in log.execute("SELECT kind, data FROM events ORDER BY id") if k in ACKNOWLEDGED]
    received = [f for life in heard for f in life if f["type"] in ACKNOWLEDGED]
    assert received and all(f in events for f in received)  # no acknowledged event lost
    decisions = [[i["phase"], i["object"], i["prop"], bool(i["needs_reset"])]
                 for i in (json.loads(r[0]) for r in log.execute("SELECT data FROM interactions ORDER BY id"))]
    return log, decisions


def test_sigkill_mid_session_resumes_from_the_log_and_loses_no_acknowledged_event(tmp_path):
    spec = generate("two-user", 3, 6)
    text = dump_scene(spec).replace('id = "u1"\n', 'id = "u1"\ntoken = "token-u1"\n', 1)
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    db = tmp_path / "session.db"
    server = Server(scene, db)
    tokens = server.start()
    assert tokens["u1"] == "token-u1" and tokens["u2"]  # u2's token made by the server
    pause = lambda d: 0.01  # noqa: E731 - a quick but not instant bot
    bots = [ScriptedUser(u, tokens[u], movement_time=pause) for u in ("u1", "u2")]
    try:
        heard = asyncio.run(_play_through_crashes(server, bots, [3, 6, 9], len(spec.script)))
        again = server.lines
        assert any(f"user u2 token {tokens['u2']}" in line for line in again), "u2 keeps its token"
        assert any("resumed" in line for line in again)
        final = _get(server.port, "/session")
        assert final["done"]
    finally:
        server.kill()
    log, decisions = check_log_after_kills(db, heard)
    sim = run_one(spec, RunConfig("pihr", "weighted", settings=EngineSettings(reset_aware=True)), 3)  # serve's default
    assert decisions == sim["decisions"]
    assert sum(1 for _ in log.execute("SELECT 1 FROM events WHERE kind = 'join'")) >= 8  # 2 users × 4 lives
