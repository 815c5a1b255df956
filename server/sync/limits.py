"""Every limit the server enforces, named, with its default and why.

One instance serves the SyncManager (frame size, flood limit) and the app (connections,
timeouts, keep-alive, outbound queues); ``pihr serve`` sets them from its flags.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

CLOSE_TIMEOUT = 4408
"""Close code for a connection that said no ``hello`` in time, or went silent (like HTTP 408)."""
CLOSE_TOO_SLOW = 1013
"""Close code ("try again later") for a connection that stopped reading: its queue is full."""
CLOSE_FULL = 1013
"""Close code when the server already has ``max_connections``."""


@dataclass(frozen=True)
class Limits:
    max_frame_bytes: int = 64 * 1024
    """A frame over this is refused by the WebSocket layer itself (close 1009)."""
    messages_per_second: float = 400.0
    """Per connection, refill of a token bucket of ``burst`` (a 120 Hz tracker with its events
    uses a third). A message over the limit is dropped unanswered; the connection hears one
    ``rate_limited`` error per second of flooding."""
    burst: float = 800.0
    max_connections: int = 64
    """Open WebSocket connections, joined or not; one more is closed at once (1013)."""
    max_users_per_session: int = 32
    """A scene with more users is refused at start (the benchmarks hold up to 32 at 120 Hz)."""
    max_sessions: int = 1
    """Sessions one server process runs (one: each study gets its own process and log)."""
    hello_timeout_s: float = 10.0
    """A connection that has not joined by then is closed (4408)."""
    idle_timeout_s: float = 60.0
    """A joined connection that sends nothing for this long is closed (4408); its user's state
    is kept for its return. Trackers stream many times a second: silence means a dead client."""
    ping_interval_s: float = 20.0
    """WebSocket ping (the ``websockets`` keep-alive, through uvicorn), so that a connection whose
    peer vanished without a close is found and dropped..."""
    ping_timeout_s: float = 20.0
    """...when its pong does not come within this."""
    queue_soft: int = 64
    """Frames waiting for a connection beyond which its stale ``offset`` and ``state`` frames are
    coalesced (only the newest of each kept): a client that reads slowly gets fresh data, not a
    backlog."""
    queue_hard: int = 1024
    """Frames still waiting after coalescing beyond which the connection is closed (1013): the
    client stopped reading; its user's state is kept for its return."""

    def __post_init__(self) -> None:
        bad = [f.name for f in fields(self) if not getattr(self, f.name) > 0]
        if self.queue_hard < self.queue_soft:
            bad.append("queue_hard < queue_soft")
        if bad:
            raise ValueError(f"invalid limits: {', '.join(bad)}")

    def uvicorn_settings(self) -> dict:
        """For ``uvicorn.Config``: the frame limit, the keep-alive ping, no per-message deflate
        (frames are a few hundred bytes; deflating each costs more time than it saves)."""
        return {"ws_max_size": self.max_frame_bytes, "ws_ping_interval": self.ping_interval_s,
                "ws_ping_timeout": self.ping_timeout_s, "ws_per_message_deflate": False}
