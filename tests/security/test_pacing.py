"""Pacing: an address in back-off has its new connections read in turn (a guesser that reconnects
as fast as it is closed costs a few handshakes a second), ``/events`` pages are built in turn, and
a loopback client cannot pick its own address with ``X-Forwarded-For`` (issue 16, rows 2 and 8)."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request

import pytest
import uvicorn
from websockets.sync.client import connect

from pihr.server.net.app import EVENTS_LONGEST_WAIT_S
from pihr.server.net.guard import h11_protocol
from pihr.server.sync.admission import Admission
from pihr.server.sync.limits import Limits
from pihr.server.sync.spacing import Spacing
from tests.support.servers import ADMIN_TOKEN, served_in_thread

# --- the rule, on the injected clock ---------------------------------------------------------------


def test_spacing_gives_each_its_turn_and_refuses_past_the_longest_wait():
    s = Spacing(4.0)  # one per 0.25 s
    assert [s.wait("a", 10.0, longest=1.0) for _ in range(5)] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert s.wait("a", 10.0, longest=1.0) is None  # its turn would be 1.25 s away
    assert s.wait("a", 10.0, longest=1.0) is None  # and a refusal takes no turn
    assert s.wait("b", 10.0, longest=1.0) == 0.0  # another key is not held up
    assert s.wait("a", 11.0, longest=1.0) == pytest.approx(0.25)  # the queue moved on with the clock
    assert s.wait("a", 100.0, longest=1.0) == 0.0  # idle long enough: at once again
    with pytest.raises(ValueError):
        Spacing(0.0)


def test_spacing_forgets_keys_whose_turn_has_come():
    s = Spacing(10.0, keep=8)
    for i in range(100):
        s.wait(f"10.0.0.{i}", float(i), longest=1.0)
    assert len(s._next) <= 9  # the memory it holds stays bounded


def test_only_an_address_in_back_off_has_its_handshakes_spaced():
    lim = Limits(auth_failures=3, auth_window_s=10.0, backoff_handshakes_per_s=2.0, header_timeout_s=2.0)
    a = Admission(lim)
    assert a.pace("10.0.0.1", 0.0) == 0.0 and a.pace("10.0.0.1", 0.0) == 0.0  # not in back-off: never waits
    for i in range(3):
        a.open(f"c{i}", "10.0.0.1", 0.0, joined=0)
        a.failed(f"c{i}", 0.0)
    waits = [a.pace("10.0.0.1", 1.0) for _ in range(7)]
    assert waits == [0.0, 0.5, 1.0, 1.5, 2.0, None, None]  # spaced; past the header timeout: closed at once
    assert a.pace("10.0.0.2", 1.0) == 0.0  # the address next door is not in back-off
    assert a.pace("10.0.0.1", 10.5) == 0.0  # the failures left the window: back-off over


# --- the HTTP protocol reads a connection only in its turn -----------------------------------------

async def _plain(scope, receive, send):
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", b"2")]})
    await send({"type": "http.response.body", "body": b"ok"})


@pytest.fixture()
def paced_server():
    """A bare app behind ``h11_protocol`` whose pace answers from a list the test fills."""
    answers: list = []
    pace = lambda address: answers.pop(0) if answers else 0.0
    config = uvicorn.Config(_plain, host="127.0.0.1", port=0, log_level="critical", lifespan="off",
                            http=h11_protocol(30.0, 256, pace))
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield port, answers
    finally:
        server.should_exit = True
        thread.join(10)


def _request(port: int, timeout: float) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    return s


def _answer(s: socket.socket) -> bytes:
    """What the server answered; b"" when it closed the connection (a reset, as its request was
    left unread, or an orderly close)."""
    try:
        return s.recv(100)
    except ConnectionResetError:
        return b""


def test_a_connection_is_not_read_before_its_turn_and_none_closes_it(paced_server):
    port, answers = paced_server
    answers += [3600.0, None, 0.0, 0.3]
    waiting = _request(port, timeout=1.0)  # its turn is an hour away
    with _request(port, timeout=30) as closed:
        assert _answer(closed) == b""  # closed at once, unanswered
    with _request(port, timeout=30) as now:
        assert now.recv(100).startswith(b"HTTP/1.1 200")
    with _request(port, timeout=30) as soon:
        assert soon.recv(100).startswith(b"HTTP/1.1 200")  # answered once its turn came
    with waiting, pytest.raises(TimeoutError):
        waiting.recv(100)  # still unread: its request was never parsed


# --- through pihr's app ---------------------------------------------------------------------------

def _hello(user: str, token: str) -> str:
    return json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": token})


def test_a_valid_user_from_an_address_in_back_off_still_joins(served):
    """Eight wrong tokens from loopback put it in back-off; the user's own connection from the same
    address waits its turn to be read, and its valid hello is welcomed."""
    port, sync, _ = served
    from tests.security.conftest import TOKENS
    for _ in range(sync.limits.auth_failures):
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=30) as ws:
            ws.send(_hello("u1", "a-wrong-token-guessed"))
            assert json.loads(ws.recv(timeout=30))["type"] == "error"
    assert len(sync.admission._failures["127.0.0.1"]) >= sync.limits.auth_failures  # in back-off
    with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=30) as ws:
        ws.send(_hello("u1", TOKENS[0]))
        assert json.loads(ws.recv(timeout=30))["type"] == "welcome"


def test_x_forwarded_for_from_loopback_is_not_the_clients_address(served):
    """uvicorn would take a loopback client's ``X-Forwarded-For`` as its address (its proxy-headers
    default), and the per-address limits would count it there: pihr turns that off."""
    port, sync, _ = served
    before = set(sync.admission.addresses)
    with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=30,
                 additional_headers={"X-Forwarded-For": "10.9.9.9", "X-Real-IP": "10.9.9.9"}):
        deadline = time.monotonic() + 30
        while not (new := set(sync.admission.addresses) - before):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert {sync.admission.addresses[c] for c in new} == {"127.0.0.1"}


def test_events_pages_come_in_turn_and_a_turn_too_far_away_is_429(tmp_path):
    from pihr.server.scenes.scene_file import load_scene
    from pihr.server.scenes.shipped import shipped_scenes
    from pihr.server.store.eventlog import EventLog
    from pihr.server.sync.build import build_sync
    gap = 2 * EVENTS_LONGEST_WAIT_S  # one page per this: the second request's turn is beyond the longest wait
    sync, _ = build_sync(load_scene(shipped_scenes()["chess"]), "pihr", "weighted", "script",
                         limits=Limits(events_pages_per_s=1 / gap))
    log = EventLog(tmp_path / "s.db")
    try:
        with served_in_thread(sync, log, log_level="critical") as port:
            def get() -> tuple[int, dict]:
                request = urllib.request.Request(f"http://127.0.0.1:{port}/events",
                                                 headers={"Authorization": f"Bearer {ADMIN_TOKEN}"})
                try:
                    with urllib.request.urlopen(request, timeout=30) as r:
                        return r.status, dict(r.headers)
                except urllib.error.HTTPError as e:
                    return e.code, dict(e.headers)
            assert get()[0] == 200
            status, headers = get()
            assert status == 429 and int(headers["retry-after"]) > 0
    finally:
        log.close()


def test_events_pages_are_built_off_the_event_loop(served):
    """The SQLite read and the JSON text of a page happen in a worker thread; ``/session`` (the
    in-memory session the loop owns) is answered on the loop's own thread."""
    port, sync, log = served
    threads: dict[str, int] = {}
    real_page, real_state = log.events_json, sync.state

    def page(*args):
        threads["events"] = threading.get_ident()
        return real_page(*args)

    def state():
        threads["session"] = threading.get_ident()
        return real_state()

    log.events_json, sync.state = page, state
    try:
        from tests.support.servers import api
        api(port, "/events")
        api(port, "/session")
    finally:
        del log.events_json, sync.state
    assert set(threads) == {"events", "session"} and threads["events"] != threads["session"]
