"""A ``pihr serve`` process that the tests kill with SIGKILL and start again on the same log,
bots that play through the crashes, and the check that the log lost no acknowledged event."""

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
from pathlib import Path

from pihr.clients.bot import ScriptedUser
from pihr.clients.netbot import NetBot
from tests.support import REPO
from tests.support.servers import ADMIN_TOKEN, api


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get(port: int, path: str):
    return api(port, path)


class Server:
    def __init__(self, scene: Path, db: Path) -> None:
        self.scene, self.db, self.port = scene, db, free_port()

    def start(self) -> dict[str, str]:
        self.proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(self.scene),
                                      "--port", str(self.port), "--db", str(self.db), "--strategy", "weighted",
                                      "--admin-token", ADMIN_TOKEN],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        tokens, lines = {}, []
        deadline = time.monotonic() + 60  # (a bound on a hang: a loaded machine starts it slowly)
        while True:
            if self.proc.poll() is not None:
                raise AssertionError(f"pihr serve exited ({self.proc.returncode}): {self.proc.stdout.read()}")
            assert time.monotonic() < deadline, f"pihr serve did not start: {lines}"
            try:
                if get(self.port, "/health")["status"] == "ok":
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


async def play_through_crashes(server: Server, bots: list[ScriptedUser], kill_at: list[int], moves: int) -> list:
    """Bots play; the server is SIGKILLed once the script reaches each cursor in ``kill_at`` (and
    every bot has joined in that life: its welcome, and so its ``join`` row, committed), then
    started again; bots reconnect. Returns what each bot heard, per server life."""
    heard: list[list[dict]] = []
    for life in range(len(kill_at) + 1):
        frames: list[dict] = []
        heard.append(frames)
        joined: set[int] = set()

        def hear(bot, m, frames=frames, joined=joined) -> None:
            frames.append(m.model_dump(mode="json"))
            if m.type == "welcome":
                joined.add(id(bot))

        stop = asyncio.Event()
        nets = [NetBot(f"ws://127.0.0.1:{server.port}/ws", b, speed=1.0, on_message=hear) for b in bots]
        tasks = [asyncio.create_task(n.run(stop)) for n in nets]
        target = kill_at[life] if life < len(kill_at) else None
        deadline = time.monotonic() + 60
        while True:
            assert time.monotonic() < deadline, "stuck"
            state = await asyncio.to_thread(get, server.port, "/session")
            if len(joined) == len(bots):  # (the cursor may be past the target at once: not before the joins)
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
