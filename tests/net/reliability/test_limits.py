"""The limits, over real sockets: the hello and idle timeouts, the connection cap, the keep-alive
ping that drops a peer gone silent, and the settings as `pihr serve` takes them."""

from __future__ import annotations

import asyncio
import json

import pytest
import websockets

from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.limits import CLOSE_FULL, CLOSE_TIMEOUT, Limits
from pihr.server.sync.manager import SyncManager
from tests.support.clock import WATCHDOG_NAP_S, HeldClock, until
from tests.support.servers import served_in_thread


def _sync(limits: Limits) -> SyncManager:
    spec = generate("two-user", 0, 1)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(mode="free"))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, limits=limits)


def _hello(user: str) -> str:
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": f"token-{user}"})


def _pose(seq: int) -> str:
    return json.dumps({"type": "pose", "seq": seq, "t": 0.0, "hand": [1, 1, 0]})


async def _offset(ws, seq: int) -> None:
    """Wait for the offset of pose ``seq`` (broadcast states in between are skipped)."""
    while (m := json.loads(await asyncio.wait_for(ws.recv(), HANG_S)))["type"] != "offset":
        pass
    assert m["seq"] == seq, m


async def _close_of(ws) -> tuple[int | None, str]:
    """The close code and reason the server ends ``ws`` with (frames before it are skipped)."""
    with pytest.raises(websockets.ConnectionClosed) as closed:
        while True:
            await asyncio.wait_for(ws.recv(), HANG_S)
    rcvd = closed.value.rcvd
    return (rcvd.code, rcvd.reason) if rcvd else (None, "")


HANG_S = 30.0
"""Real seconds any one wait may take: only a bound on a hang, never a timing the test asserts."""


def test_no_hello_and_silence_are_closed_with_4408_and_the_user_is_kept(monkeypatch):
    """On the app's clock, held by the test (``tests.support.clock``): a connection that says no
    hello is closed once the clock is past its hello deadline, not before; a joined one that keeps
    talking stays open past the idle timeout, and once silent is closed when the clock is past
    its last frame plus the idle timeout, not before; the user's state is kept."""
    clock = HeldClock(100.0).hold_app(monkeypatch)
    sync = _sync(Limits(hello_timeout_s=0.4, idle_timeout_s=0.8))
    with served_in_thread(sync) as port:
        async def main():
            url = f"ws://127.0.0.1:{port}/ws"
            async with websockets.connect(url) as mute, websockets.connect(url) as quiet:  # opened at 0
                await until(lambda: len(sync.admission.pending) == 2, HANG_S, "both connections opened")
                await quiet.send(_hello("u1"))
                await until(lambda: "u1" in sync.user_conn, HANG_S, "u1 to join")
                clock.advance(0.39)
                await quiet.send(_pose(1))  # its last frame at 0.39
                await _offset(quiet, 1)
                await asyncio.sleep(WATCHDOG_NAP_S)  # the watchdogs looked: just before the hello deadline
                assert len(sync.admission.pending) == 1 and "u1" in sync.user_conn  # neither closed
                clock.advance(0.02)  # 0.41: past the mute one's hello deadline
                assert await _close_of(mute) == (CLOSE_TIMEOUT, "no hello within 0.4 s")
                for seq in range(2, 5):  # talking keeps it open past the idle timeout...
                    clock.advance(0.4)
                    await quiet.send(_pose(seq))
                    await _offset(quiet, seq)
                # ...at 1.61, its last frame
                await asyncio.sleep(WATCHDOG_NAP_S)
                assert "u1" in sync.user_conn
                clock.advance(0.79)  # 2.40: 0.79 s of silence
                await asyncio.sleep(WATCHDOG_NAP_S)
                assert "u1" in sync.user_conn
                clock.advance(0.02)  # 2.42: silent for longer than the idle timeout
                assert await _close_of(quiet) == (CLOSE_TIMEOUT, "idle for 0.8 s")
            await until(lambda: "u1" not in sync.user_conn, HANG_S, "u1 to leave")
            assert sync.session.users["u1"].hand_real[0] == 1.0  # state kept

        asyncio.run(main())


def test_connections_over_the_cap_are_closed_at_once():
    sync = _sync(Limits(max_connections=2))
    with served_in_thread(sync) as port:
        async def main():
            url = f"ws://127.0.0.1:{port}/ws"
            async with websockets.connect(url) as a, websockets.connect(url) as b:
                await a.send(_hello("u1"))
                await b.send(_hello("u2"))
                await until(lambda: len(sync.user_conn) == 2, HANG_S, "both users to join")  # the cap is reached
                async with websockets.connect(url) as c:
                    assert (await _close_of(c))[0] == CLOSE_FULL
                await a.send(_pose(1))
                await _offset(a, 1)  # the two inside are unaffected
            await until(lambda: not sync.user_conn, HANG_S, "both users to leave")
            async with websockets.connect(url) as d:  # room again once they left
                await d.send(_hello("u1"))
                assert json.loads(await asyncio.wait_for(d.recv(), HANG_S))["type"] == "welcome"

        asyncio.run(main())


def test_the_keepalive_ping_drops_a_peer_that_went_silent_at_the_tcp_level():
    """The client stops reading (its process hung, say): no pong comes back to the server's ping,
    and the server drops the connection, keeping the user. The ``websockets`` keep-alive runs on
    the event loop's real clock, so no timing is asserted: with the idle timeout at an hour, only
    the ping (every 0.3 s, 0.3 s for its pong) can drop it within the wait's bound."""
    sync = _sync(Limits(ping_interval_s=0.3, ping_timeout_s=0.3, idle_timeout_s=3600))
    with served_in_thread(sync) as port:
        async def main():
            ws = await websockets.connect(f"ws://127.0.0.1:{port}/ws", ping_interval=None)
            await ws.send(_hello("u1"))
            assert json.loads(await asyncio.wait_for(ws.recv(), HANG_S))["type"] == "welcome"
            assert "u1" in sync.user_conn
            ws.transport.pause_reading()  # pings are no longer read, so never answered
            await until(lambda: "u1" not in sync.user_conn, HANG_S, "the dead peer to be dropped")
            ws.transport.abort()

        asyncio.run(main())


def test_limits_are_checked_and_reach_uvicorn_and_the_cli():
    with pytest.raises(ValueError, match="max_connections"):
        Limits(max_connections=0)
    with pytest.raises(ValueError, match="queue_hard < queue_soft"):
        Limits(queue_soft=10, queue_hard=5)
    settings = Limits(max_frame_bytes=1000, ping_interval_s=3, ping_timeout_s=4).uvicorn_settings()
    assert settings.items() >= {"ws_max_size": 1000, "ws_ping_interval": 3, "ws_ping_timeout": 4,
                                "ws_per_message_deflate": False, "timeout_keep_alive": 5.0}.items()
    import argparse

    from pihr.server.cli.options import limits_from
    args = argparse.Namespace(rate_limit=100.0, burst=50.0, max_connections=5, hello_timeout=1.0, idle_timeout=2.0,
                              ping_interval=3.0, ping_timeout=4.0)
    lim = limits_from(args)
    assert (lim.messages_per_second, lim.burst, lim.max_connections, lim.idle_timeout_s) == (100.0, 50.0, 5, 2.0)
    with pytest.raises(ValueError, match="users in the scene"):
        _sync(Limits(max_users_per_session=1))


def test_pihr_serve_refuses_bad_limits_with_one_line(tmp_path, capsys):
    from pihr.server.cli import main
    code = main(["serve", "--scene", "config/scenes/chess.toml", "--max-connections", "0",
                 "--db", str(tmp_path / "x.db")])
    assert code == 2 and "invalid limits: max_connections" in capsys.readouterr().err
