"""Warm-up (issue 17, item 4): one throwaway selection and placement before the first real
decision, which changes no decision, no scene, no planner and no random stream."""

from __future__ import annotations

import copy
import math
from typing import ClassVar

import numpy as np
import pytest

from pihr.server.engine import METHODS, EngineSettings, Thresholds, make_planner
from pihr.server.engine.ahead import Upcoming
from pihr.server.engine.warmup import default_tasks, warm_up
from pihr.server.scenes.scenario import generate

T2 = Thresholds.preset("T2")


def untimed(**changes) -> EngineSettings:
    """Settings whose decisions never depend on the clock (no decision budget, where there is one)."""
    settings = EngineSettings(**changes)
    return settings.with_(decision_budget_ms=math.inf) if hasattr(settings, "decision_budget_ms") else settings


def scene_of(seed: int = 3, objects: int = 14, props: int = 6):
    spec = generate("U", seed, 6, T2, n_objects=objects, n_props=props)
    return spec, spec.engine_scene(EngineSettings().footprint)


def decisions(planner, scene, spec) -> list:
    """A short sequence of selections and placements along the spec's script (the scene moves on
    after each), every field that a decision carries."""
    out = []
    hand = np.asarray(spec.users[0].reset_point, dtype=float)
    for move in spec.script:
        obj = int(move.object[1:]) - 1
        up = {"upcoming": Upcoming.alone(scene, hand, hand, target=move.target)} if planner.uses_upcoming else {}
        pick = planner.select(scene, obj, hand, hand, reset_point=hand, **up)
        place = planner.place(scene, pick.prop, obj, move.target, origin_real=scene.props[pick.prop],
                              origin_virtual=scene.objects[obj], reset_point=hand, **up)
        for d in (pick, place):
            out.append((d.kind, d.prop, d.obj, tuple(d.location), d.needs_reset, d.theta, d.gain, d.fallback,
                        None if d.importance is None else tuple(d.importance)))
        scene = scene.with_prop(pick.prop, place.location).with_object(obj, move.target)
        hand = np.asarray(place.location, dtype=float)
    return out


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("reset_aware", [False, True])
def test_a_planner_decides_the_same_after_a_warm_up(method, reset_aware):
    spec, scene = scene_of()
    settings = untimed(reset_aware=reset_aware)
    cold = decisions(make_planner(method, T2, settings), scene, spec)
    planner = make_planner(method, T2, settings)
    warm_up(planner, scene, 2, (0.4, 1.6), hand_real=(1.9, 0.1), reset_point=(1.9, 0.1), rest_point=(1.0, 0.2))
    assert decisions(planner, scene, spec) == cold


@pytest.mark.parametrize("method", sorted(METHODS))
def test_a_warm_up_leaves_the_scene_the_planner_and_the_random_streams_as_they_were(method):
    _, scene = scene_of(seed=5)
    before = copy.deepcopy(scene)
    planner = make_planner(method, T2, untimed())
    attrs = copy.deepcopy(vars(planner))
    np.random.seed(11)
    state = np.random.get_state()
    warm_up(planner, scene)
    assert np.array_equal(scene.props, before.props) and np.array_equal(scene.objects, before.objects)
    assert scene.table == before.table and scene.prop_ids == before.prop_ids
    assert vars(planner).keys() == attrs.keys()
    assert all(vars(planner)[k] == v for k, v in attrs.items())
    after = np.random.get_state()
    assert after[0] == state[0] and np.array_equal(after[1], state[1]) and after[2:] == state[2:]


class Spy:
    """A planner that records what it is asked (in ``log``, which a copy of it shares, and in its
    own ``seen``, which a deep copy does not), and spoils what it is given: the scene's arrays (in
    place, once it has placed) and its own counter (as a replay's cursor would move)."""

    name = "spy"
    log: ClassVar[list] = []

    def __init__(self, uses_upcoming: bool, horizon: int = 0) -> None:
        self.settings = EngineSettings()
        self.uses_upcoming, self.horizon = uses_upcoming, horizon
        Spy.log.clear()
        self.seen: list = []
        self.picks = 0

    def select(self, scene, obj, hand_real, hand_virtual, **kw):
        self.picks += 1
        self.seen.append("select")
        Spy.log.append(("select", obj, np.array(hand_real), kw))
        return make_planner("cc1", T2).select(scene, obj, hand_real, hand_virtual)

    def place(self, scene, prop, obj, target, **kw):
        Spy.log.append(("place", prop, obj, np.array(target), {k: copy.deepcopy(v) for k, v in kw.items()}))
        decision = make_planner("cc1", T2).place(scene, prop, obj, target)
        scene.props[:] = -1.0
        scene.objects[:] = -1.0
        return decision


def test_a_warm_up_is_one_selection_then_its_placement_on_a_copy():
    _, scene = scene_of()
    props, objects = scene.props.copy(), scene.objects.copy()
    spy = Spy(uses_upcoming=False)
    warm_up(spy, scene, 4, (0.5, 0.5), hand_real=(1.2, 0.3), weights=np.ones(scene.n_objects))
    assert np.array_equal(scene.props, props) and np.array_equal(scene.objects, objects)  # the copy was spoilt
    assert spy.picks == 0 and spy.seen == []  # a deep copy of the planner was called
    (kind1, obj, hand, kw1), (kind2, prop, obj2, target, kw2) = Spy.log
    assert (kind1, kind2, obj, obj2) == ("select", "place", 4, 4)
    assert np.array_equal(hand, [1.2, 0.3]) and np.array_equal(target, [0.5, 0.5])
    assert "upcoming" not in kw1 and "upcoming" not in kw2
    assert np.array_equal(kw1["weights"], np.ones(scene.n_objects)) and kw1["reset_point"] is not None
    assert np.array_equal(kw2["origin_real"], props[prop])  # the prop the selection chose, where it stood


def test_a_look_ahead_planner_is_warmed_with_its_whole_horizon():
    _, scene = scene_of()
    spy = Spy(uses_upcoming=True, horizon=3)
    warm_up(spy, scene, 1, (0.7, 0.9))
    (_, _, _, kw1), (_, prop, _, _, kw2) = Spy.log
    up1, up2 = kw1["upcoming"], kw2["upcoming"]
    assert np.array_equal(up1.target, [0.7, 0.9]) and np.array_equal(up2.target, [0.7, 0.9])
    assert [t.obj for t in up1.tasks] == [2, 3, 4] and len(up1.next_users) == 4
    assert np.array_equal(up2.hands_real[0], scene.props[prop]) and np.array_equal(up2.hands_virtual[0],
                                                                                  scene.objects[1])
    given = Upcoming.alone(scene, (0.1, 0.1), (0.1, 0.1))
    spy = Spy(uses_upcoming=True, horizon=3)
    warm_up(spy, scene, 1, (0.7, 0.9), upcoming=given)
    assert Spy.log[0][3]["upcoming"].tasks == () and np.array_equal(Spy.log[0][3]["upcoming"].target, [0.7, 0.9])


def test_made_up_tasks_stay_on_the_table_and_off_the_picked_object():
    _, scene = scene_of()
    tasks = default_tasks(scene, scene.n_objects - 1, 3)
    assert [t.obj for t in tasks] == [0, 1, 2]
    for t in tasks:
        assert np.all(t.target >= scene.table.lo) and np.all(t.target <= scene.table.hi)
    assert default_tasks(scene, 0, 0) == ()
    one = scene.only_objects(np.arange(scene.n_objects) == 0)
    assert default_tasks(one, 0, 3) == ()
