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
from .sync import MAX_FRAME_BYTES, Outgoing, SyncManager

UVICORN_WS_SETTINGS = {"ws_max_size": MAX_FRAME_BYTES, "ws_ping_interval": 20.0, "ws_ping_timeout": 20.0}
"""Passed to ``uvicorn.Config``: the frame limit and the WebSocket keep-alive ping."""


LOGGED = {"welcome": "join", "task": "task", "plan": "plan", "reset_prompt": "reset_prompt",
          "reset_clear": "reset_done", "error": "error"}
"""Frames the server sends that go to the log, and the event kind they are logged as."""
LOGGED_IN = {"grabbed", "placed", "reset_done", "pick", "place", "bye"}
"""Client frames logged as events (poses go to the pose table)."""


def create_app(sync: SyncManager, log: EventLog | None = None) -> FastAPI:
    app = FastAPI(title="pihr", description="Proxy-importance haptic retargeting server")
    queues: dict[str, asyncio.Queue] = {}
    ids = itertools.count(1)
    t0 = time.monotonic()

    def dispatch(frames: list[Outgoing], now: float) -> None:
        for f in frames:
            text = f.message.model_dump_json()
            kind = LOGGED.get(f.message.type)
            if log is not None and kind is not None:  # committed before the frame goes out
                log.record(now, f.user or sync.conn_user.get(f.conn or ""), kind, f.message.model_dump())
            if f.conn is not None:
                targets = [f.conn]
            elif f.user is not None:
                targets = [sync.user_conn[f.user]] if f.user in sync.user_conn else []
            else:
                targets = list(sync.user_conn.values())
            for conn in targets:
                q = queues.get(conn)
                if q is not None:
                    q.put_nowait(text)

    @app.get("/health")
    def health() -> dict:
        return {"status": "ok", "users_connected": sorted(sync.user_conn)}

    @app.get("/session")
    def session_state() -> dict:
        return sync.state().model_dump()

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
        queue: asyncio.Queue = asyncio.Queue()
        queues[conn] = queue

        async def sender() -> None:
            while True:
                await websocket.send_text(await queue.get())

        task = asyncio.create_task(sender())
        try:
            while True:
                text = await websocket.receive_text()
                now = time.monotonic() - t0
                msg = sync.parse(conn, text)
                if isinstance(msg, Outgoing):  # refused at the edge: only the error goes out (and to the log)
                    dispatch([msg], now)
                    continue
                user = sync.conn_user.get(conn)  # before the message: a bye unbinds the connection
                frames = sync.handle(conn, msg, now)
                if log is not None and user is not None:
                    _log_in(log, user, msg, frames, now)
                dispatch(frames, now)
        except WebSocketDisconnect:
            pass
        finally:
            user = sync.conn_user.get(conn)
            now = time.monotonic() - t0
            if log is not None and user is not None:
                log.record(now, user, "leave", {"conn": conn})
            dispatch(sync.disconnect(conn), now)
            queues.pop(conn, None)
            task.cancel()

    return app


def _log_in(log: EventLog, user: str, msg, frames: list[Outgoing], now: float) -> None:
    """Log an accepted client message: poses in the pose table, the other kinds as events."""
    if any(f.message.type == "error" for f in frames):
        return  # refused messages are logged through their error
    if msg.type == "pose":
        log.pose(now, user, msg.seq, msg.hand)
    elif msg.type in LOGGED_IN:
        log.record(now, user, msg.type, msg.model_dump(exclude_none=True))
