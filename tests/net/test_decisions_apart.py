"""Over the wire, a decision is made in the planner thread: while one user's pick is being planned
(held here on a gate, as long as the test likes), the other user's poses and its own are answered;
the plan comes when the decision is let through. No timing: the gate decides."""

from __future__ import annotations

import copy
import json
import threading

from websockets.sync.client import connect

from pihr.server.engine import make_planner
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.manager import SyncManager
from tests.session.test_session import two_user_scene
from tests.support.servers import served_in_thread

TOKENS = {"u1": "token-of-u1-for-tests", "u2": "token-of-u2-for-tests"}


class Gated:
    """A planner whose decisions wait for ``gate`` (set by the test), then are the real planner's."""

    def __init__(self, planner) -> None:
        self._planner = planner
        self.gate = threading.Event()
        self.waiting = threading.Event()
        self.threads: set[str] = set()

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def __deepcopy__(self, memo):  # the server's warm-up works on a copy: the real planner's, ungated
        return copy.deepcopy(self._planner, memo)

    def _wait(self) -> None:
        self.threads.add(threading.current_thread().name)
        self.waiting.set()
        assert self.gate.wait(60), "the test never opened the gate"

    def select(self, *args, **kwargs):
        self._wait()
        return self._planner.select(*args, **kwargs)

    def place(self, *args, **kwargs):
        self._wait()
        return self._planner.place(*args, **kwargs)


def _join(port: int, user: str):
    ws = connect(f"ws://127.0.0.1:{port}/ws", open_timeout=30)
    ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": TOKENS[user]}))
    assert json.loads(ws.recv(timeout=30))["type"] == "welcome"
    return ws


def _offsets(ws, seqs: list[int]) -> list[dict]:
    """Send a pose for each seq; every frame until each has its offset."""
    for seq in seqs:
        ws.send(json.dumps({"type": "pose", "seq": seq, "t": 0.01 * seq, "hand": [0.5, 0.2 + 0.001 * seq, 0.0]}))
    frames, answered = [], set()
    while answered != set(seqs):
        frame = json.loads(ws.recv(timeout=30))
        frames.append(frame)
        if frame["type"] == "offset":
            answered.add(frame["seq"])
    return frames


def test_poses_are_answered_while_a_decision_is_being_made():
    spec = two_user_scene()
    planner = Gated(make_planner("pihr", spec.thresholds))
    sync = SyncManager(Session(spec, planner, SessionConfig(mode="free")), TOKENS)
    with served_in_thread(sync) as port:
        u1, u2 = _join(port, "u1"), _join(port, "u2")
        try:
            u1.send(json.dumps({"type": "pick", "object": "V1"}))
            assert planner.waiting.wait(30)  # the decision is under way, held at the gate
            others = _offsets(u2, list(range(1, 41)))  # the other user streams on
            own = _offsets(u1, list(range(1, 11)))  # and so does the pending user itself
            assert not any(f["type"] == "plan" for f in own)  # no plan while it is being made
            assert [f["seq"] for f in others if f["type"] == "offset"] == list(range(1, 41))
            u1.send(json.dumps({"type": "pick", "object": "V3"}))  # a second pick meanwhile: refused
            while (frame := json.loads(u1.recv(timeout=30)))["type"] != "error":
                pass
            assert frame["code"] == "planning"
            planner.gate.set()
            while (frame := json.loads(u1.recv(timeout=30)))["type"] != "plan":
                pass
            assert frame["object"] == "V1" and frame["phase"] == "pick"
            assert planner.threads and all(n.startswith("pihr-planner") for n in planner.threads)
            assert sync.session.users["u1"].plan is not None and sync.session.users["u1"].pending is None
        finally:
            planner.gate.set()
            u1.close()
            u2.close()


def test_a_planner_that_fails_is_the_users_error_and_the_server_goes_on():
    spec = two_user_scene()

    class Failing(Gated):
        def select(self, *args, **kwargs):
            raise RuntimeError("no decision today")

    planner = Failing(make_planner("pihr", spec.thresholds))
    sync = SyncManager(Session(spec, planner, SessionConfig(mode="free")), TOKENS)
    with served_in_thread(sync) as port:
        u1 = _join(port, "u1")
        try:
            u1.send(json.dumps({"type": "pick", "object": "V1"}))
            while (frame := json.loads(u1.recv(timeout=30)))["type"] != "error":
                pass
            assert frame["code"] == "planning_failed" and "no decision today" in frame["message"]
            assert [f["type"] for f in _offsets(u1, [1, 2, 3]) if f["type"] == "offset"] == ["offset"] * 3
            assert sync.session.users["u1"].pending is None
        finally:
            u1.close()
