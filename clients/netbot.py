"""Run :class:`~clients.bot.ScriptedUser` s over real WebSockets (several users in one process).

One reader and one writer task per bot: the reader parses every server frame (a frame that is not
a valid server message is an error of the server, and raised), feeds the bot and queues the steps
it answers with; the writer sends them, sleeping each step's delay divided by ``speed``.
"""

from __future__ import annotations

import asyncio
import ssl as _ssl
from typing import Callable

import websockets
from pydantic import BaseModel

from pihr.clients.bot import ScriptedUser
from pihr.clients.tls import check_pin
from pihr.protocol import ErrorMsg, OffsetMsg, parse_server


class ServerError(RuntimeError):
    """The server answered with an ``error`` the bot did not expect."""


class NetBot:
    def __init__(self, url: str, bot: ScriptedUser, speed: float = 1.0,
                 on_message: Callable[[ScriptedUser, BaseModel], None] | None = None,
                 tolerate: frozenset[str] = frozenset(), ssl: _ssl.SSLContext | None = None,
                 tls_fingerprint: str | None = None) -> None:
        self.url, self.bot, self.speed, self.on_message = url, bot, speed, on_message
        self.ssl, self.tls_fingerprint = ssl, tls_fingerprint
        """``wss://``: the context (``clients.tls.client_context``) and the pinned certificate's SHA-256."""
        self.tolerate = tolerate
        """Error codes that are not a failure (e.g. ``replaced`` in a reconnection test)."""
        self.offsets: list[OffsetMsg] = []
        self.errors: list[ErrorMsg] = []
        self._steps: asyncio.Queue = asyncio.Queue()

    @property
    def offsets_in_order(self) -> bool:
        """Every pose answered once, in the order sent."""
        seqs = [o.seq for o in self.offsets]
        return seqs == sorted(set(seqs))

    async def run(self, stop: asyncio.Event, drop_after: Callable[[BaseModel], bool] | None = None) -> bool:
        """Play until ``stop`` is set (returns True) or, with ``drop_after``, until the connection is
        dropped without a close right after a message that makes it true (returns False)."""
        self.bot.connection_lost()  # nothing of an earlier connection is still to be sent
        self._steps = asyncio.Queue()
        tls = {"ssl": self.ssl} if self.ssl is not None else {}
        async with websockets.connect(self.url, open_timeout=10, close_timeout=2, **tls) as ws:
            if self.tls_fingerprint is not None:
                check_pin(ws, self.tls_fingerprint)  # raises PinMismatch before the token is sent
            self._steps.put_nowait(self.bot.hello())
            reader = asyncio.create_task(self._read(ws, drop_after))
            writer = asyncio.create_task(self._write(ws))
            stopper = asyncio.create_task(stop.wait())
            done, _ = await asyncio.wait({reader, writer, stopper}, return_when=asyncio.FIRST_COMPLETED)
            for t in (reader, writer, stopper):
                t.cancel()
            for t in done:
                if t is not stopper and not t.cancelled() and t.exception() is not None:
                    raise t.exception()
            if reader in done and not reader.exception() and reader.result() == "drop":
                ws.transport.abort()  # vanish: no close frame, as a crashed client would
                return False
            return True

    async def _read(self, ws, drop_after) -> str:
        async for frame in ws:
            msg = parse_server(frame)
            if isinstance(msg, OffsetMsg):
                self.offsets.append(msg)
            elif isinstance(msg, ErrorMsg):
                self.errors.append(msg)
                if msg.code not in self.tolerate:
                    raise ServerError(f"{self.bot.user}: {msg.code}: {msg.message}")
            if self.on_message is not None:
                self.on_message(self.bot, msg)
            for step in self.bot.receive(msg):
                self._steps.put_nowait(step)
            if drop_after is not None and drop_after(msg):
                return "drop"
        return "closed"

    async def _write(self, ws) -> None:
        while True:
            step = await self._steps.get()
            if step.delay > 0:
                await asyncio.sleep(step.delay / self.speed)
            await ws.send(step.message.model_dump_json(exclude_none=True))
            self.bot.sent(step)


async def play(url: str, bots: list[ScriptedUser], finished: Callable[[], bool], speed: float = 1.0,
               on_message=None, timeout: float = 600.0, poll: float = 0.05, ssl: _ssl.SSLContext | None = None,
               tls_fingerprint: str | None = None) -> list[NetBot]:
    """All ``bots`` over WebSockets until ``finished()``; raises what any of them raised."""
    stop = asyncio.Event()
    nets = [NetBot(url, b, speed, on_message, ssl=ssl, tls_fingerprint=tls_fingerprint) for b in bots]
    tasks = [asyncio.create_task(n.run(stop)) for n in nets]
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    try:
        while not finished():
            if loop.time() > deadline:
                raise TimeoutError(f"the session did not finish within {timeout:g} s")
            for t in tasks:
                if t.done():
                    t.result()  # raises the bot's error
            await asyncio.sleep(poll)
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    return nets
