"""Decisions made apart (``Session.deferred``): handed out as jobs, applied when they come back if
they still hold, made again when they do not; the user's poses answered meanwhile on its warp;
the same decisions as made at once; a pending decision survives a restart."""

from __future__ import annotations

import numpy as np
import pytest

from pihr.server.scenes.scenario import generate
from pihr.server.session import Error, Grabbed, Offset, Pick, Place, Placed, Plan, Planning, Pose, ResetDone, Session
from pihr.server.session.snapshot import restore, snapshot
from tests.session.test_session import session, two_user_scene
from tests.support.outputs import of, one


def deferred(spec, method="cc1", **config) -> Session:
    s = session(spec, method, **config)
    s.deferred = True
    return s


def test_a_pick_is_handed_out_and_poses_are_answered_meanwhile_on_the_current_warp():
    s = deferred(two_user_scene(), "pihr", mode="free")
    job = one(s.handle(Pick("u1", 1.0, "V1")), Planning).job
    u1 = s.users["u1"]
    assert u1.pending is job and u1.plan is None and u1.phase == "idle"  # nothing applied yet
    before = u1.offset.copy()
    for i in range(3):  # the user's own poses while its decision is being made
        out = s.handle(Pose("u1", 1.1 + i, (1.4 - 0.1 * i, 0.3), seq=i + 1))
        assert np.array_equal(one(out, Offset).offset, before) and not of(out, Plan)
    assert one(s.handle(Pick("u1", 2.0, "V3")), Error).code == "planning"  # one decision at a time
    plan = one(s.complete(job, *job.compute()), Plan)
    assert u1.pending is None and u1.plan is plan.decision and s.held[plan.decision.prop] == "u1"
    assert np.allclose(u1.redirection.origin, u1.hand_real)  # the warp starts where the hand is now


def test_a_pick_whose_prop_was_taken_meanwhile_is_made_again():
    """R1 is every planner's choice for both users: u2's decision comes back after u1's took R1."""
    s = deferred(two_user_scene(), "cc1", mode="free")
    job1 = one(s.handle(Pick("u1", 1.0, "V1")), Planning).job
    job2 = one(s.handle(Pick("u2", 1.0, "V2")), Planning).job
    d1, d2 = job1.compute()[0], job2.compute()[0]
    assert d1.prop == d2.prop == 0  # both chose R1 on the same view
    one(s.complete(job1, d1, 1.0), Plan)
    again = one(s.complete(job2, d2, 1.0), Planning).job  # R1 is u1's now: made again
    assert again is not job2 and s.users["u2"].pending is again
    plan = one(s.complete(again, *again.compute()), Plan)
    assert plan.decision.prop == 1 and s.held == {0: "u1", 1: "u2"}


def test_a_placement_whose_spot_was_taken_meanwhile_is_made_again():
    s = deferred(two_user_scene(), "cc1", mode="free")
    job = one(s.handle(Pick("u1", 1.0, "V1")), Planning).job
    one(s.complete(job, *job.compute()), Plan)
    s.handle(Grabbed("u1", 2.0))
    job = one(s.handle(Place("u1", 3.0, (1.5, 1.5))), Planning).job
    decision, ms, fitted = job.compute()
    assert fitted
    # meanwhile R2 is moved (tracked) onto the spot chosen
    s.handle(Pose("u2", 3.5, (0.5, 0.2), seq=1, props={"R2": tuple(decision.location)}))
    assert np.allclose(s.scene.props[1], decision.location)
    again = one(s.complete(job, decision, ms, fitted), Planning).job
    plan = one(s.complete(again, *again.compute()), Plan)
    assert not np.allclose(plan.decision.location, decision.location)
    assert s._fits(s._view(s.users["u1"])[0], 0, plan.decision.location)  # noqa: SLF001


def test_a_failed_decision_is_the_users_error_and_it_may_ask_again():
    s = deferred(two_user_scene(), "cc1", mode="free")
    job = one(s.handle(Pick("u1", 1.0, "V1")), Planning).job
    assert one(s.abandon(job, "boom"), Error).code == "planning_failed"
    assert s.users["u1"].pending is None and s.users["u1"].phase == "idle"
    assert s.complete(job, *job.compute()) == []  # a late result of an abandoned job is dropped
    assert of(s.handle(Pick("u1", 2.0, "V1")), Planning)


@pytest.mark.parametrize("method", ["pihr", "lookahead2"])
def test_made_apart_the_script_gets_the_same_decisions_as_made_at_once(method):
    spec = generate("U", 3, 6)
    outs = {}
    for apart in (False, True):
        s = session(spec, method, mode="script")
        s.deferred = apart
        queue, plans = list(s.start(0.0)), []
        t = 0.0
        while queue and len(plans) < 8:
            o = queue.pop(0)
            if isinstance(o, Planning):
                queue += s.complete(o.job, *o.job.compute())
            elif isinstance(o, Plan):
                plans.append((o.user, o.phase, o.prop, tuple(np.round(o.physical_target, 9)), o.reset))
                t += 1.0
                if o.reset:  # the user touches its reset point, then grabs or puts down where the plan says
                    queue += s.handle(ResetDone(o.user, t))
                queue += s.handle(Grabbed(o.user, t) if o.phase == "pick" else Placed(o.user, t))
        outs[apart] = plans
    assert outs[True] == outs[False] and len(outs[True]) == 8


def test_a_decision_under_way_is_made_again_after_a_restart():
    spec = two_user_scene()
    s = deferred(spec, "pihr", mode="free")
    job = one(s.handle(Pick("u1", 1.0, "V1")), Planning).job
    data = snapshot(s)
    assert data["users"]["u1"]["pending"]["kind"] == "pick"
    fresh = deferred(spec, "pihr", mode="free")
    restore(fresh, data)
    assert fresh.users["u1"].pending is None and fresh.to_resume
    again = one(fresh.resume_pending(), Planning).job
    assert not fresh.to_resume and fresh.users["u1"].pending is again
    a, b = job.compute()[0], again.compute()[0]
    assert a.prop == b.prop and np.array_equal(a.location, b.location)


def test_the_sync_manager_hands_out_jobs_and_their_plans_come_back_as_frames_to_commit():
    import json

    from pihr.server.sync.manager import SyncManager
    spec = two_user_scene()
    tokens = {"u1": "token-of-u1-for-tests", "u2": "token-of-u2-for-tests"}
    sync = SyncManager(session(spec, "pihr", mode="free"), tokens)
    sync.plan_apart()
    sync.connect("c1", "10.0.0.1", 0.0)
    sync.receive("c1", json.dumps({"type": "hello", "protocol": "1.0", "user": "u1",
                                   "token": "token-of-u1-for-tests"}), 0.0)
    received = sync.receive("c1", json.dumps({"type": "pick", "object": "V1"}), 1.0)
    assert len(received.jobs) == 1 and not any(f.message.type == "plan" for f in received.frames)
    job = received.jobs[0]
    done = sync.complete(job, *job.compute(), now=2.0)
    assert [f.message.type for f in done.frames if f.message.type == "plan"] == ["plan"]
    assert done.record is not None and done.record.user == "u1" and done.record.message is None
    assert done.jobs == [] and sync.session.users["u1"].plan is not None
    # a restart while u2's pick is under way: ``resume`` hands the job out again
    from pihr.server.session.snapshot import restore, snapshot
    sync.connect("c2", "10.0.0.2", 3.0)
    sync.receive("c2", json.dumps({"type": "hello", "protocol": "1.0", "user": "u2", "token": tokens["u2"]}), 3.0)
    pending = sync.receive("c2", json.dumps({"type": "pick", "object": "V2"}), 3.0).jobs
    assert len(pending) == 1
    fresh = SyncManager(restore(session(spec, "pihr", mode="free"), snapshot(sync.session)), tokens)
    fresh.plan_apart()
    again = fresh.resume(4.0).jobs
    assert len(again) == 1 and (again[0].user, again[0].obj) == ("u2", pending[0].obj)
    done = fresh.complete(again[0], *again[0].compute(), now=5.0)
    assert [f.user for f in done.frames if f.message.type == "plan"] == ["u2"]
