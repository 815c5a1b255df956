"""Property-based testing of the REST API from its own OpenAPI document, on a live server.

``schemathesis`` reads ``/openapi.json`` from a server started by the test (uvicorn on loopback)
and generates requests for every operation, valid ones (positive) and, for operations with
parameters, invalid ones (negative); each response goes through schemathesis' checks (no 5xx,
documented status code, content type and response schema, invalid data refused with 4xx). On
top of that: ``/events`` paging parameters (negative, huge, non-integer) are refused with 4xx or
clamped, never a 500; and refused logins and moves (a wrong token, another user's token, a
replayed ``hello``, another user's object) are logged as ``error`` events with the right code
and user, and no token ever shows in the log or the API.

(schemathesis' pytest integration, ``schemathesis.pytest.from_fixture``, does not run under
this pytest (it reads ``Function._nodeid``, gone in pytest 9), so the cases are drawn from
``APIOperation.as_strategy`` with hypothesis and called directly against the live URL.)
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
import re
import urllib.error
import urllib.parse
import urllib.request
from collections import Counter
from dataclasses import dataclass

import pytest
import schemathesis
import websockets

from pihr.server.sync.limits import CLOSE_AUTH
from hypothesis import HealthCheck, given, settings

from pihr.protocol import PROTOCOL_VERSION
from pihr.server.engine import make_planner
from pihr.server.net.app import create_app
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.store.eventlog import EventLog
from pihr.server.sync.manager import Limits, SyncManager
from tests.support.servers import ADMIN, connected, serve_in_thread

TIMEOUT = 10.0
SCENE = generate("two-user", 3, 3)
TOKENS = {u.id: f"token-{u.id}" for u in SCENE.users}
FILL = 1100
"""Error events logged before the API is tested: more than the 1000 of the largest page."""
INT64 = (-2**63, 2**63 - 1)


def _sync(limits: Limits | None = None) -> SyncManager:
    session = Session(SCENE, make_planner("pihr", SCENE.thresholds), SessionConfig(mode="free"))
    return SyncManager(session, dict(TOKENS), limits=limits)


OPERATIONS = [(path, method.upper(), bool(op.get("parameters")))
              for path, item in create_app(_sync()).openapi()["paths"].items() for method, op in item.items()]
"""The app's REST operations, read from its OpenAPI document (the live server's is checked to
be the same)."""


@dataclass
class Live:
    port: int
    log: EventLog

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def get(self, path: str, **query) -> tuple[int, bytes]:
        """With the experimenter's token, as every client of the API must send it."""
        url = self.base + path + ("?" + urllib.parse.urlencode(query) if query else "")
        try:
            with urllib.request.urlopen(urllib.request.Request(url, headers=ADMIN), timeout=TIMEOUT) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def json(self, path: str, **query):
        status, body = self.get(path, **query)
        assert status == 200, (path, query, status, body[:300])
        return json.loads(body)

    def all_events(self, kind: str | None = None, after: int = 0) -> list[dict]:
        rows = []
        while page := self.json("/events", after=after, limit=1000, **({"kind": kind} if kind else {}))["events"]:
            rows += page
            after = page[-1]["id"]
        return rows


async def _fill(url: str) -> None:
    """Log FILL real error events: the session's refusals (a pick of an unknown object) for a
    joined user (the edge's refusals, such as garbage, are counted in ``refused`` rows instead)."""
    user, token = next(iter(TOKENS.items()))
    async with websockets.connect(url, open_timeout=TIMEOUT, max_queue=None) as ws:
        await ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": token}))
        for i in range(FILL):
            await ws.send(json.dumps({"type": "pick", "object": "V999"}))
        errors = 0
        while errors < FILL:
            errors += json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT))["type"] == "error"


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    sync = _sync(Limits(messages_per_second=1e6, burst=1e6))
    log = EventLog(tmp_path_factory.mktemp("rest") / "session.db")
    server, thread, port = serve_in_thread(sync, log, log_level="critical")
    try:
        asyncio.run(_fill(f"ws://127.0.0.1:{port}/ws"))
        yield Live(port, log)
        assert thread.is_alive()
    finally:
        server.should_exit = True
        thread.join(10)
        log.close()


@pytest.fixture(scope="module")
def api(live):
    return schemathesis.openapi.from_url(f"{live.base}/openapi.json", timeout=TIMEOUT, headers=ADMIN)


def _as_int(value) -> int | None:
    """The integer a query value spells as pydantic reads it ("7", " 7 ", "+7", "1_000", "7.0"),
    or None."""
    text = str(value).strip()
    with contextlib.suppress(ValueError):
        return int(text)
    m = re.fullmatch(r"([+-]?[0-9][0-9_]*)\.0*", text)
    return int(m.group(1)) if m else None


def _beyond_int64(query: dict | None) -> bool:
    """``after`` outside SQLite's signed 64 bits: once a 500, now refused (see the regression test below)."""
    n = _as_int((query or {}).get("after"))
    return n is not None and not INT64[0] <= n <= INT64[1]


def check_events_page(query: dict, body: dict) -> None:
    """A 200 from /events: oldest first, after ``after``, at most ``limit`` (clamped to 1..1000)."""
    events = body["events"]
    ids = [e["id"] for e in events]
    assert ids == sorted(set(ids))
    assert len(events) <= 1000
    after, limit = _as_int(query.get("after")), _as_int(query.get("limit"))
    if after is not None:
        assert all(i > after for i in ids)
    if limit is not None:
        assert len(events) <= max(1, limit)
    if query.get("kind") is not None:
        assert all(e["kind"] == query["kind"] for e in events)


# --- schemathesis over every operation --------------------------------------------------------

def test_the_live_openapi_is_the_apps(live):
    doc = live.json("/openapi.json")
    assert [(p, m.upper(), bool(o.get("parameters"))) for p, item in doc["paths"].items()
            for m, o in item.items()] == OPERATIONS
    assert {p for p, _, _ in OPERATIONS} >= {"/health", "/session", "/metrics", "/events"}
    status, body = live.get("/docs")
    assert status == 200 and b"openapi.json" in body


CASES = [pytest.param(path, method, mode, id=f"{method} {path} {mode}")
         for path, method, has_params in OPERATIONS for mode in ("positive", "negative")
         if mode == "positive" or has_params]


@pytest.mark.parametrize("path, method, mode", CASES)
def test_an_operation_conforms_to_its_openapi(live, api, path, method, mode, report_figures):
    operation = api[path][method]
    statuses: Counter = Counter()
    known = Counter()

    @given(operation.as_strategy(generation_mode=schemathesis.GenerationMode(mode)))
    @settings(max_examples=150 if path == "/events" else 10, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    def check(case):
        response = case.call_and_validate(headers=ADMIN, timeout=TIMEOUT)  # schemathesis' checks, 5xx included
        statuses[response.status_code] += 1
        assert response.status_code < 500, (case.query, response.status_code)
        if mode == "positive":
            assert response.status_code == 200, (case.query, response.status_code, response.text[:300])
        if path == "/events" and response.status_code == 200:
            check_events_page(case.query or {}, response.json())

    check()
    report_figures(f"REST {method} {path} ({mode})",
                   [f"responses by status: {dict(sorted(statuses.items()))}; skipped: {dict(known) or 0}"])
    assert sum(statuses.values()) > 0
    # (a negative case may still be valid once serialised, e.g. a list for ``after`` sent as
    # ?after=1&after=2: schemathesis' negative_data_rejection check knows which must be a 4xx)
    assert set(statuses) <= {200} | set(range(400, 500)), statuses


# --- /events paging, by hand ------------------------------------------------------------------

PAGING = [  # (query, what it must come to: "4xx", or the number of events of a 200)
    ({"after": -1}, 100), ({"after": -5, "limit": 3}, 3), ({"after": INT64[0]}, 100), ({"after": 0}, 100),
    ({"after": INT64[1]}, 0), ({"after": 10**6}, 0), ({"limit": 0}, 1), ({"limit": -1}, 1), ({"limit": INT64[0]}, 1),
    ({"limit": 1}, 1), ({"limit": 1000}, 1000), ({"limit": 1001}, 1000), ({"limit": 10**18}, 1000),
    ({"limit": INT64[1]}, 1000), ({"limit": 2**64}, 1000), ({"limit": 10**40}, 1000), ({"limit": -10**40}, 1),
    ({"after": "abc"}, "4xx"), ({"after": "1.5"}, "4xx"), ({"after": ""}, "4xx"), ({"after": "0x10"}, "4xx"),
    ({"after": "NaN"}, "4xx"), ({"after": "Infinity"}, "4xx"), ({"after": "1e3"}, "4xx"), ({"after": "--1"}, "4xx"),
    ({"limit": "abc"}, "4xx"), ({"limit": "1.5"}, "4xx"), ({"limit": ""}, "4xx"), ({"limit": "-inf"}, "4xx"),
    ({"limit": "1e3"}, "4xx"), ({"limit": "10 0"}, "4xx"), ({"after": "\u0663"}, None), ({"limit": "\uff11"}, None),
    ({"after": " 5 "}, None), ({"limit": "+3"}, None), ({"after": "1_000"}, None), ({"kind": "error"}, 100),
    ({"kind": ""}, 0), ({"kind": "' OR 1=1 --"}, 0), ({"kind": "\x00"}, 0), ({"kind": "\u00e9" * 2000}, 0),
    ({"kind": "%"}, 0), ({"kind": "error", "limit": 1000, "after": 10}, 1000),
]
"""None: either (4xx, or a 200 that pages correctly)."""


@pytest.mark.parametrize("query, want", [pytest.param(q, w, id=json.dumps(q, ensure_ascii=True)[:60])
                                         for q, w in PAGING])
def test_events_paging_parameters_are_refused_or_clamped(live, query, want):
    status, body = live.get("/events", **query)
    assert status < 500, (query, status, body[:300])
    if want == "4xx":
        assert 400 <= status < 500, (query, status, body[:300])
        return
    if want is None and status != 200:
        assert 400 <= status < 500
        return
    assert status == 200, (query, status, body[:300])
    page = json.loads(body)
    check_events_page(query, page)
    if want is not None:
        assert len(page["events"]) == want, (query, len(page["events"]))


def test_paging_through_the_whole_log_returns_every_event_once(live):
    rows = live.all_events()
    assert len(rows) >= FILL and [r["id"] for r in rows] == sorted({r["id"] for r in rows})
    small, after = [], 0
    while page := live.json("/events", after=after, limit=97)["events"]:
        small += page
        after = page[-1]["id"]
    assert small == rows


@pytest.mark.parametrize("after", [2**63, -2**63 - 1, 10**30])
def test_events_after_beyond_64_bits_is_refused_or_clamped_not_a_500(live, after):
    status, body = live.get("/events", after=after)
    assert status < 500, (status, body[:200])


# --- tokens: refused, and logged --------------------------------------------------------------

def test_refused_logins_and_moves_are_logged_with_their_code_and_user_and_no_token_leaks(live):
    last = max((r["id"] for r in live.all_events()), default=0)

    def hello(user: str, token: str) -> str:
        return json.dumps({"type": "hello", "protocol": PROTOCOL_VERSION, "user": user, "token": token})

    async def answer(ws) -> dict:
        while (msg := json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT)))["type"] == "state":
            pass
        return msg

    async def main():
        url = f"ws://127.0.0.1:{live.port}/ws"
        async with websockets.connect(url, open_timeout=TIMEOUT) as u2, \
                websockets.connect(url, open_timeout=TIMEOUT) as x:
            await u2.send(hello("u2", TOKENS["u2"]))
            assert (await answer(u2))["type"] == "welcome"
            errors, seen = [], []
            for frame in [hello("u1", "token-wrong"),      # a wrong token
                          hello("u1", TOKENS["u2"]),       # another user's token
                          hello("u2", TOKENS["u1"])]:      # ...the other way round, for a connected user
                async with websockets.connect(url, open_timeout=TIMEOUT) as guess:  # one guess a connection
                    await guess.send(frame)
                    msg = await answer(guess)
                    seen.append(msg)
                    errors.append(msg)
                    with pytest.raises(websockets.ConnectionClosed) as closed:
                        await answer(guess)
                    assert closed.value.rcvd.code == CLOSE_AUTH
            for frame in [hello("u1", TOKENS["u1"]),       # right: joins
                          hello("u1", TOKENS["u1"]),       # replayed on the same connection
                          json.dumps({"type": "pick", "object": "V6"})]:  # u2's object
                await x.send(frame)
                msg = await answer(x)
                seen.append(msg)
                if msg["type"] == "error":
                    errors.append(msg)
            health = await asyncio.to_thread(live.json, "/session")
            return errors, seen, health

    errors, seen, health = asyncio.run(asyncio.wait_for(main(), 30))
    assert [m["type"] for m in seen] == ["error"] * 3 + ["welcome"] + ["error"] * 2
    assert [e["code"] for e in errors] == ["auth", "auth", "auth", "already_joined", "not_owner"]
    assert connected(health) == ["u1", "u2"]  # the refused hellos took nobody's seat
    # the session's refusal is a row; the edge's are counted in ``refused`` rows, failed logins
    # nobody's (not the user they tried to be), the replayed hello u1's
    rows = live.all_events(kind="error", after=last)
    assert [(r["data"]["code"], r["data"]["message"], r["user"]) for r in rows] == \
        [(errors[-1]["code"], errors[-1]["message"], "u1")]
    def refused() -> Counter:  # (code, user) → frames, over the rows (an address's guesses share rows)
        out: Counter = Counter()
        for r in live.all_events(kind="refused", after=last):
            for code, n in r["data"]["counts"].items():
                out[(code, r["user"] or "")] += n
        return out

    deadline = time.monotonic() + TIMEOUT
    while sum(refused().values()) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert refused() == {("already_joined", "u1"): 1, ("auth", ""): 3}
    everything = json.dumps([live.all_events(), live.json("/session"), live.json("/health"), live.json("/metrics"),
                             seen])
    for token in [*TOKENS.values(), "token-wrong"]:
        assert token not in everything, f"{token!r} shows in the log, the API or a frame"
