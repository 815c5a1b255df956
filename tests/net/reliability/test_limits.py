"""The limits, over real sockets: the hello and idle timeouts, the connection cap, the keep-alive
ping that drops a peer gone silent, and the settings as `pihr serve` takes them."""

from __future__ import annotations

import asyncio
import json
import time

import pytest
import websockets

from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.limits import CLOSE_FULL, CLOSE_TIMEOUT, Limits
from pihr.server.sync.manager import SyncManager
from tests.support.servers import served_in_thread


def _sync(limits: Limits) -> SyncManager:
    spec = generate("two-user", 0, 1)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(mode="free"))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, limits=limits)


def _hello(user: str) -> str:
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": f"token-{user}"})


async def _closed_code(ws, timeout: float) -> int | None:
    try:
        while True:
            await asyncio.wait_for(ws.recv(), timeout)
    except websockets.ConnectionClosed as e:
        return e.rcvd.code if e.rcvd else None


def test_no_hello_and_silence_are_closed_with_4408_and_the_user_is_kept():
    sync = _sync(Limits(hello_timeout_s=0.4, idle_timeout_s=0.8))
    with served_in_thread(sync) as port:
        async def main():
            url = f"ws://127.0.0.1:{port}/ws"
            async with websockets.connect(url) as mute:  # never says hello
                t0 = time.monotonic()
                assert await _closed_code(mute, 5) == CLOSE_TIMEOUT
                assert 0.35 < time.monotonic() - t0 < 3
            async with websockets.connect(url) as quiet:
                await quiet.send(_hello("u1"))
                for seq in range(1, 4):  # talking keeps it open past the idle timeout...
                    await asyncio.sleep(0.4)
                    await quiet.send(json.dumps({"type": "pose", "seq": seq, "t": 0.0, "hand": [1, 1, 0]}))
                assert "u1" in sync.user_conn
                t0 = time.monotonic()
                assert await _closed_code(quiet, 5) == CLOSE_TIMEOUT  # ...silence closes it
                assert 0.7 < time.monotonic() - t0 < 3
            assert "u1" not in sync.user_conn and sync.session.users["u1"].hand_real[0] == 1.0  # state kept

        asyncio.run(main())


def test_connections_over_the_cap_are_closed_at_once():
    sync = _sync(Limits(max_connections=2))
    with served_in_thread(sync) as port:
        async def main():
            url = f"ws://127.0.0.1:{port}/ws"
            async with websockets.connect(url) as a, websockets.connect(url) as b:
                await a.send(_hello("u1"))
                await b.send(_hello("u2"))
                async with websockets.connect(url) as c:
                    assert await _closed_code(c, 5) == CLOSE_FULL
                await a.send(json.dumps({"type": "pose", "seq": 1, "t": 0.0, "hand": [1, 1, 0]}))
                while True:  # the two inside are unaffected
                    m = json.loads(await asyncio.wait_for(a.recv(), 5))
                    if m["type"] == "offset":
                        break
            async with websockets.connect(url) as d:  # room again once they left
                await d.send(_hello("u1"))
                assert json.loads(await asyncio.wait_for(d.recv(), 5))["type"] == "welcome"

        asyncio.run(main())


def test_the_keepalive_ping_drops_a_peer_that_went_silent_at_the_tcp_level():
    """The client stops reading (its process hung, say): no pong comes back to the server's ping,
    and the server drops the connection within ping_interval + ping_timeout, keeping the user."""
    sync = _sync(Limits(ping_interval_s=0.3, ping_timeout_s=0.3, idle_timeout_s=60))
    with served_in_thread(sync) as port:
        async def main():
            ws = await websockets.connect(f"ws://127.0.0.1:{port}/ws", ping_interval=None)
            await ws.send(_hello("u1"))
            await asyncio.sleep(0.2)
            assert "u1" in sync.user_conn
            ws.transport.pause_reading()  # pings are no longer read, so never answered
            t0 = time.monotonic()
            while "u1" in sync.user_conn:
                assert time.monotonic() - t0 < 5, "the dead peer was not dropped"
                await asyncio.sleep(0.05)
            gone = time.monotonic() - t0
            ws.transport.abort()
            return gone

        gone = asyncio.run(main())
    assert gone < 2.0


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
