"""The experimenter's live view: the view state is the session's, the viewer connection is read-only
and needs its token, and the page, in a real headless Chromium (Debian's, driven by Playwright),
draws a running session, moves a hand when a user moves, and shows and clears a reset prompt."""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from servers import served_in_thread
from server.cli import DEMO_SCENE, build_sync
from server.retargeting import make_planner
from server.scene_file import load_scene
from server.session import Grabbed, Placed, Pose, ResetDone, Session, SessionConfig
from server.view import view_state

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TOKEN = "viewer-secret"


def _sync():
    spec = load_scene(DEMO_SCENE)
    return build_sync(spec, "pihr", "weighted", "script", token_factory=iter(["t1", "t2"]).__next__)


# ---- the view state ----------------------------------------------------------------------------------
def test_the_view_state_is_the_session_s():
    spec = load_scene(DEMO_SCENE)
    s = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(strategy="weighted", detect_from_pose=False))
    out = s.start(0.0)
    v = view_state(s)
    assert [p["id"] for p in v["props"]] == [p.id for p in spec.props]
    assert np.allclose([p["position"] for p in v["props"]], s.scene.props)
    assert [(o["id"], o["owner"]) for o in v["objects"]] == [(o.id, o.owner) for o in spec.objects]
    assert v["table"]["size"] == list(spec.table.size)
    u1 = next(u for u in v["users"] if u["id"] == "u1")
    plan = next(o for o in out if type(o).__name__ == "Plan")
    assert u1["plan"]["reset"] == plan.reset and u1["reset_prompt"] == plan.reset
    assert u1["plan"]["physical_target"] == pytest.approx(list(plan.physical_target))
    assert v["candidates"] is None  # no placement yet
    # play the first move by hand: the reset, the grab, then the placement's candidates are shown
    if plan.reset:
        s.handle(Pose("u1", 1.0, tuple(s.users["u1"].reset_point)))
        s.handle(ResetDone("u1", 1.0))
        assert not next(u for u in view_state(s)["users"] if u["id"] == "u1")["reset_prompt"]
    s.handle(Pose("u1", 2.0, tuple(s.users["u1"].plan.location)))
    s.handle(Grabbed("u1", 2.0))
    v = view_state(s)
    place = s.last_place
    assert v["candidates"]["user"] == "u1" and len(v["candidates"]["points"]) == len(place.candidates)
    assert v["candidates"]["score"] == pytest.approx(list(place.importance), abs=1e-5)
    assert v["candidates"]["chosen"] == pytest.approx(list(place.location))
    s.handle(Placed("u1", 3.0, tuple(s.users["u1"].plan.location)))
    assert view_state(s)["figures"]["moves"] == 1
    json.dumps(view_state(s))  # plain JSON


# ---- the viewer connection --------------------------------------------------------------------------
def test_the_viewer_needs_its_token_and_never_changes_the_scene():
    sync, tokens = _sync()
    with served_in_thread(sync, viewer_token=TOKEN) as port:
        with connect(f"ws://127.0.0.1:{port}/view/ws?token=wrong") as ws:
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=5)
            assert e.value.rcvd.code == 4403
        with connect(f"ws://127.0.0.1:{port}/view/ws") as ws:  # no token at all
            with pytest.raises(ConnectionClosed):
                ws.recv(timeout=5)
        before = json.dumps(view_state(sync.session))
        with connect(f"ws://127.0.0.1:{port}/view/ws?token={TOKEN}") as ws:
            first = json.loads(ws.recv(timeout=5))
            assert first["type"] == "view" and len(first["props"]) == len(sync.session.spec.props)
            # a viewer that speaks the users' protocol is not heard
            ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": tokens["u1"]}))
            ws.send(json.dumps({"type": "pose", "seq": 1, "t": 0.5, "hand": [1.0, 1.0, 0.0]}))
            ws.send("garbage")
            time.sleep(0.3)
        assert json.dumps(view_state(sync.session)) == before
        assert not sync.user_conn and not sync.session.started


# ---- the page in a real browser ----------------------------------------------------------------------
@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"),
                    reason="Debian's chromium is not installed (.ci/run installs it; under CI this test never skips)")
def test_the_page_draws_the_session_moves_a_hand_and_shows_and_clears_a_reset(tmp_path):
    from playwright.sync_api import sync_playwright
    sync, tokens = _sync()
    spec = sync.session.spec
    with served_in_thread(sync, viewer_token=TOKEN) as port, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        page.goto(f"http://127.0.0.1:{port}/view?token={TOKEN}")
        page.wait_for_selector("#status.live", timeout=10_000)
        page.wait_for_function(f"document.querySelectorAll('.prop').length === {len(spec.props)}")
        assert page.locator(".object").count() == len(spec.objects)
        assert page.locator(".prop[data-id='R1'] text").text_content() == "R1"
        owners = {o.id: o.owner for o in spec.objects}
        first = spec.objects[0].id
        assert page.locator(f".object[data-id='{first}']").get_attribute("data-owner") == owners[first]
        # both users join: the session starts, u1's first plan comes with a reset prompt
        u1 = connect(f"ws://127.0.0.1:{port}/ws")
        u2 = connect(f"ws://127.0.0.1:{port}/ws")
        msgs = []
        for ws, uid in ((u1, "u1"), (u2, "u2")):
            ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": uid, "token": tokens[uid]}))
        deadline = time.monotonic() + 5
        while not any(m.get("type") == "plan" for m in msgs) and time.monotonic() < deadline:
            msgs.append(json.loads(u1.recv(timeout=5)))
        plan = next(m for m in msgs if m.get("type") == "plan")
        assert plan["reset"], "the chess game's first pick from the reset point needs a reset (precondition)"
        page.wait_for_selector("#reset-u1.shown", timeout=5_000)
        assert page.locator(".reset-point.prompt[data-user='u1']").count() == 1
        assert page.locator(".plan[data-user='u1']").count() == 2
        page.screenshot(path=str(tmp_path / "reset.png"))
        # the hand touches the reset point: the prompt goes
        rx, ry = plan["reset_point"][:2]
        u1.send(json.dumps({"type": "pose", "seq": 1, "t": 1.0, "hand": [rx, ry, 0.0]}))
        page.wait_for_function("!document.getElementById('reset-u1').classList.contains('shown')", timeout=5_000)
        assert not page.locator("#reset-u1").is_visible()
        # the hand moves: so does its disc
        hand = page.locator(".hand-real[data-user='u1']")
        x0 = float(hand.get_attribute("data-x"))
        u1.send(json.dumps({"type": "pose", "seq": 2, "t": 1.5, "hand": [1.2, 0.6, 0.0]}))
        page.wait_for_function("Number(document.querySelector(\".hand-real[data-user='u1']\").dataset.x) === 1.2")
        assert float(hand.get_attribute("data-x")) != x0 and float(hand.get_attribute("data-y")) == 0.6
        virt = page.locator(".hand-virtual[data-user='u1']")
        assert float(virt.get_attribute("data-x")) != 1.2  # the warp: the virtual hand is elsewhere
        rows = page.locator("#figures tbody tr")
        assert rows.count() == 2 and "u1" in rows.nth(0).inner_text()
        page.screenshot(path=str(tmp_path / "moved.png"))
        assert (tmp_path / "moved.png").stat().st_size > 10_000
        u1.close()
        u2.close()
        # a page with the wrong token is told so, and shows nothing of the session
        bad = browser.new_page()
        bad.goto(f"http://127.0.0.1:{port}/view?token=nope")
        bad.wait_for_function("document.getElementById('status').textContent.startsWith('refused')")
        assert bad.locator(".prop").count() == 0
        browser.close()
