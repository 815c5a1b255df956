"""A user who joins again on a new connection: the old connection gets ``replaced`` and is then
closed (4409) by the server, so a client still on it knows at once (docs/protocol.md)."""

from __future__ import annotations

import asyncio
import json

import websockets

from pihr.protocol import ErrorMsg, parse_server
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.limits import CLOSE_REPLACED
from pihr.server.sync.manager import SyncManager
from tests.support.servers import served_in_thread


def hello(user: str) -> str:
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": f"token-{user}"})


async def replace(url: str) -> tuple[list, int | None, list]:
    heard_old: list = []
    async with websockets.connect(url) as old:
        await old.send(hello("u1"))
        heard_old.append(parse_server(await asyncio.wait_for(old.recv(), 10)))  # welcome
        async with websockets.connect(url) as new:
            await new.send(hello("u1"))
            first_new = parse_server(await asyncio.wait_for(new.recv(), 10))
            try:
                while True:
                    heard_old.append(parse_server(await asyncio.wait_for(old.recv(), 10)))
            except websockets.ConnectionClosed as e:
                code = e.rcvd.code if e.rcvd is not None else None
            return heard_old, code, [first_new]


def test_the_old_connection_is_told_then_closed():
    spec = generate("two-user", 0, 1)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig())
    sync = SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})
    with served_in_thread(sync) as port:
        heard_old, code, heard_new = asyncio.run(replace(f"ws://127.0.0.1:{port}/ws"))
    assert heard_new[0].type == "welcome"
    errors = [m for m in heard_old if isinstance(m, ErrorMsg)]
    assert [e.code for e in errors] == ["replaced"]
    assert code == CLOSE_REPLACED
