"""The socket edge: a FastAPI app (served by uvicorn) around one SyncManager.

It only moves text. Every frame goes to one SyncManager call (``receive``), which answers with
the frames to send and the record to log; the app commits the record, then sends. Each
connection has its own outbound queue and sender task, so a slow reader
never blocks the event loop or the other users. Frames over ``MAX_FRAME_BYTES`` are refused by
the WebSocket layer itself (uvicorn's ``ws_max_size``), which closes with code 1009.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import hmac
import itertools
import json
import re
import secrets
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated

from fastapi import Depends, FastAPI, WebSocket, WebSocketDisconnect
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BeforeValidator
from starlette.concurrency import run_in_threadpool

from pihr.server.engine.warmup import warm_up
from pihr.server.net.guard import HostOriginGuard, admin_guard, default_hosts
from pihr.server.net.planning import planner_executor
from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import Journal
from pihr.server.sync.limits import CLOSE_BACKOFF, CLOSE_FULL, CLOSE_REPLACED, CLOSE_TIMEOUT, CLOSE_TOO_SLOW, Limits
from pihr.server.sync.manager import Outgoing, Received, SyncManager, _echo
from pihr.server.sync.spacing import Spacing
from pihr.server.sync.view import view_state

VIEW_PAGE = Path(__file__).resolve().parent / "static" / "view.html"
VIEW_HZ = 20.0
"""How often a viewer connection is sent the view when it changed."""
MAX_VIEWERS = 8
CLOSE_FORBIDDEN = 4403
"""Close code for a viewer connection without the viewer token."""

SWITCH_INTERVAL_S = 0.0005
"""What ``pihr serve`` sets ``sys.setswitchinterval`` to: the event loop gets the interpreter back
from another thread (a planner thread, the threadpool of ``/events``) within this (CPython's
default is 5 ms)."""

EVENTS_LONGEST_WAIT_S = 10.0
"""An ``/events`` request whose turn is further away than this is answered 429."""

UVICORN_WS_SETTINGS = Limits().uvicorn_settings()
"""Passed to ``uvicorn.Config`` by default: see ``Limits.uvicorn_settings``."""

REFRESH_QUEUE_MAX = 4
"""A hands' refresh ``state`` (``Outgoing.refresh``) goes only to a connection with at most this
many frames waiting: it is a courtesy, and never the frame that makes a slow reader's queue drop
offsets."""
COALESCED = ("offset", "state")
"""Frames a newer one of the same kind makes stale (an offset answers an old pose; a state is
replaced by the next): dropped from a slow reader's queue, never plans, tasks or prompts."""


def _digits(value: object) -> object:
    """A query's integer as decimal digits only: ``1.0`` or ``1e3`` is refused (pydantic would take
    ``0.0`` as 0), so what is accepted is what the schema says."""
    if isinstance(value, str) and not re.fullmatch(r"[+-]?[0-9]+", value):
        raise ValueError("an integer in decimal digits")
    return value


WholeNumber = Annotated[int, BeforeValidator(_digits)]


class TooSlow(Exception):
    """The connection's queue is over ``queue_hard`` even after coalescing."""


DONE_DRAIN_S = 2.0
"""At the session's end, how long the server waits for the users' queues to be sent before it says
the session is over (and, with ``--exit-when-done``, stops)."""


class Outbox:
    """One connection's way out. Its own replies go straight to the socket when nothing is waiting
    (no extra trip through the event loop for an offset); frames from other users' events, or
    anything while a send is under way, queue behind in order for the sender task. The queue is
    bounded: past ``queue_soft`` stale offsets and states are coalesced, past ``queue_hard`` the
    connection is given up (the sender raises ``TooSlow``)."""

    def __init__(self, websocket: WebSocket, limits: Limits, on_too_slow=None) -> None:
        self.websocket = websocket
        self.limits = limits
        self.on_too_slow = on_too_slow
        """Called once (a coroutine function) when the queue passes ``queue_hard``: the sender may
        be stuck in a send to this very peer, so the app is told directly."""
        self.queue: deque[tuple[str, str]] = deque()
        self.ready = asyncio.Event()
        self.lock = asyncio.Lock()
        self.coalesced = 0
        self.too_slow = False
        self.last = time.monotonic()
        """When the connection last sent something (the watchdog's clock)."""
        self.end = None
        """The handler's ``end(code, reason)``: how another connection's admission closes this one."""

    def put(self, kind: str, text: str) -> None:
        if self.too_slow:
            return
        self.queue.append((kind, text))
        if len(self.queue) > self.limits.queue_soft:
            self._coalesce()
            if len(self.queue) > self.limits.queue_hard:
                self.too_slow = True
                self.queue.clear()  # nothing more will be sent to this peer
                if self.on_too_slow is not None:
                    asyncio.ensure_future(self.on_too_slow())
        self.ready.set()

    def _coalesce(self) -> None:
        newest: dict[str, int] = {}
        for i, (kind, _) in enumerate(self.queue):
            if kind in COALESCED:
                newest[kind] = i
        kept = deque(item for i, item in enumerate(self.queue) if item[0] not in COALESCED or newest[item[0]] == i)
        self.coalesced += len(self.queue) - len(kept)
        self.queue = kept

    async def reply(self, kind: str, text: str) -> None:
        if not self.queue and not self.lock.locked():
            async with self.lock:
                await self.websocket.send_text(text)
        else:
            self.put(kind, text)

    async def run(self) -> None:
        while True:
            if self.too_slow:
                raise TooSlow()
            if not self.queue:
                self.ready.clear()
                await self.ready.wait()
                continue
            _, text = self.queue.popleft()
            async with self.lock:
                await self.websocket.send_text(text)


def create_app(sync: SyncManager, log: EventLog | None = None, echo: bool = False,
               viewer_token: str | None = None, admin_token: str | None = None,
               allow_hosts: Iterable[str] | None = None, allow_origins: Iterable[str] = (),
               decisions: str = "process", on_session_done=None) -> FastAPI:
    """The app around ``sync`` (already resumed from ``log`` when it is a restart, see
    ``journal.open_log``). ``echo`` adds ``/echo``, a bare echo WebSocket on the same stack, the
    baseline of ``bench/server_rtt.py``. The live view (``/`` and ``/view``) reads the session over
    ``/view/ws?token=…`` with ``viewer_token`` (made at random when None: ``app.state.viewer_token``);
    a viewer can never change the scene: what it sends is dropped.

    The experimenter's API (``/session``, ``/metrics``, ``/events``, ``/docs``, ``/openapi.json``)
    needs ``Authorization: Bearer <admin_token>`` (made at random when None:
    ``app.state.admin_token``); ``/health`` and the view page are open. Requests must name one of
    ``allow_hosts`` in ``Host`` (default: ``guard.default_hosts()``), and a browser's WebSocket
    must come from the server's own origin or one of ``allow_origins`` (``guard.HostOriginGuard``).
    No CORS: no other origin may read the API.

    ``decisions`` says where each pick and place decision is made (``pihr.server.net.planning``):
    in a worker process (the default) or thread, on what the session handed out
    (``Received.jobs``), so that poses, other users' events and the pending user's own poses are
    answered meanwhile; a decision comes back to the loop (``SyncManager.complete``), is
    committed, then sent. ``inline``: inside ``receive``, every pose waiting for it.

    ``on_session_done(msg)`` is called once, with the ``session_done`` message, when the session
    ends, after every user's queue has been sent (or ``DONE_DRAIN_S`` passed): ``pihr serve``
    prints the summary there, and stops with ``--exit-when-done``."""
    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        # One throwaway decision before the first connection (docs/server.md): the worker started,
        # numpy's and scipy's paths and the allocator warm, wherever decisions are made.
        s = sync.session
        u = next(iter(s.users.values()))
        warm = functools.partial(warm_up, s.planner, s.scene, hand_real=u.hand_real, reset_point=u.reset_point,
                                 rest_point=u.rest_point)
        if planner is not None:
            await asyncio.get_running_loop().run_in_executor(planner, warm)
        else:
            warm()
        if sync.session.to_resume:  # decisions under way when the server stopped: made again
            await deliver(sync.resume(time.monotonic() - t0))
        yield
        for task in list(planning):
            task.cancel()
        if planner is not None:
            planner.shutdown(wait=True, cancel_futures=True)  # the worker ends before the server (no leaked semaphores)
        if journal is not None:  # the refused frames still counted go in their rows
            journal.flush_due(time.monotonic() - t0, everything=True)

    app = FastAPI(lifespan=lifespan, title="pihr", description="Proxy-importance haptic retargeting server",
                  docs_url=None, redoc_url=None, openapi_url=None)  # served below, behind the token
    app.state.admin_token = admin_token = admin_token or secrets.token_urlsafe(16)
    app.add_middleware(HostOriginGuard, hosts=default_hosts() if allow_hosts is None else allow_hosts,
                       origins=allow_origins)
    admin = [Depends(admin_guard(admin_token))]
    app.state.viewer_token = viewer_token = viewer_token or secrets.token_urlsafe(12)
    page = VIEW_PAGE.read_text(encoding="utf-8")
    viewers: set[int] = set()
    readers = asyncio.Lock()
    """Held while an ``/events`` page is read and built (in the threadpool): one at a time."""
    pages = Spacing(sync.limits.events_pages_per_s)
    outboxes: dict[str, Outbox] = {}
    ids = itertools.count(1)
    limits = sync.limits
    journal = Journal(log, sync) if log is not None else None
    # Session time goes on from where the log stopped, so that times stay monotonic over restarts.
    t0 = time.monotonic() - (log.last_time() if log is not None else 0.0)
    sync.epoch = time.time() - (time.monotonic() - t0)  # the wall clock at session time 0 (``ended_at``)
    app.state.pace = lambda address: sync.pace(address, time.monotonic() - t0)
    """For the HTTP protocol (``guard.uvicorn_settings``): when a new connection from an address
    may be read."""

    planner = planner_executor(decisions)
    if planner is not None:
        sync.plan_apart()
    planning: set[asyncio.Task] = set()
    """Decisions under way (strong references: the loop keeps only weak ones)."""

    async def decide(job) -> None:
        """One job of ``Received.jobs``, made in the planner (process or thread), applied back on the loop."""
        try:
            decision, decision_ms, fitted = await asyncio.get_running_loop().run_in_executor(planner, job.compute)
            received = sync.complete(job, decision, decision_ms, fitted, time.monotonic() - t0)
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - a planner's failure is its user's error, not the server's end
            received = sync.abandon(job, _echo(f"{type(e).__name__}: {e}"), time.monotonic() - t0)
        await deliver(received)

    def start(jobs) -> None:
        for job in jobs:
            task = asyncio.create_task(decide(job))
            planning.add(task)
            task.add_done_callback(planning.discard)

    async def deliver(received: Received) -> None:
        """What the session gave outside any connection's frame (a decision made, or resumed):
        committed, then sent, then its own jobs started."""
        frames = received.frames
        if journal is not None and received.record is not None:
            frames = frames + journal.commit(received.record)
        await dispatch(frames)
        start(received.jobs)

    async def ended(msg) -> None:
        """The session's end, once its ``session_done`` is on its way to every user."""
        await asyncio.sleep(0.05)  # the frame's own replies (``dispatch``'s last loop) go out first
        deadline = time.monotonic() + DONE_DRAIN_S
        while any(box.queue for box in outboxes.values()) and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        on_session_done(msg)

    async def close_replaced(conn: str) -> None:
        """A user's old connection, once its ``replaced`` error is sent (or ``DONE_DRAIN_S`` passed):
        closed, so that a client still on it learns it at once instead of being ignored."""
        box = outboxes.get(conn)
        deadline = time.monotonic() + DONE_DRAIN_S
        while box is not None and box.queue and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        if box is not None and box.end is not None:
            await box.end(CLOSE_REPLACED, "replaced: this user connected again on another connection")

    async def dispatch(frames: list[Outgoing], own: str | None = None) -> None:
        """Address each frame. The other connections' frames are queued first, then ``own`` (the
        connection whose message this answers) gets its replies directly: a connection that is
        slow to take its own replies never holds up what the others are owed."""
        mine: list[tuple[str, str]] = []
        for f in frames:
            if f.message.type == "error" and f.message.code == "replaced" and f.conn is not None:
                task = asyncio.create_task(close_replaced(f.conn))
                planning.add(task)
                task.add_done_callback(planning.discard)
            if f.message.type == "session_done" and f.conn is None and f.user is None and on_session_done:
                task = asyncio.create_task(ended(f.message))  # after this frame's sends (below)
                planning.add(task)
                task.add_done_callback(planning.discard)
            text = f.message.model_dump_json()
            kind = f.message.type
            if f.conn is not None:
                targets = [f.conn]
            elif f.user is not None:
                targets = [sync.user_conn[f.user]] if f.user in sync.user_conn else []
            else:
                targets = list(sync.user_conn.values())
            for conn in targets:
                box = outboxes.get(conn)
                if box is None or (f.refresh and len(box.queue) > REFRESH_QUEUE_MAX):
                    continue
                if conn == own:
                    mine.append((kind, text))
                else:
                    box.put(kind, text)
        box = outboxes.get(own) if own is not None else None
        for kind, text in mine:
            await box.reply(kind, text)

    @app.get("/", response_class=HTMLResponse)
    @app.get("/view", response_class=HTMLResponse)
    def view_page() -> HTMLResponse:
        """The experimenter's live view: open it as /view?token=VIEWER_TOKEN."""
        return HTMLResponse(page)

    @app.websocket("/view/ws")
    async def view_ws(websocket: WebSocket, token: str = "") -> None:
        await websocket.accept()
        if not hmac.compare_digest(token.encode(), viewer_token.encode()):
            await websocket.close(code=CLOSE_FORBIDDEN, reason="wrong or missing viewer token")
            return
        if len(viewers) >= MAX_VIEWERS:
            await websocket.close(code=CLOSE_FULL, reason=f"the server has {MAX_VIEWERS} viewers")
            return
        me = id(websocket)
        viewers.add(me)

        async def drain() -> None:  # read-only: whatever a viewer sends goes nowhere
            while (await websocket.receive())["type"] != "websocket.disconnect":
                pass

        reader = asyncio.create_task(drain())
        last, seen = None, None
        try:
            while not reader.done():
                if sync.version != seen:
                    seen = sync.version
                    text = json.dumps(view_state(sync.session, set(sync.user_conn), participant=sync.participant))
                    if text != last:
                        await websocket.send_text(text)
                        last = text
                await asyncio.wait({reader}, timeout=1.0 / VIEW_HZ)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            reader.cancel()
            viewers.discard(me)

    @app.get("/health")
    async def health() -> dict:
        """Up, how many are connected, and whether the log is being written (``log``: ``ok``,
        ``off``, or what went wrong while the session goes on in memory). Open to anyone (a
        container's health check has no token), so it says no user ids: who is in the session
        is ``/session``'s, behind the token."""
        return {"status": "ok", "users": len(sync.user_conn), "connections": len(outboxes),
                "log": "off" if journal is None else journal.status,
                "coalesced_frames": sum(b.coalesced for b in outboxes.values())}

    @app.get("/session", dependencies=admin)
    async def session_state() -> dict:
        """The whole session (hands included): read on the event loop, which owns it."""
        return {**sync.state().model_dump(), "cursor": sync.session.cursor, "started": sync.session.started,
                "done": sync.session.done}

    @app.get("/metrics", dependencies=admin)
    async def metrics() -> dict:
        return sync.session.metrics()

    @app.get("/events", dependencies=admin)
    async def events(after: WholeNumber = 0, limit: WholeNumber = 100, kind: str | None = None) -> Response:
        """The session log, oldest first; page with ``after`` = the last id you have. Pages are
        built one at a time, at most ``events_pages_per_s`` (a reader in a tight loop waits its
        turn), in the threadpool: ``EventLog.events_json`` reads on a read-only connection of its
        own and gives the JSON text itself, so neither the read nor encoding the page happens on
        the event loop, where the poses are answered."""
        if log is None:
            return Response('{"events":[],"logging":false}', media_type="application/json")
        wait = pages.wait(None, time.monotonic(), EVENTS_LONGEST_WAIT_S)
        if wait is None:
            return JSONResponse({"detail": "too many /events requests waiting; try again later"}, status_code=429,
                                headers={"Retry-After": str(int(EVENTS_LONGEST_WAIT_S))})
        if wait > 0:
            await asyncio.sleep(wait)
        async with readers:  # readers in parallel would take the interpreter from the poses
            text = await run_in_threadpool(log.events_json, after, limit, kind)
        return Response(text, media_type="application/json")

    @app.get("/openapi.json", include_in_schema=False, dependencies=admin)
    async def openapi() -> JSONResponse:
        return JSONResponse(app.openapi())

    @app.get("/docs", include_in_schema=False, dependencies=admin)
    async def docs() -> HTMLResponse:
        """Swagger UI (it fetches /openapi.json, which needs the token too: use it with a client
        that sends the header, or read /openapi.json itself)."""
        return get_swagger_ui_html(openapi_url="/openapi.json", title="pihr API")

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        conn = f"c{next(ids)}"
        admit = sync.connect(conn, websocket.client.host if websocket.client else None, time.monotonic() - t0)
        if admit.close is not None:
            await websocket.close(code=admit.close[0], reason=admit.close[1])
            return
        for old in admit.evict:  # room made for this one: the oldest that have not joined go
            if outboxes.get(old) is not None and outboxes[old].end is not None:
                await outboxes[old].end(CLOSE_BACKOFF, "closed to make room: say hello sooner")
        handler = asyncio.current_task()
        ended: list[str] = []

        async def end(code: int, reason: str) -> None:
            """Close from outside the receive loop, then stop the loop (a dead peer may never
            answer the close)."""
            ended.append(reason)
            try:
                await websocket.close(code=code, reason=reason)
            except Exception:  # noqa: BLE001 - the socket may be gone already
                pass
            handler.cancel()

        async def too_slow() -> None:
            if not ended:
                await end(CLOSE_TOO_SLOW, f"too slow: over {limits.queue_hard} frames waiting")

        box = outboxes[conn] = Outbox(websocket, limits, too_slow)
        box.end = end

        async def sender() -> None:
            try:
                await box.run()
            except TooSlow:
                await too_slow()
            except Exception:  # noqa: BLE001 - a send to a socket that went away
                handler.cancel()

        async def watchdog() -> None:
            while True:
                joined = conn in sync.conn_user
                limit = limits.idle_timeout_s if joined else limits.hello_timeout_s
                deadline = sync.hello_deadline(conn)  # counted from the opening, whatever was sent
                if joined or deadline is None:
                    left = box.last + limit - time.monotonic()
                else:
                    left = deadline - (time.monotonic() - t0)
                if left <= 0:
                    await end(CLOSE_TIMEOUT, f"idle for {limit:g} s" if joined else f"no hello within {limit:g} s")
                    return
                await asyncio.sleep(min(left, 1.0) + 0.01)

        tasks = [asyncio.create_task(sender()), asyncio.create_task(watchdog())]
        try:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    break
                box.last = time.monotonic()
                frame = message["text"] if message.get("text") is not None else message.get("bytes", b"")
                received = sync.receive(conn, frame, box.last - t0)
                frames = received.frames
                if journal is not None and received.record is not None:  # committed before any answer goes out
                    frames = frames + journal.commit(received.record)
                if received.delay_s:  # a wrong token from an address in back-off: known wrong only late
                    await asyncio.sleep(received.delay_s)
                await dispatch(frames, conn)
                start(received.jobs)  # decisions this frame asked for: made apart, sent when ready
                if received.close is not None:  # a failed hello: one guess per connection
                    await end(*received.close)
        except WebSocketDisconnect:
            pass
        except asyncio.CancelledError:
            # ours (``end``), or the server shutting down with this connection still open: either way
            # the connection is over, and the leave below is logged; nothing to report as an error
            pass
        finally:
            for t in tasks:
                t.cancel()
            user = sync.conn_user.get(conn)
            if journal is not None and user is not None:
                journal.leave(time.monotonic() - t0, user, conn, ended[0] if ended else "closed")
            if journal is not None:
                journal.closed(time.monotonic() - t0, conn)
            outboxes.pop(conn, None)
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
