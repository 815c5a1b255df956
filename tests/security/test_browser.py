"""Browser protections: an Origin allowlist on the WebSockets, a Host allowlist against DNS
rebinding, and no CORS (issue 16, item 5 of the attack list)."""

from __future__ import annotations

import http.client
import socket

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from pihr.server.net.guard import HostOriginGuard, default_hosts, host_name
from tests.support.servers import ADMIN


def _ws(port: int, path: str, host: str | None = None, **headers: str) -> int:
    """A WebSocket handshake to the server on loopback, naming ``host`` (default 127.0.0.1:port)
    in its URI and so in ``Host``; 101 when accepted, else the handshake's HTTP status."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    try:
        with connect(f"ws://{host or f'127.0.0.1:{port}'}{path}", sock=sock, additional_headers=headers,
                     open_timeout=10):
            return 101
    except InvalidStatus as e:
        return e.response.status_code
    finally:
        sock.close()


def _http(port: int, method: str, path: str, headers: dict) -> tuple[int, dict]:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.putrequest(method, path, skip_host="Host" in headers)
    for k, v in headers.items():
        c.putheader(k, v)
    c.endheaders()
    r = c.getresponse()
    r.read()
    c.close()
    return r.status, {k.lower(): v for k, v in r.getheaders()}


@pytest.mark.parametrize("path", ["/ws", "/view/ws?token=viewer-token-for-tests"])
def test_a_foreign_browser_origin_is_refused_before_accept(served, path):
    port, _, _ = served
    for origin in ["http://evil.example", "null", f"http://evil.example:{port}", f"https://127.0.0.1:{port}",
                   f"http://localhost:{port}"]:  # the Host is 127.0.0.1: localhost is another origin
        assert _ws(port, path, Origin=origin) == 403, origin


@pytest.mark.parametrize("path", ["/ws", "/view/ws?token=viewer-token-for-tests"])
def test_native_clients_and_the_servers_own_pages_get_in(served, path):
    port, _, _ = served
    assert _ws(port, path) == 101  # no Origin: a native client (the tracker, Unity, bots)
    assert _ws(port, path, Origin=f"http://127.0.0.1:{port}") == 101  # the page /view served itself
    assert _ws(port, path, Origin=f"http://localhost:{port}", host=f"localhost:{port}") == 101


def test_a_listed_origin_gets_in_and_others_do_not():
    guard = HostOriginGuard(None, hosts=["127.0.0.1"], origins=["https://lab.example:8443/"])
    assert guard.origin_ok("https://lab.example:8443", "127.0.0.1:8765", "ws")
    assert guard.origin_ok(None, "127.0.0.1:8765", "ws")
    assert guard.origin_ok("https://127.0.0.1:8765", "127.0.0.1:8765", "wss")
    assert not guard.origin_ok("http://lab.example:8443", "127.0.0.1:8765", "ws")
    assert not guard.origin_ok("http://127.0.0.1:8765", "127.0.0.1:8765", "wss")  # not our scheme


@pytest.mark.parametrize("host", ["evil.example", "evil.example:{port}", "127.0.0.1.evil.example", ""])
def test_a_foreign_host_is_refused_on_http_and_on_websockets(served, host):
    """DNS rebinding: evil.example made to resolve to 127.0.0.1 still says so in Host."""
    port, _, _ = served
    host = host.format(port=port)
    for path in ["/health", "/session", "/view"]:
        status, _ = _http(port, "GET", path, {"Host": host, **ADMIN})
        assert status == 400, (path, host, status)
    if host and "." in host:
        assert _ws(port, "/ws", host=host) == 403


@pytest.mark.parametrize("host", ["127.0.0.1:{port}", "localhost:{port}", "[::1]:{port}", "LOCALHOST"])
def test_local_names_are_allowed(served, host):
    port, _, _ = served
    assert _http(port, "GET", "/health", {"Host": host.format(port=port)})[0] == 200


def test_default_hosts_are_loopback_the_bound_address_and_this_machines_names():
    hosts = default_hosts("10.1.2.3")
    assert {"localhost", "127.0.0.1", "::1", "10.1.2.3", socket.gethostname().lower()} <= hosts
    assert "0.0.0.0" not in default_hosts("0.0.0.0")
    assert [host_name(h) for h in ["[::1]:80", "A.b:1", "x", "::1"]] == ["::1", "a.b", "x", "::1"]


@pytest.mark.parametrize("method, path", [("GET", "/health"), ("GET", "/session"), ("OPTIONS", "/session"),
                                          ("OPTIONS", "/events")])
def test_no_cors_a_cross_origin_page_cannot_read_the_api(served, method, path):
    port, _, _ = served
    status, headers = _http(port, method, path, {"Origin": "http://evil.example", **ADMIN,
                                                 "Access-Control-Request-Method": "GET",
                                                 "Access-Control-Request-Headers": "authorization"})
    assert not any(h.startswith("access-control-") for h in headers), headers
    assert method == "GET" or status in (401, 405)  # a preflight is never granted
