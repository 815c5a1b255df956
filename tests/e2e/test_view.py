"""The experimenter's live view: the view state is the session's, the viewer connection is read-only
and needs its token, and the page, in a real headless Chromium (Debian's, driven by Playwright),
draws a running session, moves a hand when a user moves, and shows and clears a reset prompt.
The figures it shows (resets still over the thresholds after a reset, the reset-rate gap, the
thresholds and their translation rule) are checked against the session's interactions."""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections import deque

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from pihr.server.engine import make_planner
from pihr.server.scenes.scene_file import load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.session import (
    Error,
    Grabbed,
    MoveDone,
    Placed,
    Plan,
    Pose,
    ResetDone,
    Session,
    SessionConfig,
    SessionDone,
)
from pihr.server.sync.build import build_sync
from pihr.server.sync.manager import SyncManager
from pihr.server.sync.view import view_state
from tests.support.servers import served_in_thread

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TOKEN = "viewer-secret"


def _two_sided():
    """The demo scene under the two-sided translation rule: not the default, so a view that
    showed a rule of its own instead of the session's would be caught."""
    spec = load_scene(shipped_scenes()["chess"])
    assert spec.thresholds.translation_rule != "two-sided"  # precondition
    return spec.with_thresholds(spec.thresholds.with_rule("two-sided"))


def _sync(spec=None):
    spec = spec or load_scene(shipped_scenes()["chess"])
    return build_sync(spec, "pihr", "weighted", "script", token_factory=iter(["t1", "t2"]).__next__)


def _play(s: Session, check) -> dict[str, list[float]]:
    """Play the script to its end as bots that follow every plan exactly, calling ``check`` with
    the paths so far after every step. Returns each user's real-hand path per finished move, measured from the poses sent
    (from the pick plan to the placement; the way back to the rest point is no part of a move)."""
    hand = {uid: np.asarray(u.hand_real, dtype=float) for uid, u in s.users.items()}
    path = {uid: 0.0 for uid in s.users}
    done: dict[str, list[float]] = {uid: [] for uid in s.users}
    t = 0.0

    def pose(uid, p, in_move):
        p = np.asarray(p, dtype=float)[:2]
        if in_move:
            path[uid] += math.hypot(*(p - hand[uid]))
        hand[uid] = p
        return Pose(uid, t, (float(p[0]), float(p[1])))

    queue = deque(s.start(t))
    check(done)
    while queue:
        out = queue.popleft()
        t += 1.0
        assert not isinstance(out, Error), out
        if isinstance(out, SessionDone):
            break
        events = []
        if isinstance(out, Plan):
            if out.phase == "pick":
                path[out.user] = 0.0
            if out.reset:
                events += [pose(out.user, out.reset_point, True), ResetDone(out.user, t)]
            dest = np.asarray(out.physical_target, dtype=float)
            events.append(pose(out.user, dest, True))
            events.append(Grabbed(out.user, t) if out.phase == "pick" else Placed(out.user, t, tuple(dest)))
        elif isinstance(out, MoveDone):
            u = s.users[out.user]
            if u.rest_point is not None:
                events.append(pose(out.user, u.rest_point - u.idle_offset, False))
        for ev in events:
            queue.extend(s.handle(ev))
            if isinstance(ev, Placed):
                done[ev.user].append(path[ev.user])
            check(done)
    assert s.done
    return done


def _expected(s: Session, paths: dict[str, list[float]]) -> tuple[dict, dict]:
    """The view's figures, counted from ``session.interactions`` (and the hand paths): per user,
    and for the session."""
    def ratio(a, b):
        return a / b if b else 0.0

    users = {}
    for uid in s.users:
        mine = [i for i in s.interactions if i.user == uid]
        resets = [i for i in mine if i.needs_reset]
        over = sum(i.over_from_reset is True for i in resets)
        users[uid] = {"moves": len(paths[uid]), "redirections": len(mine), "resets": len(resets),
                      "reset_rate": ratio(len(resets), len(mine)),
                      "post_reset_over_threshold": over,
                      "post_reset_over_threshold_rate": ratio(over, len(resets)),
                      "hand_distance_per_move_m": ratio(sum(paths[uid]), len(paths[uid]))}
    resets = sum(u["resets"] for u in users.values())
    over = sum(u["post_reset_over_threshold"] for u in users.values())
    rates = [u["reset_rate"] for u in users.values()]
    total = {"resets": resets, "post_reset_over_threshold": over,
             "post_reset_over_threshold_rate": ratio(over, resets), "reset_rate_gap": max(rates) - min(rates)}
    return users, total


def _assert_figures(v: dict, users: dict, total: dict) -> None:
    for u in v["users"]:
        want = users[u["id"]]
        assert set(want) <= set(u["figures"])
        for k, x in want.items():
            assert u["figures"][k] == pytest.approx(x, abs=1e-4), (u["id"], k)
    for k, x in total.items():
        assert v["figures"][k] == pytest.approx(x, abs=1e-4), k


# ---- the view state ----------------------------------------------------------------------------------
def test_the_view_state_is_the_session_s():
    spec = load_scene(shipped_scenes()["chess"])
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


def test_the_view_shows_the_resets_still_over_the_thresholds_the_gap_and_the_rule():
    spec = _two_sided()
    s = Session(spec, make_planner("pihr", spec.thresholds),
                SessionConfig(strategy="weighted", mode="script", detect_from_pose=False))
    v = view_state(s)
    assert v["thresholds"] == {"angular_deg": 15.0, "translation": 1.2, "name": "T2", "translation_rule": "two-sided"}
    assert v["figures"]["post_reset_over_threshold"] == 0 and v["figures"]["reset_rate_gap"] == 0
    seen = []

    def check(paths):  # after every step, not only at the end: the figures follow the session
        users, total = _expected(s, paths)
        _assert_figures(view_state(s), users, total)
        seen.append(total["post_reset_over_threshold"])

    paths = _play(s, check)
    # over_from_reset is said of the reset redirections, and of them only
    assert all((i.over_from_reset is None) == (not i.needs_reset) for i in s.interactions)
    users, total = _expected(s, paths)
    v = view_state(s)
    _assert_figures(v, users, total)
    # preconditions that make the checks above able to fail: some resets are over the thresholds
    # and some are not, the users differ, and each moved its hand
    assert 0 < total["post_reset_over_threshold"] < total["resets"], total
    assert users["u1"]["post_reset_over_threshold"] != users["u2"]["post_reset_over_threshold"]
    assert users["u1"]["post_reset_over_threshold_rate"] != pytest.approx(users["u2"]["post_reset_over_threshold_rate"])
    assert total["reset_rate_gap"] > 0.01
    assert all(u["hand_distance_per_move_m"] > 0 for u in users.values())
    assert len(set(seen)) > 2  # the count grew during the game
    assert v["figures"]["done"] and v["thresholds"]["translation_rule"] == "two-sided"
    json.dumps(v)


# ---- the viewer connection --------------------------------------------------------------------------
def test_the_viewer_needs_its_token_and_never_changes_the_scene():
    sync, tokens = _sync()
    with served_in_thread(sync, viewer_token=TOKEN) as port:
        with connect(f"ws://127.0.0.1:{port}/view/ws?token=wrong") as ws, pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=5)
        assert e.value.rcvd.code == 4403
        with connect(f"ws://127.0.0.1:{port}/view/ws") as ws, pytest.raises(ConnectionClosed):  # no token at all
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
    sync, tokens = _sync(_two_sided())
    spec = sync.session.spec
    with served_in_thread(sync, viewer_token=TOKEN) as port, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        page.goto(f"http://127.0.0.1:{port}/view?token={TOKEN}")
        page.wait_for_selector("#status.live", timeout=10_000)
        page.wait_for_function(f"document.querySelectorAll('#table .prop').length === {len(spec.props)}")
        assert page.locator("#table .object").count() == len(spec.objects)
        assert page.locator("#table .prop-label[data-id='R1']").text_content() == "R1"
        owners = {o.id: o.owner for o in spec.objects}
        first = spec.objects[0].id
        assert page.locator(f"#table .object[data-id='{first}']").get_attribute("data-owner") == owners[first]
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
        # the figures: nothing is in flight now (the pose above is drawn, nothing else was sent),
        # so the session can be read here and the page must show the same
        users, total = _expected(sync.session, {uid: [] for uid in sync.session.users})
        assert total["post_reset_over_threshold"] >= 1  # precondition: u1's first reset is over the thresholds
        for i, uid in enumerate(("u1", "u2")):
            cells = rows.nth(i).locator("td").all_inner_texts()
            want = users[uid]
            assert cells[5:] == [f"{want['post_reset_over_threshold']}/{want['resets']}",
                                 f"{want['post_reset_over_threshold_rate']:.3f}"], (uid, cells)
        text = lambda sel: page.locator(sel).text_content()
        assert text("#post-over") == str(total["post_reset_over_threshold"])
        assert text("#post-resets") == str(total["resets"])
        assert text("#post-rate") == f"{total['post_reset_over_threshold_rate']:.3f}"
        assert page.locator("#gap-box").is_visible() and text("#gap") == f"{total['reset_rate_gap']:.3f}"
        assert text("#thresholds") == "T2: θ 15°, g 1.2, two-sided"
        assert [h.strip() for h in page.locator("#figures thead th").all_inner_texts()][5:] == \
            ["over after reset", "over rate"]
        live = page.evaluate("window.pihrView")
        page.screenshot(path=str(tmp_path / "moved.png"))
        assert (tmp_path / "moved.png").stat().st_size > 10_000
        u1.close()
        u2.close()
        # a page with the wrong token is told so, and shows nothing of the session
        bad = browser.new_page()
        bad.goto(f"http://127.0.0.1:{port}/view?token=nope")
        bad.wait_for_function("document.getElementById('status').textContent.startsWith('refused')")
        assert bad.locator("#table .prop").count() == 0
        # that page, cut off from the server, draws states made here: every figure in its place...
        made = json.loads(json.dumps(live))
        made["users"][0]["figures"].update(redirections=11, resets=7, reset_rate=0.6364, post_reset_over_threshold=3,
                                           post_reset_over_threshold_rate=0.4286)
        made["users"][1]["figures"].update(redirections=5, resets=2, reset_rate=0.4, post_reset_over_threshold=0,
                                           post_reset_over_threshold_rate=0.0)
        made["figures"].update(redirections=16, resets=9, post_reset_over_threshold=3,
                               post_reset_over_threshold_rate=0.3333, reset_rate_gap=0.2364)
        made["thresholds"] = {"angular_deg": 20.5, "translation": 1.35, "name": "custom", "translation_rule": "one-sided"}
        bad.evaluate("v => draw(v)", made)
        brows = bad.locator("#figures tbody tr")
        assert brows.nth(0).locator("td").all_inner_texts()[3:] == ["7/11", "0.636", "3/7", "0.429"]
        assert brows.nth(1).locator("td").all_inner_texts()[3:] == ["2/5", "0.400", "0/2", "0.000"]
        btext = lambda sel: bad.locator(sel).text_content()
        assert (btext("#post-over"), btext("#post-resets"), btext("#post-rate"), btext("#gap")) == \
            ("3", "9", "0.333", "0.236")
        assert bad.locator("#gap-box").is_visible()
        assert btext("#thresholds") == "custom: θ 20.5°, g 1.35, one-sided"
        # ...no gap with one user, and a name is shown as text, never run as markup
        made["users"] = made["users"][:1]
        made["thresholds"]["name"] = "<img src=x onerror=\"window.pwned=1\">"
        bad.evaluate("v => draw(v)", made)
        assert not bad.locator("#gap-box").is_visible()
        assert btext("#thresholds") == "<img src=x onerror=\"window.pwned=1\">: θ 20.5°, g 1.35, one-sided"
        assert bad.locator("img").count() == 0 and bad.evaluate("window.pwned === undefined")
        browser.close()


# ---- the page: finished, who and how, to scale, labels apart, hands off the table, a legend ----------
LABELS = """() => [...document.querySelectorAll('#table .label')].map(t => {
  const r = t.getBoundingClientRect();
  return {text: t.textContent, cls: t.getAttribute('class'), x0: r.left, y0: r.top, x1: r.right, y1: r.bottom}; })"""
BOX = """sel => { const r = document.querySelector(sel).getBoundingClientRect();
  return {x0: r.left, y0: r.top, x1: r.right, y1: r.bottom}; }"""
KINDS = "() => [...new Set([...document.querySelectorAll('#table [data-kind]')].map(e => e.dataset.kind))]"


def _meet(a: dict, b: dict) -> bool:
    return a["x0"] < b["x1"] and b["x0"] < a["x1"] and a["y0"] < b["y1"] and b["y0"] < a["y1"]


def _inside(a: dict, b: dict, tol: float = 0.01) -> bool:
    return a["x0"] >= b["x0"] - tol and a["y0"] >= b["y0"] - tol and a["x1"] <= b["x1"] + tol and a["y1"] <= b["y1"] + tol


def _assert_labels_apart(page, v: dict) -> list[dict]:
    """One label per prop and per object still on the board, no two label boxes meeting, all in the view."""
    boxes = page.evaluate(LABELS)
    ids = sorted(b["text"] for b in boxes if "prop-label" in b["cls"] or "object-label" in b["cls"])
    assert ids == sorted([p["id"] for p in v["props"]] + [o["id"] for o in v["objects"] if not o["removed"]])
    clashes = [(a["text"], b["text"]) for i, a in enumerate(boxes) for b in boxes[:i] if _meet(a, b)]
    assert not clashes, clashes
    view = page.evaluate(BOX, "#table")
    assert all(_inside(b, view) for b in boxes)
    assert page.locator("#table .label[data-overlap]").count() == 0
    return boxes


def _finished(participant: str = "P07"):
    """The two-sided chess game played to its end, served by a SyncManager made for ``participant``;
    and the view state late in the game (a plan under way, the last placement's candidates shown)."""
    spec = _two_sided()
    s = Session(spec, make_planner("pihr", spec.thresholds),
                SessionConfig(strategy="weighted", mode="script", detect_from_pose=False))
    late = []

    def check(_paths):
        if not late and s.cursor >= 26 and s.last_place is not None and any(u.plan for u in s.users.values()):
            late.append(view_state(s, participant=participant))

    _play(s, check)
    assert late and not late[0]["finished"] and late[0]["candidates"]  # preconditions
    return SyncManager(s, {"u1": "t1", "u2": "t2"}, participant=participant), late[0]


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"),
                    reason="Debian's chromium is not installed (.ci/run installs it; under CI this test never skips)")
def test_the_page_says_finished_shows_who_and_how_to_scale_with_labels_apart_and_hands_kept_on_the_table():
    from playwright.sync_api import sync_playwright
    sync, late = _finished()
    s, spec = sync.session, sync.session.spec
    (w, h), (ox, oy) = spec.table.size, late["table"]["origin"]
    with served_in_thread(sync, viewer_token=TOKEN) as port, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        errors = []
        page.on("pageerror", errors.append)
        text = lambda sel: page.locator(sel).text_content()
        page.goto(f"http://127.0.0.1:{port}/view?token={TOKEN}")
        # the served session is over: "finished", never "live"
        page.wait_for_selector("#status.finished", timeout=10_000)
        assert text("#status") == "finished" and page.locator("#status.live").count() == 0
        served = page.evaluate("window.pihrView")
        assert served["finished"] and text("#cursor") == text("#script") == str(len(spec.script))
        # who and how: the method, strategy, mode and thresholds the session has, the participant the server sent
        assert text("#method") == s.planner.name == served["method"]
        assert (text("#strategy"), text("#mode")) == ("weighted", "script")
        assert text("#thresholds") == "T2: θ 15°, g 1.2, two-sided"
        assert text("#participant") == (served["participant"] or "—")
        kinds = set(page.evaluate(KINDS))
        # a scale bar of a round length in metres, as long as that length is at the table's scale
        table = page.evaluate(BOX, "#table .table-area")
        bar = page.evaluate(BOX, "#table .scale-bar-line")
        metres = float(page.locator("#table .scale-bar").get_attribute("data-metres"))
        px_per_m = (table["x1"] - table["x0"]) / w
        assert (table["y1"] - table["y0"]) / h == pytest.approx(px_per_m, rel=1e-3)  # the table is to scale
        assert bar["x1"] - bar["x0"] == pytest.approx(metres * px_per_m, abs=0.5)
        assert 0 < metres <= w and any(math.isclose(metres / 10 ** math.floor(math.log10(metres)), m)
                                       for m in (1, 2, 2.5, 5))
        assert text("#table .scale-bar text") == f"{metres:g} m"
        assert bar["y0"] > table["y1"]  # under the table, over nothing drawn on it
        boxes = _assert_labels_apart(page, served)
        props = {p["id"]: page.evaluate(BOX, f"#table .prop[data-id='{p['id']}'] rect") for p in served["props"]}
        # no id lies under (or over) a prop other than its own: the first problem reported
        assert not [(b["text"], k) for b in boxes for k, r in props.items() if b["text"] != k and _meet(b, r)]

        # late in the game: "live", the participant, the state's own strategy and mode
        made = json.loads(json.dumps(late))
        made.update(strategy="ownership", mode="free")
        page.evaluate("v => draw(v)", made)
        assert text("#status") == "live" and page.locator("#status.finished").count() == 0
        assert (text("#participant"), text("#strategy"), text("#mode")) == ("P07", "ownership", "free")
        _assert_labels_apart(page, late)
        kinds |= set(page.evaluate(KINDS))

        # crowded: every object on one of three spots, every prop on the middle one: still apart
        crowd = json.loads(json.dumps(late))
        spots = [[ox + w / 2 + dx, oy + h / 2] for dx in (-0.05, 0.0, 0.05)]
        for i, o in enumerate(crowd["objects"]):
            o["position"] = spots[i % 3]
        for p in crowd["props"]:
            p["position"] = spots[1]
        page.evaluate("v => draw(v)", crowd)
        _assert_labels_apart(page, crowd)
        assert page.locator("#table .leader").count() > len(crowd["objects"]) // 2  # most are led away
        kinds |= set(page.evaluate(KINDS))

        # hands off the table: drawn at its edge, hollow, an arrow outwards, and said so
        off = json.loads(json.dumps(late))
        u1, u2 = off["users"]
        u1["hand_real"] = [ox - 0.3, oy + h / 2]  # off the left edge
        u1["hand_virtual"] = [ox + w + 0.2, oy + h + 0.1]  # off the top right corner
        u2["hand_real"], u2["hand_virtual"] = [ox + 0.4, oy + 0.3], [ox + 0.45, oy + 0.3]  # on the table
        page.evaluate("v => draw(v)", off)
        table = page.evaluate(BOX, "#table .table-area")
        k = (table["x1"] - table["x0"]) / w
        to_px = lambda p: (table["x0"] + (p[0] - ox) * k, table["y0"] + (oy + h - p[1]) * k)
        for sel, true in ((".hand-real[data-user='u1']", u1["hand_real"]), (".hand-virtual[data-user='u1']", u1["hand_virtual"])):
            hand = page.locator(f"#table {sel}")
            assert "off-table" in hand.get_attribute("class") and hand.get_attribute("data-off-table") == "true"
            assert float(hand.get_attribute("data-x")) == pytest.approx(true[0])  # the true position is kept
            r = page.evaluate(BOX, f"#table {sel}")
            assert _inside(r, table), (sel, r, table)
            assert min(abs(r["x0"] - table["x0"]), abs(r["x1"] - table["x1"])) < 3  # at the edge it left by
        real = page.evaluate(BOX, "#table .hand-real[data-user='u1']")
        assert (real["y0"] + real["y1"]) / 2 == pytest.approx(to_px(u1["hand_real"])[1], abs=0.5)  # along the edge
        arrows = page.evaluate("""() => [...document.querySelectorAll("#table .off-table-arrow[data-user='u1']")]
                                   .map(a => { const r = a.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; })""")
        assert len(arrows) == 2
        centre = lambda r: np.array([(r["x0"] + r["x1"]) / 2, (r["y0"] + r["y1"]) / 2])
        for sel, true in ((".hand-real[data-user='u1']", u1["hand_real"]), (".hand-virtual[data-user='u1']", u1["hand_virtual"])):
            at = centre(page.evaluate(BOX, f"#table {sel}"))
            out = np.asarray(to_px(true)) - at  # from the marker to where the hand is
            # one arrow next to the marker points there
            assert any(np.dot(c - at, out) / (np.linalg.norm(c - at) * np.linalg.norm(out)) > 0.98
                       and np.linalg.norm(c - at) < 25 for c in (np.array([(a[0] + a[2]) / 2, (a[1] + a[3]) / 2]) for a in arrows)), sel
        assert any(a[0] < real["x0"] for a in arrows)  # the real hand's over the left edge
        assert page.locator("#table .off-table-label[data-user='u1']").text_content() == "u1 hands off table"
        for sel, true in ((".hand-real[data-user='u2']", u2["hand_real"]), (".hand-virtual[data-user='u2']", u2["hand_virtual"])):
            assert "off-table" not in page.locator(f"#table {sel}").get_attribute("class")
            r = page.evaluate(BOX, f"#table {sel}")
            assert ((r["x0"] + r["x1"]) / 2, (r["y0"] + r["y1"]) / 2) == pytest.approx(to_px(true), abs=0.5)
        assert page.locator("#table .off-table-label").count() == 1
        _assert_labels_apart(page, off)
        kinds |= set(page.evaluate(KINDS))

        # everything drawn is in the legend, the black ring (the chosen placement) by name
        assert {"chosen", "candidate", "off-table", "scale-bar", "label", "prop", "object"} <= kinds  # precondition
        legend = set(page.evaluate("() => [...document.querySelectorAll('#legend li')].map(li => li.dataset.kind)"))
        assert kinds <= legend, kinds - legend
        assert "black ring" in page.locator("#legend li[data-kind='chosen']").text_content()
        assert page.evaluate("getComputedStyle(document.querySelector('#table .chosen')).stroke") == "rgb(0, 0, 0)"
        assert not errors, errors  # no state above made the page's script fail
        browser.close()
