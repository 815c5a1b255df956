"""What keeps the server safe on a lab network, around the app: the experimenter's token on the REST
API, the Host and Origin allowlists (DNS rebinding, a hostile page in the experimenter's browser),
and the HTTP protocol that does not let half-open requests hold the file descriptors (slowloris).

uvicorn (0.57, h11) has no timeout for a request whose headers never complete: ``timeout_keep_alive``
only starts after a response, and ``limit_concurrency`` is checked only once the headers are in. So
``h11_protocol`` subclasses uvicorn's ``H11Protocol``: a connection must finish its request headers
within ``header_timeout_s`` and at most ``max_pending_http`` connections may be waiting for theirs
(one more closes the oldest), so they can never take the descriptors a real user needs. Given
``pace`` (the app's ``app.state.pace``), a new connection is not read before its turn: an address
in back-off has its handshakes spaced (``pihr.server.sync.admission``), the others wait in the
kernel's buffer, unread, at the cost of a timer.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import logging
import socket
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from typing import Any

import h11
from fastapi import HTTPException, Request
from uvicorn.protocols.http.h11_impl import H11Protocol

from pihr.server.sync.limits import Limits

LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode()).digest()


def same_token(given: str, expected: str) -> bool:
    """Constant time, whatever the lengths: digests of equal length are compared."""
    return hmac.compare_digest(_digest(given), _digest(expected))


def admin_guard(token: str):
    """A FastAPI dependency: ``Authorization: Bearer <token>`` or 401 with ``WWW-Authenticate: Bearer``
    (RFC 6750). Read from the header itself (not ``HTTPBearer``, whose missing-header answer is a
    403 in some FastAPI versions)."""

    def require_admin(request: Request) -> None:
        scheme, _, given = request.headers.get("authorization", "").partition(" ")
        if scheme.lower() != "bearer" or not same_token(given.strip(), token):
            raise HTTPException(401, "the experimenter's token is needed: Authorization: Bearer …",
                                headers={"WWW-Authenticate": "Bearer"})

    return require_admin


# --- Host and Origin ----------------------------------------------------------------------------

def default_hosts(bound: str | None = None) -> set[str]:
    """The names a request may carry in ``Host`` by default: the bound address, loopback and this
    machine's names and their addresses (a lab client that dials the machine by name or IP)."""
    hosts = set(LOCAL_HOSTS)
    if bound and bound not in ("0.0.0.0", "::", ""):
        hosts.add(bound)
    for name in {socket.gethostname(), socket.getfqdn()}:
        if name:
            hosts.add(name)
            try:
                hosts.update(socket.gethostbyname_ex(name)[2])
            except OSError:
                pass
    return {h.lower() for h in hosts}


def host_name(host: str) -> str:
    """``host[:port]`` → host, lower case; ``[::1]:8765`` → ``::1``."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:].partition("]")[0]
    if host.count(":") == 1:
        return host.partition(":")[0]
    return host


class HostOriginGuard:
    """ASGI middleware. Every HTTP request and WebSocket handshake must name an allowed ``Host``
    (DNS rebinding: a page of evil.example that resolves to 127.0.0.1 still says
    ``Host: evil.example``): else 400, or a WebSocket refused before accept (uvicorn answers 403).
    A WebSocket with an ``Origin`` (a browser; native clients send none) must come from the
    server's own origin (``http(s)://`` + the request's Host) or an ``allow_origins`` one.
    Starlette's TrustedHostMiddleware would answer a WebSocket with an HTTP response, which the
    ASGI WebSocket spec does not allow before accept, and does not parse ``[::1]:port``."""

    def __init__(self, app, hosts: Iterable[str], origins: Iterable[str] = ()) -> None:
        self.app = app
        self.hosts = {h.lower() for h in hosts}
        self.any_host = "*" in self.hosts
        self.origins = {o.rstrip("/").lower() for o in origins}

    def host_ok(self, host: str) -> bool:
        return self.any_host or host_name(host) in self.hosts

    def origin_ok(self, origin: str | None, host: str, scheme: str) -> bool:
        if origin is None:
            return True
        origin = origin.rstrip("/").lower()
        own = {"ws": "http", "wss": "https"}.get(scheme, scheme)
        return origin == f"{own}://{host.lower()}" or origin in self.origins

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers: dict[bytes, bytes] = {}
        for k, v in scope["headers"]:
            headers.setdefault(k, v)
        host = headers.get(b"host", b"").decode("latin-1")
        if scope["type"] == "http":
            if not self.host_ok(host):
                body = b"host not allowed (see pihr serve --allow-host)"
                await send({"type": "http.response.start", "status": 400,
                            "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
            return await self.app(scope, receive, send)
        origin = headers.get(b"origin")
        if not self.host_ok(host) or not self.origin_ok(None if origin is None else origin.decode("latin-1"),
                                                         host, scope.get("scheme", "ws")):
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008})  # before accept: HTTP 403
            return
        return await self.app(scope, receive, send)


# --- HTTP: half-open requests --------------------------------------------------------------------

Pace = Callable[[str | None], "float | None"]
"""A client address → seconds its new connection waits before it is read, or None: close it."""


def h11_protocol(header_timeout_s: float, max_pending: int, pace: Pace | None = None) -> type[H11Protocol]:
    """uvicorn's h11 protocol with a deadline for request headers, a cap on the connections
    still sending them and, with ``pace``, new connections read in their turn (see the module's
    docstring)."""

    class GuardedH11Protocol(H11Protocol):
        def _pending(self) -> OrderedDict:
            """The server's connections still waiting for request headers, oldest first."""
            state = self.server_state
            if not hasattr(state, "pihr_pending"):
                state.pihr_pending = OrderedDict()
            return state.pihr_pending

        def _wait_headers(self) -> None:
            pending = self._pending()
            self._header_timer = self.loop.call_later(header_timeout_s, self._headers_late)
            pending[self] = None
            while len(pending) > max_pending:
                oldest, _ = pending.popitem(last=False)
                oldest._drop()

        def _headers_in(self) -> None:
            self._pending().pop(self, None)
            timer = getattr(self, "_header_timer", None)
            if timer is not None:
                timer.cancel()
                self._header_timer = None

        def _headers_late(self) -> None:
            self._header_timer = None
            if self.conn.their_state is h11.IDLE:
                self._drop()

        def _drop(self) -> None:
            self._headers_in()
            if not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._wait_headers()
            self._pace_timer = None
            if pace is None:
                return
            peer = transport.get_extra_info("peername")
            wait = pace(peer[0] if peer else None)
            if wait is None:
                self._drop()
            elif wait > 0:
                transport.pause_reading()  # before a byte is read: the handshake waits, unparsed
                self._pace_timer = self.loop.call_later(wait, self._turn)

        def _turn(self) -> None:
            self._pace_timer = None
            if not self.transport.is_closing():
                self.transport.resume_reading()

        def data_received(self, data: bytes) -> None:
            super().data_received(data)
            if self.conn.their_state is not h11.IDLE:  # a request's headers are in (or an upgrade)
                self._headers_in()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
                self._wait_headers()  # keep-alive: the next request's headers are on the clock too

        def connection_lost(self, exc: Exception | None) -> None:
            self._headers_in()
            if getattr(self, "_pace_timer", None) is not None:
                self._pace_timer.cancel()
                self._pace_timer = None
            super().connection_lost(exc)

    return GuardedH11Protocol


def uvicorn_settings(limits: Limits, pace: Pace | None = None) -> dict[str, Any]:
    """``limits.uvicorn_settings()`` plus the guarded HTTP protocol (given the app's
    ``app.state.pace``, new connections are read in their turn): what every server of the app
    passes to ``uvicorn.Config``/``uvicorn.run``."""
    return {**limits.uvicorn_settings(), "http": h11_protocol(limits.header_timeout_s, limits.max_pending_http, pace)}


# --- out of descriptors: one line a second --------------------------------------------------------

class OncePerSecond(logging.Filter):
    """asyncio's accept loop reports "socket.accept() out of system resource" with a traceback
    through the loop's exception handler, and so does every other call that meets EMFILE; under
    a flood of connections that is megabytes of stderr. One line a second instead (no traceback),
    saying how many were left out."""

    def __init__(self, interval_s: float = 1.0) -> None:
        super().__init__()
        self.interval_s = interval_s
        self.last = -float("inf")
        self.skipped = 0

    @staticmethod
    def _resource(record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        message = record.getMessage()
        return ("out of system resource" in message or "_start_serving" in message  # its retries
                or (isinstance(exc, OSError) and exc.errno in (24, 23)))  # EMFILE, ENFILE

    def filter(self, record: logging.LogRecord) -> bool:
        if not self._resource(record):
            return True
        now = time.monotonic()
        if now - self.last < self.interval_s:
            self.skipped += 1
            return False
        self.last = now
        exc = record.exc_info[1] if record.exc_info else None
        record.msg = f"{record.getMessage()}: {exc}" + (f" ({self.skipped} more left out)" if self.skipped else "")
        record.args, record.exc_info, record.exc_text = (), None, None
        self.skipped = 0
        return True


def quiet_resource_errors() -> None:
    """Install ``OncePerSecond`` on the loggers that report accept and connection errors."""
    f = OncePerSecond()
    for name in ("asyncio", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(x, OncePerSecond) for x in logger.filters):
            logger.addFilter(f)

