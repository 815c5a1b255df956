"""The session's transition table: every row the machine takes, and a request in the wrong phase
refused by it with the error clients were always sent."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from pihr.protocol import Phase
from pihr.server.engine import PRESETS, Table, make_planner
from pihr.server.scenes.scenario import MoveSpec, ObjectSpec, PropSpec, SceneSpec, UserSpec
from pihr.server.session import (Error, Grabbed, MoveDone, Pick, Place, Placed, Plan, Pose, ResetDone, Session,
                                 SessionConfig)
from pihr.server.session.machine import REFUSALS, TRANSITIONS, Trigger, allowed
from tests.support.outputs import of, one

T2 = PRESETS["T2"]
RESET = (1.95, 0.05)



def spec_of(props, objects, script, rest_point=None) -> SceneSpec:
    user = UserSpec("u1", RESET, rest_point=rest_point, hand=rest_point or (1.0, 0.2))
    return SceneSpec("transitions", Table((2.0, 2.0)), T2, (user,),
                     tuple(PropSpec(f"R{i + 1}", p) for i, p in enumerate(props)),
                     tuple(ObjectSpec(oid, pos, "u1") for oid, pos in objects),
                     tuple(MoveSpec(*m) for m in script))


def resets_scene(rest_point=None) -> SceneSpec:
    """One move whose pick and place both need a reset under the paper's planners (the prop 0.9 m
    left of its object; the target left of the prop)."""
    return spec_of([(0.1, 1.0), (1.8, 1.8)], [("V1", (1.0, 1.0)), ("V2", (1.7, 1.6))],
                   [("u1", "V1", (0.3, 1.0))], rest_point)


def plain_scene(rest_point=None) -> SceneSpec:
    """One move with no reset: the prop right under its object, the target a short reach away."""
    return spec_of([(0.5, 0.5), (1.5, 1.6)], [("V1", (0.5, 0.5)), ("V2", (1.4, 1.5))],
                   [("u1", "V1", (0.55, 0.55))], rest_point)


def recorded(monkeypatch) -> list[tuple[Phase, Trigger, Phase]]:
    """Every (phase, trigger, next phase) the session takes from now on."""
    rows: list = []
    advance = Session._advance

    def spy(user, trigger):
        before = user.phase
        advance(user, trigger)
        rows.append((before, trigger, user.phase))
    monkeypatch.setattr(Session, "_advance", staticmethod(spy))
    return rows


def play(s: Session, detect: bool) -> None:
    """Follow the script's plans exactly (events said by the client, or seen from the pose)."""
    t = 0.0
    queue = deque(s.start(t))
    while queue:
        o = queue.popleft()
        t += 1.0
        out = []
        if isinstance(o, MoveDone) and s.users[o.user].rest_point is not None:
            u = s.users[o.user]
            out = s.handle(Pose(o.user, t, tuple(u.rest_point - u.idle_offset)))
        elif isinstance(o, Plan):
            if o.reset:
                out += s.handle(Pose(o.user, t, tuple(o.reset_point)))
                out += [] if detect else s.handle(ResetDone(o.user, t))
            out += s.handle(Pose(o.user, t, tuple(o.physical_target)))
            if not detect:
                out += s.handle(Grabbed(o.user, t) if o.phase == "pick" else Placed(o.user, t))
        assert not of(out, Error), out
        queue.extend(out)
    assert s.done


def test_the_table_moves_between_phases_by_triggers():
    assert all(isinstance(p, Phase) and isinstance(t, Trigger) and isinstance(n, Phase) and n != p
               for (p, t), n in TRANSITIONS.items())
    # from each phase, one way on per trigger; a reset phase is entered only by a plan that needs one
    assert all(n.is_reset == t.name.endswith("_RESET") for (p, t), n in TRANSITIONS.items())


def test_plan_rows_agree_with_the_protocols_mapping():
    for plan in ("pick", "place"):
        for source in (p for p in Phase if allowed(p, Trigger.plan(plan, False))):
            assert TRANSITIONS[source, Trigger.plan(plan, False)] == Phase.warp_for(plan)
            assert TRANSITIONS[source, Trigger.plan(plan, True)] == Phase.reset_for(plan)
        assert TRANSITIONS[Phase.reset_for(plan), Trigger.RESET_DONE] == Phase.warp_for(plan)


def test_every_phase_is_reached_and_left():
    sources = {p for p, _ in TRANSITIONS}
    targets = set(TRANSITIONS.values())
    assert sources == targets == set(Phase)


@pytest.mark.parametrize("method", ["pihr", "cc1", "cc2"])
@pytest.mark.parametrize("detect", [False, True], ids=["events", "poses"])
def test_every_row_is_taken_and_nothing_else(monkeypatch, method, detect):
    rows = recorded(monkeypatch)
    for scene in (resets_scene(), plain_scene(), resets_scene((1.0, 0.2)), plain_scene((1.0, 0.2))):
        s = Session(scene, make_planner(method, T2), SessionConfig(detect_from_pose=detect))
        before = len(rows)
        play(s, detect)
        phases = [r[0] for r in rows[before:]] + [rows[-1][2]]
        assert phases[0] == phases[-1] == Phase.IDLE
        assert all(a[2] == b[0] for a, b in zip(rows[before:], rows[before + 1:]))  # one chain, no jumps
    assert all(TRANSITIONS[p, trig] == n for p, trig, n in rows)
    assert {(p, trig) for p, trig, _ in rows} == set(TRANSITIONS)


# --- refused, by the table's rule, with today's errors ---------------------------------------

def free(phase: Phase, rest_point=None) -> Session:
    """A free-mode session (nothing planned by itself) with u1 brought to ``phase``."""
    s = Session(resets_scene(rest_point), make_planner("cc1", T2), SessionConfig(mode="free", detect_from_pose=False))
    steps = {Phase.IDLE: [], Phase.RESET_PICK: [Pick("u1", 1.0, "V1")],
             Phase.REACHING: [Pick("u1", 1.0, "V1"), ResetDone("u1", 2.0)],
             Phase.HOLDING: [Pick("u1", 1.0, "V1"), ResetDone("u1", 2.0), Grabbed("u1", 3.0)],
             Phase.RESET_PLACE: [Pick("u1", 1.0, "V1"), ResetDone("u1", 2.0), Grabbed("u1", 3.0),
                                 Place("u1", 4.0, (0.3, 1.0))]}
    steps[Phase.CARRYING] = steps[Phase.RESET_PLACE] + [ResetDone("u1", 5.0)]
    for ev in steps[phase]:
        assert not of(s.handle(ev), Error)
    assert s.users["u1"].phase == phase
    return s


REQUESTS = {Trigger.PLAN_PICK: lambda: Pick("u1", 9.0, "V1"), Trigger.PLAN_PLACE: lambda: Place("u1", 9.0, (1.0, 1.5)),
            Trigger.GRABBED: lambda: Grabbed("u1", 9.0), Trigger.PLACED: lambda: Placed("u1", 9.0)}
"""A client's request, by the row it asks for."""

WORDS = {Trigger.PLAN_PICK: "idle", Trigger.PLAN_PLACE: "holding", Trigger.GRABBED: "reaching a prop",
         Trigger.PLACED: "carrying a prop"}
CODES = {Trigger.PLAN_PICK: "busy", Trigger.PLAN_PLACE: "not_holding", Trigger.GRABBED: "not_reaching",
         Trigger.PLACED: "not_carrying"}
IGNORED = {(Phase.HOLDING, Trigger.GRABBED), (Phase.IDLE, Trigger.PLACED)}
"""The late duplicate of a grab or a placement already done: ignored, not refused."""

WRONG = [(phase, trig) for phase in Phase if phase != Phase.RETURNING for trig in REQUESTS
         if not allowed(phase, trig) and (phase, trig) not in IGNORED]


def test_the_refusals_are_todays_codes():
    assert {t: code for t, (code, _) in REFUSALS.items()} == CODES
    assert {t: words for t, (_, words) in REFUSALS.items()} == WORDS


@pytest.mark.parametrize("phase,trigger", WRONG, ids=[f"{p}-{t}" for p, t in WRONG])
def test_a_request_in_the_wrong_phase_is_refused_and_changes_nothing(phase, trigger):
    s = free(phase)
    u = s.users["u1"]
    plan, held, n = u.plan, dict(s.held), len(s.interactions)
    err = one(s.handle(REQUESTS[trigger]()), Error)
    assert (err.user, err.code, err.message) == ("u1", CODES[trigger], f"user u1 is {phase.value}, not {WORDS[trigger]}")
    assert u.phase == phase and u.plan is plan and s.held == held and len(s.interactions) == n


@pytest.mark.parametrize("phase,trigger", sorted(IGNORED))
def test_the_late_duplicate_of_a_detection_is_ignored(phase, trigger):
    s = free(phase)
    assert s.handle(REQUESTS[trigger]()) == [] and s.users["u1"].phase == phase


@pytest.mark.parametrize("phase", [p for p in Phase if not p.is_reset and p != Phase.RETURNING])
def test_reset_done_outside_a_reset_is_ignored(phase):
    s = free(phase)
    assert s.handle(ResetDone("u1", 9.0)) == [] and s.users["u1"].phase == phase


def test_returning_has_no_pick_until_the_rest_point():
    """Script mode: the next task waits for the rest point; a pick asked for meanwhile is refused."""
    s = Session(plain_scene((1.0, 0.2)), make_planner("cc1", T2), SessionConfig(detect_from_pose=False))
    plan = one(s.start(0.0), Plan)
    s.handle(Pose("u1", 1.0, tuple(plan.physical_target)))
    place = one(s.handle(Grabbed("u1", 2.0)), Plan)
    s.handle(Pose("u1", 3.0, tuple(place.physical_target)))
    s.handle(Placed("u1", 4.0))
    u = s.users["u1"]
    assert u.phase == Phase.RETURNING and not allowed(u.phase, Trigger.PLAN_PICK)
    err = one(s._plan_pick(u, 1, 5.0, move=None), Error)
    assert (err.code, err.message) == ("busy", "user u1 is returning, not idle")
    assert u.phase == Phase.RETURNING
    s.handle(Pose("u1", 6.0, tuple(np.asarray(u.rest_point) - u.idle_offset)))
    assert u.phase == Phase.IDLE and s.done
