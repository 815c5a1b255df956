"""A clock the test holds, for the live-server tests whose rules are about time (the flood limiter,
the hello and idle timeouts): the server sees the time the test gives it, so what a test asserts
does not depend on how fast a loaded machine runs it (CI: a busy 2-core machine).

The sans-I/O layers take ``now`` as an argument already (SyncManager, Admission, Spacing); the app
reads ``time.monotonic()`` itself. ``HeldClock.hold_frames`` gives chosen users' frames the held time
at ``SyncManager.receive``; ``HeldClock.hold_app`` gives it to every clock reading of the app
(session time, hello and idle deadlines, the watchdog). The app's own event loop and the
``websockets`` keep-alive keep the real clock.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable

WATCHDOG_NAP_S = 1.1
"""A little over the longest nap of the app's per-connection watchdog (``min(left, 1.0) + 0.01``):
after this much real time with the clock held, the watchdog has looked at least once. Waiting it
out can only make a "still open" check pass wrongly when the machine is very slow, never fail."""


class HeldClock:
    """Session seconds that only the test moves (``advance``)."""

    def __init__(self, now: float = 0.0) -> None:
        self.now = now
        self.frames = 0
        """Frames ``SyncManager.receive`` has handled on this clock (``hold_frames``): a test
        waits for these instead of sleeping."""

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds

    def hold_frames(self, sync, users: Iterable[str]) -> HeldClock:
        """From now on, a frame on the connection of one of ``users`` (once it has joined: its
        ``hello`` comes on the server's clock) reaches ``sync.receive`` at ``self.now``; every other
        frame at the server's time. Start at 0.0 (the default) to be before any server time: the
        flood limiter then gives nothing back for the time between the hello and the first held
        frame, and its bucket refills only when the test advances the clock."""
        users = set(users)
        inner = sync.receive

        def receive(conn: str, frame, now: float):
            held = sync.conn_user.get(conn) in users
            try:
                return inner(conn, frame, self.now if held else now)
            finally:
                self.frames += held

        sync.receive = receive
        return self

    def hold_app(self, monkeypatch) -> HeldClock:
        """Every ``time.monotonic()`` of ``pihr.server.net.app`` reads this clock (until the test
        ends): call before the app is made (its session time counts from then). The app has no
        clock parameter; replacing the module's ``time`` binding reaches every reading and nothing
        else (asyncio and websockets import ``time`` themselves). The rest of ``time`` (the wall
        clock, say) is the real one."""
        from pihr.server.net import app

        monkeypatch.setattr(app, "time", _Time(self))
        return self


class _Time:
    """The ``time`` module, but for ``monotonic``."""

    def __init__(self, monotonic: Callable[[], float]) -> None:
        self.monotonic = monotonic

    def __getattr__(self, name: str):
        return getattr(time, name)


async def until(predicate: Callable[[], object], timeout: float = 30.0, what: str = "the condition") -> None:
    """Poll ``predicate`` until it holds; ``timeout`` (real seconds) only bounds a hang."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.005)


def wait_until(predicate: Callable[[], object], timeout: float = 30.0, what: str = "the condition") -> None:
    """``until`` for a test outside any event loop (the server in its own thread)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)
