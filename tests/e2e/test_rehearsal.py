"""A two-user study rehearsed on one machine, over the wire: `pihr track --backend mock --user u1
--user u2` against a live server on the chess scene makes the decisions of `pihr simulate` on the
same scene, method and seed, and both users get the server's `session_done` (the process exits 0).
And the two-process layout (a mock per user, one reporting the props) leaves every placement
where it was made: no prop is put back where a mock's own copy of the table had it."""

from __future__ import annotations

import asyncio
import re
import time

import numpy as np

from pihr.clients.track import MockRoles, Streamer, run_all
from pihr.clients.trackers.mock import MockConfig, MockTracker, MockWorld
from pihr.protocol import PlanMsg
from pihr.server.cli import main
from pihr.server.engine import EngineSettings
from pihr.server.scenes.scene_file import load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.study.simulator.runner import run_record
from pihr.server.sync.build import build_sync
from tests.support.servers import api, connected, served_in_thread

SETTINGS = EngineSettings(reset_aware=True)
"""`pihr serve`'s default engine (pihr, weighted strategy, reset-aware), as `pihr demo` runs it."""
FAST = ["--speed", "100", "--dwell", "0"]
"""Hands at 100 m/s without a pause: a goal still gets a frame of its own (the mock never skips one),
so the session is the same at any speed; only the wall-clock time shrinks."""


def _chess():
    spec = load_scene(shipped_scenes()["chess"])
    sync, tokens = build_sync(spec, "pihr", "weighted", "script", settings=SETTINGS)
    return spec, sync, tokens


def _all_gone(port: int, timeout: float = 10.0) -> None:
    """Wait until the server sees nobody connected (so that stopping it cuts no connection)."""
    deadline = time.monotonic() + timeout
    while connected(api(port, "/session")):
        assert time.monotonic() < deadline, "the clients did not leave"
        time.sleep(0.02)


def _figures(record: dict) -> dict:
    """Per user: moves, redirections, resets, and the hand's path to the millimetre (a path made of
    every chosen location: another placement would change it)."""
    return {uid: (u["moves"], u["redirections"], u["resets"], round(u["hand_distance_m"], 3))
            for uid, u in record["users"].items()}


def test_pihr_track_with_two_mock_users_rehearses_chess_as_the_simulator_and_exits_on_session_done(capsys):
    spec, sync, tokens = _chess()
    with served_in_thread(sync) as port:
        code = main(["track", "--server", f"ws://127.0.0.1:{port}/ws", "--backend", "mock",
                     "--user", "u1", "--token", tokens["u1"], "--user", "u2", "--token", tokens["u2"],
                     *FAST, "--duration", "120"])
        _all_gone(port)
    out = capsys.readouterr().out
    assert code == 0, out
    assert sync.session.done
    live = run_record(sync.session, "pihr/weighted+reset-aware (wire)", 0, [0.0])
    sim = run_one(spec, RunConfig("pihr", "weighted", settings=SETTINGS), 0)
    assert len(live["decisions"]) == 2 * len(spec.script) == 68
    assert live["decisions"] == sim["decisions"]  # (phase, object, prop, reset) in the script's order
    assert _figures(live) == _figures(sim)
    # Both users were told the session is done (the server's session_done) and stopped on it;
    # the summary comes from that message.
    for user in ("u1", "u2"):
        assert re.search(rf"^pihr track: {user}: the session is done; stopped after \d+ poses", out, re.MULTILINE), out
        u = sim["users"][user]
        assert re.search(rf"^pihr track:   {user}: {u['moves']} moves, {u['redirections']} redirections, "
                         rf"{u['resets']} resets", out, re.MULTILINE), out
    assert re.search(rf"^pihr track: session done at \S+: {len(spec.script)} moves", out, re.MULTILINE), out
    # the plain output has a line per plan
    plans = re.findall(r"^u[12]: plan (pick|place) (\S+) with prop (\S+), reset (yes|no)$", out, re.MULTILINE)
    assert [[p, o, r, y == "yes"] for p, o, r, y in plans] == sim["decisions"]


def test_two_mocks_apart_one_reporting_the_props_never_put_a_placed_prop_back():
    """What two `pihr track` processes do (a world each; u2 with --no-props): every pick is planned
    where that prop was last placed, by whichever user, and the scene ends as the placements left it."""
    spec, sync, tokens = _chess()
    plans: list[PlanMsg] = []

    def mock(user: str, report: bool) -> MockTracker:
        m = MockTracker(user, MockConfig(speed=100.0, dwell=0.0, settle_radius=0.06), world=MockWorld(),
                        report_props=report)
        observe = m.observe

        def spy(msg) -> None:
            if isinstance(msg, PlanMsg) and (not plans or plans[-1] != msg):
                plans.append(msg)
            observe(msg)

        m.observe = spy
        return m

    with served_in_thread(sync) as port:
        url = f"ws://127.0.0.1:{port}/ws"
        streamers = [Streamer(url, "u1", tokens["u1"], mock("u1", True), MockRoles()),
                     Streamer(url, "u2", tokens["u2"], mock("u2", False), MockRoles())]

        async def go() -> list[str]:
            stop = asyncio.Event()
            asyncio.get_running_loop().call_later(120, stop.set)
            return await run_all(streamers, stop)

        results = asyncio.run(go())
        _all_gone(port)
    assert results == ["done", "done"] and sync.session.done
    assert all(s.errors == [] for s in streamers)
    where = {p.id: np.asarray(p.position, dtype=float) for p in spec.props}
    picks = wrong = 0
    for plan in plans:
        at = np.asarray(plan.physical_target[:2], dtype=float)
        if plan.phase == "pick":
            picks += 1
            wrong += bool(np.linalg.norm(at - where[plan.prop]) > 1e-6)
        else:
            where[plan.prop] = at
    assert picks == len(spec.script) and wrong == 0
    scene = sync.session.scene
    for pid, at in where.items():
        assert np.linalg.norm(scene.props[sync.session.prop_index[pid]] - at) < 1e-6, pid
