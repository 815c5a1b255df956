"""The pose streamer behind ``pihr track``: tracker poses in, protocol frames out, offsets back.

On a fixed-rate schedule (the tracker's rate) it reads the backend, maps the user's hand tracker
and the prop trackers to the table frame with the roles file, and sends one ``pose`` (hand, and
the props that are tracked this frame); poses of a tracker that is not tracked this frame are
skipped, never sent as garbage. What the server answers goes to the backend (a mock user follows
plans) and to a compact live status line. When the server goes away it reconnects with
exponential backoff and says ``hello`` again (the server sends the state and the plan again);
it gives up, saying why, on a refusal (wrong token, wrong protocol) or after
``max_attempts`` failed connections in a row. It ends when the server says ``session_done``
(every scripted move is done): it says ``bye`` and :meth:`Streamer.run` returns "done".

Several streamers run in one process side by side (:func:`run_all`): ``pihr track --backend mock
--user u1 --user u2`` rehearses a two-user study on one mock table (``clients.trackers.mock``).

``net_delay`` adds a one-way delay to every frame in both directions (experiments on latency
over loopback); ``trace`` records, per pose, what a client that applies the last ``offset`` and
one that warps locally from ``plan`` (``clients.local_warp``) would render.
"""

from __future__ import annotations

import asyncio
import shutil
import ssl
import sys
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import websockets

from pihr.clients.local_warp import LocalWarp
from pihr.clients.tls import PinMismatch, check_pin
from pihr.clients.trackers.base import TrackerBackend
from pihr.protocol import (PROTOCOL_VERSION, Bye, ErrorMsg, GrabbedMsg, Hello, OffsetMsg, PickMsg, PlacedMsg,
                           PlaceMsg, PlanMsg, PoseMsg, ResetClearMsg, ResetDoneMsg, ResetPromptMsg, SessionDoneMsg,
                           Welcome, parse_server)

FATAL = {"auth", "protocol", "unknown_session"}
"""Errors after which reconnecting cannot help."""


class RoleMap(Protocol):
    """Which tracker is what, and where the table is (``clients.calibration.roles.Roles``)."""

    def hand_serial(self, user: str) -> str: ...
    def prop_of(self, serial: str) -> str | None: ...
    def to_table(self, serial: str, position) -> tuple[float, float, float]: ...


class MockRoles:
    """Roles of the mock backend: its own serials; its tracking space is the table frame."""

    def hand_serial(self, user: str) -> str:
        from pihr.clients.trackers.mock import hand_serial
        return hand_serial(user)

    def prop_of(self, serial: str) -> str | None:
        from pihr.clients.trackers.mock import PROP_PREFIX
        return serial[len(PROP_PREFIX):] if serial.startswith(PROP_PREFIX) else None

    def to_table(self, serial: str, position) -> tuple[float, float, float]:
        return (float(position[0]), float(position[1]), float(position[2]))


@dataclass
class TraceRow:
    seq: int
    t: float
    hand: tuple[float, float]
    last_offset: tuple[float, float] | None
    """What a client applying the last received ``offset`` shows (None before the first)."""
    local_offset: tuple[float, float]
    """What a client warping locally from ``plan`` shows."""


class GiveUp(RuntimeError):
    """The streamer stopped for good; the message says why."""


class Streamer:
    def __init__(self, url: str, user: str, token: str, backend: TrackerBackend, roles: RoleMap, *,
                 session: str | None = None, net_delay: float = 0.0, max_attempts: int = 8,
                 backoff: tuple[float, float] = (0.5, 8.0), status: Callable[[str], None] | None = None,
                 trace: bool = False, ssl_context: ssl.SSLContext | None = None,
                 tls_fingerprint: str | None = None) -> None:
        self.url, self.user, self.token, self.session = url, user, token, session
        self.ssl_context, self.tls_fingerprint = ssl_context, tls_fingerprint
        """``wss://``: the context (``clients.tls.client_context``) and the pinned certificate's SHA-256."""
        self.backend, self.roles = backend, roles
        self.net_delay, self.max_attempts, self.backoff = net_delay, max_attempts, backoff
        self.status = status
        self.seq = 0
        self.sent_at: dict[int, float] = {}
        self.rtts: list[float] = []
        self.offsets: dict[int, tuple[float, float]] = {}
        self.last_offset: tuple[float, float] | None = None
        self.local = LocalWarp(user)
        self.trace: list[TraceRow] | None = [] if trace else None
        self.phase = "connecting"
        self.reset_prompt: tuple | None = None
        self.skipped = 0
        self.connections = 0
        self.errors: list[ErrorMsg] = []
        self.done: SessionDoneMsg | None = None
        """The server's ``session_done``, once it came: the streamer has stopped."""
        self._over: asyncio.Event | None = None
        self._t0 = time.monotonic()
        self._last_status = 0.0

    # --- the loop -----------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event | None = None) -> str:
        """Stream until the server says ``session_done`` (returns "done"), ``stop`` is set (returns
        "stopped") or giving up (raises GiveUp)."""
        stop = stop or asyncio.Event()
        self._over = asyncio.Event()
        failures, last = 0, ""
        while not stop.is_set():
            try:
                await self._connection(stop)
                failures = 0
                if self.done is not None:
                    return "done"
                if stop.is_set():
                    break
                last = "the server closed the connection"
            except GiveUp:
                raise
            except (OSError, websockets.WebSocketException, asyncio.TimeoutError) as e:
                if self.done is not None:
                    return "done"  # the connection went after session_done (a server that exits when done)
                last = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            failures += 1
            if failures >= self.max_attempts:
                raise GiveUp(f"gave up after {failures} failed connections to {self.url}: {last}")
            wait = min(self.backoff[1], self.backoff[0] * 2 ** (failures - 1))
            self._say(f"{self.user}: connection lost ({last}); retrying in {wait:.1f} s "
                      f"({failures}/{self.max_attempts})", force=True)
            try:
                await asyncio.wait_for(stop.wait(), wait)
            except asyncio.TimeoutError:
                pass
        return "stopped"

    async def _connection(self, stop: asyncio.Event) -> None:
        tls = {"ssl": self.ssl_context} if self.ssl_context is not None else {}
        try:
            ws = await websockets.connect(self.url, open_timeout=5, close_timeout=2, max_size=2 ** 20, **tls)
        except ssl.SSLCertVerificationError as e:  # the wrong server, or a wrong CA file: retrying cannot help
            raise GiveUp(f"the server's certificate is not trusted ({self.url}): {e.verify_message or e}") from e
        async with ws:
            if self.tls_fingerprint is not None:
                try:
                    check_pin(ws, self.tls_fingerprint)  # before the token is sent
                except PinMismatch as e:
                    raise GiveUp(f"refused {self.url}: {e}") from e
            self.connections += 1
            self.phase = "joining"
            outbox: asyncio.Queue = asyncio.Queue()
            sender = asyncio.create_task(self._send(ws, outbox))
            self._queue(outbox, Hello(protocol=PROTOCOL_VERSION, session=self.session, user=self.user,
                                      token=self.token))
            reader = asyncio.create_task(self._read(ws, outbox))
            streamer = asyncio.create_task(self._stream(outbox))
            stopper = asyncio.create_task(stop.wait())
            over = asyncio.create_task(self._over.wait())
            tasks = (reader, streamer, sender, stopper, over)
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in tasks:
                t.cancel()
            for t in done:
                if over not in done and t is not stopper and not t.cancelled() and t.exception() is not None:
                    raise t.exception()
            if over in done:  # the session is over: leave politely (the server unbinds the user)
                try:
                    await ws.send(Bye().model_dump_json())
                except websockets.WebSocketException:
                    pass  # gone already: nothing is lost

    def _queue(self, outbox: asyncio.Queue, msg) -> None:
        outbox.put_nowait((time.monotonic() + self.net_delay, msg.model_dump_json(exclude_none=True),
                           getattr(msg, "seq", None) if isinstance(msg, PoseMsg) else None))

    async def _send(self, ws, outbox: asyncio.Queue) -> None:
        while True:
            due, text, seq = await outbox.get()
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            await ws.send(text)

    async def _read(self, ws, outbox: asyncio.Queue) -> None:
        """Frames are stamped as they arrive and handled ``net_delay`` after that (a delay line,
        not a delay per frame: a burst stays a burst)."""
        line: asyncio.Queue = asyncio.Queue()

        async def handle() -> None:
            while True:
                due, frame = await line.get()
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                msg = parse_server(frame)
                self._handle(msg)
                observe = getattr(self.backend, "observe", None)
                if observe is not None:
                    observe(msg)

        async def receive() -> None:
            async for frame in ws:
                line.put_nowait((time.monotonic() + self.net_delay, frame))

        tasks = {asyncio.create_task(handle()), asyncio.create_task(receive())}
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
        for t in done:
            if not t.cancelled() and t.exception() is not None:
                raise t.exception()

    def _handle(self, msg) -> None:
        self.local.observe(msg)
        if isinstance(msg, OffsetMsg):
            t0 = self.sent_at.pop(msg.seq, None)
            if t0 is not None:
                self.rtts.append(time.monotonic() - t0)
            self.last_offset = (msg.offset[0], msg.offset[1])
            self.offsets[msg.seq] = self.last_offset
        elif isinstance(msg, Welcome):
            self.phase = "joined"
            self._say(f"{self.user}: joined {self.url} (protocol {msg.protocol}, thresholds {msg.thresholds.name})",
                      force=True)
        elif isinstance(msg, PlanMsg):
            self.phase = f"{msg.phase} {msg.object}←{msg.prop}"
            self._say(f"{self.user}: plan {msg.phase} {msg.object} with prop {msg.prop}, "
                      f"reset {'yes' if msg.reset else 'no'}", force=True)
        elif isinstance(msg, ResetPromptMsg):
            self.reset_prompt = msg.reset_point
            self._say(f"{self.user}: RESET — touch the reset point at ({msg.reset_point[0]:.2f}, "
                      f"{msg.reset_point[1]:.2f})", force=True)
        elif isinstance(msg, ResetClearMsg):
            self.reset_prompt = None
        elif isinstance(msg, SessionDoneMsg):
            if self.done is None:
                self.done = msg
                self.phase = "session done"
                self._say(f"{self.user}: the server says the session is done", force=True)
            if self._over is not None:
                self._over.set()
        elif isinstance(msg, ErrorMsg):
            self.errors.append(msg)
            if msg.code in FATAL:
                raise GiveUp(f"the server refused {self.user}: {msg.code}: {msg.message}")
            self._say(f"{self.user}: server says {msg.code}: {msg.message}", force=True)

    async def _stream(self, outbox: asyncio.Queue) -> None:
        """The fixed-rate schedule: one backend frame per period, whatever the sending costs."""
        period = 1.0 / self.backend.rate_hz
        hand_id = self.roles.hand_serial(self.user)
        prop_ids: dict[str, str | None] = {}
        nxt = time.monotonic()
        while True:
            frame = self.backend.poses()
            for ev in frame.events:
                msg = _event_message(ev)
                if msg is not None:
                    self._queue(outbox, msg)
            hand = frame.devices.get(hand_id)
            if hand is not None and hand.valid:
                h = self.roles.to_table(hand_id, hand.position)
                props = {}
                for serial, d in frame.devices.items():
                    if serial not in prop_ids:
                        prop_ids[serial] = self.roles.prop_of(serial)
                    if prop_ids[serial] is not None and d.valid:
                        props[prop_ids[serial]] = self.roles.to_table(serial, d.position)
                self.seq += 1
                now = time.monotonic()
                self.sent_at[self.seq] = now
                if self.trace is not None:
                    self.trace.append(TraceRow(self.seq, now, (h[0], h[1]), self.last_offset,
                                               self.local.offset((h[0], h[1]))))
                self._queue(outbox, PoseMsg(seq=self.seq, t=max(0.0, frame.t - self._t0), hand=h,
                                            props=props or None))
            else:
                self.skipped += 1
            self._status_line()
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))

    # --- what the user sees -------------------------------------------------------------------

    def _status_line(self) -> None:
        if self.status is None:
            return
        now = time.monotonic()
        if now - self._last_status < 0.25:
            return
        self._last_status = now
        rtt = f"{self.rtts[-1] * 1e3:5.1f} ms" if self.rtts else "  -  "
        off = f"({self.last_offset[0]:+.3f}, {self.last_offset[1]:+.3f})" if self.last_offset else "(-, -)"
        reset = "  RESET!" if self.reset_prompt is not None else ""
        self.status(f"\r{self.user} | seq {self.seq:6d} | rtt {rtt} | {self.phase:<18} | offset {off} | "
                    f"skipped {self.skipped}{reset}   ")

    def _say(self, text: str, force: bool = False) -> None:
        if self.status is not None:
            self.status("\n" + text + "\n" if force else text)


def _event_message(ev: dict):
    kind = ev.get("kind")
    if kind == "grabbed":
        return GrabbedMsg()
    if kind == "placed":
        pos = ev.get("position")
        return PlacedMsg(position=tuple(pos) if pos is not None else None)
    if kind == "reset_done":
        return ResetDoneMsg()
    if kind == "pick":
        return PickMsg(object=ev["object"])
    if kind == "place":
        return PlaceMsg(target=tuple(ev["target"]))
    return None  # connected / disconnected: nothing to tell the server


async def run_all(streamers: list[Streamer], stop: asyncio.Event | None = None) -> list[str]:
    """Several streamers side by side (one process, e.g. mock users sharing one table) until each
    is done or ``stop`` is set; what each ``run`` returned. One that gives up stops the others and
    its GiveUp is raised."""
    stop = stop or asyncio.Event()
    tasks = [asyncio.create_task(s.run(stop)) for s in streamers]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
    finally:
        stop.set()
        results = await asyncio.gather(*tasks, return_exceptions=True)
    for r in results:
        if isinstance(r, BaseException):
            raise r
    return list(results)


def done_lines(msg: SessionDoneMsg) -> list[str]:
    """What ``session_done`` says, for people: the session's line, then one line per user."""
    who = f" for participant {msg.participant}" if msg.participant else ""
    moves = sum(u.moves for u in msg.users.values())
    head = (f"session done{who} at {msg.ended_at}: {moves} moves in {msg.completion_time_s:.1f} s, "
            f"reset rate {msg.reset_rate:.2f}")
    lines = [head]
    for uid, u in msg.users.items():
        lines.append(f"  {uid}: {u.moves} moves, {u.redirections} redirections, {u.resets} resets "
                     f"(reset rate {u.reset_rate:.2f}), hand {u.hand_distance_m:.2f} m")
    return lines


class StatusBoard:
    """One status line for several streamers on a terminal: each user's part, side by side;
    their plain lines (plans, prompts, errors) pass through as they are."""

    def __init__(self, write: Callable[[str], None]) -> None:
        self.write = write
        self.parts: dict[str, str] = {}

    def for_user(self, user: str) -> Callable[[str], None]:
        def status(text: str) -> None:
            if text.startswith("\r"):
                self.parts[user] = text[1:].strip()
                self.write("\r" + "  ‖  ".join(self.parts.values()) + "   ")
            else:
                self.write(text)
        return status


def print_status(text: str) -> None:
    """The live status line on a terminal (redrawn in place); plain lines otherwise."""
    if sys.stdout.isatty():
        if text.startswith("\r"):  # redrawn in place: it must not wrap
            text = "\r" + text[1:shutil.get_terminal_size().columns]
        sys.stdout.write(text)
    elif not text.startswith("\r"):
        sys.stdout.write(text.strip("\n") + "\n")
    sys.stdout.flush()
