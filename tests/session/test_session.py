"""The pure session state machine, driven by hand on small hand-made scenes with the real planners.

Events in (Pose, Pick, Place, Grabbed, Placed, ResetDone), messages out (Task, Plan, ResetPrompt,
ResetClear, Offset, MoveDone, StateChanged, SessionDone, Error). docs/design.md §3, §4, §8.
"""

from __future__ import annotations

import copy
from collections import deque

import numpy as np
import pytest

from pihr.server.engine import PRESETS, Table, gains, make_planner, needs_reset
from pihr.server.scenes.scenario import MoveSpec, ObjectSpec, PropSpec, SceneSpec, UserSpec
from pihr.server.session import (Error, Grabbed, MoveDone, Offset, Pick, Place, Placed, Plan, Pose, ResetClear,
                                 ResetDone, ResetPrompt, Session, SessionConfig, SessionDone, StateChanged, Task)
from tests.support.outputs import of, one

METHODS = ["pihr", "cc1", "cc2"]
T2 = PRESETS["T2"]
RESET = (1.95, 0.05)


def spec_of(props, objects, script=(), users=None, name="hand-made") -> SceneSpec:
    users = users or (UserSpec("u1", RESET, hand=(1.0, 0.2)),)
    return SceneSpec(name, Table((2.0, 2.0)), T2, tuple(users),
                     tuple(PropSpec(f"R{i + 1}", p) for i, p in enumerate(props)),
                     tuple(ObjectSpec(oid, pos, owner) for oid, pos, owner in objects),
                     tuple(MoveSpec(*m) for m in script))


def unwind_scene() -> SceneSpec:
    """One move whose pick and place both need a reset under every planner: the prop R1 is 0.9 m
    left of its object, and the target is left of the prop, so the place carries a 0.9 m offset
    into its reset."""
    return spec_of([(0.1, 1.0), (1.8, 1.8)],
                   [("V1", (1.0, 1.0), "u1"), ("V2", (1.7, 1.6), "u1")],
                   [("u1", "V1", (0.3, 1.0))])


def aligned_scene() -> SceneSpec:
    """R1 right under V1: a pick from anywhere is a plain reach (θ = 0, g = 1), no reset."""
    return spec_of([(0.5, 0.5), (1.5, 1.6)],
                   [("V1", (0.5, 0.5), "u1"), ("V2", (1.4, 1.5), "u1"), ("V3", (1.0, 1.8), "u1")],
                   [("u1", "V1", (0.6, 1.2))])


def script_scene() -> SceneSpec:
    """Four moves on a 3-prop / 5-object scene."""
    return spec_of([(0.3, 0.3), (1.6, 0.5), (1.0, 1.6)],
                   [("V1", (0.4, 0.5), "u1"), ("V2", (1.5, 0.4), "u1"), ("V3", (0.9, 1.5), "u1"),
                    ("V4", (0.2, 1.7), "u1"), ("V5", (1.8, 1.8), "u1")],
                   [("u1", "V1", (1.2, 1.0)), ("u1", "V4", (0.5, 0.9)), ("u1", "V2", (0.3, 0.2)),
                    ("u1", "V1", (1.7, 1.2))])


def two_user_scene(n_props: int = 2) -> SceneSpec:
    """R1 sits between u1's V1 and u2's V2, so every planner wants it for both; R2 is far."""
    props = [(1.0, 1.0), (0.2, 1.8)][:n_props]
    return spec_of(props,
                   [("V1", (0.9, 1.0), "u1"), ("V2", (1.1, 1.0), "u2"), ("V3", (1.6, 0.4), "u1"),
                    ("V4", (0.4, 0.4), "u2"), ("V5", (1.0, 1.8), None)],
                   users=(UserSpec("u1", RESET, rest_point=(1.5, 0.2), hand=(1.5, 0.2)),
                          UserSpec("u2", (0.05, 0.05), rest_point=(0.5, 0.2), hand=(0.5, 0.2))))


def session(spec, method="cc1", **config) -> Session:
    return Session(spec, make_planner(method, spec.thresholds), SessionConfig(**config))


class Hand:
    """Sends poses with increasing seq and checks each Offset answers it."""

    def __init__(self, s: Session, user: str = "u1") -> None:
        self.s, self.user, self.seq, self.t = s, user, 0, 0.0
        self.path = 0.0
        self.at = np.asarray(s.users[user].hand_real, dtype=float).copy()

    def pose(self, hand, props=None) -> tuple[list, Offset]:
        self.seq += 1
        self.t += 1.0
        hand = np.asarray(hand, dtype=float)
        self.path += float(np.linalg.norm(hand - self.at))
        self.at = hand.copy()
        out = self.s.handle(Pose(self.user, self.t, tuple(hand), self.seq, props))
        off = one(out, Offset)
        assert off.user == self.user and off.seq == self.seq
        assert np.allclose(off.virtual_hand, hand + off.offset, atol=1e-12, rtol=0)
        return out, off

    def send(self, event_type, *args) -> list:
        self.t += 1.0
        return self.s.handle(event_type(self.user, self.t, *args))


def snapshot(s: Session) -> dict:
    return {
        "props": s.scene.props.copy(), "objects": s.scene.objects.copy(), "held": dict(s.held),
        "removed": set(s.removed), "cursor": s.cursor, "n_interactions": len(s.interactions),
        "users": {uid: (u.phase, u.obj, u.prop, u.hand_real.copy(), u.hand_virtual.copy(),
                        copy.deepcopy(u.stats), u.move_distance, u.move_resets)
                  for uid, u in s.users.items()},
    }


def assert_same(a: dict, b: dict) -> None:
    assert np.array_equal(a["props"], b["props"]) and np.array_equal(a["objects"], b["objects"])
    assert a["held"] == b["held"] and a["removed"] == b["removed"] and a["cursor"] == b["cursor"]
    assert a["n_interactions"] == b["n_interactions"]
    for uid, ua in a["users"].items():
        ub = b["users"][uid]
        assert ua[:3] == ub[:3]
        assert np.array_equal(ua[3], ub[3]) and np.array_equal(ua[4], ub[4])
        assert ua[5:] == ub[5:]


def play(s: Session, hands: dict[str, Hand], first: list, *, detect: bool, check=None) -> list:
    """Follow every plan exactly: to the reset point if prompted, then to the physical target.
    Returns everything the session said. ``check(plan, hand, offset_at_target)`` runs per plan."""
    log = list(first)
    queue = deque(first)
    while queue:
        o = queue.popleft()
        if isinstance(o, MoveDone):  # back to the rest point, keeping the offset (script mode waits)
            u = s.users[o.user]
            if u.rest_point is not None:
                out, _ = hands[o.user].pose(u.rest_point - u.idle_offset)
                assert not of(out, Error), out
                log += out
                queue.extend(out)
            continue
        if not isinstance(o, Plan):
            continue
        h = hands[o.user]
        events = []
        if o.reset:
            out, _ = h.pose(o.reset_point)
            events += out
            if detect:
                assert of(out, ResetClear), "the pose on the reset point clears the reset"
            else:
                assert not of(out, ResetClear)
                events += h.send(ResetDone)
        out, off = h.pose(o.physical_target)
        events += out
        if check:
            check(o, h, off)
        if not detect:
            events += h.send(Grabbed) if o.phase == "pick" else h.send(Placed, None)
        assert not of(events, Error), events
        log += events
        queue.extend(events)
    return log


# --- script mode: tasks and plans -------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_script_mode_hands_out_task_and_pick_plan(method):
    spec = script_scene()
    s = session(spec, method)
    out = s.start(0.0)
    task = one(out, Task)
    assert (task.user, task.object, task.target, task.move) == ("u1", "V1", (1.2, 1.0), 0)
    plan = one(out, Plan)
    assert (plan.user, plan.phase, plan.object) == ("u1", "pick", "V1")
    p = s.prop_index[plan.prop]
    assert np.array_equal(plan.physical_target, s.scene.props[p])
    assert np.array_equal(plan.virtual_target, s.scene.objects[s.object_index["V1"]])
    assert np.array_equal(plan.origin_real, (1.0, 0.2)) and np.array_equal(plan.origin_virtual, (1.0, 0.2))
    theta, g = gains(plan.origin_real, plan.origin_virtual, plan.physical_target, plan.virtual_target)
    assert plan.reset == bool(needs_reset(theta, g, T2))
    assert bool(of(out, ResetPrompt)) == plan.reset
    assert s.held == {p: "u1"}
    assert of(out, StateChanged)


def test_free_mode_start_hands_out_nothing():
    assert session(script_scene(), mode="free").start(0.0) == []


def test_aligned_pick_needs_no_reset():
    s = session(aligned_scene(), "cc1")
    out = s.start(0.0)
    plan = one(out, Plan)
    assert plan.prop == "R1" and not plan.reset
    assert not of(out, ResetPrompt)
    assert s.users["u1"].phase == "reaching"


# --- resets -----------------------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_reset_prompt_unwinds_offset_and_clears_at_reset_point(method):
    s = session(unwind_scene(), method)
    h = Hand(s)
    out = s.start(0.0)
    plan = one(out, Plan)
    assert plan.reset
    prompt = one(out, ResetPrompt)
    assert np.array_equal(prompt.reset_point, RESET)
    assert s.users["u1"].phase == "reset_pick"
    # a pose on the prop before the reset is not a grab
    out, _ = h.pose(plan.physical_target)
    assert not of(out, StateChanged) and s.users["u1"].phase == "reset_pick"
    out, _ = h.pose(RESET)
    assert one(out, ResetClear).user == "u1"
    out, off = h.pose(plan.physical_target)
    assert np.allclose(off.virtual_hand, plan.virtual_target, atol=1e-12)
    place = one(out, Plan)
    assert place.phase == "place" and place.reset
    assert one(out, ResetPrompt).user == "u1"
    # carrying the prop to the reset point: the offset V1 − R1 = (0.9, 0) unwinds to zero,
    # linearly on a straight line (α = the fraction of the way)
    start = np.asarray(plan.physical_target)
    o0 = plan.virtual_target - plan.physical_target
    assert np.allclose(o0, (0.9, 0.0))
    norms = []
    for f in np.linspace(0.0, 1.0, 11):
        out, off = h.pose(start + f * (np.asarray(RESET) - start))
        assert np.allclose(off.offset, (1.0 - f) * o0, atol=1e-12)
        norms.append(np.linalg.norm(off.offset))
        assert bool(of(out, ResetClear)) == (f == 1.0)
    assert all(a > b for a, b in zip(norms, norms[1:]))
    assert norms[-1] == pytest.approx(0.0, abs=1e-12)


def test_reset_cleared_within_reset_radius_only():
    s = session(unwind_scene(), "cc1", reset_radius=0.05)
    h = Hand(s)
    s.start(0.0)
    out, _ = h.pose((RESET[0] - 0.06, RESET[1]))
    assert not of(out, ResetClear) and s.users["u1"].phase == "reset_pick"
    out, _ = h.pose((RESET[0] - 0.03, RESET[1] + 0.03))  # 4.2 cm
    assert of(out, ResetClear) and s.users["u1"].phase == "reaching"


@pytest.mark.parametrize("method", METHODS)
def test_redirection_after_reset_starts_from_the_reset_point(method):
    """Cleared 4 cm from the reset point, the redirection still runs from (reset, reset)."""
    s = session(unwind_scene(), method)
    h = Hand(s)
    plan = one(s.start(0.0), Plan)
    near = np.array([RESET[0] - 0.04, RESET[1]])
    out, _ = h.pose(near)
    assert of(out, ResetClear)
    _, off = h.pose(RESET)
    assert np.array_equal(off.offset, np.zeros(2))  # at the origin: the origin offset, zero
    mid = (np.asarray(RESET) + plan.physical_target) / 2
    _, off = h.pose(mid)  # halfway: α = 1/2
    assert np.allclose(off.offset, 0.5 * (plan.virtual_target - plan.physical_target), atol=1e-12)
    _, off = h.pose(plan.physical_target)
    assert np.allclose(off.virtual_hand, plan.virtual_target, atol=1e-12)


def test_reset_done_event_clears_it_and_duplicates_are_ignored():
    s = session(unwind_scene(), "cc1", detect_from_pose=False)
    h = Hand(s)
    plan = one(s.start(0.0), Plan)
    out, _ = h.pose(RESET)  # detection is off: the client must say so
    assert not of(out, ResetClear) and s.users["u1"].phase == "reset_pick"
    h.pose((1.7, 0.3))  # the client says "done" 35 cm away: the session takes its word
    assert h.send(ResetDone) == [ResetClear("u1")]
    assert s.users["u1"].phase == "reaching"
    before = snapshot(s)
    assert h.send(ResetDone) == []  # a duplicate
    assert_same(before, snapshot(s))
    _, off = h.pose(RESET)
    assert np.array_equal(off.offset, np.zeros(2))
    _, off = h.pose(plan.physical_target)
    assert np.allclose(off.virtual_hand, plan.virtual_target, atol=1e-12)


def test_events_out_of_phase_are_errors_that_change_nothing():
    s = session(unwind_scene(), "cc1", detect_from_pose=False)
    h = Hand(s)
    s.start(0.0)
    before = snapshot(s)
    assert one(h.send(Grabbed), Error).code == "not_reaching"  # still owes the reset
    assert one(h.send(Placed, None), Error).code == "not_carrying"
    assert_same(before, snapshot(s))


def test_reset_gains_from_the_reset_point_are_logged():
    s = session(unwind_scene(), "cc1", detect_from_pose=False)
    hands = {"u1": Hand(s)}
    play(s, hands, s.start(0.0), detect=False)
    assert len(s.interactions) == 2
    for i in s.interactions:
        assert i.needs_reset
        assert i.theta_from_reset is not None and i.gain_from_reset is not None
        assert np.isfinite(i.theta_from_reset) and i.gain_from_reset > 0.0  # one-sided: below 1 when shorter
        assert i.over_from_reset == bool(needs_reset(i.theta_from_reset, i.gain_from_reset, T2))


# --- offsets and the warp ---------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("detect", [True, False])
def test_warp_exact_at_both_ends_of_every_redirection(method, detect):
    s = session(script_scene(), method, detect_from_pose=detect)
    hands = {"u1": Hand(s)}
    seen = []
    first = s.start(0.0)
    log = []
    queue = deque(first)
    while queue:
        o = queue.popleft()
        log.append(o)
        if not isinstance(o, Plan):
            continue
        seen.append(o)
        h = hands[o.user]
        events = []
        if o.reset:
            out, _ = h.pose(o.reset_point)
            events += out if detect else out + h.send(ResetDone)
            origin_real, origin_virtual = np.asarray(o.reset_point), np.asarray(o.reset_point)
        else:
            origin_real, origin_virtual = o.origin_real, o.origin_virtual
            assert np.allclose(h.at, origin_real)
        _, off = h.pose(origin_real)
        assert np.allclose(off.virtual_hand, origin_virtual, atol=1e-12, rtol=0)
        mid = (origin_real + o.physical_target) / 2
        _, off = h.pose(mid)
        o0, o1 = origin_virtual - origin_real, o.virtual_target - o.physical_target
        assert np.allclose(off.offset, (o0 + o1) / 2, atol=1e-12)
        out, off = h.pose(o.physical_target)
        assert np.allclose(off.virtual_hand, o.virtual_target, atol=1e-12, rtol=0)
        events += out
        if not detect:
            events += h.send(Grabbed) if o.phase == "pick" else h.send(Placed, None)
        assert not of(events, Error), events
        queue.extend(events)
    assert len(seen) == 2 * len(s.spec.script)
    assert of(log, SessionDone) and s.done


def test_idle_offset_is_carried_between_moves():
    s = session(aligned_scene(), "cc1", mode="free", detect_from_pose=False)
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    h.pose(plan.physical_target)
    h.send(Grabbed)
    _, off = h.pose((0.7, 0.7))  # holding, no redirection: offset = V1 − R1 at the grab
    assert np.allclose(off.offset, s.scene.objects[0] - s.scene.props[0])
    place = one(h.send(Place, (1.4, 1.0)), Plan)
    h.pose(place.physical_target)
    one(h.send(Placed, None), MoveDone)
    for hand in [(0.2, 0.2), (1.9, 1.9)]:
        _, off = h.pose(hand)
        assert np.allclose(off.offset, place.virtual_target - place.physical_target, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_every_pose_gets_its_offset(seed):
    """Random poses through every phase: each Pose gets one Offset with its seq; virtual = hand + offset."""
    rng = np.random.default_rng(seed)
    s = session(script_scene(), "pihr", detect_from_pose=True)
    h = Hand(s)
    queue = deque(s.start(0.0))
    while queue:
        o = queue.popleft()
        if not isinstance(o, Plan):
            continue
        for _ in range(5):
            h.pose(rng.uniform(0.3, 1.7, 2))  # anywhere (never within reach of a detection)
        events = []
        if o.reset:
            events += h.pose(o.reset_point)[0]
        events += h.pose(o.physical_target)[0]
        queue.extend(events)
    assert s.done and h.seq > 4 * 5


def test_bad_pose_is_an_error_and_changes_nothing():
    s = session(script_scene(), "cc1")
    s.start(0.0)
    before = snapshot(s)
    out = s.handle(Pose("u1", 1.0, (float("nan"), 0.5), 7))
    assert one(out, Error).code == "bad_pose" and not of(out, Offset)
    assert_same(before, snapshot(s))


def test_unknown_user_is_an_error():
    s = session(script_scene(), "cc1")
    s.start(0.0)
    before = snapshot(s)
    assert one(s.handle(Pose("u9", 1.0, (0.5, 0.5), 1)), Error).code == "unknown_user"
    assert_same(before, snapshot(s))


# --- grab and place detection -----------------------------------------------------------------

def test_grab_detected_from_pose_within_grab_radius_only():
    s = session(aligned_scene(), "cc1", mode="free", grab_radius=0.02)
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    assert not plan.reset
    prop = np.asarray(plan.physical_target)
    out, _ = h.pose(prop + (0.021, 0.0))
    assert s.users["u1"].phase == "reaching" and not of(out, StateChanged)
    out, _ = h.pose(prop + (0.0, 0.019))
    assert s.users["u1"].phase == "holding" and of(out, StateChanged)
    assert h.send(Grabbed) == []  # the client's late duplicate is ignored
    assert s.users["u1"].phase == "holding"


def test_place_detected_from_pose_then_late_placed_ignored():
    s = session(aligned_scene(), "cc1", mode="free")
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    h.pose(plan.physical_target)
    place = one(h.send(Place, (1.2, 0.9)), Plan)
    assert place.phase == "place" and not place.reset
    loc = np.asarray(place.physical_target)
    out, _ = h.pose(loc + (0.03, 0.0))
    assert not of(out, MoveDone)
    out, _ = h.pose(loc + (0.01, 0.01))
    done = one(out, MoveDone)
    assert (done.object, done.prop, done.resets) == ("V1", "R1", 0)
    before = snapshot(s)
    assert h.send(Placed, None) == []
    assert_same(before, snapshot(s))
    # the prop stands where planned (the pose was 1.4 cm off: the plan's location is kept)
    assert np.array_equal(s.scene.props[0], loc)
    assert np.array_equal(s.scene.objects[0], (1.2, 0.9))
    assert s.held == {}


def test_grab_and_place_from_events_without_pose_detection():
    s = session(aligned_scene(), "cc1", mode="free", detect_from_pose=False)
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    out, _ = h.pose(plan.physical_target)
    assert s.users["u1"].phase == "reaching" and not of(out, StateChanged)
    assert of(h.send(Grabbed), StateChanged)
    assert h.send(Grabbed) == []
    place = one(h.send(Place, (1.2, 0.9)), Plan)
    out, _ = h.pose(place.physical_target)
    assert not of(out, MoveDone)
    one(h.send(Placed, None), MoveDone)
    assert h.send(Placed, None) == []


def test_script_mode_late_grabbed_after_pose_detection_is_ignored():
    s = session(aligned_scene(), "cc1")
    h = Hand(s)
    plan = one(s.start(0.0), Plan)
    out, _ = h.pose(plan.physical_target)
    assert one(out, Plan).phase == "place"
    assert h.send(Grabbed) == []


def test_script_mode_late_placed_after_pose_detection_is_ignored():
    spec = script_scene()
    s = session(spec, "cc1")
    h = Hand(s)
    queue = deque(s.start(0.0))
    while queue:
        o = queue.popleft()
        if isinstance(o, Plan):
            if o.reset:
                h.pose(o.reset_point)
            out, _ = h.pose(o.physical_target)
            if of(out, MoveDone):
                break
            queue.extend(out)
    assert s.cursor == 1
    assert h.send(Placed, None) == []


def test_client_placed_position_wins_over_the_plan():
    s = session(aligned_scene(), "pihr", mode="free", detect_from_pose=False)
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    p = s.prop_index[plan.prop]
    h.pose(plan.physical_target)
    h.send(Grabbed)
    place = one(h.send(Place, (1.2, 0.9)), Plan)
    real = np.asarray(place.physical_target) + (0.013, -0.021)
    h.pose(real)
    one(h.send(Placed, tuple(real)), MoveDone)
    assert np.array_equal(s.scene.props[p], real)
    assert np.array_equal(s.scene.objects[s.object_index["V1"]], place.virtual_target)
    _, off = h.pose(real)
    assert np.allclose(off.offset, place.virtual_target - real, atol=1e-12)


def test_placed_with_non_finite_position_is_refused():
    s = session(aligned_scene(), "cc1", mode="free", detect_from_pose=False)
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    h.pose(plan.physical_target)
    h.send(Grabbed)
    h.send(Place, (1.2, 0.9))
    before = snapshot(s)
    assert one(h.send(Placed, (float("inf"), 0.5)), Error).code == "bad_position"
    assert_same(before, snapshot(s))


# --- tracked props ----------------------------------------------------------------------------

def test_tracked_prop_positions_update_free_props_only():
    s = session(aligned_scene(), "cc1", mode="free", detect_from_pose=False)
    h = Hand(s)
    plan = one(h.send(Pick, "V1"), Plan)
    assert plan.prop == "R1"
    r1_before = s.scene.props[0].copy()
    out, _ = h.pose((0.8, 0.8), props={"R2": (1.45, 1.55), "R1": (0.9, 0.9), "R9": (0.1, 0.1)})
    assert np.array_equal(s.scene.props[1], (1.45, 1.55))  # nobody holds R2
    assert np.array_equal(s.scene.props[0], r1_before)  # R1 is being reached for
    assert of(out, StateChanged)
    out, _ = h.pose((0.8, 0.8), props={"R2": (1.45, 1.55)})  # no change, no broadcast
    assert not of(out, StateChanged)
    out, _ = h.pose((0.8, 0.8), props={"R2": (float("nan"), 1.0)})
    assert np.array_equal(s.scene.props[1], (1.45, 1.55)) and not of(out, StateChanged)
    # tracker jitter within the deadband leaves the scene (and everybody's screens) alone
    for dx in (0.003, -0.004, 0.0049):
        out, _ = h.pose((0.8, 0.8), props={"R2": (1.45 + dx, 1.55)})
        assert np.array_equal(s.scene.props[1], (1.45, 1.55)) and not of(out, StateChanged)
    out, _ = h.pose((0.8, 0.8), props={"R2": (1.45 + 0.0051, 1.55)})  # a real move
    assert np.array_equal(s.scene.props[1], (1.45 + 0.0051, 1.55)) and of(out, StateChanged)


def test_tracked_prop_position_is_used_by_the_next_plan():
    s = session(aligned_scene(), "cc1", mode="free")
    h = Hand(s)
    h.pose((1.0, 1.0), props={"R2": (1.9, 0.1)})
    plan = one(h.send(Pick, "V2"), Plan)  # V2 at (1.4, 1.5): R1 is now nearer than R2
    assert plan.prop == "R1"
    h2 = session(aligned_scene(), "cc1", mode="free")
    Hand(h2).pose((1.0, 1.0), props={"R2": (1.4, 1.4)})
    plan2 = one(h2.handle(Pick("u1", 2.0, "V2")), Plan)
    assert plan2.prop == "R2" and np.array_equal(plan2.physical_target, (1.4, 1.4))


# --- free mode --------------------------------------------------------------------------------

def test_free_mode_pick_and_place_work():
    s = session(two_user_scene(), "pihr", mode="free")
    h = Hand(s)
    out = h.send(Pick, "V3")
    assert not of(out, Task)
    plan = one(out, Plan)
    assert (plan.phase, plan.object) == ("pick", "V3")
    if plan.reset:
        h.pose(plan.reset_point)
    out, _ = h.pose(plan.physical_target)
    assert s.users["u1"].phase == "holding" and not of(out, Plan)  # free mode waits for Place
    place = one(h.send(Place, (1.2, 0.5)), Plan)
    assert place.phase == "place" and np.array_equal(place.virtual_target, (1.2, 0.5))
    if place.reset:
        h.pose(place.reset_point)
    out, _ = h.pose(place.physical_target)
    done = one(out, MoveDone)
    assert done.move == -1 and done.object == "V3"
    assert s.users["u1"].phase == "idle" and s.held == {}
    assert np.array_equal(s.scene.objects[s.object_index["V3"]], (1.2, 0.5))


@pytest.mark.parametrize("method", METHODS)
def test_picking_another_users_object_is_refused(method):
    s = session(two_user_scene(), method, mode="free")
    before = snapshot(s)
    err = one(s.handle(Pick("u1", 1.0, "V2")), Error)
    assert err.code == "not_owner" and err.user == "u1"
    assert_same(before, snapshot(s))


def test_pick_while_busy_is_refused():
    s = session(two_user_scene(), "cc1", mode="free")
    one(s.handle(Pick("u1", 1.0, "V1")), Plan)
    before = snapshot(s)
    assert one(s.handle(Pick("u1", 2.0, "V3")), Error).code == "busy"
    assert_same(before, snapshot(s))


def test_picking_an_object_someone_is_moving_is_refused():
    s = session(two_user_scene(), "cc1", mode="free")
    one(s.handle(Pick("u1", 1.0, "V5")), Plan)  # unowned
    before = snapshot(s)
    assert one(s.handle(Pick("u2", 2.0, "V5")), Error).code == "object_busy"
    assert_same(before, snapshot(s))


@pytest.mark.parametrize("target", [(2.5, 1.0), (1.0, -0.3), (0.02, 1.0), (1.0, 1.97)])
def test_place_off_the_table_is_refused(target):
    s = session(two_user_scene(), "cc1", mode="free", detect_from_pose=False)
    h = Hand(s)
    plan = one(h.send(Pick, "V3"), Plan)
    if plan.reset:
        h.send(ResetDone)
    h.pose(plan.physical_target)
    h.send(Grabbed)
    before = snapshot(s)
    assert one(h.send(Place, target), Error).code == "off_table"
    assert_same(before, snapshot(s))
    assert one(h.send(Place, (1.0, 1.4)), Plan).phase == "place"  # still holding, can place


def test_free_mode_other_refusals_change_nothing():
    s = session(two_user_scene(), "cc1", mode="free")
    before = snapshot(s)
    assert one(s.handle(Place("u1", 1.0, (1.0, 1.0))), Error).code == "not_holding"
    assert one(s.handle(Pick("u1", 1.0, "V99")), Error).code == "unknown_object"
    assert one(s.handle(Pick("u9", 1.0, "V1")), Error).code == "unknown_user"
    assert_same(before, snapshot(s))


def test_pick_and_place_refused_in_script_mode():
    s = session(script_scene(), "cc1")
    s.start(0.0)
    before = snapshot(s)
    assert one(s.handle(Pick("u1", 1.0, "V2")), Error).code == "script_mode"
    assert one(s.handle(Place("u1", 1.0, (1.0, 1.0))), Error).code == "script_mode"
    assert_same(before, snapshot(s))


# --- several users ----------------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_a_prop_held_by_another_user_is_never_offered(method):
    s = session(two_user_scene(), method, mode="free")
    p1 = one(s.handle(Pick("u1", 1.0, "V1")), Plan)
    p2 = one(s.handle(Pick("u2", 1.0, "V2")), Plan)
    assert p1.prop == "R1"  # the prop right between them
    assert p2.prop != p1.prop
    if p2.decision.candidate_props is not None:
        assert s.prop_index[p1.prop] not in set(p2.decision.candidate_props.tolist())
    assert s.held == {s.prop_index[p1.prop]: "u1", s.prop_index[p2.prop]: "u2"}


def test_no_free_prop_is_an_error_until_it_is_put_down():
    s = session(two_user_scene(n_props=1), "pihr", mode="free", detect_from_pose=False)
    h1, h2 = Hand(s, "u1"), Hand(s, "u2")
    plan = one(h1.send(Pick, "V1"), Plan)
    before = snapshot(s)
    assert one(h2.send(Pick, "V2"), Error).code == "no_free_prop"
    assert_same(before, snapshot(s))
    if plan.reset:
        h1.send(ResetDone)
    h1.pose(plan.physical_target)
    h1.send(Grabbed)
    place = one(h1.send(Place, (1.4, 1.4)), Plan)
    if place.reset:
        h1.send(ResetDone)
    h1.pose(place.physical_target)
    one(h1.send(Placed, None), MoveDone)
    assert one(h2.send(Pick, "V2"), Plan).prop == "R1"


def test_two_users_script_alternates_and_offers_held_props_to_nobody():
    spec = two_user_scene(n_props=2)
    spec = spec.with_script([MoveSpec("u1", "V1", (0.7, 1.3)), MoveSpec("u2", "V2", (1.3, 0.7)),
                             MoveSpec("u1", "V3", (1.7, 1.0)), MoveSpec("u2", "V4", (0.6, 0.8))])
    s = session(spec, "pihr", strategy="ownership", detect_from_pose=False)
    hands = {"u1": Hand(s, "u1"), "u2": Hand(s, "u2")}
    log = play(s, hands, s.start(0.0), detect=False)
    tasks = of(log, Task)
    assert [t.user for t in tasks] == ["u1", "u2", "u1", "u2"]
    assert [d.user for d in of(log, MoveDone)] == ["u1", "u2", "u1", "u2"]
    m = s.metrics()
    assert m["users"]["u1"]["moves"] == 2 and m["users"]["u2"]["moves"] == 2
    assert m["redirections"] == 8


# --- metrics ----------------------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("detect", [True, False])
def test_metrics_match_the_interactions(method, detect):
    spec = script_scene()
    s = session(spec, method, detect_from_pose=detect)
    hands = {"u1": Hand(s)}
    log = play(s, hands, s.start(0.0), detect=detect)
    plans = of(log, Plan)
    dones = of(log, MoveDone)
    moves = len(spec.script)
    m = s.metrics()
    assert m["moves"] == moves == len(dones)
    assert m["redirections"] == 2 * moves == len(plans) == len(s.interactions)
    resets = sum(p.reset for p in plans)
    assert m["resets"] == resets == sum(i.needs_reset for i in s.interactions) == sum(d.resets for d in dones)
    assert len(of(log, ResetPrompt)) == resets == len(of(log, ResetClear))
    assert m["reset_rate"] == pytest.approx(resets / (2 * moves))
    assert 0 < m["hand_distance_per_move_m"]
    assert m["hand_distance_per_move_m"] == pytest.approx(hands["u1"].path / moves, rel=1e-9)
    assert sum(d.distance for d in dones) == pytest.approx(hands["u1"].path, rel=1e-9)
    assert m["hand_distance_per_redirection_m"] == pytest.approx(hands["u1"].path / (2 * moves), rel=1e-9)
    assert [d.move for d in dones] == list(range(moves))
    assert [(i.phase, i.object) for i in s.interactions] == \
        [(ph, mv.object) for mv in spec.script for ph in ("pick", "place")]
    assert [(i.prop, i.needs_reset) for i in s.interactions] == [(p.prop, p.reset) for p in plans]
    # each move's virtual object ends on its target, its prop where the place plan put it
    for mv, place in zip(spec.script, [p for p in plans if p.phase == "place"]):
        assert np.array_equal(place.virtual_target, mv.target)
    final = {}
    for mv in spec.script:
        final[mv.object] = mv.target
    for oid, target in final.items():
        assert np.array_equal(s.scene.objects[s.object_index[oid]], target)
    assert m["completion_time_s"] == pytest.approx(hands["u1"].t - 0.0)
    assert of(log, SessionDone) and s.done


def test_distance_counts_only_during_moves_in_free_mode():
    s = session(aligned_scene(), "cc1", mode="free", detect_from_pose=False)
    h = Hand(s)
    h.pose((1.9, 1.9))  # idle wandering: not part of any move
    h.pose((0.1, 1.9))
    start = h.path
    plan = one(h.send(Pick, "V1"), Plan)
    h.pose(plan.physical_target)
    h.send(Grabbed)
    place = one(h.send(Place, (1.2, 0.9)), Plan)
    h.pose(place.physical_target)
    done = one(h.send(Placed, None), MoveDone)
    moved = h.path - start
    h.pose((1.9, 1.9))  # idle again
    assert done.distance == pytest.approx(moved, rel=1e-12)
    assert s.metrics()["hand_distance_per_move_m"] == pytest.approx(moved, rel=1e-12)


def test_captured_object_leaves_the_board_after_its_move():
    spec = script_scene()
    spec = SceneSpec(spec.name, spec.table, spec.thresholds, spec.users, spec.props, spec.objects,
                     spec.script, captures=((0, "V5"),))
    s = session(spec, "pihr", detect_from_pose=False)
    hands = {"u1": Hand(s)}
    queue = deque(s.start(0.0))
    while queue and s.cursor == 0:
        o = queue.popleft()
        if isinstance(o, Plan):
            if o.reset:
                hands["u1"].send(ResetDone)
            hands["u1"].pose(o.physical_target)
            queue.extend(hands["u1"].send(Grabbed) if o.phase == "pick" else hands["u1"].send(Placed, None))
    assert s.cursor == 1
    assert s.removed == {s.object_index["V5"]}
    view, kept = s._view()  # the engine no longer sees it
    assert s.object_index["V5"] not in kept and view.n_objects == len(spec.objects) - 1
    assert "V5" not in view.object_ids
