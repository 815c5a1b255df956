"""The experimenter's API needs the admin token; /health is open and names nobody; /events reads
never take the writer's lock (issue 16, items 3 and 4 of the attack list)."""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request

import pytest

from pihr.server.net.app import create_app
from pihr.server.net.guard import same_token
from tests.support.servers import ADMIN_TOKEN, api

PROTECTED = ["/session", "/events", "/events?limit=1000", "/metrics", "/docs", "/openapi.json"]


def _get(port: int, path: str, headers: dict | None = None) -> tuple[int, dict, bytes]:
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


@pytest.mark.parametrize("path", PROTECTED)
@pytest.mark.parametrize("auth", [None, "Bearer wrong-token", f"Bearer {ADMIN_TOKEN}x", f"Basic {ADMIN_TOKEN}",
                                  f"Bearer {ADMIN_TOKEN[:-1]}", "Bearer "])
def test_the_api_without_the_admin_token_is_401_with_a_bearer_challenge(served, path, auth):
    port, _, _ = served
    status, headers, body = _get(port, path, {"Authorization": auth} if auth else {})
    assert status == 401 and headers.get("www-authenticate") == "Bearer", (status, headers)
    assert b'"users"' not in body and b"hand" not in body  # nothing of the session leaks in the refusal


@pytest.mark.parametrize("path", PROTECTED)
def test_the_api_with_the_admin_token_answers(served, path):
    port, _, _ = served
    status, _, _ = _get(port, path, {"Authorization": f"Bearer {ADMIN_TOKEN}"})
    assert status == 200
    status, _, _ = _get(port, path, {"Authorization": f"bearer {ADMIN_TOKEN}"})  # the scheme is case-insensitive
    assert status == 200


@pytest.mark.parametrize("path", ["/redoc", "/docs/oauth2-redirect"])
def test_no_other_docs_are_served(served, path):
    port, _, _ = served
    assert _get(port, path)[0] == 404
    assert _get(port, path, {"Authorization": f"Bearer {ADMIN_TOKEN}"})[0] == 404


def test_health_is_open_and_names_no_user(served):
    port, sync, _ = served
    status, _, body = _get(port, "/health")
    health = json.loads(body)
    assert status == 200 and health["status"] == "ok"
    assert set(health) == {"status", "users", "connections", "log", "coalesced_frames"}
    assert not any(u in body.decode() for u in sync.session.users)  # no user id (u1, u2)


def test_the_admin_token_is_made_at_random_and_compared_in_constant_time(served):
    port, sync, log = served
    a, b = create_app(sync, log), create_app(sync, log)
    assert a.state.admin_token != b.state.admin_token and len(a.state.admin_token) >= 16
    assert same_token("x" * 5, "x" * 5) and not same_token("x", "x" * 1000) and not same_token("", "y")
    assert create_app(sync, log, admin_token="given").state.admin_token == "given"


def test_events_read_on_their_own_connection_never_wait_for_the_writers_lock(served):
    """The rule behind item (8): the writer's lock held (as by a pose write on the event loop),
    a page of /events is still read, both by the log and through the app."""
    port, _, log = served
    log.record(0.0, None, "note", {"x": 1})
    pages: list = []
    with log._lock:  # noqa: SLF001 - the very lock the per-pose writes take
        reader = threading.Thread(target=lambda: pages.append(log.events(limit=1000)), daemon=True)
        reader.start()
        reader.join(30)
        assert not reader.is_alive(), "events() waited for the writer's lock"
        pages.append(api(port, "/events?limit=1000", timeout=30)["events"])
    assert pages[0] and pages[0] == pages[1]
