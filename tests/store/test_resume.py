"""A server that dies and is started again on the same log goes on with the same session.

In process first (the journal and the snapshot, crash points anywhere), then for real: ``pihr
serve`` in a subprocess killed with SIGKILL mid-session, started again on the same ``--db``,
bots reconnecting over WebSockets.
"""

from __future__ import annotations

import asyncio
import json
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from pihr.clients.bot import ScriptedUser
from pihr.protocol import ErrorMsg, PlanMsg, ResetPromptMsg, TaskMsg, parse_server
from pihr.server.engine import EngineSettings, make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import dump_scene
from pihr.server.session import Session, SessionConfig
from pihr.server.session.snapshot import restore, snapshot
from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import Journal, LogMismatch, identity, open_log
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.sync.manager import SyncManager
from tests.support.crashes import Server, check_log_after_kills, get, play_through_crashes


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
        received = sync.receive(self.conns[u], step.message.model_dump_json(exclude_none=True), now)
        out = received.frames + self.journal.commit(received.record)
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

def test_sigkill_mid_session_resumes_from_the_log_and_loses_no_acknowledged_event(tmp_path):
    spec = generate("two-user", 3, 6)
    text = dump_scene(spec).replace('id = "u1"\n', 'id = "u1"\ntoken = "token-u1-0123456789"\n', 1)
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    db = tmp_path / "session.db"
    server = Server(scene, db)
    tokens = server.start()
    assert tokens["u1"] == "token-u1-0123456789" and tokens["u2"]  # u2's token made by the server
    pause = lambda d: 0.01  # noqa: E731 - a quick but not instant bot
    bots = [ScriptedUser(u, tokens[u], movement_time=pause) for u in ("u1", "u2")]
    try:
        heard = asyncio.run(play_through_crashes(server, bots, [3, 6, 9], len(spec.script)))
        again = server.lines
        assert any("user u2 keeps the token issued at first start" in line for line in again), "u2 keeps its token"
        assert not any(tokens["u2"] in line for line in again), "a token is printed once, at the first start"
        assert any("resumed" in line for line in again)
        final = get(server.port, "/session")
        assert final["done"]
    finally:
        server.kill()
    log, decisions = check_log_after_kills(db, heard)
    sim = run_one(spec, RunConfig("pihr", "weighted", settings=EngineSettings(reset_aware=True)), 3)  # serve's default
    assert decisions == sim["decisions"]
    assert sum(1 for _ in log.execute("SELECT 1 FROM events WHERE kind = 'join'")) >= 8  # 2 users × 4 lives
