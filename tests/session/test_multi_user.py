"""Several users sharing the props (docs/design.md §8, §9; the paper's §3.4 and §5): three users, props
held by another user, ownership, determinism, the chess scene, the generated two-user study and
its CLI.
"""

from __future__ import annotations

import copy
import io
import json
from contextlib import redirect_stdout

import numpy as np
import pytest

from pihr.server.cli import main
from pihr.server.engine import PRESETS, Table, make_planner, object_weights
from pihr.server.engine.strategies import STRATEGIES, WeightedParams
from pihr.server.scenes.scenario import ObjectSpec, PropSpec, SceneSpec, UserSpec, generate, generate_script
from pihr.server.scenes.scene_file import load_scene
from pihr.server.session import (Error, Grabbed, MoveDone, Pick, Place, Placed, Plan, Pose, ResetDone, Session,
                                 SessionConfig, Task)
from pihr.server.study.simulator import runner as runner_module
from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many, run_one
from tests.support import REPO
from tests.support.outputs import of, one

T2 = PRESETS["T2"]
CHESS = REPO / "config" / "scenes" / "chess.toml"
PARAMS = WeightedParams(w1=0.6, w2=0.15, w3=1.4)
"""Explicit weighted parameters (not the defaults, which a sweep may change)."""

CONDITIONS = [("pihr", s) for s in STRATEGIES] + [("cc1", "equivalent"), ("cc2", "equivalent")]


def config(method, strategy) -> RunConfig:
    return RunConfig(method=method, strategy=strategy, weighted=PARAMS, named_strategy=True)


def condition_id(c) -> str:
    return c[0] if c[0] != "pihr" else f"pihr/{c[1]}"


def snapshot(s: Session) -> dict:
    return {"props": s.scene.props.copy(), "objects": s.scene.objects.copy(), "held": dict(s.held),
            "removed": set(s.removed), "cursor": s.cursor, "interactions": len(s.interactions),
            "users": {uid: (u.phase, u.obj, u.prop, u.hand_real.copy(), u.hand_virtual.copy(),
                            copy.deepcopy(u.stats)) for uid, u in s.users.items()}}


def assert_same(a: dict, b: dict) -> None:
    assert np.array_equal(a["props"], b["props"]) and np.array_equal(a["objects"], b["objects"])
    assert (a["held"], a["removed"], a["cursor"], a["interactions"]) == \
        (b["held"], b["removed"], b["cursor"], b["interactions"])
    for uid, ua in a["users"].items():
        ub = b["users"][uid]
        assert ua[:3] == ub[:3] and ua[5] == ub[5]
        assert np.array_equal(ua[3], ub[3]) and np.array_equal(ua[4], ub[4])


def without_timing(run: dict) -> dict:
    run = dict(run)
    run.pop("decision_ms")
    return run


def check_run(spec: SceneSpec, run: dict) -> None:
    """A finished scripted run: every move done, two redirections each, in script order, by the
    moving user on that user's own object; resets add up per user and overall."""
    script = spec.script
    owner = {o.id: o.owner for o in spec.objects}
    decisions = run["decisions"]
    assert run["moves"] == len(script) and run["redirections"] == 2 * len(script) == len(decisions)
    resets = {u.id: 0 for u in spec.users}
    for k, move in enumerate(script):
        pick, place = decisions[2 * k], decisions[2 * k + 1]
        assert (pick[0], place[0]) == ("pick", "place")
        assert pick[1] == place[1] == move.object and pick[2] == place[2]
        assert owner[move.object] in (None, move.user)
        resets[move.user] += pick[3] + place[3]
    assert run["resets"] == sum(d[3] for d in decisions) == sum(resets.values())
    assert set(run["users"]) == {u.id for u in spec.users}
    for uid, m in run["users"].items():
        n = sum(1 for mv in script if mv.user == uid)
        assert m["moves"] == n and m["redirections"] == 2 * n
        assert m["resets"] == resets[uid] <= m["redirections"]
        assert m["reset_rate"] == pytest.approx(m["resets"] / m["redirections"] if n else 0.0)
        assert m["hand_distance_per_move_m"] > 0.0
    assert run["reset_rate"] == pytest.approx(run["resets"] / run["redirections"])


# --- three users ------------------------------------------------------------------------------

def three_user_spec(moves: int = 4, seed: int = 3) -> SceneSpec:
    users = (UserSpec("u1", (1.95, 0.05), rest_point=(1.0, 0.1)),
             UserSpec("u2", (0.05, 1.95), rest_point=(1.0, 1.9)),
             UserSpec("u3", (0.05, 0.05), rest_point=(0.1, 1.0)))
    props = [(0.4, 0.4), (1.6, 0.5), (1.0, 1.0), (0.5, 1.5), (1.5, 1.6)]
    objects = [("A1", (0.3, 0.7), "u1"), ("A2", (1.3, 0.3), "u1"), ("A3", (1.8, 1.2), "u1"),
               ("B1", (0.7, 1.8), "u2"), ("B2", (1.2, 1.4), "u2"), ("B3", (1.7, 1.8), "u2"),
               ("C1", (0.2, 1.2), "u3"), ("C2", (0.7, 0.2), "u3"), ("C3", (0.8, 1.0), "u3")]
    spec = SceneSpec("three-users", Table((2.0, 2.0)), T2, users,
                     tuple(PropSpec(f"R{i + 1}", p) for i, p in enumerate(props)),
                     tuple(ObjectSpec(*o) for o in objects))
    return spec.with_script(generate_script(spec, seed, moves))


def test_three_user_script_alternates_and_keeps_to_own_objects():
    spec = three_user_spec()
    assert [m.user for m in spec.script] == ["u1", "u2", "u3"] * 4
    owner = {o.id: o.owner for o in spec.objects}
    assert all(owner[m.object] == m.user for m in spec.script)


@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_three_users_run_to_the_end(condition):
    spec = three_user_spec()
    run = run_one(spec, config(*condition), 3)
    assert run["method"] == condition_id(condition)
    check_run(spec, run)
    assert set(run["users"]) == {"u1", "u2", "u3"}


# --- a prop held by another user --------------------------------------------------------------

def held_spec() -> SceneSpec:
    """R1 sits between u1's V1 and u2's V2 (and near u3's V3): every planner wants it for each;
    R2 is far. Three users, so that all props can be taken while a third one asks."""
    users = (UserSpec("u1", (1.95, 0.05), hand=(1.0, 0.2)), UserSpec("u2", (0.05, 1.95), hand=(1.0, 1.8)),
             UserSpec("u3", (0.05, 0.05), hand=(0.2, 1.0)))
    objects = [("V1", (0.9, 1.0), "u1"), ("V2", (1.1, 1.0), "u2"), ("V3", (1.0, 1.1), "u3"),
               ("V4", (1.6, 0.4), "u1"), ("V5", (0.4, 1.6), "u2"), ("V6", (0.4, 0.4), "u3")]
    return SceneSpec("held", Table((2.0, 2.0)), T2, users,
                     (PropSpec("R1", (1.0, 1.0)), PropSpec("R2", (0.2, 1.8))),
                     tuple(ObjectSpec(*o) for o in objects))


def session(spec, method="pihr", strategy="equivalent", **kw) -> Session:
    return Session(spec, make_planner(method, spec.thresholds),
                   SessionConfig(strategy=strategy, mode="free", detect_from_pose=False, weighted=PARAMS, **kw))


def take(s: Session, user: str, obj: str, grab: bool) -> Plan:
    plan = one(s.handle(Pick(user, 1.0, obj)), Plan)
    if grab:
        if plan.reset:
            s.handle(ResetDone(user, 2.0))
        assert not of(s.handle(Grabbed(user, 3.0)), Error)
        assert s.users[user].phase == "holding"
    return plan


@pytest.mark.parametrize("grab", [False, True], ids=["reaching", "holding"])
@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_a_prop_held_by_another_user_is_never_offered(condition, grab):
    s = session(held_spec(), *condition)
    alone = session(held_spec(), *condition)
    assert one(alone.handle(Pick("u2", 1.0, "V2")), Plan).prop == "R1"  # u2's choice, R1 free
    p1 = take(s, "u1", "V1", grab)
    assert p1.prop == "R1"
    p2 = one(s.handle(Pick("u2", 1.0, "V2")), Plan)
    assert p2.prop == "R2"
    cands = p2.decision.candidate_props
    if cands is not None:  # PIHR reports its candidates
        assert 0 not in set(np.asarray(cands).tolist())
    assert s.held == {0: "u1", 1: "u2"}


@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_no_free_prop_refuses_the_pick_and_changes_nothing(condition):
    s = session(held_spec(), *condition)
    take(s, "u1", "V1", grab=True)
    take(s, "u2", "V2", grab=False)
    before = snapshot(s)
    out = s.handle(Pick("u3", 4.0, "V3"))
    assert one(out, Error).code == "no_free_prop" and not of(out, Plan)
    assert_same(before, snapshot(s))
    assert s.users["u3"].phase == "idle"


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_a_prop_put_down_is_offered_again(strategy):
    s = session(held_spec(), "pihr", strategy)
    take(s, "u1", "V1", grab=True)
    place = one(s.handle(Place("u1", 4.0, (0.9, 1.2))), Plan)
    if place.reset:
        s.handle(ResetDone("u1", 5.0))
    assert of(s.handle(Placed("u1", 6.0)), MoveDone)
    assert s.held == {}
    p2 = one(s.handle(Pick("u2", 7.0, "V2")), Plan)
    assert 0 in set(np.asarray(p2.decision.candidate_props).tolist())


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_weights_of_a_decision_see_every_users_real_and_virtual_hands(strategy):
    """u2 holds a prop (real hand on the prop, virtual hand on its object: an offset); u1's pick
    is planned with this strategy's weights, the weighted ones from both users' current
    (real, virtual) hands, evaluated here at several R."""
    spec = generate("two-user", 0, 1)
    log: list = []

    class Recorder:
        def __init__(self, inner):
            self.inner, self.name, self.settings = inner, inner.name, inner.settings
            self.uses_upcoming, self.horizon = inner.uses_upcoming, inner.horizon

        def select(self, scene, obj, *a, weights=None, **kw):
            log.append(weights)
            return self.inner.select(scene, obj, *a, weights=weights, **kw)

    s = Session(spec, Recorder(make_planner("pihr", spec.thresholds)),
                SessionConfig(strategy=strategy, mode="free", detect_from_pose=False, weighted=PARAMS))
    mine = [o.id for o in spec.objects if o.owner == "u2"]
    far = max(mine, key=lambda oid: min(np.linalg.norm(np.subtract(p.position, s.scene.objects[s.object_index[oid]]))
                                        for p in spec.props))  # the one farthest from any prop
    take(s, "u2", far, grab=True)
    u2 = s.users["u2"]
    assert np.linalg.norm(u2.hand_virtual - u2.hand_real) > 0.05
    one(s.handle(Pick("u1", 5.0, next(o.id for o in spec.objects if o.owner == "u1"))), Plan)
    weights = log[-1]
    owners = [o.owner for o in spec.objects]
    hands = {uid: (u.hand_real.copy(), u.hand_virtual.copy()) for uid, u in s.users.items()}
    virtual_only = {uid: (v, v) for uid, (_, v) in hands.items()}
    props, objects = s.scene.props, s.scene.objects
    if strategy != "weighted":
        assert np.array_equal(np.asarray(weights), object_weights(strategy, owners, "u1"))
        return
    differs = False
    mid = (hands["u2"][0] + hands["u2"][1]) / 2
    radii = sorted(np.linalg.norm(objects - mid, axis=1)[[i for i, o in enumerate(owners) if o == "u2"]])
    for r in [0.05] + [x + 1e-6 for x in radii] + [3.0]:
        kw = dict(props=props, objects=objects, d_valid=0.4, r_region=r, params=PARAMS)
        expected = object_weights("weighted", owners, "u1", hands=hands, **kw)
        assert np.array_equal(weights(0.4, r), expected)
        differs |= not np.array_equal(expected, object_weights("weighted", owners, "u1", hands=virtual_only, **kw))
    assert differs  # the midpoint, not the virtual hand alone


def side_by_side_spec() -> SceneSpec:
    """Each user's prop right under its object, so that a placement keeps no offset."""
    users = (UserSpec("u1", (1.95, 0.05), hand=(0.5, 0.3)), UserSpec("u2", (0.05, 1.95), hand=(1.5, 0.3)))
    objects = [("V1", (0.5, 0.5), "u1"), ("V2", (1.5, 0.5), "u2"), ("V3", (0.5, 1.5), "u1"), ("V4", (1.5, 1.5), "u2")]
    return SceneSpec("side-by-side", Table((2.0, 2.0)), T2, users,
                     (PropSpec("R1", (0.5, 0.5)), PropSpec("R2", (1.5, 0.5)), PropSpec("R3", (1.0, 1.8))),
                     tuple(ObjectSpec(*o) for o in objects))


@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_two_users_placing_at_once_are_not_sent_to_the_same_spot(condition):
    for t1, t2 in [((1.44, 1.58), (1.46, 1.64)), ((1.2, 1.2), (1.25, 1.22)), ((1.02, 1.63), (0.95, 1.72))]:
        s = session(side_by_side_spec(), *condition)
        take(s, "u1", "V1", grab=True)
        take(s, "u2", "V2", grab=True)
        a = one(s.handle(Place("u1", 4.0, t1)), Plan).physical_target
        b = one(s.handle(Place("u2", 4.0, t2)), Plan).physical_target
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) >= 0.10 - 1e-9, (t1, t2, a, b)  # touching is fine


# --- ownership --------------------------------------------------------------------------------

@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_picking_another_users_object_is_refused(condition):
    s = session(held_spec(), *condition)
    for user, obj in [("u1", "V2"), ("u2", "V1"), ("u3", "V4"), ("u1", "V6")]:
        before = snapshot(s)
        out = s.handle(Pick(user, 1.0, obj))
        assert one(out, Error).code == "not_owner" and not of(out, Plan)
        assert_same(before, snapshot(s))
    # and the owner may
    assert one(s.handle(Pick("u2", 2.0, "V2")), Plan).object == "V2"


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_scripted_two_user_runs_move_own_objects_only(condition, seed):
    spec = generate("two-user", seed, 4)
    run = run_one(spec, config(*condition), seed)
    check_run(spec, run)


# --- the same seed, the same result -----------------------------------------------------------

@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_two_user_run_is_reproducible(condition):
    a = run_one(generate("two-user", 5, 5), config(*condition), 5)
    b = run_one(generate("two-user", 5, 5), config(*condition), 5)
    assert without_timing(a) == without_timing(b)
    assert generate("two-user", 5, 5) == generate("two-user", 5, 5)


def test_strategies_make_different_decisions_on_the_same_script():
    """The three strategies see the same script and scene but are not the same planner."""
    runs = {s: run_one(generate("two-user", 5, 10), config("pihr", s), 5) for s in STRATEGIES}
    decisions = {s: json.dumps(r["decisions"]) for s, r in runs.items()}
    assert len(set(decisions.values())) > 1


def test_run_many_does_not_depend_on_the_number_of_workers():
    factory = GeneratedScene("two-user", 3, T2)
    configs = [config(*c) for c in CONDITIONS]
    one_worker = run_many(factory, configs, [0, 1], workers=1, progress=False)
    two_workers = run_many(factory, configs, [0, 1], workers=2, progress=False)
    assert [without_timing(r) for r in one_worker] == [without_timing(r) for r in two_workers]
    assert [(r["method"], r["seed"]) for r in one_worker] == \
        [(condition_id(c), s) for c in CONDITIONS for s in (0, 1)]


# --- the chess scene --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def chess():
    return load_scene(CHESS)


def test_chess_scene_is_the_papers_fig1(chess):
    assert len(chess.objects) == 32 and len(chess.props) == 4
    assert sum(o.owner == "u1" for o in chess.objects) == sum(o.owner == "u2" for o in chess.objects) == 16
    assert len(chess.script) == 34
    owner = {o.id: o.owner for o in chess.objects}
    assert all(owner[m.object] == m.user for m in chess.script)
    assert chess.captures and all(owner[oid] != chess.script[k].user for k, oid in chess.captures)


class Spy:
    """A planner that records which objects the engine was shown at every decision."""

    def __init__(self, inner, log):
        self.inner, self.log = inner, log
        self.name, self.settings, self.thresholds = inner.name, inner.settings, inner.thresholds
        self.uses_upcoming, self.horizon = inner.uses_upcoming, inner.horizon

    def select(self, scene, obj, *args, **kw):
        self.log.append(("pick", scene.object_ids, scene.object_ids[obj]))
        return self.inner.select(scene, obj, *args, **kw)

    def place(self, scene, prop, obj, *args, **kw):
        self.log.append(("place", scene.object_ids, scene.object_ids[obj]))
        return self.inner.place(scene, prop, obj, *args, **kw)


@pytest.mark.parametrize("condition", CONDITIONS, ids=condition_id)
def test_chess_runs_to_the_end_and_captured_pieces_leave_the_board(chess, condition, monkeypatch):
    log: list = []
    real = runner_module.make_planner
    monkeypatch.setattr(runner_module, "make_planner", lambda *a, **k: Spy(real(*a, **k), log))
    run = run_one(chess, config(*condition), 0)
    check_run(chess, run)
    # 33 plies, white's castling being two script moves: 18 moves for u1, 16 for u2
    assert run["moves"] == 34 and run["users"]["u1"]["moves"] == 18 and run["users"]["u2"]["moves"] == 16
    assert len(log) == 68
    captured_at = {oid: k for k, oid in chess.captures}
    for i, (phase, shown, moved) in enumerate(log):
        move = i // 2
        assert moved == chess.script[move].object and phase == ("pick", "place")[i % 2]
        gone = {oid for oid, k in captured_at.items() if k < move}
        assert gone.isdisjoint(shown)  # off the board: not in the engine's view
        assert set(captured_at) - gone <= set(shown)  # still on the board until captured
        assert len(shown) == 32 - len(gone)
        assert moved not in gone
    for k, oid in chess.captures:
        assert all(m.object != oid for m in chess.script[k + 1:])


# --- the generated two-user study -------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 7])
def test_generated_two_user_scene(seed):
    spec = generate("two-user", seed, 6)
    assert len(spec.objects) == 10 and len(spec.props) == 5
    assert [u.id for u in spec.users] == ["u1", "u2"]
    assert sum(o.owner == "u1" for o in spec.objects) == sum(o.owner == "u2" for o in spec.objects) == 5
    corners = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], dtype=float)
    near = []
    for u in spec.users:
        d = np.linalg.norm(corners - np.asarray(u.reset_point), axis=1)
        assert d.min() <= 0.1
        near.append(int(np.argmin(d)))
        assert u.rest_point is not None and 0 < u.rest_point[0] < 2 and 0 < u.rest_point[1] < 2
    assert (near[0] - near[1]) % 4 == 2  # opposite corners
    assert spec.users[0].rest_point != spec.users[1].rest_point
    assert [m.user for m in spec.script] == ["u1", "u2"] * 6
    owner = {o.id: o.owner for o in spec.objects}
    assert all(owner[m.object] == m.user for m in spec.script)
    for m in spec.script:
        assert 0.05 <= m.target[0] <= 1.95 and 0.05 <= m.target[1] <= 1.95


def test_generated_two_user_default_moves_and_layout_independent_of_moves():
    a, b = generate("two-user", 2), generate("two-user", 2, 3)
    assert len(a.script) == 50  # 25 moves each by default (the paper's study 2)
    assert (a.props, a.objects, a.users) == (b.props, b.objects, b.users)
    assert a.script[:6] == b.script


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_next_task_waits_for_the_user_back_at_rest(strategy):
    """Script mode: after u1's move the next task (u2's) comes only once u1's virtual hand is back
    at its rest point."""
    spec = generate("two-user", 1, 2)
    s = Session(spec, make_planner("pihr", spec.thresholds),
                SessionConfig(strategy=strategy, detect_from_pose=False, weighted=PARAMS))
    out = s.start(0.0)
    plan = one(out, Plan)
    assert one(out, Task).user == "u1"
    t = 1.0
    for phase in ("pick", "place"):
        if plan.reset:
            s.handle(ResetDone("u1", t))
        s.handle(Pose("u1", t, tuple(plan.physical_target)))
        out = s.handle((Grabbed if phase == "pick" else Placed)("u1", t))
        t += 1.0
        if phase == "pick":
            plan = one(out, Plan)
    assert of(out, MoveDone) and not of(out, Task)
    u1 = s.users["u1"]
    assert u1.phase == "returning"
    halfway = (np.asarray(u1.hand_real) + (u1.rest_point - u1.idle_offset)) / 2.0
    assert not of(s.handle(Pose("u1", t, tuple(halfway))), Task)
    out = s.handle(Pose("u1", t + 1.0, tuple(u1.rest_point - u1.idle_offset)))
    assert one(out, Task).user == "u2" and one(out, Plan).user == "u2"
    assert s.users["u1"].phase == "idle"


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_placement_pr_starts_from_the_rest_point(strategy):
    """With a rest point, the placement's PR is computed from it (docs/design.md §8): the session's plan is
    the planner's placement with ``next_from_virtual`` = the user's rest point."""
    spec = generate("two-user", 4, 1)
    planner = make_planner("pihr", spec.thresholds)
    s = Session(spec, planner, SessionConfig(strategy=strategy, detect_from_pose=False, weighted=PARAMS))
    plan = one(s.start(0.0), Plan)
    if plan.reset:
        s.handle(ResetDone("u1", 1.0))
    s.handle(Pose("u1", 2.0, tuple(plan.physical_target)))
    u1 = s.users["u1"]
    place = one(s.handle(Grabbed("u1", 3.0)), Plan)
    owners = [o.owner for o in spec.objects]
    hands = {uid: (u.hand_real.copy(), u.hand_virtual.copy()) for uid, u in s.users.items()}
    props, objects = s.scene.props.copy(), s.scene.objects.copy()

    def weights(d_valid, r_region):
        return object_weights(strategy, owners, "u1", hands=hands, props=props, objects=objects,
                              d_valid=d_valid, r_region=r_region, params=PARAMS)
    direct = planner.place(s.scene, u1.prop, u1.obj, spec.script[0].target, origin_real=s.scene.props[u1.prop],
                           origin_virtual=s.scene.objects[u1.obj], weights=weights,
                           next_from_virtual=u1.rest_point)
    assert np.array_equal(place.physical_target, direct.location)
    assert np.array_equal(place.decision.pr, direct.pr)
    from_target = planner.place(s.scene, u1.prop, u1.obj, spec.script[0].target,
                                origin_real=s.scene.props[u1.prop], origin_virtual=s.scene.objects[u1.obj],
                                weights=weights)
    assert not np.array_equal(place.decision.pr, from_target.pr)  # the rest point made a difference


# --- the CLI ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cli_doc(tmp_path_factory):
    path = tmp_path_factory.mktemp("multi") / "two-user.json"
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["simulate", "--generate", "two-user", "--seeds", "2", "--moves", "3", "--strategies",
                   "equivalent,ownership,weighted", "--json", str(path), "--no-progress", "--reset-aware", "off"])
    return rc, buf.getvalue(), json.loads(path.read_text())


def test_cli_two_user_summary_has_every_condition(cli_doc):
    rc, text, doc = cli_doc
    assert rc == 0
    assert set(doc["summary"]) == {"pihr/equivalent", "pihr/ownership", "pihr/weighted", "cc1", "cc2"}
    for entry in doc["summary"].values():
        assert entry["runs"] == 2
        for k in ("reset_rate", "hand_distance_per_move_m", "completion_time_s"):
            assert set(entry[k]) == {"mean", "std"}
    for name in doc["summary"]:
        assert name in text


def test_cli_two_user_runs_have_per_user_metrics(cli_doc):
    _, _, doc = cli_doc
    runs = doc["runs"]
    assert len(runs) == 10 and doc["moves"] == 3
    assert {(r["method"], r["seed"]) for r in runs} == \
        {(c, s) for c in ("pihr/equivalent", "pihr/ownership", "pihr/weighted", "cc1", "cc2") for s in (0, 1)}
    for r in runs:
        assert r["moves"] == 6 and r["redirections"] == 12
        assert set(r["users"]) == {"u1", "u2"}
        for m in r["users"].values():
            assert m["moves"] == 3 and m["redirections"] == 6
            assert 0 <= m["resets"] <= 6 and m["reset_rate"] == pytest.approx(m["resets"] / 6)
            assert m["hand_distance_per_move_m"] > 0
        assert sum(m["resets"] for m in r["users"].values()) == r["resets"]
        spec = generate("two-user", r["seed"], 3)
        check_run(spec, r)


def test_cli_runs_match_run_one(cli_doc):
    """The CLI's runs are run_one's, with the default weighted parameters."""
    _, _, doc = cli_doc
    r = next(r for r in doc["runs"] if r["method"] == "pihr/weighted" and r["seed"] == 1)
    direct = run_one(generate("two-user", 1, 3), RunConfig("pihr", "weighted", named_strategy=True), 1)
    assert without_timing(json.loads(json.dumps(direct))) == without_timing(r)
