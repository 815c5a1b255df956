"""Bad input over real sockets on loopback: uvicorn started by the test, websockets clients.
The socket layer of the bad-input tests: every case runs sans-I/O in tests/sync/test_bad_input.py;
here one case per error code on its own connection, all of them beside a steady user, binary
frames, frames over 64 KiB and a flood.

Every bad frame gets one ``error`` with the right code, is logged as one ``error`` event, and
leaves the connection usable, the other user undisturbed and the scene unchanged; frames over
64 KiB close the connection with 1009; a flood is throttled (frames dropped, one
``rate_limited`` error per second) without starving the other user.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import Counter
from dataclasses import dataclass

import pytest
import websockets

from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.store.eventlog import EventLog
from pihr.server.sync.limits import CLOSE_AUTH
from pihr.server.sync.manager import MAX_FRAME_BYTES, Limits, SyncManager
from tests.support.bad_input import FRESH, JOINED, SCRIPT, is_hello, pose
from tests.support.clock import HeldClock, until
from tests.support.servers import api, connected, serve_in_thread

TIMEOUT = 5.0
"""Seconds any single socket operation may take before the test fails (nothing may hang)."""


# --- the server -------------------------------------------------------------------------------

@dataclass
class Served:
    spec: object
    sync: SyncManager
    log: EventLog
    port: int

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def get(self, path: str) -> dict:
        return api(self.port, path, TIMEOUT)

    async def aget(self, path: str) -> dict:
        return await asyncio.wait_for(asyncio.to_thread(self.get, path), TIMEOUT + 1)

    def error_rows(self) -> list[dict]:
        return self.log.events(kind="error", limit=1000)

    def logged(self, after: int = 0) -> Counter:
        """(code, user) of every error frame the log accounts for: an ``error`` row each (the
        session's refusals), or counted in a connection's ``refused`` row (the edge's)."""
        out: Counter = Counter()
        for r in self.log.events(after=after, limit=1000):
            if r["kind"] == "error":
                out[(r["data"]["code"], r["user"])] += 1
            elif r["kind"] == "refused":
                for code, n in r["data"]["counts"].items():
                    out[(code, r["user"])] += n
        return out

    def last_id(self) -> int:
        rows = self.log.events(after=0, limit=100000)
        return rows[-1]["id"] if rows else 0


@contextlib.contextmanager
def serving(tmp_path, mode: str = "free", limits: Limits | None = None):
    limits = limits or Limits(auth_failures=10_000)  # here every failed hello is a test case (back-off: tests/security)
    spec = generate("two-user", 3, 3)
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(mode=mode))
    sync = SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users}, limits=limits)
    log = EventLog(tmp_path / f"session-{mode}.db")
    server, thread, port = serve_in_thread(sync, log, log_level="critical")
    try:
        yield Served(spec, sync, log, port)
    finally:
        server.should_exit = True
        thread.join(10)
        log.close()


@pytest.fixture
def served(tmp_path):
    with serving(tmp_path, "free") as s:
        yield s


# --- a client ---------------------------------------------------------------------------------

class Client:
    """One websockets connection, with the user's start hand for its poses."""

    def __init__(self, ws, hand=(1.0, 1.0)) -> None:
        self.ws = ws
        self.hand = hand
        self.seq = 0
        self.errors: list[dict] = []

    @classmethod
    @contextlib.asynccontextmanager
    async def connect(cls, s: Served, user: str = "u1", **kw):
        hand = next(u.start_hand for u in s.spec.users if u.id == user)
        async with websockets.connect(s.url, open_timeout=TIMEOUT, close_timeout=2, **kw) as ws:
            yield cls(ws, hand)

    async def send(self, frame) -> None:
        if isinstance(frame, (dict, list)):
            frame = json.dumps(frame)
        await asyncio.wait_for(self.ws.send(frame), TIMEOUT)

    async def recv(self, timeout: float = TIMEOUT) -> dict:
        raw = await asyncio.wait_for(self.ws.recv(), timeout)
        assert isinstance(raw, str), f"the server sent a binary frame: {raw!r}"
        msg = json.loads(raw)
        if msg.get("type") == "error":
            self.errors.append(msg)
        return msg

    async def expect(self, kind: str) -> dict:
        """The next frame of ``kind``; ``state`` broadcasts (another user joining or leaving, say)
        may come in between and are skipped, unless a ``state`` is what is expected."""
        msg = await self.recv()
        while msg["type"] == "state" and kind != "state":
            msg = await self.recv()
        assert msg["type"] == kind, f"expected {kind}, got {msg}"
        return msg

    async def expect_error(self, code: str) -> dict:
        msg = await self.expect("error")
        assert msg["code"] == code, msg
        assert isinstance(msg["message"], str) and msg["message"]
        return msg

    async def hello(self, user: str = "u1", token: str | None = None) -> None:
        await self.send({"type": "hello", "protocol": "1.0", "user": user, "token": token or f"token-{user}"})
        welcome = await self.expect("welcome")
        assert welcome["user"] == user and "token" not in json.dumps(welcome["scene"])
        await self.expect("state")

    async def pose(self) -> int:
        self.seq += 1
        await self.send({"type": "pose", "seq": self.seq, "t": 0.0, "hand": [self.hand[0], self.hand[1], 0.0]})
        return self.seq

    async def answered_pose(self) -> None:
        """A valid pose gets its offset (the very next frame), with its seq."""
        seq = await self.pose()
        offset = await self.expect("offset")
        assert offset["seq"] == seq, offset


class SteadyUser:
    """A well-behaved user on its own connection: a pose every ``period`` s, each answered by an
    offset with the same seq, in order, and nothing else."""

    def __init__(self, client: Client, period: float = 0.005) -> None:
        self.client = client
        self.period = period
        self.sent: dict[int, float] = {}
        self.answered: list[int] = []
        self.others: list[dict] = []
        self.states: list[dict] = []
        """``state`` broadcasts (other connections joining or leaving send one)."""
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task] = []

    async def _send(self) -> None:
        while not self._stop.is_set():
            self.sent[self.client.seq + 1] = time.monotonic()
            await self.client.pose()
            await asyncio.sleep(self.period)

    async def _read(self) -> None:
        while True:
            msg = await self.client.recv(timeout=3600)
            if msg["type"] == "offset":
                self.answered.append(msg["seq"])
            elif msg["type"] == "state":
                self.states.append(msg)
            else:
                self.others.append(msg)

    async def answered_again(self) -> None:
        """Wait until one more pose than now has been answered."""
        n = len(self.answered)
        deadline = time.monotonic() + TIMEOUT
        while len(self.answered) <= n:
            assert time.monotonic() < deadline, "the steady user is no longer answered"
            assert not self._tasks[1].done(), self._tasks[1].exception()
            await asyncio.sleep(0.002)

    def start(self) -> None:
        self._tasks = [asyncio.create_task(self._send()), asyncio.create_task(self._read())]

    async def stop(self, expected_errors: tuple[str, ...] = ()) -> None:
        """Stop sending, wait for the last answer, and check every pose was answered in order and
        nothing else came but the ``expected_errors``."""
        self._stop.set()
        await asyncio.wait_for(self._tasks[0], TIMEOUT)
        deadline = time.monotonic() + TIMEOUT
        while len(self.answered) < len(self.sent) and time.monotonic() < deadline:
            assert not self._tasks[1].done(), self._tasks[1].exception()
            await asyncio.sleep(0.01)
        self._tasks[1].cancel()
        assert self.answered == sorted(self.sent), "the steady user missed or reordered offsets"
        assert [m.get("code") for m in self.others] == list(expected_errors), self.others
        # joins and leaves are broadcast, but the garbage moved nothing on the table
        assert all((m["props"], m["objects"]) == (self.states[0]["props"], self.states[0]["objects"])
                   for m in self.states)


def run(coro, timeout: float = 25.0):
    async def bounded():
        return await asyncio.wait_for(coro, timeout)
    return asyncio.run(bounded())


def one_per_code(cases):
    """The first case of each error code: the socket layer's share. Every case runs sans-I/O in
    tests/sync/test_bad_input.py, and all of them go through one socket in the test below that
    sends the garbage of one user beside another."""
    seen: set[str] = set()
    return [(i, f, c) for i, f, c in cases if not (c in seen or seen.add(c))]


CASES = ([pytest.param("free", True, f, c, id=i) for i, f, c in one_per_code(JOINED)]
         + [pytest.param("free", False, f, c, id=i) for i, f, c in one_per_code(FRESH)]
         + [pytest.param("script", True, f, c, id=i) for i, f, c in one_per_code(SCRIPT)])


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One server per mode for the many one-frame cases; each case leaves it as it found it."""
    with contextlib.ExitStack() as stack:
        servers: dict[str, Served] = {}

        def get(mode: str) -> Served:
            if mode not in servers:
                servers[mode] = stack.enter_context(serving(tmp_path_factory.mktemp(mode), mode))
            return servers[mode]
        yield get


async def nobody_connected(s: Served) -> None:
    deadline = time.monotonic() + TIMEOUT
    while connected(await s.aget("/session")):
        assert time.monotonic() < deadline, "a closed connection still holds its user"
        await asyncio.sleep(0.01)


@pytest.mark.parametrize("mode, joined, frame, code", CASES)
def test_a_bad_frame_gets_one_error_is_logged_and_the_connection_stays_usable(shared, mode, joined, frame, code):
    s = shared(mode)

    async def main():
        await nobody_connected(s)
        before = await s.aget("/session")
        async with Client.connect(s) as c:
            if joined:
                await c.hello()
                await c.answered_pose()
            await c.send(frame)
            await c.expect_error(code)
            if not joined and is_hello(frame):  # a failed hello: one guess, then closed
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    await c.recv()
                assert closed.value.rcvd.code == CLOSE_AUTH
                return before, await s.aget("/session"), c.errors
            if not joined:
                await c.hello()  # the same connection can still join...
            await c.answered_pose()  # ...and is answered, seq for seq
            await c.answered_pose()
        await nobody_connected(s)
        return before, await s.aget("/session"), c.errors

    last = s.last_id()
    before, after, errors = run(main())
    assert after == before  # the refused frame changed nothing in the session
    assert [e["code"] for e in errors] == [code]
    deadline = time.monotonic() + TIMEOUT
    while not s.logged(last) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s.logged(last) == Counter({(code, "u1" if joined else None): 1})
    rows = s.log.events(after=last)
    assert any(r["data"].get("message", r["data"].get("last")) == errors[0]["message"] for r in rows)


def test_a_binary_frame_gets_bad_message_and_the_connection_stays_usable(served):
    async def main():
        async with Client.connect(served) as c:
            await c.hello()
            await c.send(pose().encode())
            await c.expect_error("bad_message")
            await c.answered_pose()

    run(main())
    assert served.logged() == Counter({("bad_message", "u1"): 1})


# --- nobody else is disturbed -----------------------------------------------------------------

def test_garbage_from_one_user_disturbs_neither_the_other_user_nor_the_scene_and_every_error_is_logged(served):
    s = served

    async def main():
        async with Client.connect(s, "u1") as bad, Client.connect(s, "u2") as good:
            await good.hello("u2")
            steady = SteadyUser(good)
            steady.start()
            expected: list[tuple[str, str | None]] = []  # (code, user) of every error frame sent
            # before hello, on the connection that will then join as u1
            for _, frame, code in FRESH:
                if is_hello(frame):  # a failed hello closes its connection: on strangers below
                    continue
                await bad.send(frame)
                await bad.expect_error(code)
                expected.append((code, None))
            await bad.hello("u1")
            await bad.answered_pose()
            before = await s.aget("/session")
            for _, frame, code in JOINED:
                await bad.send(frame)
                await bad.expect_error(code)
                await bad.answered_pose()
                expected.append((code, "u1"))
                await steady.answered_again()  # u2 is answered between any two bad frames
            # other connections fail to join meanwhile
            for _, frame, code in FRESH:
                async with Client.connect(s) as stranger:
                    await stranger.send(frame)
                    await stranger.expect_error(code)
                    expected.append((code, None))
                    if is_hello(frame):  # a failed hello: closed
                        with pytest.raises(websockets.ConnectionClosed):
                            await stranger.recv()
                    else:
                        await stranger.send(pose())  # still not joined: still answered
                        await stranger.expect_error("hello_first")
                        expected.append(("hello_first", None))
                    bad.errors += stranger.errors
                await steady.answered_again()
            after = await s.aget("/session")
            await steady.stop()
            assert len(steady.answered) >= len(JOINED) + len(FRESH)  # (how promptly is no rule a test can hold)
            return before, after, bad.errors, good.errors, expected

    before, after, errors, good_errors, expected = run(main())
    assert after == before  # props, objects, every user's phase, hands and counts, cursor
    assert all(u["phase"] == "idle" and u["connected"] for u in after["users"].values())
    assert good_errors == []
    assert [e["code"] for e in errors] == [c for c, _ in expected]
    hellos = sum(is_hello(f) for _, f, _ in FRESH)
    assert len(errors) == (len(FRESH) - hellos) * 3 + hellos + len(JOINED)
    # the log accounts for every error frame that went out, with its code and user: the session's
    # refusals a row each, the edge's counted in one ``refused`` row per connection and second
    deadline = time.monotonic() + TIMEOUT
    while s.logged() != Counter(expected) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert s.logged() == Counter(expected)


def test_refused_free_mode_moves_change_nothing_and_the_user_can_go_on(served):
    s = served

    async def main():
        async with Client.connect(s, "u1") as u1, Client.connect(s, "u2") as u2:
            await u1.hello("u1")
            await u2.hello("u2")
            await u1.send({"type": "pick", "object": "V1"})
            plan = await u1.expect("plan")
            assert plan["phase"] == "pick" and plan["object"] == "V1"
            if plan["reset"]:
                await u1.expect("reset_prompt")
                await u1.expect("state")
                await u1.send({"type": "reset_done"})
                await u1.expect("reset_clear")
            else:
                await u1.expect("state")
            await u1.send({"type": "grabbed"})
            await u1.expect("state")
            await u1.answered_pose()
            for _ in range(2):  # u2 heard both changes: the pick and the grab
                assert (await u2.expect("state"))["users"]["u1"]["phase"] in ("reset_pick", "reaching", "holding")
            steady = SteadyUser(u2)
            steady.start()
            before = await s.aget("/session")
            assert before["users"]["u1"]["phase"] == "holding"
            refused = [
                ({"type": "place", "target": [2.5, 1.0, 0.0]}, "off_table"),
                ({"type": "place", "target": [1.0, -0.3, 0.0]}, "off_table"),
                ({"type": "place", "target": [1.98, 1.0, 0.0]}, "off_table"),  # the cube would overhang
                ({"type": "place", "target": [-9999.0, 9999.0, 0.0]}, "off_table"),
                ({"type": "pick", "object": "V2"}, "busy"),
                ({"type": "pick", "object": "V6"}, "busy"),
                ({"type": "grabbed", "extra": 1}, "bad_message"),
            ]
            for frame, code in refused:
                await u1.send(frame)
                await u1.expect_error(code)
                await u1.answered_pose()
            # u2 cannot take u1's object, held or not
            await u2.send({"type": "pick", "object": "V1"})
            await u2.send({"type": "pick", "object": "V2"})
            await until(lambda: len(steady.others) >= 2, TIMEOUT, "u2's picks to be refused")
            after = await s.aget("/session")
            await steady.stop(expected_errors=("not_owner", "not_owner"))
            # and u1 goes on: a place on the table is planned
            await u1.send({"type": "place", "target": [1.0, 1.0, 0.0]})
            plan = await u1.expect("plan")
            assert plan["phase"] == "place" and plan["object"] == "V1"
            return before, after, u1.errors + steady.others

    before, after, errors = run(main())
    assert after == before
    assert len(errors) == 9
    session_refusals = [(e["code"], "u1") for e in errors[:7] if e["code"] != "bad_message"] + [("not_owner", "u2")] * 2
    assert [(r["data"]["code"], r["user"]) for r in s.error_rows()] == session_refusals
    deadline = time.monotonic() + TIMEOUT
    while s.logged()[("bad_message", "u1")] < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s.logged()[("bad_message", "u1")] == 1  # an edge refusal: counted in a ``refused`` row


# --- frames over 64 KiB -----------------------------------------------------------------------

def test_a_frame_over_64_kib_closes_that_connection_with_1009_only(served):
    s = served

    async def main():
        async with Client.connect(s, "u1", max_size=None) as u1, Client.connect(s, "u2") as u2:
            await u1.hello("u1")
            await u2.hello("u2")
            steady = SteadyUser(u2)
            steady.start()
            # exactly at the limit is still a frame: a valid pose padded with spaces
            body = pose(seq=41)
            await u1.send(body + " " * (MAX_FRAME_BYTES - len(body.encode())))
            offset = await u1.expect("offset")
            assert offset["seq"] == 41
            await u1.send(pose(seq=42) + " " * MAX_FRAME_BYTES)
            with pytest.raises(websockets.ConnectionClosed) as closed:
                while True:
                    await u1.recv()
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009, closed.value
            # the server stays up and u1's seat is freed...
            deadline = time.monotonic() + TIMEOUT
            while connected(health := await s.aget("/session")) != ["u2"]:
                assert time.monotonic() < deadline, health
                await asyncio.sleep(0.02)
            assert s.get("/health")["status"] == "ok"
            await steady.answered_again()
            await steady.stop()  # ...u2 was answered all along
            # ...and u1 can come back
            async with Client.connect(s, "u1") as again:
                await again.hello("u1")
                await again.answered_pose()
            return u1.errors + again.errors + u2.errors

    assert run(main()) == []
    assert s.error_rows() == []  # no error frame went out, so none is logged
    assert s.get("/health")["status"] == "ok"


# --- a flood ----------------------------------------------------------------------------------

FLOOD = 3000
UNCOALESCED = dict(queue_soft=100_000, queue_hard=100_000)
"""Outbound queues that never coalesce: a flooding client that reads slower than the server answers
(a loaded machine) would otherwise have its stale offsets dropped from its queue, by design
(tests/net/reliability/test_faults.py), which is not the rule under test here."""


def test_a_flood_is_throttled_without_starving_the_other_user(tmp_path):
    """u1 floods 3000 poses with its limiter on a clock the test holds (``tests.support.clock``):
    exactly the burst (less the hello) answered, in order, one ``rate_limited``, the rest dropped;
    u2, on the server's clock, is answered pose for pose meanwhile, also while u1 is throttled;
    once the held clock has moved on by a full refill, u1 is answered again, every pose."""
    with serving(tmp_path, "free", Limits(auth_failures=10_000, **UNCOALESCED)) as s:
        _flood(s)


def _flood(s: Served) -> None:
    limits = s.sync.limits
    assert (limits.messages_per_second, limits.burst) == (Limits().messages_per_second, Limits().burst)

    async def main():
        async with Client.connect(s, "u1") as u1, Client.connect(s, "u2") as u2:
            await u1.hello("u1")  # on the server's clock: a full bucket, less this hello
            await u2.hello("u2")
            clock = HeldClock().hold_frames(s.sync, {"u1"})
            steady = SteadyUser(u2, period=0.01)
            steady.start()
            frames: list[dict] = []

            async def read():
                while True:
                    msg = await u1.recv(timeout=3600)
                    frames.append(msg)
                    if msg["type"] == "offset" and msg["seq"] == FLOOD + 20:
                        return

            reader = asyncio.create_task(read())
            h = u1.hand
            for seq in range(1, FLOOD + 1):
                await u1.send(f'{{"type":"pose","seq":{seq},"t":0,"hand":[{h[0]},{h[1]},0]}}')
            await until(lambda: clock.frames == FLOOD, TIMEOUT, "the flood to reach the limiter")
            await steady.answered_again()  # u2 is answered while u1's bucket is empty
            after_flood = await s.aget("/session")
            clock.advance(limits.burst / limits.messages_per_second)  # u1's bucket refills, all of it
            u1.seq = FLOOD
            for _ in range(20):  # served again, every pose
                await u1.pose()
            await asyncio.wait_for(reader, TIMEOUT)
            await steady.stop()  # every one of u2's poses answered, in order, and nothing else
            return frames, after_flood

    frames, after_flood = run(main())
    kinds = [(m["type"], m.get("seq", m.get("code"))) for m in frames if m["type"] in ("offset", "error")]
    answered = int(limits.burst) - 1  # the hello took one
    # throttled: the burst, in order, then one rate_limited error, the rest dropped without a word
    assert kinds == [("offset", q) for q in range(1, answered + 1)] + [("error", "rate_limited")] + \
        [("offset", q) for q in range(FLOOD + 1, FLOOD + 21)]
    # the flood moved nothing and its one error frame is logged (counted, not a row each)
    assert all(u["phase"] == "idle" for u in after_flood["users"].values())
    deadline = time.monotonic() + TIMEOUT
    while s.logged() != Counter({("rate_limited", "u1"): 1}) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s.logged() == Counter({("rate_limited", "u1"): 1})
    assert s.get("/health")["status"] == "ok"
