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
CLOSE_AUTH = 4401
"""Close code after a failed ``hello`` (wrong token, unknown user, other protocol or session, a
hello that does not parse): one guess per connection (like HTTP 401)."""
CLOSE_REPLACED = 4409
"""Close code for a user's old connection once the same user joined on a new one (like HTTP 409):
its ``replaced`` error is sent first."""
CLOSE_BACKOFF = 4429
"""Close code for the oldest not-joined connection, closed to make room (like HTTP 429)."""
MAX_ECHO_BYTES = 200
"""At most this much of a client's input is quoted in an error message or a log row: a 60 KB
bad tag must not become 60 KB of log."""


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
    max_unjoined: int = 16
    """Open connections that have not joined (no successful ``hello`` yet), apart from the joined
    users' ``max_connections``. One more closes the oldest not-joined one (4429) rather than
    refusing the newcomer: a user with a valid token always gets in, whatever strangers hold."""
    max_unjoined_per_address: int = 4
    """The same, per client address: the newcomer closes that address's oldest not-joined one."""
    auth_failures: int = 8
    """Failed hellos from one address within ``auth_window_s`` that put it in back-off: while so
    many are in the window, each further failed hello from it is answered (and its connection
    closed, 4401) only ``backoff_delay_s`` later. A valid hello is never delayed."""
    auth_window_s: float = 10.0
    backoff_delay_s: float = 2.0
    """In back-off, a wrong token is known wrong only this late, and the address holds at most
    ``max_unjoined_per_address`` connections: at most 4 guesses per 2 s."""
    backoff_handshakes_per_s: float = 8.0
    """In back-off, the address's new connections are read (their HTTP handshake parsed) at most
    this often, spaced, the others waiting their turn unread; one whose turn is over
    ``header_timeout_s`` away is closed at once. So a guesser that reconnects as fast as it is
    closed costs the server a few handshakes a second, not hundreds; a valid user from the same
    address waits its turn (the number of that address's connections waiting ÷ this), then its
    hello is let in at once."""
    events_pages_per_s: float = 20.0
    """``/events`` pages are built at most this often (20 000 events a second at 1 000 a page),
    spaced: a reader polling in a loop waits its turn instead of taking the interpreter from the
    poses; one whose turn is over 10 s away is answered 429 with ``Retry-After``."""
    refused_log_interval_s: float = 1.0
    """Refused frames (unparseable, over the flood limit, before hello, failed hellos) are not
    written one row each: per connection they are counted by code and written as one ``refused``
    row at most this often, and when the connection closes."""
    header_timeout_s: float = 5.0
    """HTTP: a connection must finish its request headers (a WebSocket handshake's too) within
    this, from its accept or its last response; else it is closed. uvicorn has no such timeout,
    so half-open requests (slowloris) would hold their file descriptors for ever."""
    max_pending_http: int = 256
    """HTTP connections still sending their request headers; one more closes the oldest of them,
    so they never take all the process's descriptors (1 024 by default) and a real handshake,
    which sends its headers at once, always gets through."""
    keep_alive_s: float = 5.0
    """An idle HTTP keep-alive connection is closed after this (uvicorn's ``timeout_keep_alive``)."""
    http_concurrency: int = 512
    """uvicorn's ``limit_concurrency``: with this many connections and tasks, an HTTP request is
    answered 503 (uvicorn does not count WebSocket upgrades against it)."""
    max_header_bytes: int = 16 * 1024
    """Request line and headers larger than this are refused (400; h11's
    ``max_incomplete_event_size``)."""
    backlog: int = 128
    """Connections the kernel holds for ``accept`` (uvicorn's ``backlog``, 2 048 by default). asyncio
    also accepts up to this many in one go before any of them is handled, so it bounds the
    descriptors a burst of connections takes at once: with ``max_pending_http`` well under the
    1 024 a process gets."""

    def __post_init__(self) -> None:
        bad = [f.name for f in fields(self) if not getattr(self, f.name) > 0]
        if self.queue_hard < self.queue_soft:
            bad.append("queue_hard < queue_soft")
        if bad:
            raise ValueError(f"invalid limits: {', '.join(bad)}")

    def uvicorn_settings(self) -> dict:
        """For ``uvicorn.Config``: the frame limit, the keep-alive ping, no per-message deflate
        (frames are a few hundred bytes; deflating each costs more time than it saves), and the
        HTTP limits (the header timeout is in ``pihr.server.net.guard.uvicorn_settings``, which
        adds its protocol to these). No proxy headers: pihr is not behind a proxy, and uvicorn
        would otherwise take any loopback client's ``X-Forwarded-For`` as its address, which the
        per-address limits count by."""
        return {"ws_max_size": self.max_frame_bytes, "ws_ping_interval": self.ping_interval_s,
                "ws_ping_timeout": self.ping_timeout_s, "ws_per_message_deflate": False,
                "timeout_keep_alive": self.keep_alive_s, "limit_concurrency": self.http_concurrency,
                "h11_max_incomplete_event_size": self.max_header_bytes, "backlog": self.backlog,
                "proxy_headers": False}
