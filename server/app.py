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

from .sync import MAX_FRAME_BYTES, Outgoing, SyncManager

UVICORN_WS_SETTINGS = {"ws_max_size": MAX_FRAME_BYTES, "ws_ping_interval": 20.0, "ws_ping_timeout": 20.0}
"""Passed to ``uvicorn.Config``: the frame limit and the WebSocket keep-alive ping."""


def create_app(sync: SyncManager) -> FastAPI:
    app = FastAPI(title="pihr", description="Proxy-importance haptic retargeting server")
    queues: dict[str, asyncio.Queue] = {}
    ids = itertools.count(1)
    t0 = time.monotonic()

    def dispatch(frames: list[Outgoing]) -> None:
        for f in frames:
            text = f.message.model_dump_json()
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
                dispatch(sync.receive(conn, text, time.monotonic() - t0))
        except WebSocketDisconnect:
            pass
        finally:
            dispatch(sync.disconnect(conn))
            queues.pop(conn, None)
            task.cancel()

    return app
