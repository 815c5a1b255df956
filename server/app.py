"""The socket edge: a FastAPI app (served by uvicorn) around one SyncManager.

It only moves text. Every frame goes to the SyncManager (``receive``), which answers with the
frames to send; each connection has its own outbound queue and sender task, so a slow reader
never blocks the event loop or the other users. Frames over ``MAX_FRAME_BYTES`` are refused by
the WebSocket layer itself (uvicorn's ``ws_max_size``), which closes with code 1009.
"""

from __future__ import annotations

import asyncio
import itertools
import time

from fastapi import FastAPI, WebSocket, WebSocketDisconnect

from .eventlog import EventLog
from .journal import Journal
from .sync import MAX_FRAME_BYTES, Outgoing, SyncManager

UVICORN_WS_SETTINGS = {"ws_max_size": MAX_FRAME_BYTES, "ws_ping_interval": 20.0, "ws_ping_timeout": 20.0,
                       "ws_per_message_deflate": False}
"""Passed to ``uvicorn.Config``: the frame limit, the WebSocket keep-alive ping, and no
compression (frames are a few hundred bytes; deflating each costs more time than it saves)."""


class Outbox:
    """One connection's way out. Its own replies go straight to the socket when nothing is waiting
    (no extra trip through the event loop for an offset); frames from other users' events, or
    anything while a send is under way, queue behind in order for the sender task."""

    def __init__(self, websocket: WebSocket) -> None:
        self.websocket = websocket
        self.queue: asyncio.Queue = asyncio.Queue()
        self.lock = asyncio.Lock()

    async def reply(self, text: str) -> None:
        if self.queue.empty() and not self.lock.locked():
            async with self.lock:
                await self.websocket.send_text(text)
        else:
            self.queue.put_nowait(text)

    async def run(self) -> None:
        while True:
            text = await self.queue.get()
            async with self.lock:
                await self.websocket.send_text(text)


def create_app(sync: SyncManager, log: EventLog | None = None, echo: bool = False) -> FastAPI:
    """The app around ``sync`` (already resumed from ``log`` when it is a restart, see
    ``journal.open_log``). ``echo`` adds ``/echo``, a bare echo WebSocket on the same stack, the
    baseline of ``bench/server_rtt.py``."""
    app = FastAPI(title="pihr", description="Proxy-importance haptic retargeting server")
    outboxes: dict[str, Outbox] = {}
    ids = itertools.count(1)
    journal = Journal(log, sync) if log is not None else None
    # Session time goes on from where the log stopped, so that times stay monotonic over restarts.
    t0 = time.monotonic() - (log.last_time() if log is not None else 0.0)

    async def dispatch(frames: list[Outgoing], own: str | None = None) -> None:
        """Address each frame; ``own`` (the connection whose message this answers) gets its
        replies directly, the others through their queues."""
        for f in frames:
            text = f.message.model_dump_json()
            if f.conn is not None:
                targets = [f.conn]
            elif f.user is not None:
                targets = [sync.user_conn[f.user]] if f.user in sync.user_conn else []
            else:
                targets = list(sync.user_conn.values())
            for conn in targets:
                box = outboxes.get(conn)
                if box is None:
                    continue
                if conn == own:
                    await box.reply(text)
                else:
                    box.queue.put_nowait(text)

    @app.get("/health")
    def health() -> dict:
        return {"status": "ok", "users_connected": sorted(sync.user_conn)}

    @app.get("/session")
    def session_state() -> dict:
        return {**sync.state().model_dump(), "cursor": sync.session.cursor, "started": sync.session.started,
                "done": sync.session.done}

    @app.get("/metrics")
    def metrics() -> dict:
        return sync.session.metrics()

    @app.get("/events")
    def events(after: int = 0, limit: int = 100, kind: str | None = None) -> dict:
        """The session log, oldest first; page with ``after`` = the last id you have."""
        if log is None:
            return {"events": [], "logging": False}
        return {"events": log.events(after, limit, kind), "logging": True}

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        conn = f"c{next(ids)}"
        box = outboxes[conn] = Outbox(websocket)
        task = asyncio.create_task(box.run())
        try:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    break
                text = message.get("text")
                now = time.monotonic() - t0
                refused = sync.throttle(conn, now)
                if refused is None:
                    msg = sync.parse(conn, text) if text is not None else \
                        sync.refuse(conn, "bad_message", "binary frames are not part of the protocol: send JSON text")
                    if isinstance(msg, Outgoing):  # refused at the edge: only the error goes out
                        msg, refused = None, [msg]
                if refused is not None:
                    if journal is not None and refused:
                        journal.commit(now, sync.conn_user.get(conn), None, refused)
                    await dispatch(refused, conn)
                    continue
                user = sync.conn_user.get(conn)  # before the message: a bye unbinds the connection
                frames = sync.handle(conn, msg, now)
                if journal is not None:  # committed before any answer goes out
                    journal.commit(now, user, msg, frames)
                await dispatch(frames, conn)
        except WebSocketDisconnect:
            pass
        finally:
            user = sync.conn_user.get(conn)
            if journal is not None and user is not None:
                journal.leave(time.monotonic() - t0, user, conn)
            outboxes.pop(conn, None)
            task.cancel()
            await dispatch(sync.disconnect(conn))

    if echo:
        @app.websocket("/echo")
        async def echo_ws(websocket: WebSocket) -> None:
            await websocket.accept()
            try:
                while True:
                    await websocket.send_text(await websocket.receive_text())
            except WebSocketDisconnect:
                pass

    return app
